"""One writer per run folder: an advisory lock (`flock`) on `<run>/.lock`, held by `run` (and
`rescore`, `demo`) for its whole life and released by the kernel when the process ends, however
it ends. A second writer refuses, naming the holder's PID and start time, or waits (`--wait`).
Where the file system cannot lock (ENOLCK, EOPNOTSUPP: some network file systems) the writer
refuses with that reason unless locking is turned off (`--no-lock`). A writer that takes a folder
first completes or removes what a killed report left there (`atomic.recover_report`). `report`
takes only the report lock (`atomic.report_lock`): it reads the records once (a torn last line is
dropped), a consistent snapshot, while a run goes on.
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import sys
import time
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path

from harvestbench.atomic import recover_report
from harvestbench.records import RECORDS

LOCK = ".lock"
_HELD: dict[Path, int | None] = {}  # folders this process holds (None: held without a lock)


class FolderLockError(OSError):
    """The folder is locked by another run, or cannot be locked here (`strerror` says which)."""


def _holder(fd: int) -> str:
    try:
        info = json.loads(os.pread(fd, 4096, 0) or b"{}")
        return f"pid {info['pid']}, started {info['started']}"
    except (OSError, ValueError, KeyError, TypeError):
        return "a process that has not yet written its PID"


def _check_folder(run_dir: Path) -> None:
    if run_dir.exists() and not run_dir.is_dir():
        raise NotADirectoryError(errno.ENOTDIR, "not a directory (a file is in the way)", str(run_dir))
    run_dir.mkdir(parents=True, exist_ok=True)


def _acquire(run_dir: Path, wait: bool) -> int:
    """An open descriptor of the folder's lock file, locked by this process."""
    _check_folder(run_dir)
    fd = os.open(run_dir / LOCK, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _holder(fd)
            if not wait:
                why = f"in use by another run ({holder}); wait for it with --wait, or give --new or another --out"
                raise FolderLockError(errno.EBUSY, why, str(run_dir)) from None
            print(f"{run_dir}: in use by another run ({holder}); waiting for it to end", file=sys.stderr)
            fcntl.flock(fd, fcntl.LOCK_EX)
        info = {"pid": os.getpid(), "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
        os.ftruncate(fd, 0)
        os.pwrite(fd, json.dumps(info).encode(), 0)
        return fd
    except OSError as exc:
        os.close(fd)
        if exc.errno in (errno.ENOLCK, errno.EOPNOTSUPP) and not isinstance(exc, FolderLockError):
            why = (f"the file system cannot lock files here ({os.strerror(exc.errno)}); give --no-lock "
                   "if no other run can write this folder")  # fmt: skip
            raise FolderLockError(exc.errno, why, str(run_dir)) from None
        raise


@contextmanager
def holding(run_dir: Path, wait: bool = False, lock: bool = True) -> Iterator[Path]:
    """Hold `run_dir` for the block (a no-op where this process holds it already)."""
    key = run_dir.resolve()
    if key in _HELD:
        yield run_dir
        return
    if lock:
        fd: int | None = _acquire(run_dir, wait)
    else:
        _check_folder(run_dir)
        fd = None
    _HELD[key] = fd
    try:
        recover_report(run_dir)
        yield run_dir
    finally:
        del _HELD[key]
        if fd is not None:
            os.close(fd)  # the lock goes with its descriptor


@contextmanager
def holding_fresh(run_dir: Path, lock: bool = True) -> Iterator[Path]:
    """Hold the first of `run_dir`, `<run_dir>-2`, `<run_dir>-3`, ... that holds no run and no
    other process holds, so two `--new` runs started at once get different folders."""
    n = 1
    while True:
        cand = run_dir if n == 1 else run_dir.with_name(f"{run_dir.name}-{n}")
        n += 1
        if (cand / RECORDS).exists():
            continue
        stack = ExitStack()
        try:
            held = stack.enter_context(holding(cand, lock=lock))
        except FolderLockError as exc:
            if exc.errno == errno.EBUSY:
                continue
            raise
        with stack:
            if (held / RECORDS).exists():  # another run took it, and ended, in between
                continue
            yield held
            return
