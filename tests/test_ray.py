"""The Ray executor on a real multi-node Ray cluster on this machine (a head with no CPUs and two
one-CPU worker nodes, all on 127.0.0.1): the same records as the local executor, scenes through
the object store, a worker node killed mid-run, the driver killed and resumed."""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

# Ray replaces a loopback address by the machine's own unless told it runs on one host only; this
# cluster must stay on 127.0.0.1.
os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"

import ray
from ray.cluster_utils import Cluster
from typer.testing import CliRunner

from fake_providers import FakeProviderServer
from harvestbench.cli import app
from harvestbench.data.samples import samples_of
from harvestbench.experiments.config import load_config
from harvestbench.experiments.executors import make_executor
from harvestbench.experiments.executors.ray_executor import RayExecutor, pack_scene, scene_on_worker
from harvestbench.experiments.run import run_experiment
from harvestbench.records import Record, read_records
from loopback import loopback_registry as _registry
from loopback import plan_reply as _reply

FAKE_KEY = "sk-test-HBSECRET0123456789"
LOOPBACK = {"node_ip_address": "127.0.0.1"}
runner = CliRunner()


@pytest.fixture(scope="module")
def cluster() -> Iterator[Cluster]:
    fast_death = {"health_check_period_ms": 500, "health_check_failure_threshold": 3}  # a dead node found in ~2 s
    head = {"num_cpus": 0, "include_dashboard": False, "_system_config": fast_death, **LOOPBACK}
    c = Cluster(initialize_head=True, head_node_args=head)
    for _ in range(2):
        c.add_node(num_cpus=1, **LOOPBACK)
    c.wait_for_nodes()
    ray.init(address=c.address, log_to_driver=False)
    yield c
    ray.shutdown()
    c.shutdown()


@pytest.fixture()
def server() -> Iterator[FakeProviderServer]:
    with FakeProviderServer() as srv:
        yield srv


def _config(tmp_path: Path, data: Path, **extra: object) -> Path:
    cfg = {
        "name": "t",
        "datasets": [str(data)],
        "planners": ["optimal", "traditional", "zone"],
        "models": ["local-fake"],
        "arms": [2],
        "threads": 1,
        "lift_depth": True,
        **extra,
    }
    path = tmp_path / "cfg.yaml"
    path.write_text(json.dumps(cfg))
    return path


def _small(synth_dir: Path, tmp_path: Path, names: tuple[str, ...] = ("apple-0", "apple-1", "citrus-0")) -> Path:
    """A dataset of the smaller synthetic scenes (the optimal planner proves them at once)."""
    root = tmp_path / "data"
    for name in names:
        shutil.copytree(synth_dir / name, root / name)
    return root


def _plan(rec: Record) -> dict[str, Any]:
    """The plan without the solver's own timings."""
    return {k: v for k, v in (rec.plan.to_json() if rec.plan else {}).items() if k != "solver"}


def _by_key(run_dir: Path) -> dict[str, Record]:
    return {r.key: r for r in read_records(run_dir)}


def test_ray_run_gives_the_local_executors_records(
    cluster: Cluster, tmp_path: Path, synth_dir: Path, server: FakeProviderServer, monkeypatch: pytest.MonkeyPatch
) -> None:
    server.state.reply = _reply(2)
    monkeypatch.setenv("HB_TEST_FAKE_KEY", FAKE_KEY)
    cfg, reg = _config(tmp_path, _small(synth_dir, tmp_path)), _registry(tmp_path, server.url)
    common = ["--registry", str(reg), "--no-report", "--no-cache"]
    res = runner.invoke(app, ["run", str(cfg), "--out", str(tmp_path / "ray"), *common,
                              "--executor", "ray", "--address", cluster.address])  # fmt: skip
    assert res.exit_code == 0, res.output
    assert server.state.calls == 3  # one call per model sample, made from the driver
    res = runner.invoke(app, ["run", str(cfg), "--out", str(tmp_path / "local"), *common])
    assert res.exit_code == 0, res.output
    on_ray, local = _by_key(tmp_path / "ray"), _by_key(tmp_path / "local")
    assert set(on_ray) == set(local) and len(local) == 3 * 4
    assert Counter(r.method for r in on_ray.values()) == {"optimal": 3, "traditional": 3, "zone": 3, "local-fake": 3}
    for key, rec in local.items():
        other = on_ray[key]
        assert other.status == rec.status == "done"
        assert other.metrics == rec.metrics and other.metrics_depth_lifted == rec.metrics_depth_lifted, key
        assert _plan(other) == _plan(rec) and other.parse_status == rec.parse_status
        assert other.perception == rec.perception and (rec.perception is not None) == (rec.method == "traditional")
        assert (other.scene_dir, other.image_sha256, other.prompt_sha256) == (
            rec.scene_dir,
            rec.image_sha256,
            rec.prompt_sha256,
        )


def test_a_scene_reaches_a_worker_through_the_object_store(cluster: Cluster, tmp_path: Path, synth_dir: Path) -> None:
    """The driver reads the scene once; the worker writes its own copy from the object store,
    so the task runs even when the driver's folder is gone (no shared file system)."""
    folder = tmp_path / "apple-0"
    shutil.copytree(synth_dir / "apple-0", folder)
    shipped = ray.put(pack_scene(folder))
    shutil.rmtree(folder)
    where, scene_id, node = ray.get(scene_on_worker.remote(str(folder), shipped))
    assert scene_id == "apple-0" and not Path(where).is_relative_to(tmp_path) and Path(where).name == "apple-0"
    assert node != ray.get_runtime_context().get_node_id()  # a worker node, not the driver's


def test_tasks_larger_than_every_node_are_refused_before_anything_runs(
    cluster: Cluster, tmp_path: Path, synth_dir: Path
) -> None:
    from harvestbench.experiments.executors import RunContext

    cfg = load_config(_config(tmp_path, _small(synth_dir, tmp_path, ("apple-0",)), planners=["zone"], models=[]))
    emitted: list[Record] = []
    with pytest.raises(ValueError, match=r"need 2 CPUs .* largest node of the Ray cluster has 1"):
        RayExecutor(cluster.address, cpus_per_task=2).run(samples_of(cfg, []), RunContext(cfg), emitted.append)
    assert emitted == []


def test_executor_config_and_factory(tmp_path: Path) -> None:
    path = tmp_path / "c.yaml"
    path.write_text(json.dumps({"name": "x", "datasets": ["d"], "executor": {"kind": "ray", "cpus_per_task": 2}}))
    cfg = load_config(path)
    assert (cfg.executor.kind, cfg.executor.cpus_per_task, cfg.executor.address) == ("ray", 2, None)
    executor = make_executor("ray", "127.0.0.1:1", 2)
    assert isinstance(executor, RayExecutor) and executor.cpus_per_task == 2
    path.write_text(json.dumps({"name": "x", "datasets": ["d"], "executor": {"kind": "dask"}}))
    with pytest.raises(ValueError, match=r"executor\.kind"):
        load_config(path)


def test_the_local_executor_never_imports_ray(tmp_path: Path, synth_dir: Path) -> None:
    cfg = _config(tmp_path, _small(synth_dir, tmp_path, ("apple-0",)), planners=["zone"], models=[])
    code = (
        "import sys; from harvestbench.cli import main; sys.argv = ['harvestbench', 'run', sys.argv[1], "
        "'--out', sys.argv[2], '--no-report']\n"
        "try:\n    main()\nexcept SystemExit as e:\n    assert not e.code, e.code\n"
        "assert 'ray' not in sys.modules, 'ray was imported'\n"
    )
    proc = subprocess.run([sys.executable, "-c", code, str(cfg), str(tmp_path / "r")], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert len(read_records(tmp_path / "r")) == 1


def test_executor_ray_without_an_address_starts_a_local_instance(tmp_path: Path, synth_dir: Path) -> None:
    cfg = _config(tmp_path, _small(synth_dir, tmp_path, ("apple-0",)), planners=["zone", "optimal"], models=[])
    cmd = [sys.executable, "-m", "harvestbench.cli", "run", str(cfg), "--out", str(tmp_path / "r"), "--no-report",
           "--executor", "ray"]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "ray: 2 done, 0 failed, 0 running; per node done/failed: " in proc.stderr  # the per-node line
    assert [r.status for r in read_records(tmp_path / "r")] == ["done", "done"]


def _run_cli(cfg: Path, out: Path, reg: Path, address: str | None, *extra: str) -> subprocess.Popen[bytes]:
    """`harvestbench run` on Ray in its own process group (no address: a fresh local instance)."""
    env = {**os.environ, "HB_TEST_FAKE_KEY": FAKE_KEY}
    cmd = [sys.executable, "-m", "harvestbench.cli", "run", str(cfg), "--out", str(out), "--registry", str(reg),
           "--no-report", "--executor", "ray", *(["--address", address] if address else []), *extra]  # fmt: skip
    return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True)


def test_driver_killed_mid_run_resumes_with_nothing_lost_duplicated_or_called_twice(
    cluster: Cluster, tmp_path: Path, synth_dir: Path, server: FakeProviderServer
) -> None:
    server.state.reply = _reply(2)
    server.state.delay_s = 0.3
    cfg = _config(tmp_path, synth_dir, planners=["optimal", "zone"], variants=["V1", "V3"], lift_depth=False)
    reg, run_dir = _registry(tmp_path, server.url), tmp_path / "killed"
    n_models, n_all = 12, 12 + 12
    proc = _run_cli(cfg, run_dir, reg, cluster.address)
    deadline = time.time() + 90
    while time.time() < deadline and proc.poll() is None:
        if sum(r.sample.kind == "model" for r in read_records(run_dir)) >= 3:
            break
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    before = read_records(run_dir)
    finished_models = {r.key: r for r in before if r.sample.kind == "model"}
    assert 3 <= len(finished_models) < n_models, "the kill must land in the middle of the model samples"
    calls_before = server.state.calls
    resumed = _run_cli(cfg, run_dir, reg, cluster.address)
    out, _ = resumed.communicate(timeout=120)
    assert resumed.returncode == 0, out.decode()
    records = read_records(run_dir)
    keys = [r.key for r in records]
    assert len(keys) == len(set(keys)) == n_all, "no sample lost, none duplicated"
    assert all(r.status == "done" for r in records)
    assert {k: r.to_json() for k, r in finished_models.items()} == {
        r.key: r.to_json() for r in records if r.key in finished_models
    }
    # every model sample was called once; only a call in flight at the kill (concurrency 1) may
    # have been made twice, and none of a sample that was finished
    assert server.state.calls <= n_models + 1 and calls_before >= len(finished_models)
    texts = Counter(json.dumps(s.body.get("messages"), sort_keys=True) for s in server.state.seen)
    assert len(texts) == n_models and sum(texts.values()) == server.state.calls


class _KillsAWorkerNode(RayExecutor):
    """The Ray executor, removing (no graceful stop) a worker node that has already recorded a
    sample, when the third record arrives: its worker process is warm and busy with the next task."""

    def __init__(self, cluster: Cluster) -> None:
        super().__init__(cluster.address)
        self.cluster = cluster
        self.killed: str | None = None

    def run(self, samples: Any, ctx: Any, emit: Any) -> None:
        seen = 0

        def killing_emit(rec: Record) -> None:
            nonlocal seen
            seen += 1
            if seen >= 3 and self.killed is None:
                busy = [n for n in self.cluster.worker_nodes if n.node_id in self.by_node]
                if busy:
                    self.killed = busy[0].node_id
                    self.cluster.remove_node(busy[0], allow_graceful=False)
            emit(rec)

        super().run(samples, ctx, killing_emit)


def test_a_worker_node_killed_mid_run_has_its_tasks_retried(cluster: Cluster, tmp_path: Path, synth_dir: Path) -> None:
    cfg = load_config(_config(tmp_path, synth_dir, planners=["optimal", "zone"], models=[], arms=[2, 3]))
    executor = _KillsAWorkerNode(cluster)
    summary = run_experiment(cfg, tmp_path / "run", [], executor=executor)
    records = read_records(tmp_path / "run")
    keys = [r.key for r in records]
    assert len(keys) == len(set(keys)) == len(samples_of(cfg, [])) == 6 * 2 * 2
    assert summary.done == len(keys) and all(r.status == "done" for r in records)
    # the victim died while both nodes were busy (4 tasks in flight for 2 CPUs, 22 samples left):
    # its task ran again on the other node, which finished the run
    assert executor.killed is not None
    for _ in range(300):  # the GCS marks the node dead within a few health checks
        alive = [n["NodeID"] for n in ray.nodes() if n["Alive"] and n["Resources"].get("CPU")]
        if executor.killed not in alive:
            break
        time.sleep(0.1)
    assert executor.killed not in alive
    assert len(alive) == 1 and alive[0] in executor.by_node


def test_progress_shows_running_tasks_and_per_node_counts(cluster: Cluster, tmp_path: Path, synth_dir: Path) -> None:
    from harvestbench.experiments.executors import RunContext

    cfg = load_config(_config(tmp_path, _small(synth_dir, tmp_path, ("apple-0", "apple-1")), planners=["zone"],
                              models=[]))  # fmt: skip
    executor = RayExecutor(cluster.address)
    seen: list[str] = []
    executor.run(samples_of(cfg, []), RunContext(cfg), lambda rec: seen.append(executor.status()))
    assert len(seen) == 2
    per_node = re.fullmatch(r"\| 0 running; per node done/failed: (.*)", seen[-1])
    assert per_node is not None, seen
    counts = {n: tuple(map(int, c.split("/"))) for n, c in (p.split(" ") for p in per_node.group(1).split(", "))}
    workers = {n["NodeID"][:8] for n in ray.nodes() if n.get("Alive")}
    assert (
        set(counts) <= workers and sum(d for d, _ in counts.values()) == 2 and all(f == 0 for _, f in counts.values())
    )


def _descendants(pid: int) -> list[int]:
    """Every process below `pid`, from /proc (Linux)."""
    children: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            parent = int(stat.read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):  # a process that ended meanwhile
            continue
        children.setdefault(parent, []).append(int(stat.parent.name))
    found, todo = [], [pid]
    while todo:
        kids = children.get(todo.pop(), [])
        found += kids
        todo += kids
    return found


def _victim(pids: list[int], victim: str) -> list[int]:
    """The raylet (by its name) or the Ray driver process (`multiprocessing` spawn) among `pids`."""
    found = []
    for pid in pids:
        try:
            name = Path(f"/proc/{pid}/comm").read_text().strip()
            cmdline = Path(f"/proc/{pid}/cmdline").read_bytes()
        except OSError:
            continue
        if (name == "raylet") if victim == "raylet" else (b"spawn_main" in cmdline):
            found.append(pid)
    return found


@pytest.mark.parametrize("victim", ["raylet", "driver"])
def test_the_raylet_or_the_driver_killed_mid_run_gives_every_sample_a_record_exit_3_and_a_rerun_finishes(
    tmp_path: Path, synth_dir: Path, server: FakeProviderServer, victim: str
) -> None:
    """Issue 23: the raylet of the run's own local instance, or the Ray driver process itself, is
    SIGKILLed while planner tasks and model calls are in flight. Whoever notices first (the
    driver's watch, or the run's process seeing the driver process end, as when Ray ends it),
    every unfinished sample gets a one-line `worker` error record, the summary is printed, exit
    3, and a rerun finishes exactly those samples."""
    server.state.reply = _reply(2)
    server.state.delay_s = 0.5  # 12 model calls one at a time: about 6 s of them
    cfg = _config(tmp_path, synth_dir, planners=["optimal", "zone"], variants=["V1", "V3"], lift_depth=False)
    reg, run_dir = _registry(tmp_path, server.url), tmp_path / "run"
    n_all = 12 + 12
    proc = _run_cli(cfg, run_dir, reg, None, "--no-cache")  # no address: a local instance of its own
    try:
        deadline = time.time() + 120
        while time.time() < deadline and proc.poll() is None:
            if any(r.sample.kind == "model" for r in read_records(run_dir)):
                break
            time.sleep(0.05)
        assert proc.poll() is None, "the run must still be going"
        victims = _victim(_descendants(proc.pid), victim)
        assert len(victims) == 1, f"the run has one {victim} process"
        os.kill(victims[0], signal.SIGKILL)
        out, _ = proc.communicate(timeout=120)
    finally:
        with contextlib.suppress(ProcessLookupError):  # what is left of that instance
            os.killpg(proc.pid, signal.SIGKILL)
    text = out.decode()
    assert proc.returncode == 3, text
    records = read_records(run_dir)
    keys = [r.key for r in records]
    assert len(keys) == len(set(keys)) == n_all, "every sample has one record"
    done = {r.key for r in records if r.status == "done"}
    errors = [r for r in records if r.status == "error"]
    assert done and errors and len(done) + len(errors) == n_all
    assert all(r.error_kind == "worker" and r.error and "\n" not in r.error for r in errors), errors
    said = {"raylet": ("stopped answering", "driver process ended"), "driver": ("ended (killed by signal 9)",)}
    assert all(any(words in (r.error or "") for words in said[victim]) for r in errors), errors
    assert re.search(rf"{n_all} samples: 0 already done, {len(done)} done now, {len(errors)} errors", text), text
    again = _run_cli(cfg, run_dir, reg, None, "--no-cache")
    try:
        out, _ = again.communicate(timeout=180)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(again.pid, signal.SIGKILL)
    text = out.decode()
    assert again.returncode == 0, text
    assert re.search(rf"{n_all} samples: {len(done)} already done, {len(errors)} done now, 0 errors", text), text
    final = read_records(run_dir)
    assert len(final) == n_all + len(errors), "no done sample ran again"
    assert {r.key for r in final[n_all:]} == {r.key for r in errors} and all(r.status == "done" for r in final[n_all:])
