"""Faults of the machine, not of the model (issue 23): one writer per run folder, outputs whole
or absent, and one clear line with exit status 4 for no space, no permission, not a directory
and a name the file system cannot encode; the same command resumes once the cause is gone."""

from __future__ import annotations

import errno
import fcntl
import hashlib
import json
import os
import random
import resource
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from typer.testing import CliRunner

from fake_providers import FakeProviderServer
from harvestbench.atomic import recover
from harvestbench.cli import app
from harvestbench.records import RECORDS
from loopback import loopback_registry
from recs import read_records

EXIT_FAULT = 4
ENV = {"HB_TEST_FAKE_KEY": "sk-test-HBSECRET0123456789"}


def _config(tmp: Path, data: Path, models: list[str], **extra: object) -> Path:
    cfg = {"name": "mf", "datasets": [str(data)], "planners": ["zone"], "models": models, "variants": ["V1"],
           "arms": [2], "figures": [], **extra}  # fmt: skip
    path = tmp / "cfg.yaml"
    path.write_text(json.dumps(cfg))
    return path


def _cmd(*args: str | bytes) -> list[str | bytes]:
    return [sys.executable, "-m", "harvestbench.cli", *args]


def _cli(*args: str | bytes, **kw: object) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, **ENV}
    return subprocess.run(_cmd(*args), capture_output=True, text=True, errors="replace", timeout=240, env=env, **kw)  # type: ignore[call-overload,no-any-return]


def _start(*args: str | bytes) -> subprocess.Popen[str]:
    env = {**os.environ, **ENV}
    return subprocess.Popen(_cmd(*args), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)


def _one_fault_line(res: subprocess.CompletedProcess[str], *needles: str) -> None:
    assert res.returncode == EXIT_FAULT, (res.returncode, res.stdout + res.stderr)
    assert "Traceback" not in res.stderr, res.stderr
    errors = [ln for ln in res.stderr.splitlines() if ln.startswith("error: ")]
    assert len(errors) == 1, res.stderr
    for n in needles:
        assert n in errors[0], (n, errors[0])


def _leftovers(root: Path) -> list[Path]:
    return [p for p in root.rglob("*") if p.name.endswith((".tmp", ".hbtmp"))]


def _keys_once(run_dir: Path, n: int) -> None:
    keys = [r["key"] for r in read_records(run_dir)]
    assert len(keys) == len(set(keys)) == n, (len(keys), len(set(keys)))


@pytest.fixture()
def server() -> Iterator[FakeProviderServer]:
    with FakeProviderServer() as srv:
        yield srv


def _wait_started(run_dir: Path, proc: subprocess.Popen[str]) -> None:
    """Until the first run holds the folder (its lock names it) or has written a record."""
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and proc.poll() is None:
        lock = run_dir / ".lock"
        if (lock.is_file() and lock.stat().st_size) or (run_dir / RECORDS).is_file():
            return
        time.sleep(0.05)


def test_a_second_run_on_a_held_folder_refuses_or_waits_and_each_call_is_paid_once(
    tmp_path: Path, synth_dir: Path, server: FakeProviderServer
) -> None:
    server.state.delay_s = 1.0  # six model calls, one at a time: the first run lasts > 6 s
    reg = loopback_registry(tmp_path, server.url)
    cfg = _config(tmp_path, synth_dir, ["local-fake"])
    run_dir = tmp_path / "run"
    args = ("run", str(cfg), "--out", str(run_dir), "--registry", str(reg), "--no-report")
    first = _start(*args)
    _wait_started(run_dir, first)
    second = _cli(*args)  # refused at once, naming the holder
    waiter = _start(*args, "--wait")  # waits for the first, then finds every sample done
    out, err = first.communicate(timeout=240)
    assert first.returncode == 0, out + err
    _one_fault_line(second, str(run_dir), f"pid {first.pid}", "started ", "--wait")
    w_out, w_err = waiter.communicate(timeout=240)
    assert waiter.returncode == 0, w_out + w_err
    assert "12 already done, 0 done now" in w_out, w_out
    _keys_once(run_dir, 12)
    assert server.state.calls == 6  # each model call once


def test_two_new_runs_started_at_once_get_different_folders(
    tmp_path: Path, synth_dir: Path, server: FakeProviderServer
) -> None:
    server.state.delay_s = 0.5
    reg = loopback_registry(tmp_path, server.url)
    cfg = _config(tmp_path, synth_dir, ["local-fake"])
    base = tmp_path / "run"
    # --no-cache: the two runs share one response cache, so with it the second could take some of
    # the first's replies from it and the call count would depend on timing
    args = ("run", str(cfg), "--out", str(base), "--registry", str(reg), "--no-report", "--new", "--no-cache")
    procs = [_start(*args) for _ in range(2)]
    outs = [p.communicate(timeout=240) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outs
    folders = sorted(ln.split("run folder: ")[1] for _, err in outs for ln in err.splitlines() if "run folder: " in ln)
    assert folders == [str(base), str(base) + "-2"], outs
    for f in folders:
        _keys_once(Path(f), 12)
    assert server.state.calls == 12  # each run's 6 model samples called once


def test_a_file_system_that_cannot_lock_is_refused_unless_no_lock(
    tmp_path: Path, synth_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def no_locks(fd: int, op: int) -> None:
        raise OSError(errno.ENOLCK, os.strerror(errno.ENOLCK))

    monkeypatch.setattr(fcntl, "flock", no_locks)
    cfg = _config(tmp_path, synth_dir, [], scenes=["apple-0"])
    run_dir = tmp_path / "run"
    res = CliRunner().invoke(app, ["run", str(cfg), "--out", str(run_dir), "--no-report"])
    assert res.exit_code == EXIT_FAULT and "cannot lock" in res.output and "--no-lock" in res.output, res.output
    assert not (run_dir / RECORDS).exists()
    res = CliRunner().invoke(app, ["run", str(cfg), "--out", str(run_dir), "--no-report", "--no-lock"])
    assert res.exit_code == 0, res.output
    _keys_once(run_dir, 1)


def _fill(root: Path, leave: int) -> Path:
    """Fill the file system of `root` but `leave` bytes."""
    filler = root / "filler"
    with filler.open("wb") as fh:
        try:
            while True:
                fh.write(b"\0" * 65536)
                fh.flush()
        except OSError as exc:
            assert exc.errno == errno.ENOSPC
    size = filler.stat().st_size
    os.truncate(filler, max(0, size - leave))
    return filler


def _pages(*paths: Path) -> int:
    return sum(-(-p.stat().st_size // 4096) * 4096 for p in paths)


def test_a_full_disk_is_one_line_cuts_no_record_and_the_same_command_resumes(tmp_path: Path, synth_dir: Path) -> None:
    cfg = _config(tmp_path, synth_dir, [])
    probe = tmp_path / "probe"  # the sizes a run writes, on the ordinary disk
    assert _cli("run", str(cfg), "--out", str(probe), "--no-report").returncode == 0
    disk = tmp_path / "disk"
    disk.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=4m", "tmpfs", str(disk)]).returncode == 0
    run_dir = disk / "run"
    args = ("run", str(cfg), "--out", str(run_dir))
    try:
        if mounted:
            fixed = _pages(*(probe / n for n in ("config.yaml", "provenance.json", "invocations.jsonl")))
            filler = _fill(disk, fixed + 4096 + _pages(probe / RECORDS) // 2)
            res = _cli(*args)
        else:  # no tmpfs here: a file-size limit makes the records file "full" half way
            filler = None
            limit = (probe / RECORDS).stat().st_size // 2

            def small_files() -> None:
                signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
                resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

            res = _cli(*args, preexec_fn=small_files)
        _one_fault_line(res, str(run_dir))
        assert ("No space left on device" if mounted else "File too large") in res.stderr
        assert (run_dir / RECORDS).read_bytes().endswith(b"\n")  # no torn line
        kept = len(read_records(run_dir))
        assert 0 < kept < 6 and not _leftovers(run_dir)
        if filler is not None:
            filler.unlink()
        res = _cli(*args)
        assert res.returncode == 0, res.stdout + res.stderr
        assert f"{kept} already done, {6 - kept} done now" in res.stdout
        _keys_once(run_dir, 6)
        report = (run_dir / "report.html").read_bytes()
        if filler is not None:  # a full disk while the report is rebuilt: the old one stays whole
            filler = _fill(disk, 0)
            (run_dir / ".report-stamp.json").unlink()  # a stale report: the rerun rebuilds it
            res = _cli(*args)
            _one_fault_line(res, "the report could not be built", "No space left on device")
            assert (run_dir / "report.html").read_bytes() == report and not _leftovers(run_dir)
            filler.unlink()
    finally:
        if mounted:
            subprocess.run(["umount", str(disk)], check=True)


def test_an_immutable_folder_and_a_plain_file_are_one_line_and_resume(tmp_path: Path, synth_dir: Path) -> None:
    assert shutil.which("chattr"), "e2fsprogs (chattr) is needed for a permission fault as root"
    data = tmp_path / "data"
    shutil.copytree(synth_dir / "apple-0", data / "apple-0")
    cfg = _config(tmp_path, data, [])
    run_dir = tmp_path / "run"
    assert _cli("run", str(cfg), "--out", str(run_dir), "--no-report").returncode == 0
    shutil.copytree(synth_dir / "apple-1", data / "apple-1")  # a second scene to run
    subprocess.run(["chattr", "-R", "+i", str(run_dir)], check=True)
    try:
        res = _cli("run", str(cfg), "--out", str(run_dir))
        _one_fault_line(res, str(run_dir), "Operation not permitted")
    finally:
        subprocess.run(["chattr", "-R", "-i", str(run_dir)], check=True)
    res = _cli("run", str(cfg), "--out", str(run_dir))
    assert res.returncode == 0 and "1 already done, 1 done now" in res.stdout, res.stdout + res.stderr
    plain = tmp_path / "plain"
    plain.write_text("not a folder")
    res = _cli("run", str(cfg), "--out", str(plain))
    _one_fault_line(res, str(plain), "not a directory")
    assert plain.read_text() == "not a folder"


def _outputs(run_dir: Path) -> dict[str, str]:
    files = [run_dir / "report.html", *sorted((run_dir / "tables").glob("*")), *sorted((run_dir / "figures").glob("*"))]
    return {str(p.relative_to(run_dir)): hashlib.sha256(p.read_bytes()).hexdigest() for p in files if p.is_file()}


def _sizes(run_dir: Path) -> dict[str, int]:
    files = [run_dir / "report.html", *(run_dir / "tables").glob("*"), *(run_dir / "figures").glob("*")]
    return {str(p): p.stat().st_size for p in files if p.is_file()}


def test_sigkill_during_report_leaves_the_old_report_or_the_new_never_a_mix(tmp_path: Path, synth_dir: Path) -> None:
    cfg = _config(tmp_path, synth_dir, [], figures=["harvested_vs_delta", "errors"])
    run_dir = tmp_path / "run"
    assert _cli("run", str(cfg), "--out", str(run_dir), "--no-report").returncode == 0
    lines = (run_dir / RECORDS).read_text().splitlines(keepends=True)
    old_dir, new_dir = tmp_path / "old", tmp_path / "new"
    shutil.copytree(run_dir, new_dir)
    (run_dir / RECORDS).write_text("".join(lines[:3]))  # the old report: half the records
    assert _cli("report", str(run_dir)).returncode == 0
    shutil.copytree(run_dir, old_dir)
    t0 = time.monotonic()
    assert _cli("report", str(new_dir)).returncode == 0
    full = time.monotonic() - t0
    old, new = _outputs(old_dir), _outputs(new_dir)
    assert old != new
    rng = random.Random(23)
    for i in range(6):
        shutil.rmtree(run_dir)
        shutil.copytree(old_dir, run_dir)
        (run_dir / RECORDS).write_text("".join(lines))
        before = {p: os.stat(p).st_mtime_ns for p in _sizes(run_dir)}
        proc = _start("report", str(run_dir))
        if i % 2:  # at a random moment
            time.sleep(rng.uniform(0.0, full))
        else:  # soon after it starts writing
            while (
                proc.poll() is None
                and {p: os.stat(p).st_mtime_ns for p in _sizes(run_dir)} == before
                and not [p for p in run_dir.iterdir() if p.name.endswith(".hbtmp")]
            ):
                time.sleep(0.002)
            time.sleep(rng.uniform(0.0, 0.3))
        proc.kill()
        proc.communicate()
        recover(run_dir, "tables", "figures")  # what the next report does first
        assert 0 not in _sizes(run_dir).values(), (i, _sizes(run_dir))
        assert _outputs(run_dir) in (old, new), i
        assert not _leftovers(run_dir)


def _report_lock_held(run_dir: Path) -> bool:
    fd = os.open(run_dir / ".report.lock", os.O_RDWR | os.O_CREAT, 0o666)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    finally:
        os.close(fd)  # a lock this probe took goes with its descriptor
    return False


def test_two_reports_at_once_one_waits_and_the_folder_ends_with_the_newer_whole(
    tmp_path: Path, synth_dir: Path
) -> None:
    cfg = _config(tmp_path, synth_dir, [], figures=["harvested_vs_delta", "errors"])
    run_dir, new_dir = tmp_path / "run", tmp_path / "new"
    assert _cli("run", str(cfg), "--out", str(run_dir), "--no-report").returncode == 0
    lines = (run_dir / RECORDS).read_text().splitlines(keepends=True)
    shutil.copytree(run_dir, new_dir)
    assert _cli("report", str(new_dir)).returncode == 0
    new = _outputs(new_dir)
    (run_dir / RECORDS).write_text("".join(lines[:3]))
    first = _start("report", str(run_dir))  # reads three records, once it holds the report lock
    deadline = time.monotonic() + 60
    while not _report_lock_held(run_dir) and first.poll() is None and time.monotonic() < deadline:
        time.sleep(0.002)
    grown = run_dir / "records.grown"  # the run went on: all six records (swapped in whole, so a
    grown.write_text("".join(lines))  # reader sees the three or the six, never an empty file)
    os.replace(grown, run_dir / RECORDS)
    second = _start("report", str(run_dir))
    outs = [first.communicate(timeout=120), second.communicate(timeout=120)]
    assert [first.returncode, second.returncode] == [0, 0], outs
    assert "another report of this folder is being built; waiting for it" in outs[1][1], outs[1][1]
    assert _outputs(run_dir) == new  # the second built after the first, from every record
    assert not _leftovers(run_dir)


def test_a_run_that_takes_the_folder_completes_a_killed_reports_commit(tmp_path: Path, synth_dir: Path) -> None:
    cfg = _config(tmp_path, synth_dir, [], scenes=["apple-0"])
    run_dir = tmp_path / "run"
    assert _cli("run", str(cfg), "--out", str(run_dir)).returncode == 0
    old = (run_dir / "tables" / "main.md").read_text()
    gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    staging = run_dir / f".report-staging.{int(gone.stdout)}.0123abcd.hbtmp"  # a dead process's commit
    (staging / "tables").mkdir(parents=True)
    (staging / "tables" / "main.md").write_text(old + "new\n")
    (staging / "report.html").write_text("<html>new</html>")
    (staging / "commit.json").write_text(json.dumps(["tables/main.md", "report.html"]))
    res = _cli("run", str(cfg), "--out", str(run_dir), "--no-report")  # nothing to run; takes the folder
    assert res.returncode == 0, res.stdout + res.stderr
    assert (run_dir / "tables" / "main.md").read_text() == old + "new\n"
    assert (run_dir / "report.html").read_text() == "<html>new</html>"
    assert not staging.exists()


def test_rescore_refuses_a_held_folder_naming_the_run_or_waits_for_it(
    tmp_path: Path, synth_dir: Path, server: FakeProviderServer
) -> None:
    cfg = _config(tmp_path, synth_dir, ["local-fake"], scenes=["apple-0"])
    server.state.delay_s = 3.0  # the run's one model call: it holds the folder > 3 s
    reg = loopback_registry(tmp_path, server.url)
    run_dir = tmp_path / "run"
    first = _start("run", str(cfg), "--out", str(run_dir), "--registry", str(reg), "--no-report")
    deadline = time.monotonic() + 60
    while not (run_dir / RECORDS).is_file():  # the planner's record: the model call is under way
        assert first.poll() is None and time.monotonic() < deadline, first.communicate()
        time.sleep(0.02)
    refused = _cli("rescore", str(run_dir))
    waited = _cli("rescore", str(run_dir), "--wait")
    out, err = first.communicate(timeout=120)
    assert first.returncode == 0, out + err
    _one_fault_line(refused, str(run_dir), f"pid {first.pid}", "--wait")
    assert waited.returncode == 0 and "rescored 2 records; 0 changed" in waited.stdout, waited.stdout + waited.stderr
    assert "waiting for it to end" in waited.stderr
    _keys_once(run_dir, 2)


def test_two_new_demos_started_at_once_get_different_folders(tmp_path: Path) -> None:
    base = tmp_path / "demo"
    args = ("demo", "--scenes", "1", "--arms", "2", "--out", str(base), "--new")
    env = {k: v for k, v in os.environ.items() if not k.endswith("_API_KEY")}  # the rows that need no key
    procs = [subprocess.Popen(_cmd(*args), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
             for _ in range(2)]  # fmt: skip
    outs = [p.communicate(timeout=240) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outs
    said = [ln for out, _ in outs for ln in out.splitlines() if "run folder: " in ln]
    folders = sorted(ln.split("run folder: ")[1].strip() for ln in said)
    assert folders == [str(base), str(base) + "-2"], outs
    n = {len(read_records(Path(f))) for f in folders}
    assert len(n) == 1 and n.pop() > 0
    for f in folders:
        assert (Path(f) / "report.html").is_file()


def test_a_non_utf8_out_gets_a_whole_report(tmp_path: Path, synth_dir: Path) -> None:
    cfg = _config(tmp_path, synth_dir, [], scenes=["apple-0"])
    run_dir = os.fsencode(tmp_path) + b"/run-\xff"
    res = _cli("run", str(cfg), "--out", run_dir)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "could not be built" not in res.stderr
    html = (Path(os.fsdecode(run_dir)) / "report.html").read_text(encoding="utf-8")
    assert html.rstrip().endswith("</html>")
    _keys_once(Path(os.fsdecode(run_dir)), 1)
