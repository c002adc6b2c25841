"""The report's provider batches (`report.html`'s "Provider batches" section and
`tables/batches.md`), from the run folder's ledger read through `vlm/batches/ledger.py`: each
batch still open (model, provider, batch id, requests, submission time and its age when the
report was built, the status a poll last wrote) and the closed batches counted by how they
closed. A run without a ledger (no batches) has neither."""

from __future__ import annotations

import time
from collections import Counter
from pathlib import Path

from harvestbench.vlm.batches.ledger import LedgerEntry, open_and_closed

HEAD = ["Model", "Provider", "Batch id", "Requests", "Submitted (UTC)", "Age at build", "Status last seen"]
CLOSED_AS = {
    "ended": "ended (every request has its result in the records)",
    "expired": "expired or cancelled (unfinished samples: errors of kind batch_expired)",
    "failed": "rejected at validation",
    "refused": "refused at submission",
    "dropped": "dropped (the submission never reached the provider)",
}
NOTE = (
    "An open batch's samples have no record yet and are in no table; the next run of the same command "
    "collects them. Ages are as of the report's build; the status is the one the last poll wrote."
)


def _utc(t: float) -> str:
    return time.strftime("%Y-%m-%d %H:%M", time.gmtime(t))


def _age(seconds: float) -> str:
    m = int(max(0.0, seconds)) // 60
    return f"{m // 1440}d {m % 1440 // 60}h" if m >= 1440 else f"{m // 60}h {m % 60:02d}m"


def _status(e: LedgerEntry) -> str:
    if e.batch_id is None:
        return "unconfirmed: no batch id yet (the next run looks the batch up by its tag)"
    if e.seen is None or e.seen_at is None:
        return "not polled yet"
    total, completed, failed = e.counts
    parts = [f"{n} {what}" for n, what in ((completed, "done"), (failed, "failed")) if n is not None]
    counts = ", ".join(parts) + (f" of {total}" if total is not None else "")
    return f"{e.seen}" + (f" ({counts})" if counts else "") + f" at {_utc(e.seen_at)}"


def batch_rows(run_dir: Path, now: float | None = None) -> tuple[list[list[str]], Counter[str]] | None:
    """(one row per open batch, the closed batches by how they closed); None: no ledger."""
    ledger = open_and_closed(run_dir)
    if ledger is None:
        return None
    now = time.time() if now is None else now
    flying, closed = ledger
    rows = []
    for e in flying:
        at = e.submitted_at or e.at
        rows.append([e.model, e.provider or "unknown", e.batch_id or "(not known yet)", str(len(e.keys)), _utc(at),
                     _age(now - at), _status(e)])  # fmt: skip
    return rows, closed


def closed_lines(closed: Counter[str]) -> list[str]:
    """How the closed batches closed, one line per way (counts)."""
    return [f"{n} {CLOSED_AS.get(how, how)}" for how, n in sorted(closed.items())]


def in_flight_text(rows: list[list[str]]) -> str:
    if not rows:
        return "No provider batch in flight: every submitted batch is closed."
    return f"{len(rows)} provider batches in flight ({sum(int(r[3]) for r in rows)} requests)."


def batches_markdown(run_dir: Path) -> str | None:
    """tables/batches.md (None: the run has no ledger)."""
    from harvestbench.report.rows import markdown_table

    got = batch_rows(run_dir)
    if got is None:
        return None
    rows, closed = got
    head = in_flight_text(rows)
    table = markdown_table(HEAD, rows, NOTE) if rows else ""
    done = "".join(f"\n- {x}" for x in closed_lines(closed)) or "\n- none"
    return f"{head}\n\n{table}\nClosed batches:{done}\n"


def batches_html(run_dir: Path) -> str | None:
    """The "Provider batches" section's body (None: the run has no ledger)."""
    from html import escape

    got = batch_rows(run_dir)
    if got is None:
        return None
    rows, closed = got
    out = f"<p>{escape(in_flight_text(rows))}</p>"
    if rows:
        th = "".join(f"<th>{escape(h)}</th>" for h in HEAD)
        body = "".join("<tr>" + "".join(f"<td>{escape(c)}</td>" for c in r) + "</tr>" for r in rows)
        out += (f'<div class="scroll"><table class="plain" id="batches-open"><thead><tr>{th}</tr></thead>'
                f"<tbody>{body}</tbody></table></div><p class=note>{escape(NOTE)}</p>")  # fmt: skip
    done = closed_lines(closed)
    out += "<h3>Closed batches</h3>" + (
        "<ul>" + "".join(f"<li>{escape(x)}</li>" for x in done) + "</ul>" if done else "<p>None yet.</p>"
    )
    return out
