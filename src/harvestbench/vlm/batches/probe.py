"""Whether an OpenAI-compatible server offers the Batch API: one `GET <base_url>/batches?limit=1`
through the `openai` SDK (`client.batches.list(limit=1)`), once per base URL and key, read-only (it
lists; nothing is created, no model is called). A server that answers with a list has batches;
one that answers 404 or 405 (vLLM's server has no `/v1/batches`), any other HTTP error, or that
cannot be reached within `PROBE_TIMEOUT_S` has none, and its models run per call."""

from __future__ import annotations

import asyncio
from collections.abc import Iterable

from harvestbench.vlm.registry import ModelEntry

PROBE_TIMEOUT_S = 10.0  # a server that answers nothing this long is taken as without batches


async def probe_one(entry: ModelEntry, timeout_s: float = PROBE_TIMEOUT_S) -> str | None:
    """None where the entry's server answers the batch list, else why its models run per call."""
    import openai

    from harvestbench.vlm.batches.openai_batch import OpenAICompatibleBatches

    try:
        backend = OpenAICompatibleBatches(entry, timeout_s=timeout_s)
    except Exception as exc:  # no base URL: the per-call adapter says the same, per sample
        return str(exc)
    where = f"{entry.base_url.rstrip('/')}/batches" if entry.base_url else "/batches"
    try:
        await backend.client.batches.list(limit=1)
    except openai.APIStatusError as exc:
        if exc.status_code in (404, 405):
            return f"the server has no batch API (GET {where} answered HTTP {exc.status_code})"
        said = backend.calls.error_text(exc)[:200]  # a refused key or a server fault, not "no batch API"
        return f"the batch list could not be read (GET {where} answered HTTP {exc.status_code}: {said})"
    except openai.APITimeoutError:
        return f"the server has no batch API here (GET {where} did not answer in {timeout_s:.0f} s)"
    except Exception as exc:  # refused, unreachable, or an answer that is not a batch list
        return f"the server has no batch API here (GET {where}: {backend.calls.error_text(exc)[:200]})"
    finally:
        await backend.aclose()
    return None


def probe_servers(entries: Iterable[ModelEntry], timeout_s: float = PROBE_TIMEOUT_S) -> dict[str, str | None]:
    """Per model name: None where its server answers the batch list, else why not; each (base
    URL, key variables) probed once (the models of one server and key share its answer), all at once."""
    entries = list(entries)
    first: dict[tuple[str, tuple[str, ...]], ModelEntry] = {}
    for e in entries:  # a server and the key it is asked with (one key may be refused, another not)
        first.setdefault(_server(e), e)

    async def every() -> list[str | None]:
        return list(await asyncio.gather(*(probe_one(e, timeout_s) for e in first.values())))

    answers = dict(zip(first, asyncio.run(every()), strict=True)) if first else {}
    return {e.name: answers[_server(e)] for e in entries}


def _server(entry: ModelEntry) -> tuple[str, tuple[str, ...]]:
    return entry.base_url or "", entry.key_envs()
