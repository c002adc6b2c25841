"""What a run folder says about itself: the resolved config, provenance, and each invocation."""

from __future__ import annotations

import time
from pathlib import Path

from pydantic import JsonValue

from harvestbench.experiments.config import RunConfig
from harvestbench.run_folder import CONFIG, PROVENANCE, Invocation, Provenance, RunDir


def _now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


def write_run_files(
    cfg: RunConfig, run_dir: Path, argv: list[str], models: list[str], skipped: list[tuple[str, str]] | None = None
) -> None:
    """`config.yaml` and `provenance.json` when the folder starts a run (never overwritten once
    records exist), and one line per invocation in `invocations.jsonl`."""
    run_dir.mkdir(parents=True, exist_ok=True)
    folder = RunDir(run_dir)
    fresh = not folder.has_records()
    prov = provenance(cfg, argv)
    if fresh or not folder.file(CONFIG).is_file():
        folder.write_config(cfg.model_dump(mode="json"))
    if fresh or not folder.file(PROVENANCE).is_file():
        folder.write_provenance(prov)
    # each invocation says what it ran on too: a resumed run may continue on another machine
    lock = prov.lock or {}
    sha, matches = lock.get("sha256"), lock.get("matches")
    folder.append_invocation(Invocation(
        at=_now(), command=argv, models=models, skipped=skipped or [], limit=cfg.limit,
        package_version=prov.package_version, git_revision=prov.git_revision, git_dirty=prov.git_dirty,
        python=prov.python, lock_sha256=sha if isinstance(sha, str) else None,
        lock_matches=matches if isinstance(matches, bool) else None,
    ))  # fmt: skip


def provenance(cfg: RunConfig, argv: list[str]) -> Provenance:
    """What the run ran on (`harvestbench.environment`: every installed distribution, Python,
    platform, git revision and dirty flag, the lock and whether the installed set matches it),
    the datasets and the config. Unknown facts are None, never guessed."""
    from harvestbench.environment import environment
    from harvestbench.vlm.cache import package_version
    from harvestbench.vlm.prompt import TEMPLATE_VERSION

    env = environment()
    from harvestbench.data.suites import AK_FUJI, AK_FUJI_VERSION, SUITES
    from harvestbench.data.synth import GENERATOR_VERSION

    datasets: dict[str, dict[str, JsonValue]] = {}
    for name in cfg.datasets:
        if name in SUITES:
            spec = SUITES[name]
            datasets[name] = {"generator": GENERATOR_VERSION, "seed": spec.seed, "crop": spec.crop, "size": spec.size}
            if spec.canopy_m is not None:
                datasets[name].update(canopy_m=spec.canopy_m, height=spec.height)
        elif name == AK_FUJI:
            datasets[name] = {"importer": AK_FUJI_VERSION, "source": "ak-fuji-rgbd (GRAP-UdL-AT, MIT)"}
        else:
            datasets[name] = {"folder": str(Path(name).resolve())}
    return Provenance(
        package_version=package_version(),
        datasets=datasets,
        git_revision=env["git"]["revision"],
        git_dirty=env["git"]["dirty"],
        python=env["python"]["version"],
        python_build=f"{env['python']['implementation']} {env['python']['build']} ({env['python']['compiler']})",
        platform=env["platform"]["system"],
        machine=env["platform"]["machine"],
        lock=env["lock"],
        dependencies=env["distributions"],
        template_version=TEMPLATE_VERSION,
        seed=cfg.seed,
        command=argv,
        config=cfg.model_dump(mode="json"),
    )
