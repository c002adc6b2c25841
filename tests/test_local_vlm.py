"""Open-weights models in-process (`provider: transformers`): tiny random-weight models of two real
architectures (tests/tiny_vlm.py: LLaVA, Idefics3), saved with their real processors into a
folder and run through `harvestbench run` with a user registry named in the run config."""

from __future__ import annotations

import functools
import io
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from importlib import resources
from pathlib import Path
from typing import Any

import pytest
import yaml
from typer.testing import CliRunner

from harvestbench.cli import app
from harvestbench.records import RECORDS, Record, read_records
from harvestbench.scene import load_scene
from harvestbench.vlm.images import ImageLimits
from harvestbench.vlm.prompt import PromptSpec, render_text
from harvestbench.vlm.route import prompt_spec, scene_images
from tiny_vlm import ARCHITECTURES, build

runner = CliRunner()
MAX_OUT = 8


@pytest.fixture(scope="module")
def weights(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """One folder per architecture (built once for the module)."""
    root = tmp_path_factory.mktemp("weights")
    return {arch: build(arch, root / arch) for arch in ARCHITECTURES}


def _data(synth_dir: Path, tmp_path: Path, names: tuple[str, ...] = ("apple-0", "citrus-0")) -> Path:
    root = tmp_path / "data"
    for name in names:
        shutil.copytree(synth_dir / name, root / name)
    return root


def _registry(path: Path, folders: dict[str, Path], batch_size: int = 1, **options: Any) -> Path:
    opts = {"dtype": "float32", "attn_implementation": "eager", **options}
    models = {
        f"tiny-{arch}": {"provider": "transformers", "model_id": f"tiny/{arch}", "weights": str(folder),
                         "batch_size": batch_size, "options": opts, "params": {"max_output_tokens": MAX_OUT}}
        for arch, folder in folders.items()
    }  # fmt: skip
    path.write_text(json.dumps({"models": models}))
    return path


def _config(tmp_path: Path, data: Path, models: list[str], registry: str = "reg.yaml", **extra: Any) -> Path:
    cfg = {"name": "t", "datasets": [str(data)], "models": models, "arms": [2, 3], "registry": registry, **extra}
    path = tmp_path / "cfg.yaml"
    path.write_text(json.dumps(cfg))
    return path


def _run(cfg: Path, out: Path, *args: str) -> Any:
    return runner.invoke(app, ["run", str(cfg), "--out", str(out), "--no-report", *args])


def _prompt_tokens(folder: Path, rec: Record) -> int:
    """The prompt's tokens as the checkpoint's processor makes them (image tokens included)."""
    from PIL import Image
    from transformers import AutoProcessor

    processor = AutoProcessor.from_pretrained(folder, local_files_only=True)
    scene = load_scene(rec.scene_dir)
    spec = prompt_spec(scene, rec.sample.arms)
    images = scene_images(scene, spec, ImageLimits(max_long_edge=2048, max_bytes=20 * 1024 * 1024))
    content = [*({"type": "image"} for _ in images), {"type": "text", "text": render_text(spec)}]
    text = processor.apply_chat_template([{"role": "user", "content": content}], add_generation_prompt=True)
    pil = [Image.open(io.BytesIO(im.data)).convert("RGB") for im in images]
    return int(processor(text=[text], images=[pil], return_tensors="pt")["input_ids"].shape[1])


@pytest.mark.parametrize("arch", ARCHITECTURES)
def test_a_user_registry_in_the_config_runs_and_batches_give_the_same_replies(
    arch: str, weights: dict[str, Path], synth_dir: Path, tmp_path: Path
) -> None:
    data = _data(synth_dir, tmp_path)
    _registry(tmp_path / "reg.yaml", {arch: weights[arch]}, batch_size=1)
    cfg = _config(tmp_path, data, [f"tiny-{arch}"])
    res = _run(cfg, tmp_path / "b1")
    assert res.exit_code == 0, res.output
    one = {r.key: r for r in read_records(tmp_path / "b1")}
    assert len(one) == 4 and all(r.status == "done" for r in one.values())
    for rec in one.values():
        assert rec.usage is not None and rec.cost_usd is None and not rec.cached
        assert rec.usage.input_tokens == _prompt_tokens(weights[arch], rec)  # image tokens included
        assert rec.usage.output_tokens is not None and 1 <= rec.usage.output_tokens <= MAX_OUT
        assert rec.parse_status in ("failed", "ok", "partial") and rec.latency_s is not None and rec.latency_s > 0
    # batch size 4: the same replies and counts, every sample generated again (no cache)
    _registry(tmp_path / "reg.yaml", {arch: weights[arch]}, batch_size=4)
    res = _run(cfg, tmp_path / "b4", "--no-cache")
    assert res.exit_code == 0, res.output
    four = {r.key: r for r in read_records(tmp_path / "b4")}
    assert set(four) == set(one)
    for key, rec in one.items():
        assert (four[key].reply, four[key].usage) == (rec.reply, rec.usage) and not four[key].cached
    # the cache: the same weights and options hit it
    res = _run(cfg, tmp_path / "again")
    assert res.exit_code == 0 and all(r.cached for r in read_records(tmp_path / "again"))


def test_other_weights_never_hit_the_cache(weights: dict[str, Path], synth_dir: Path, tmp_path: Path) -> None:
    from harvestbench.vlm.providers.weights import LocalOptions, fingerprint

    other = build("llava", tmp_path / "other", seed=1)  # same config and processor, other weights
    assert fingerprint(str(other), LocalOptions()) != fingerprint(str(weights["llava"]), LocalOptions())
    eager = LocalOptions(attn_implementation="eager")
    assert fingerprint(str(other), eager) != fingerprint(str(other), LocalOptions())  # the options count too
    data = _data(synth_dir, tmp_path, ("apple-0",))
    _registry(tmp_path / "reg.yaml", {"llava": weights["llava"]})
    cfg = _config(tmp_path, data, ["tiny-llava"], arms=[2])
    assert _run(cfg, tmp_path / "a").exit_code == 0
    _registry(tmp_path / "reg.yaml", {"llava": other})
    assert _run(cfg, tmp_path / "b").exit_code == 0
    assert not read_records(tmp_path / "b")[0].cached


def test_a_weights_folder_that_cannot_load_is_an_error_before_any_sample(
    weights: dict[str, Path], synth_dir: Path, tmp_path: Path
) -> None:
    data = _data(synth_dir, tmp_path, ("apple-0",))
    bare = tmp_path / "bare"
    shutil.copytree(weights["llava"], bare)
    (bare / "chat_template.jinja").unlink()
    cases = {tmp_path / "absent": "is not a directory", bare: "has no chat template"}
    for folder, why in cases.items():
        _registry(tmp_path / "reg.yaml", {"llava": folder})
        res = _run(_config(tmp_path, data, ["tiny-llava"]), tmp_path / "r")
        assert res.exit_code == 2 and why in res.output, res.output
        assert not (tmp_path / "r" / RECORDS).exists()


def test_a_device_map_without_accelerate_is_an_error_before_any_sample(
    weights: dict[str, Path], synth_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The shipped GLM entry shards with `device_map: auto`, which `transformers` does through the
    `accelerate` package; the lock leaves it out, so without it the run stops before any sample
    and says what to install, rather than failing every sample at load."""
    import importlib.util

    assert importlib.util.find_spec("accelerate") is None  # the locked environment
    data = _data(synth_dir, tmp_path, ("apple-0",))
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text(json.dumps({"name": "g", "datasets": [str(data)], "models": ["glm-4.5v-local"]}))
    monkeypatch.setenv("HARVESTBENCH_GLM_WEIGHTS", str(weights["llava"]))  # stands in for the real folder
    res = _run(cfg, tmp_path / "r")
    assert res.exit_code == 2 and "needs the accelerate package" in res.output, res.output
    assert not (tmp_path / "r" / RECORDS).exists()


def test_the_shipped_local_entries_take_their_folder_from_the_environment(
    weights: dict[str, Path], synth_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    data = _data(synth_dir, tmp_path, ("apple-0",))
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text(json.dumps({"name": "q", "datasets": [str(data)], "models": ["qwen2.5-vl-7b-local"]}))
    monkeypatch.delenv("HARVESTBENCH_QWEN_WEIGHTS", raising=False)
    res = _run(cfg, tmp_path / "r")
    assert res.exit_code == 2 and "HARVESTBENCH_QWEN_WEIGHTS unset" in res.output, res.output
    monkeypatch.setenv("HARVESTBENCH_QWEN_WEIGHTS", str(weights["idefics3"]))  # stands in for the real folder
    res = _run(cfg, tmp_path / "r", "--dry-run")
    assert res.exit_code == 0 and "qwen2.5-vl-7b-local" in res.output and "transformers" in res.output, res.output
    assert "refuses" not in res.output


def test_a_user_entry_replaces_the_shipped_one_and_the_dry_run_says_so(
    weights: dict[str, Path], synth_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from harvestbench.vlm.registry import load_registry

    mine = tmp_path / "mine.yaml"
    mine.write_text(json.dumps({"models": {"qwen2.5-vl-7b-local": {
        "provider": "transformers", "model_id": "tiny", "weights": str(weights["llava"])}}}))  # fmt: skip
    reg = load_registry(mine)
    assert reg["qwen2.5-vl-7b-local"].weights == str(weights["llava"]) and "gpt-4o" in reg  # merged, not replaced
    monkeypatch.setenv("HARVESTBENCH_REGISTRY", str(mine))
    assert load_registry()["qwen2.5-vl-7b-local"].model_id == "tiny"
    monkeypatch.delenv("HARVESTBENCH_REGISTRY")
    cfg = _config(tmp_path, _data(synth_dir, tmp_path, ("apple-0",)), ["qwen2.5-vl-7b-local"], registry="mine.yaml")
    res = _run(cfg, tmp_path / "r", "--dry-run")
    assert res.exit_code == 0, res.output
    assert f"registry: qwen2.5-vl-7b-local: the entry in {mine} replaces the shipped one" in res.output


class Forward:
    """A wrapper around a model class's real `forward` that runs out of memory (a real
    `torch.OutOfMemoryError`) on a prompt of more than one row, and on any row holding `token`."""

    def __init__(self, cls: Any, token: int) -> None:
        self.cls, self.real, self.token, self.rows = cls, cls.forward, token, []

    def __call__(self, model: Any, *args: Any, **kwargs: Any) -> Any:
        import torch

        ids = kwargs.get("input_ids")
        if ids is not None and ids.shape[1] > 1:  # the prompt's forward pass, not a decoding step
            self.rows.append(ids.shape[0])
            if ids.shape[0] > 1 or bool((ids == self.token).any()):
                raise torch.OutOfMemoryError("CUDA out of memory. Tried to allocate 2.00 GiB")
        return self.real(model, *args, **kwargs)


def test_out_of_memory_splits_the_batch_and_a_sample_alone_is_a_resources_error(
    weights: dict[str, Path], synth_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from transformers import AutoTokenizer, LlavaForConditionalGeneration

    tok = AutoTokenizer.from_pretrained(weights["llava"])
    apple, citrus_ids = (set(tok(render_text(PromptSpec(c, 2)))["input_ids"]) for c in ("apple", "citrus"))
    citrus = min(citrus_ids - apple)  # a token only a citrus prompt holds
    wrapper = Forward(LlavaForConditionalGeneration, citrus)

    @functools.wraps(wrapper.real)  # its signature, which `generate` checks its inputs against
    def forward(model: Any, *args: Any, **kwargs: Any) -> Any:
        return wrapper(model, *args, **kwargs)

    monkeypatch.setattr(LlavaForConditionalGeneration, "forward", forward)
    data = _data(synth_dir, tmp_path, ("apple-0", "apple-1", "citrus-0", "citrus-1"))
    _registry(tmp_path / "reg.yaml", {"llava": weights["llava"]}, batch_size=4)
    cfg = _config(tmp_path, data, ["tiny-llava"], arms=[2])
    res = _run(cfg, tmp_path / "r", "--no-cache")  # every sample generated here
    assert res.exit_code == 3, res.output
    assert wrapper.rows == [4, 2, 1, 1, 2, 1, 1], res.output  # halves, down to one sample
    recs = read_records(tmp_path / "r")
    done = sorted(r.sample.scene for r in recs if r.status == "done")
    failed = [r for r in recs if r.status == "error"]
    assert done == ["apple-0", "apple-1"] and sorted(r.sample.scene for r in failed) == ["citrus-0", "citrus-1"]
    for r in failed:
        assert r.error_kind == "resources" and r.metrics is None
        assert "batch size 1" in (r.error or "") and "640x480" in (r.error or "") and "resident" in (r.error or "")
    monkeypatch.setattr(LlavaForConditionalGeneration, "forward", wrapper.real)  # the memory is back
    res = _run(cfg, tmp_path / "r")  # a resources error is retried on resume
    assert res.exit_code == 0, res.output
    latest = {r.key: r for r in read_records(tmp_path / "r")}
    assert len(latest) == 4 and all(r.status == "done" for r in latest.values())


KILLED_RUN = """
import json, pathlib, sys, time
from transformers import GenerationMixin
real = GenerationMixin.generate
records = pathlib.Path(sys.argv[sys.argv.index("--out") + 1]) / "records.jsonl"
def counted(self, *args, **kwargs):
    if records.exists() and records.read_text().count("\\n") >= 2:  # a batch on disk: wait for the kill
        time.sleep(float(sys.argv[2]))
    out = real(self, *args, **kwargs)
    with open(sys.argv[1], "a") as f:
        f.write(json.dumps(int(kwargs["input_ids"].shape[0])) + "\\n")
    return out
GenerationMixin.generate = counted
from harvestbench.cli import app
app(sys.argv[3:])
"""


def _counted_run(script: Path, log: Path, pause: float, cfg: Path, out: Path) -> subprocess.Popen[bytes]:
    args = [sys.executable, str(script), str(log), str(pause), "run", str(cfg), "--out", str(out), "--no-report",
            "--no-cache"]  # fmt: skip
    with (log.parent / "output.txt").open("wb") as output:  # a file: a pipe nobody reads would fill up
        return subprocess.Popen(args, stdout=output, stderr=subprocess.STDOUT, env=os.environ.copy())


def _generated(log: Path) -> int:
    return sum(json.loads(line) for line in log.read_text().splitlines()) if log.exists() else 0


def test_a_killed_run_resumes_without_generating_a_finished_sample_again(
    weights: dict[str, Path], synth_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Killed (SIGKILL) once the first batch's records are on disk; the rerun generates only the
    samples without a record (counted by a wrapper around the model's `generate`; no cache)."""
    from transformers import GenerationMixin

    script = tmp_path / "counted.py"
    script.write_text(KILLED_RUN)
    data = _data(synth_dir, tmp_path, ("apple-0", "apple-1", "citrus-0"))
    _registry(tmp_path / "reg.yaml", {"idefics3": weights["idefics3"]}, batch_size=2)
    cfg, out = _config(tmp_path, data, ["tiny-idefics3"]), tmp_path / "r"
    proc = _counted_run(script, tmp_path / "first.log", 60.0, cfg, out)
    deadline = time.monotonic() + 120
    while not (out / RECORDS).exists() or len((out / RECORDS).read_text().splitlines()) < 2:
        assert proc.poll() is None and time.monotonic() < deadline, (tmp_path / "output.txt").read_text()[-2000:]
        time.sleep(0.2)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    after_kill = {r.key for r in read_records(out) if r.status == "done"}
    assert len(after_kill) == 2 and _generated(tmp_path / "first.log") == 2
    rows, real = [], GenerationMixin.generate

    @functools.wraps(real)
    def counted(model: Any, *args: Any, **kwargs: Any) -> Any:
        rows.append(int(kwargs["input_ids"].shape[0]))
        return real(model, *args, **kwargs)

    monkeypatch.setattr(GenerationMixin, "generate", counted)
    res = _run(cfg, out, "--no-cache")  # the rerun, here
    assert res.exit_code == 0, res.output
    latest = {r.key: r for r in read_records(out)}
    assert len(latest) == 6 and all(r.status == "done" for r in latest.values())
    assert sum(rows) == 6 - len(after_kill) and rows == [2, 2]  # nothing generated twice


def test_on_ray_two_cpu_actors_give_the_local_executors_records(
    weights: dict[str, Path], synth_dir: Path, tmp_path: Path
) -> None:
    """`--executor ray`: the model in two actors (one copy each, one CPU each), fed batches from
    the driver; the records equal the local executor's but for the timing fields."""
    os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"  # keep the cluster on 127.0.0.1
    from ray.cluster_utils import Cluster

    data = _data(synth_dir, tmp_path, ("apple-0", "citrus-0"))
    _registry(tmp_path / "reg.yaml", {"llava": weights["llava"]}, batch_size=2)
    cfg = _config(tmp_path, data, ["tiny-llava"], executor={"model_actors": 2})
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 4, "include_dashboard": False,
                                                            "node_ip_address": "127.0.0.1"})  # fmt: skip
    try:
        res = _run(cfg, tmp_path / "ray", "--no-cache", "--executor", "ray", "--address", cluster.address)
        assert res.exit_code == 0, res.output
    finally:
        cluster.shutdown()
    res = _run(cfg, tmp_path / "local", "--no-cache")
    assert res.exit_code == 0, res.output
    timing = {"latency_s", "started_at", "finished_at", "request_id"}
    on_ray = {r.key: r.model_dump(exclude=timing) for r in read_records(tmp_path / "ray")}
    local = {r.key: r.model_dump(exclude=timing) for r in read_records(tmp_path / "local")}
    assert len(local) == 4 and on_ray == local


def test_ask_takes_the_weights_folder_on_the_command_line(
    weights: dict[str, Path], synth_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("HARVESTBENCH_QWEN_WEIGHTS", raising=False)
    # the shipped entry as it is but for its 4,096 output tokens, which a random tiny model
    # spends in full (minutes on a CPU): the registry merged over the shipped one
    shipped = yaml.safe_load((resources.files("harvestbench") / "configs" / "models.yaml").read_text())
    entry = shipped["models"]["qwen2.5-vl-7b-local"]
    entry["params"] = {**entry["params"], "max_output_tokens": MAX_OUT}
    (tmp_path / "reg.yaml").write_text(json.dumps({"models": {"qwen2.5-vl-7b-local": entry}}))
    monkeypatch.setenv("HARVESTBENCH_REGISTRY", str(tmp_path / "reg.yaml"))
    scene = str(synth_dir / "apple-0")
    res = runner.invoke(app, ["ask", scene, "--model", "qwen2.5-vl-7b-local", "--json", "--no-cache"])
    assert res.exit_code == 2 and "HARVESTBENCH_QWEN_WEIGHTS unset" in res.output, res.output
    res = runner.invoke(app, ["ask", scene, "--model", "qwen2.5-vl-7b-local", "--json", "--no-cache",
                              "--weights", str(weights["idefics3"])])  # fmt: skip
    assert res.exit_code == 0, res.output
    rec = json.loads(res.stdout.strip().splitlines()[-1])
    assert rec["status"] == "done" and rec["usage"]["input_tokens"] > 0 and rec["cost_usd"] is None
