"""The console in a log and on a terminal (issue 26): not on a terminal (a file, CI) every line is
whole (nothing wrapped at 80 columns, no "…" cut), the table's note is one line; on a 100-column
pseudo-terminal the table fits; a resumed demo says how many samples were already done."""

from __future__ import annotations

import fcntl
import os
import pty
import re
import select
import struct
import subprocess
import sys
import termios
from pathlib import Path

DEMO = ("demo", "--scenes", "1", "--arms", "2")


def _env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.endswith("_API_KEY") and k not in ("COLUMNS", "LINES")}
    return {**env, "TERM": "xterm"}


def _to_file(tmp_path: Path, out: Path) -> str:
    log = tmp_path / "log.txt"
    with log.open("wb") as fh:
        res = subprocess.run([sys.executable, "-m", "harvestbench.cli", *DEMO, "--out", str(out)], stdout=fh,
                             stderr=subprocess.STDOUT, env=_env(), timeout=300)  # fmt: skip
    text = log.read_text(encoding="utf-8")
    assert res.returncode == 0, text
    return text


def _on_pty(out: Path, cols: int) -> str:
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 40, cols, 0, 0))
    proc = subprocess.Popen([sys.executable, "-m", "harvestbench.cli", *DEMO, "--out", str(out)], stdin=slave,
                            stdout=slave, stderr=slave, env=_env(), close_fds=True)  # fmt: skip
    os.close(slave)
    chunks = []
    while True:
        ready, _, _ = select.select([master], [], [], 300)
        if not ready:
            break
        try:
            data = os.read(master, 65536)
        except OSError:  # the child closed the terminal
            break
        if not data:
            break
        chunks.append(data)
    proc.wait(timeout=60)
    os.close(master)
    assert proc.returncode == 0
    return b"".join(chunks).decode("utf-8", "replace")


def test_a_demo_logged_to_a_file_has_whole_lines_and_its_resume_says_what_was_done(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    text = _to_file(tmp_path, out)
    assert "…" not in text, text
    report = str(out / "report.html")
    assert any(ln.startswith("records: ") and ln.rstrip().endswith(report) for ln in text.splitlines()), text
    note = next(ln for ln in text.splitlines() if ln.startswith("n = scenes/fruit"))
    assert "95 % bootstrap CI" in note and "not shown here" not in note  # every column, intervals, one line
    progress = next(ln for ln in text.splitlines() if " done " in ln and " errors " in ln and "cost $" in ln)
    total = int(progress.split("/")[1].split()[0])
    assert total > 0 and f"{total}/{total}" in progress, progress
    again = _to_file(tmp_path, out)  # the same command again: nothing to run
    assert f"{total} samples: {total} already done, 0 done now" in again, again
    assert "report up to date" in again


def test_a_demo_on_a_100_column_terminal_fits_it(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    text = _on_pty(out, 100)
    lines = [ln for ln in text.replace("\r\n", "\n").split("\n") if ln.strip()]
    table = [ln for ln in lines if ln.startswith(("┃", "│", "┏", "┡", "└", "┗"))]
    assert table, text
    plain = [re.sub(r"\x1b\[[0-9;?]*[A-Za-z]", "", ln) for ln in table]
    assert max(len(ln) for ln in plain) <= 100, max(plain, key=len)
