"""Files whole or absent: every output is written under a temporary name beside its place, flushed
to disk, and renamed over it; a failed write removes its temporary file.

A report is a set of files (tables, figures, report.html) staged in one hidden folder of the run
and renamed into place together by `Staged.commit`, report.html last. Before the renames a journal
names them, so a process killed in the middle of renaming leaves a journal that the next report
(`recover`) completes: the folder never keeps a mix of an old and a new report. A staging folder
or temporary file of a process that no longer exists is removed by `recover`. One report is
built at a time per run folder (`report_lock`), so two concurrent reports cannot interleave their
renames; a run that takes its folder (`folder_lock.holding`) recovers it first.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import os
import re
import secrets
import shutil
import sys
from collections.abc import Iterator
from pathlib import Path
from types import TracebackType

TMP_SUFFIX = ".hbtmp"
_OWNED = re.compile(r"\.(\d+)\.[0-9a-f]{8}\.hbtmp$")  # .<name>.<pid>.<random>.hbtmp
JOURNAL = "commit.json"
REPORT_LOCK = ".report.lock"
REPORT_DIRS = ("tables", "figures")  # the report's folders in a run (report.html beside them)


def _tmp_name(path: Path) -> Path:
    return path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}{TMP_SUFFIX}")


def _write_synced(path: Path, data: bytes) -> None:
    with open(path, "xb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())


def write_bytes_atomic(path: Path, data: bytes) -> None:
    """Write `path` whole or leave it as it was (no temporary file stays behind on failure)."""
    tmp = _tmp_name(path)
    try:
        _write_synced(tmp, data)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def write_text_atomic(path: Path, text: str, errors: str = "strict") -> None:
    write_bytes_atomic(path, text.encode("utf-8", errors))


def append_line(path: Path, line: str) -> None:
    """Append one line and flush it to disk; a failed append (no space) is cut back off, so the
    file never ends in a torn line."""
    append_lines(path, [line])


def append_lines(path: Path, lines: list[str]) -> None:
    """Append the lines with one flush to disk, whole or not at all (a failed append is cut back off)."""
    data = "".join(line if line.endswith("\n") else line + "\n" for line in lines).encode("utf-8")
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o666)
    try:
        size = os.fstat(fd).st_size
        try:
            view = memoryview(data)
            while view:
                view = view[os.write(fd, view) :]
            os.fsync(fd)
        except BaseException:
            with contextlib.suppress(OSError):
                os.ftruncate(fd, size)
            raise
    finally:
        os.close(fd)


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class Staged:
    """A set of files written under `root`'s hidden staging folder, then renamed into place together.

    `with Staged(root) as stage:` ... `stage.commit()`; leaving the block without a commit (an
    error) removes the staging folder and every file in it."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.dir = _tmp_name(root / "report-staging")
        self.files: list[str] = []  # relative to root, in the order they are renamed into place

    def __enter__(self) -> Staged:
        self.dir.mkdir()
        return self

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        shutil.rmtree(self.dir, ignore_errors=True)

    def path(self, rel: str) -> Path:
        """Where the file that will become `root/rel` is written now."""
        if rel in self.files:
            self.files.remove(rel)
        self.files.append(rel)
        out = self.dir / rel
        out.parent.mkdir(parents=True, exist_ok=True)
        return out

    def folder(self, rel: str) -> Path:
        """A staging folder for files a library writes itself (figures); `adopt` them after."""
        out = self.dir / rel
        out.mkdir(parents=True, exist_ok=True)
        return out

    def adopt(self, paths: list[Path]) -> None:
        """Files written into a `folder` of this stage, to be renamed into place by the commit."""
        for p in paths:
            self.path(str(p.relative_to(self.dir)))

    def write_text(self, rel: str, text: str) -> Path:
        """A text output (a path name in it that is not UTF-8 is written escaped, never fails)."""
        out = self.path(rel)
        _write_synced(out, text.encode("utf-8", "backslashreplace"))
        return out

    def commit(self, last: str | None = None) -> None:
        """Rename every staged file into place (`last` after the others), journalled."""
        order = [f for f in self.files if f != last] + [f for f in self.files if f == last]
        for rel in order:  # a figure written by a library: flush it to disk too
            fd = os.open(self.dir / rel, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        for rel in {str(Path(r).parent) for r in order}:
            (self.root / rel).mkdir(parents=True, exist_ok=True)
        _write_synced(self.dir / JOURNAL, json.dumps(order).encode())
        _roll_forward(self.dir, self.root)


def _roll_forward(staging: Path, root: Path) -> None:
    try:
        order = json.loads((staging / JOURNAL).read_text(encoding="utf-8"))
    except ValueError:  # killed while writing the journal: no file was renamed yet
        order = []
    for rel in order:
        if (staging / rel).exists():
            os.replace(staging / rel, root / rel)
    shutil.rmtree(staging, ignore_errors=True)


def recover(root: Path, *subdirs: str) -> None:
    """Finish the commit of a report whose process was killed while renaming, and remove the
    staging folders and temporary files that processes no longer running left in `root` and `subdirs`."""
    if not root.is_dir():
        return
    for folder in (root, *(root / s for s in subdirs)):
        if not folder.is_dir():
            continue
        for p in folder.iterdir():
            m = _OWNED.search(p.name)
            if m is None or _alive(int(m.group(1))):
                continue
            if p.is_dir() and (p / JOURNAL).is_file():
                _roll_forward(p, root)
            elif p.is_dir():
                shutil.rmtree(p, ignore_errors=True)
            else:
                with contextlib.suppress(OSError):
                    p.unlink()


@contextlib.contextmanager
def report_lock(root: Path) -> Iterator[None]:
    """Hold `root`'s report lock (an exclusive `flock` on `<root>/.report.lock`, released by the
    kernel however the process ends), waiting for a report another process is building. Where the
    file system cannot lock, reports go unlocked: each file is still whole."""
    fd = os.open(root / REPORT_LOCK, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            print(f"{root}: another report of this folder is being built; waiting for it", file=sys.stderr)
            fcntl.flock(fd, fcntl.LOCK_EX)
        except OSError as exc:
            if exc.errno not in (errno.ENOLCK, errno.EOPNOTSUPP):
                raise
        yield
    finally:
        os.close(fd)


def recover_report(root: Path) -> None:
    """`recover` the report outputs of `root` (tables, figures, report.html) under its report lock."""
    with report_lock(root):
        recover(root, *REPORT_DIRS)
