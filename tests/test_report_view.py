"""The report and the console as a person sees them: the HTML report in headless Chromium at
1280x800 and 390x844 (screenshots kept under artefacts/), and `demo` in a 100-column terminal."""

from __future__ import annotations

import fcntl
import json
import os
import pty
import re
import select
import shutil
import socket
import struct
import subprocess
import sys
import termios
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from fake_providers import FakeProviderServer
from harvestbench.cli import app
from harvestbench.report.html import SECTIONS

ROOT = Path(__file__).resolve().parents[1]
ARTEFACTS = ROOT / "artefacts"
KEY = "HBSECRET-view"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture()
def server() -> Iterator[FakeProviderServer]:
    with FakeProviderServer() as srv:
        srv.state.check = False
        yield srv


def _run_with_models(tmp: Path, synth_dir: Path, url: str) -> Path:
    dead = f"http://127.0.0.1:{_free_port()}/v1"  # nothing listens: every call of that model errs
    entry = {"provider": "openai-compatible", "params": {"max_output_tokens": 256},
             "price_per_mtok": {"input": 1.0, "output": 2.0, "source": "test", "date": "2026-12-12"}}  # fmt: skip
    models = {
        "model-a": {**entry, "model_id": "a", "base_url": url},
        "model-b": {**entry, "model_id": "b", "base_url": url},
        "model-down": {**entry, "model_id": "c", "base_url": dead},
        "model-keyless": {**entry, "model_id": "d", "base_url": url, "api_key_env": "HB_VIEW_UNSET_KEY",
                          "key_required": True},
    }  # fmt: skip
    (tmp / "models.yaml").write_text(yaml.safe_dump({"models": models}))
    cfg = {"name": "view", "datasets": [str(synth_dir)], "limit": 3, "planners": ["optimal", "zone"],
           "models": "keyed", "variants": ["V1", "V4"], "arms": [2], "max_attempts": 1, "timeout_s": 5,
           "figures": ["harvested_vs_delta", "errors"], "description": "The view test's run."}  # fmt: skip
    (tmp / "view.yaml").write_text(yaml.safe_dump(cfg))
    run_dir = tmp / "run"
    res = CliRunner().invoke(app, ["run", str(tmp / "view.yaml"), "--out", str(run_dir), "--registry",
                                   str(tmp / "models.yaml"), "--no-cache"])  # fmt: skip
    assert res.exit_code == 3, res.output  # model-down errored
    return run_dir


def _chromium(html: Path, size: str, profile: Path, shot: Path | None = None) -> tuple[str, str]:
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    assert chromium, "Chromium is installed by `make test` (Debian package chromium)"
    flags = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
             "--disable-background-networking", "--disable-component-update", "--disable-sync",
             f"--user-data-dir={profile}", "--enable-logging=stderr", "--v=0", f"--window-size={size}",
             "--hide-scrollbars", "--virtual-time-budget=5000"]  # fmt: skip
    flags += [f"--screenshot={shot}"] if shot else ["--dump-dom"]
    proc = subprocess.run([chromium, *flags, html.as_uri()], capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return proc.stdout, proc.stderr


def test_report_in_chromium_at_desktop_and_phone_width(
    tmp_path: Path, synth_dir: Path, server: FakeProviderServer, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("HB_VIEW_UNSET_KEY", raising=False)
    server.state.reply = json.dumps({"trajectory_steps_meters": {"Arm_1": [[0.0, 3.0, 0.0]], "Arm_2": []}})
    run_dir = _run_with_models(tmp_path, synth_dir, server.url + "/v1")
    html = run_dir / "report.html"
    text = html.read_text()
    # no network: a policy that forbids it, and no address to fetch (the SVG namespace is a name)
    assert "default-src 'none'" in text
    assert not re.findall(r"(?:src|href)=[\"']?https?://", text)
    assert "https://" not in text.replace("http://www.w3.org/2000/svg", "")
    page = text.split('<script id="scene-data"')[0]  # the sections, not the embedded replies
    assert "|---" not in page and "**" not in page and "<pre>|" not in page  # no raw Markdown anywhere
    ARTEFACTS.mkdir(exist_ok=True)
    for size, name in (("1280,800", "report-1280.png"), ("390,844", "report-390.png")):
        dom, log = _chromium(html, size, tmp_path / f"p{name}")
        assert 'data-rendered="yes"' in dom
        for section in SECTIONS:
            assert f'<section id="{section}"' in dom, section
        scroll = int(re.search(r'data-scroll-width="(\d+)"', dom).group(1))  # type: ignore[union-attr]
        client = int(re.search(r'data-client-width="(\d+)"', dom).group(1))  # type: ignore[union-attr]
        assert scroll <= client, (size, scroll, client)  # the page body never scrolls sideways
        assert not [ln for ln in log.splitlines() if "Uncaught" in ln or "Refused to" in ln], log[-2000:]
        assert 'data-headline-visible="yes"' in dom, size  # harvested at 0.25 m seen without scrolling sideways
        assert 'data-number-align="right"' in dom and 'data-name-lines="1"' in dom, size  # the failure table
        _chromium(html, size, tmp_path / f"s{name}", ARTEFACTS / name)
        assert (ARTEFACTS / name).stat().st_size > 10_000
    dom, _ = _chromium(html, "1280,800", tmp_path / "again")
    results = dom.split('<section id="results"')[1].split("</section>")[0]
    for row in ("Optimal planner", "model-a", "model-b", "model-down"):
        assert row in results, row
    errors = dom.split('<section id="errors"')[1].split("</section>")[0]
    assert "model-down" in errors and "connection" in errors  # errored samples by reason
    assert "model-keyless" in errors and "HB_VIEW_UNSET_KEY" in errors  # the skipped model and why
    assert "Δ Harvested % δ=0.25" in dom  # V4 against V1, paired
    assert "hallucinated" in dom and "Detection %" in dom.split('<section id="definitions"')[1]
    _check_layout(dom, run_dir)
    assert KEY not in text


def _rows(table: str) -> list[tuple[str, str]]:
    """(method, dataset) of each body row of a table: its first two cells."""
    body = table.split("<tbody>")[1].split("</tbody>")[0]
    cells = [re.findall(r"<td[^>]*>(?:<span[^>]*>)?([^<]*)", row) for row in body.split("</tr>") if "<td" in row]
    return [(c[0], c[1]) for c in cells]


def _check_layout(dom: str, run_dir: Path) -> None:
    """Issue 26: the failure rows in the order of Results, the scene list one entry per scene with
    nothing after it, scene cards without long floats, one subtitle sentence each, one definition
    of the harvested ratios."""
    results = dom.split('<section id="results"')[1].split("</section>")[0]
    main = results.split('<table class="results"><thead><tr><th colspan')[1]
    failures = dom.split('<section id="failures"')[1].split("</section>")[0]
    order = [r for r in _rows(main)]
    failure_order = _rows(failures)
    assert failure_order and failure_order == [r for r in order if r in failure_order], (order, failure_order)
    scenes = {(r["sample"]["dataset"], r["sample"]["scene"]) for r in map(json.loads, (run_dir / "records.jsonl")
              .read_text().splitlines())}  # fmt: skip
    browser = dom.split('<div id="browser">')[1]
    listing, after = browser.split("</ul>", 1)
    assert listing.count("<li>") == len(scenes) == 3 and all(f"{ds} / {sid} (" in listing for ds, sid in scenes)
    assert after.startswith('<div id="view">'), after[:200]  # no bare scene ids after the list
    cards = browser.split('<div id="samples">')[1].split('<script id="scene-data"')[0]
    shown = re.sub(r"<svg.*?</svg>|<pre class=\"reply\">.*?</pre>", "", cards, flags=re.S)  # the cards' own text
    shown = re.sub(r"<[^>]+>", " ", shown)
    assert "harvested_ratio δ=0.25" in shown and not re.findall(r"\d\.\d{4,}", shown), shown[:2000]
    assert '<p class="lede">The view test\'s run.</p>' in dom and re.search(
        r"<p>\d+ samples, \d+ of them errored\.</p>", dom
    )
    definitions = dom.split('<section id="definitions"')[1].split("</section>")[0]
    assert definitions.count("<dt>Harvested %") == 1 and "Harvested % (δ=1.0, δ=0.5, δ=0.25)" in definitions


def _pty_run(args: list[str], cols: int, env: dict[str, str], timeout: float = 300) -> str:
    """Run a command in a pseudo-terminal `cols` wide; everything it wrote, as the terminal got it."""
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 40, cols, 0, 0))
    proc = subprocess.Popen(args, stdin=slave, stdout=slave, stderr=slave, env=env, close_fds=True)
    os.close(slave)
    chunks: list[bytes] = []
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        ready, _, _ = select.select([master], [], [], 0.5)
        if ready:
            try:
                data = os.read(master, 65536)
            except OSError:
                break
            if not data:
                break
            chunks.append(data)
        elif proc.poll() is not None:
            break
    proc.wait(timeout=30)
    os.close(master)
    assert proc.returncode == 0, b"".join(chunks)[-3000:]
    return b"".join(chunks).decode("utf-8", errors="replace")


def test_demo_in_a_100_column_terminal_fits(tmp_path: Path) -> None:
    env = {**os.environ, "TERM": "xterm-256color", "COLUMNS": "100", "LINES": "40"}
    env["HARVESTBENCH_CACHE"] = os.environ["HARVESTBENCH_CACHE"]
    out = _pty_run([sys.executable, "-m", "harvestbench.cli", "demo", "--scenes", "1", "--out", str(tmp_path / "d")],
                   100, env)  # fmt: skip
    plain = re.sub(r"\x1b\[[0-9;?]*[ -/]*[@-~]|\x1b\][^\x07]*\x07", "", out)
    lines = [seg for line in plain.split("\n") for seg in line.split("\r")]
    assert "Optimal planner" in plain and "HarvestBench demo" in plain
    too_wide = [ln for ln in lines if len(ln) > 100]
    assert not too_wide, too_wide
    assert "…" not in plain  # no cell was cut
