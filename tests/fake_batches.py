"""A loopback server speaking the three batch wire formats as the official SDKs send and expect
them: OpenAI's Files and Batches (a multipart file upload of purpose `batch`, batch create,
retrieve and list, the output and error files as JSONL content), Anthropic's Message Batches
(create, retrieve, list and the JSONL results stream at `results_url`) and Gemini's batch mode
(`models/{model}:batchGenerateContent` with inline requests, `batches/{name}` get and list, the
inline responses in the job's output), and a per-call chat completion for what runs outside
a batch.

Each batch holds its input lines; it ends (on a retrieve, once `hold` is clear) in the state
that `mode` says: `complete` (every request answered, those whose custom id ends in a key of
`fail_keys` with a per-request 400 in the error file), `expire` (the first `expire_after`
requests answered, the rest `batch_expired` in the error file, status `expired`) or `fail` (the
whole batch rejected at validation, no request run: OpenAI fails the batch, Gemini refuses the
create with a 400). `keep_metadata` False drops a batch's metadata, as an OpenAI-compatible
server may. `create_delay_s` answers a batch create
that late, after the batch exists (a client killed meanwhile leaves it orphaned, as a kill
between the provider's acceptance and the client's record of the id does). Every request is
logged (`log`), so a test proves from the server's side what was sent and how often."""

from __future__ import annotations

import contextlib
import itertools
import json
import threading
import time
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any


@dataclass
class BatchState:
    reply: str = '{"trajectory_steps_meters": {"Arm_1": [[0.0, 3.0, 0.0]]}}'
    mode: str = "complete"
    fail_keys: set[str] = field(default_factory=set)
    expire_after: int = 1
    create_delay_s: float = 0.0
    keep_metadata: bool = True  # False: a batch is listed without the metadata it was created with
    hold: threading.Event = field(default_factory=threading.Event)  # set: batches stay in progress
    files: dict[str, bytes] = field(default_factory=dict)
    batches: dict[str, dict[str, Any]] = field(default_factory=dict)
    log: list[tuple[str, str]] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)
    ids: itertools.count[int] = field(default_factory=itertools.count)

    requests: dict[str, list[tuple[str, dict[str, Any]]]] = field(default_factory=dict)  # batch -> (custom id, body)

    def inputs(self) -> list[dict[str, Any]]:
        """Every request of every batch created, in order (what was submitted): custom id and body."""
        return [{"custom_id": cid, "body": body} for reqs in self.requests.values() for cid, body in reqs]

    def count(self, method: str, prefix: str) -> int:
        return sum(m == method and p.split("?")[0].rstrip("/") == prefix for m, p in self.log)


def _completion(text: str) -> dict[str, Any]:
    return {
        "id": "chatcmpl-batch", "object": "chat.completion", "created": 0, "model": "fake-model",
        "choices": [{"index": 0, "message": {"role": "assistant", "content": text}, "finish_reason": "stop"}],
        "usage": {"prompt_tokens": 1000, "completion_tokens": 100, "total_tokens": 1100},
    }  # fmt: skip


class _Handler(BaseHTTPRequestHandler):
    state: BatchState
    protocol_version = "HTTP/1.1"

    def log_message(self, *args: object) -> None:
        return

    def _send(self, status: int, body: dict[str, Any] | bytes, kind: str = "application/json") -> None:
        data = body if isinstance(body, bytes) else json.dumps(body).encode()
        self.send_response(status)
        self.send_header("Content-Type", kind)
        self.send_header("Content-Length", str(len(data)))
        self.end_headers()
        with contextlib.suppress(BrokenPipeError, ConnectionResetError):  # a client killed mid-request
            self.wfile.write(data)

    def _new_id(self, prefix: str) -> str:
        with self.state.lock:
            return f"{prefix}-{next(self.state.ids)}"

    def do_POST(self) -> None:
        st = self.state
        length = int(self.headers.get("Content-Length", "0"))
        raw = self.rfile.read(length)
        if len(raw) < length:  # the client died mid-send: the server saw no request
            self.close_connection = True
            return
        st.log.append(("POST", self.path))
        if self.path.endswith("/messages/batches"):
            self._anthropic_create(json.loads(raw)["requests"])
            return
        if self.path.endswith("/files"):
            fid = self._new_id("file")
            st.files[fid] = _multipart_file(raw, self.headers.get("Content-Type", ""))
            self._send(200, {"id": fid, "object": "file", "bytes": len(st.files[fid]), "created_at": int(time.time()),
                             "filename": "input.jsonl", "purpose": "batch", "status": "processed"})  # fmt: skip
            return
        if self.path.endswith("/batches"):
            body = json.loads(raw)
            bid = self._new_id("batch")
            fid = body["input_file_id"]
            batch = {"id": bid, "object": "batch", "endpoint": body["endpoint"], "input_file_id": fid,
                     "completion_window": body["completion_window"], "status": "in_progress",
                     "created_at": int(time.time()), "metadata": body.get("metadata") if st.keep_metadata else None,
                     "request_counts": {"total": len(self._lines(fid)), "completed": 0, "failed": 0}}  # fmt: skip
            if st.mode == "fail":
                message = "line 1: model 'fake-model' is not supported by the Batch API"
                batch["status"] = "failed"
                batch["errors"] = {"object": "list", "data": [
                    {"code": "invalid_request", "message": message, "line": 1, "param": "body.model"}]}  # fmt: skip
            st.requests[bid] = [(x["custom_id"], x["body"]) for x in self._lines(fid)]
            st.batches[bid] = batch
            time.sleep(st.create_delay_s)
            self._send(200, batch)
            return
        if self.path.endswith("/chat/completions"):  # a per-call request (a sample no batch holds)
            self._send(200, _completion(st.reply))
            return
        if self.path.endswith(":batchGenerateContent"):
            self._gemini_create(json.loads(raw)["batch"], self.path.split("/models/")[1].split(":")[0])
            return
        self._send(404, {"error": {"message": "unknown path " + self.path}})

    def _anthropic_create(self, reqs: list[dict[str, Any]]) -> None:
        st = self.state
        if st.mode == "fail":  # Anthropic validates a batch when it is created: a 400, no batch
            message = "requests.0.params.model: model 'fake-model' does not support Message Batches"
            self._send(400, {"type": "error", "error": {"type": "invalid_request_error", "message": message}})
            return
        bid = "msgbatch_" + self._new_id("a").replace("-", "")
        st.requests[bid] = [(r["custom_id"], r["params"]) for r in reqs]
        now = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
        counts = {"processing": len(reqs), "succeeded": 0, "errored": 0, "canceled": 0, "expired": 0}
        st.batches[bid] = {"id": bid, "type": "message_batch", "processing_status": "in_progress",
                           "request_counts": counts, "ended_at": None, "created_at": now, "expires_at": now,
                           "archived_at": None, "cancel_initiated_at": None, "results_url": None}  # fmt: skip
        time.sleep(st.create_delay_s)
        self._send(200, st.batches[bid])

    def _anthropic_get(self, path: str) -> None:
        st = self.state
        if path.endswith("/messages/batches"):
            data = [b for b in st.batches.values() if b.get("type") == "message_batch"][::-1]
            self._send(200, {"data": data, "has_more": False, "first_id": data[0]["id"] if data else None,
                             "last_id": data[-1]["id"] if data else None})  # fmt: skip
            return
        parts = path.split("/")
        bid = parts[4]
        batch = st.batches.get(bid)
        if batch is None:
            self._send(404, {"type": "error", "error": {"type": "not_found_error", "message": "no such batch"}})
            return
        if path.endswith("/results"):
            self._send(200, st.files[bid + "/results"], "application/binary")
            return
        if batch["processing_status"] == "in_progress" and not st.hold.is_set():
            lines, counts = [], {"processing": 0, "succeeded": 0, "errored": 0, "canceled": 0, "expired": 0}
            params = dict(st.requests[bid])
            for cid, what in self._outcomes(st.requests[bid]):
                if what == "ok":
                    result: dict[str, Any] = {"type": "succeeded", "message": _anthropic_reply(st.reply)}
                    forced = (params[cid].get("tool_choice") or {}).get("name")
                    if forced:  # structured output: the answer is the forced tool's input
                        block = {"type": "tool_use", "id": "toolu_batch", "name": forced, "input": json.loads(st.reply)}
                        result["message"].update(content=[block], stop_reason="tool_use")
                    counts["succeeded"] += 1
                elif what == "fail":
                    err = {"type": "invalid_request_error", "message": "Invalid image: could not be decoded"}
                    result = {"type": "errored", "error": {"type": "error", "error": err}}
                    counts["errored"] += 1
                else:
                    result = {"type": "expired"}
                    counts["expired"] += 1
                lines.append(json.dumps({"custom_id": cid, "result": result}))
            st.files[bid + "/results"] = ("\n".join(lines) + "\n").encode()
            batch.update(processing_status="ended", request_counts=counts, ended_at=batch["created_at"],
                         results_url=f"http://127.0.0.1:{self.server.server_address[1]}{path}/results")  # fmt: skip
        self._send(200, batch)

    def _gemini_create(self, spec: dict[str, Any], model: str) -> None:
        st = self.state
        name = "batches/" + self._new_id("g")
        reqs = spec["inputConfig"]["requests"]["requests"]
        st.requests[name] = [(r["metadata"]["custom_id"], r["request"]) for r in reqs]
        now = time.strftime("%Y-%m-%dT%H:%M:%S.000000Z", time.gmtime())
        meta = {"@type": "type.googleapis.com/google.ai.generativelanguage.v1beta.GenerateContentBatch",
                "model": f"models/{model}", "displayName": spec.get("displayName"), "createTime": now,
                "updateTime": now, "state": "BATCH_STATE_PENDING", "name": name}  # fmt: skip
        op: dict[str, Any] = {"name": name, "metadata": meta, "_meta": [r.get("metadata") for r in reqs]}
        if st.mode == "fail":  # Gemini validates a batch when it is created: a 400, no job
            message = "model 'fake-model' does not support batch mode"
            self._send(400, {"error": {"code": 400, "message": message, "status": "INVALID_ARGUMENT"}})
            return
        st.batches[name] = op
        time.sleep(st.create_delay_s)
        self._send(200, {k: v for k, v in op.items() if not k.startswith("_")})

    def _gemini_get(self, path: str) -> None:
        st = self.state
        if path.endswith("/batches"):
            ops = [b for b in st.batches.values() if "@type" in (b.get("metadata") or {})][::-1]
            self._send(200, {"operations": [{k: v for k, v in b.items() if not k.startswith("_")} for b in ops]})
            return
        op = st.batches.get("batches/" + path.rsplit("/", 1)[1])
        if op is None:
            self._send(404, {"error": {"code": 404, "message": "no such batch", "status": "NOT_FOUND"}})
            return
        if op["metadata"]["state"] == "BATCH_STATE_PENDING" and not st.hold.is_set():
            outcomes = self._outcomes(st.requests[op["name"]])
            responses = []
            for (_, what), md in zip(outcomes, op["_meta"], strict=True):
                if what == "ok":
                    responses.append({"response": _gemini_reply(st.reply), "metadata": md})
                elif what == "fail":
                    responses.append({"error": {"code": 400, "message": "Invalid image: could not be decoded"},
                                      "metadata": md})  # fmt: skip
            op["metadata"]["output"] = {"inlinedResponses": {"inlinedResponses": responses}}
            op["metadata"]["state"] = "BATCH_STATE_EXPIRED" if st.mode == "expire" else "BATCH_STATE_SUCCEEDED"
            op["done"] = True
        self._send(200, {k: v for k, v in op.items() if not k.startswith("_")})

    def _outcomes(self, reqs: list[tuple[str, dict[str, Any]]]) -> list[tuple[str, str]]:
        """(custom id, ok | fail | expired) of each request of a batch that ends now."""
        st, out = self.state, []
        for i, (cid, _) in enumerate(reqs):
            if st.mode == "expire" and i >= st.expire_after:
                out.append((cid, "expired"))
            elif any(cid.endswith(k) for k in st.fail_keys):
                out.append((cid, "fail"))
            else:
                out.append((cid, "ok"))
        return out

    def do_GET(self) -> None:
        st = self.state
        st.log.append(("GET", self.path))
        path = self.path.split("?")[0]
        if "x-goog-api-key" in {k.lower() for k in self.headers}:  # google-genai (its API version: v1 or v1beta)
            self._gemini_get(path)
            return
        if path.startswith("/v1/messages/batches"):
            self._anthropic_get(path)
            return
        if path.endswith("/batches"):
            openai = [b for b in st.batches.values() if b.get("object") == "batch"]
            data = sorted(openai, key=lambda b: (b["created_at"], int(b["id"].split("-")[1])), reverse=True)
            self._send(200, {"object": "list", "data": data, "first_id": data[0]["id"] if data else None,
                             "last_id": data[-1]["id"] if data else None, "has_more": False})  # fmt: skip
            return
        if "/batches/" in path:
            batch = st.batches.get(path.rsplit("/", 1)[1])
            if batch is None:
                self._send(404, {"error": {"message": "no such batch"}})
                return
            if batch["status"] == "in_progress" and not st.hold.is_set():
                self._finish(batch)
            self._send(200, batch)
            return
        if path.endswith("/content"):
            fid = path.split("/")[-2]
            self._send(200, st.files[fid], "application/octet-stream")
            return
        self._send(404, {"error": {"message": "unknown path " + self.path}})

    def _lines(self, fid: str) -> list[dict[str, Any]]:
        return [json.loads(x) for x in self.state.files[fid].decode().splitlines() if x.strip()]

    def _finish(self, batch: dict[str, Any]) -> None:
        st = self.state
        out, err = [], []
        for i, (cid, what) in enumerate(self._outcomes(st.requests[batch["id"]])):
            head = {"id": f"req-{i}", "custom_id": cid}
            if what == "expired":
                why = "This request could not be executed before the completion window expired."
                err.append({**head, "response": None, "error": {"code": "batch_expired", "message": why}})
            elif what == "fail":
                body = {"error": {"message": "Invalid image: could not be decoded", "type": "invalid_request_error"}}
                err.append(
                    {**head, "error": None, "response": {"status_code": 400, "request_id": f"r{i}", "body": body}}
                )
            else:
                ok = {"status_code": 200, "request_id": f"r{i}", "body": _completion(st.reply)}
                out.append({**head, "error": None, "response": ok})
        for name, rows in (("output_file_id", out), ("error_file_id", err)):
            if rows:
                fid = self._new_id("file")
                st.files[fid] = "".join(json.dumps(r) + "\n" for r in rows).encode()
                batch[name] = fid
        batch["status"] = "expired" if st.mode == "expire" else "completed"
        batch["request_counts"] = {"total": len(out) + len(err), "completed": len(out), "failed": len(err)}


def _anthropic_reply(text: str) -> dict[str, Any]:
    return {"id": "msg_batch", "type": "message", "role": "assistant", "model": "fake-model",
            "content": [{"type": "text", "text": text}], "stop_reason": "end_turn", "stop_sequence": None,
            "usage": {"input_tokens": 1000, "output_tokens": 100}}  # fmt: skip


def _gemini_reply(text: str) -> dict[str, Any]:
    return {
        "candidates": [{"content": {"role": "model", "parts": [{"text": text}]}, "finishReason": "STOP", "index": 0}],
        "usageMetadata": {"promptTokenCount": 1000, "candidatesTokenCount": 100, "totalTokenCount": 1100},
        "modelVersion": "fake-model", "responseId": "resp-batch",
    }  # fmt: skip


def _multipart_file(raw: bytes, content_type: str) -> bytes:
    """The file part's bytes of a multipart/form-data body."""
    boundary = content_type.split("boundary=", 1)[1].strip('"').encode()
    for part in raw.split(b"--" + boundary):
        head, _, body = part.partition(b"\r\n\r\n")
        if b'name="file"' in head:
            return body.rsplit(b"\r\n", 1)[0]
    raise ValueError("no file part")


class _Server(ThreadingHTTPServer):
    daemon_threads = True


class FakeBatchServer:
    """`with FakeBatchServer() as srv:`; the OpenAI base URL is `srv.url + "/v1"`, Gemini's `srv.url`."""

    def __init__(self) -> None:
        self.state = BatchState()
        self.httpd = _Server(("127.0.0.1", 0), type("Handler", (_Handler,), {"state": self.state}))
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.httpd.server_address[1]}"

    def __enter__(self) -> FakeBatchServer:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()
