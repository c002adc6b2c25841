"""A loopback model server, run in its own process, that misbehaves the way real ones do.

It speaks three wire formats, chosen by the path: Anthropic Messages (`POST /v1/messages`),
Gemini generateContent (`POST /v1beta/models/{model}:generateContent`), and OpenAI chat
completions (any other POST). The model names the fault: FAULTS for OpenAI; COMMON (status
codes, the transport, the deadline, bodies that are not JSON) and ANTHROPIC_BODIES /
GEMINI_BODIES (200 bodies of wrong shape) for the other two. `POST /control {"mode": "healthy"}`
switches every model to a correct answer; `GET /calls` lists every call seen (wire, model,
headers, mode).
Start it with `python tests/fault_server.py PORT_FILE`; it writes its port there and serves until
killed. Only 127.0.0.1 is bound.
"""

from __future__ import annotations

import contextlib
import email.utils
import json
import socket
import struct
import sys
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

REPLY = '{"trajectory_steps_meters": {"Arm_1": [[0.0, 3.0, 0.0]], "Arm_2": []}}'
USAGE = {"prompt_tokens": 1000, "completion_tokens": 100, "total_tokens": 1100}

# fault -> what a correct harness makes of it: "done" (a model result) or "error" (no usable reply)
FAULTS: dict[str, str] = {
    "f-429-seconds": "done",  # 429 with Retry-After: 1, then a good answer
    "f-429-date": "done",  # 429 with Retry-After as an HTTP date, then a good answer
    "f-500": "error",
    "f-502": "error",
    "f-503": "error",
    "f-400": "error",  # not retried
    "f-401": "error",  # not retried
    "f-reset": "error",  # the connection is reset
    "f-hang": "error",  # no answer before the deadline
    "f-trickle": "error",  # a body trickled past the deadline
    "f-invalid-json": "error",
    "f-choices-string": "error",
    "f-usage-string": "done",  # usage unknown
    "f-prompt-tokens-string": "done",  # input tokens unknown
    "f-content-parts": "done",  # content as a list of parts: joined
    "f-content-dict": "error",
    "f-null-content": "done",  # the model said nothing: a model failure (parse failed)
    "f-empty-choices": "error",
    "f-html": "error",
    "f-missing-usage": "done",  # tokens and cost unknown
    "f-408": "error",  # request timeout: retried, then a timeout
    "f-details-string": "done",  # reasoning and cached counts of the wrong type: unknown, not 0
}


# faults every wire answers, each in its own error and reply format (the OpenAI wire: those in FAULTS)
COMMON = {
    "f-429-seconds", "f-429-date", "f-429-retry-info", "f-500", "f-502", "f-503", "f-529", "f-400", "f-401",
    "f-403", "f-reset", "f-hang", "f-trickle", "f-invalid-json", "f-html",
}  # fmt: skip
A_TEXT = [{"type": "text", "text": REPLY}]
A_USAGE = {"input_tokens": 1000, "output_tokens": 100, "cache_read_input_tokens": 0, "cache_creation_input_tokens": 0}
G_PARTS = [{"text": REPLY}]
G_USAGE = {"promptTokenCount": 1000, "candidatesTokenCount": 100, "totalTokenCount": 1100}
SAFETY = [{"category": "HARM_CATEGORY_DANGEROUS_CONTENT", "probability": "HIGH"}]


def message(content: Any, usage: Any = A_USAGE, **extra: Any) -> dict[str, Any]:
    """An Anthropic Messages API reply."""
    body: dict[str, Any] = {
        "id": "msg_fault",
        "type": "message",
        "role": "assistant",
        "model": "fault",
        "content": content,
        "stop_reason": "end_turn",
        "stop_sequence": None,
        **extra,
    }
    if usage is not None:
        body["usage"] = usage
    return body


def generated(candidate: Any = None, usage: Any = G_USAGE, **extra: Any) -> dict[str, Any]:
    """A Gemini generateContent reply with one candidate (by default the good answer)."""
    cand = {"content": {"role": "model", "parts": G_PARTS}, "finishReason": "STOP", "index": 0}
    body: dict[str, Any] = {
        "candidates": [cand if candidate is None else candidate],
        "modelVersion": "fault",
        "responseId": "resp-fault",
        **extra,
    }
    if usage is not None:
        body["usageMetadata"] = usage
    return body


_HALF = len(REPLY) // 2
# 200 bodies of the wrong shape, by model name
ANTHROPIC_BODIES: dict[str, Any] = {
    "f-content-string": message(REPLY),  # content is a list of blocks
    "f-content-null": message(None),
    "f-block-without-text": message([{"type": "text"}]),
    "f-block-string": message([REPLY]),
    "f-text-blocks": message([{"type": "text", "text": REPLY[:_HALF]}, {"type": "text", "text": REPLY[_HALF:]}]),
    "f-usage-string": message(A_TEXT, usage="a lot"),
    "f-tokens-string": message(A_TEXT, usage={**A_USAGE, "input_tokens": "many"}),
    "f-cache-tokens-string": message(A_TEXT, usage={**A_USAGE, "cache_read_input_tokens": "some"}),
    "f-missing-usage": message(A_TEXT, usage=None),
    "f-refusal": message([], stop_reason="refusal"),
    "f-thinking-only": message([{"type": "thinking", "thinking": "Let me think.", "signature": "c2ln"}]),
    "f-empty-content": message([]),
    "f-error-200": {"type": "error", "error": {"type": "overloaded_error", "message": "Overloaded"}},
    "f-error-200-unknown": {"type": "error", "error": "it broke"},
    "f-list-body": [message(A_TEXT)],
}
GEMINI_BODIES: dict[str, Any] = {
    "f-candidates-empty": {**generated(), "candidates": []},
    "f-candidates-string": {**generated(), "candidates": "many"},
    "f-candidate-string": generated("a candidate"),
    "f-content-string": generated({"content": REPLY, "finishReason": "STOP", "index": 0}),
    "f-parts-missing": generated({"content": {"role": "model"}, "finishReason": "STOP", "index": 0}),
    "f-parts-string": generated({"content": {"role": "model", "parts": REPLY}, "finishReason": "STOP"}),
    "f-part-text-number": generated({"content": {"role": "model", "parts": [{"text": 42}]}, "finishReason": "STOP"}),
    "f-text-parts": generated(
        {"content": {"role": "model", "parts": [{"text": REPLY[:_HALF]}, {"text": REPLY[_HALF:]}]}, "index": 0}
    ),
    "f-thought-part": generated(
        {"content": {"role": "model", "parts": [{"text": "Let me think.", "thought": True}, *G_PARTS]}, "index": 0},
        usage={**G_USAGE, "thoughtsTokenCount": 50, "totalTokenCount": 1150},
    ),
    "f-safety": generated({"finishReason": "SAFETY", "index": 0, "safetyRatings": SAFETY}),
    "f-prompt-blocked": {  # proto3 JSON leaves out zero counts: no candidatesTokenCount
        "promptFeedback": {"blockReason": "SAFETY", "safetyRatings": SAFETY},
        "usageMetadata": {"promptTokenCount": 1000, "totalTokenCount": 1000},
        "modelVersion": "fault",
    },
    "f-usage-string": generated(usage="a lot"),
    "f-tokens-string": generated(usage={**G_USAGE, "promptTokenCount": "many"}),
    "f-thoughts-string": generated(usage={**G_USAGE, "thoughtsTokenCount": "some"}),
    "f-missing-usage": generated(usage=None),
    "f-error-200": {"error": {"code": 503, "message": "The model is overloaded.", "status": "UNAVAILABLE"}},
    "f-list-body": [generated()],
}


def completion(content: Any, usage: Any = USAGE, **extra: Any) -> dict[str, Any]:
    body: dict[str, Any] = {
        "id": "chatcmpl-fault",
        "object": "chat.completion",
        "created": 0,
        "model": "fault",
        "choices": [{"index": 0, "message": {"role": "assistant", "content": content}, "finish_reason": "stop"}],
        **extra,
    }
    if usage is not None:
        body["usage"] = usage
    return body


class State:
    def __init__(self) -> None:
        self.mode = "faulty"
        self.calls: list[dict[str, Any]] = []
        self.seen: dict[str, int] = {}
        self.lock = threading.Lock()


class Handler(BaseHTTPRequestHandler):
    state: State
    protocol_version = "HTTP/1.1"
    wire = "openai"  # of the request being answered

    def log_message(self, *args: object) -> None:
        return

    def _send(self, status: int, body: bytes | dict[str, Any], ctype: str = "application/json", **headers: str) -> None:
        data = body if isinstance(body, bytes) else json.dumps(body).encode()
        self.send_response(status)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(data)))
        for k, v in headers.items():
            self.send_header(k.replace("_", "-"), v)
        self.end_headers()
        self.wfile.write(data)

    def do_GET(self) -> None:
        if self.path == "/calls":
            with self.state.lock:
                self._send(200, {"calls": self.state.calls})
        else:
            self._send(404, {"error": "not found"})

    def do_POST(self) -> None:
        raw = self.rfile.read(int(self.headers.get("Content-Length", "0")))
        if self.path == "/control":
            with self.state.lock:
                self.state.mode = json.loads(raw)["mode"]
            self._send(200, {"mode": self.state.mode})
            return
        body = json.loads(raw)
        if self.path.endswith("/v1/messages"):
            self.wire, model, bodies = "anthropic", str(body.get("model")), ANTHROPIC_BODIES
        elif self.path.endswith(":generateContent"):
            self.wire, model = "gemini", self.path.rsplit("/models/", 1)[-1].split(":")[0]
            bodies = GEMINI_BODIES
        else:
            self.wire, model, bodies = "openai", str(body.get("model")), {}
        st = self.state
        with st.lock:
            st.seen[self.wire + ":" + model] = nth = st.seen.get(self.wire + ":" + model, 0) + 1
            mode = st.mode
            st.calls.append(
                {
                    "wire": self.wire,
                    "model": model,
                    "mode": mode,
                    "headers": dict(self.headers.items()),
                    "t": time.time(),
                }
            )
        known = model in FAULTS if self.wire == "openai" else model in COMMON
        if mode != "healthy" and model in bodies:
            self._send(200, bodies[model])
        elif mode == "healthy" or not known:
            self._send(200, self._ok())
        else:
            getattr(self, "_" + model[2:].replace("-", "_"))(nth)

    def _ok(self) -> dict[str, Any]:
        """The good answer in this request's wire format."""
        if self.wire == "anthropic":
            return message(A_TEXT)
        return generated() if self.wire == "gemini" else completion(REPLY)

    # --- faults -------------------------------------------------------------------------

    def _error(self, code: int, details: list[Any] | None = None, **headers: str) -> None:
        if self.wire == "anthropic":  # the Messages API's error types by status
            types = {400: "invalid_request_error", 401: "authentication_error", 403: "permission_error",
                     429: "rate_limit_error", 529: "overloaded_error"}  # fmt: skip
            body: dict[str, Any] = {
                "type": "error",
                "error": {"type": types.get(code, "api_error"), "message": "fault"},
            }
        elif self.wire == "gemini":  # google.rpc.Status
            status = {400: "INVALID_ARGUMENT", 401: "UNAUTHENTICATED", 403: "PERMISSION_DENIED",
                      429: "RESOURCE_EXHAUSTED", 503: "UNAVAILABLE"}.get(code, "INTERNAL")  # fmt: skip
            body = {"error": {"code": code, "message": f"fault {code}", "status": status, "details": details or []}}
        else:
            body = {"error": {"message": f"fault {code}", "type": "server_error", "code": code}}
        self._send(code, body, **headers)

    def _429_seconds(self, nth: int) -> None:
        if nth == 1:
            self._error(429, Retry_After="1")
        else:
            self._send(200, self._ok())

    def _429_date(self, nth: int) -> None:
        if nth == 1:
            self._error(429, Retry_After=email.utils.formatdate(time.time() + 1.5, usegmt=True))
        else:
            self._send(200, self._ok())

    def _429_retry_info(self, nth: int) -> None:  # Google's RetryInfo in the error body, no header
        if nth == 1:
            self._error(429, [{"@type": "type.googleapis.com/google.rpc.RetryInfo", "retryDelay": "1s"}])
        else:
            self._send(200, self._ok())

    def _500(self, nth: int) -> None:
        self._error(500)

    def _502(self, nth: int) -> None:
        self._error(502)

    def _503(self, nth: int) -> None:
        self._error(503)

    def _400(self, nth: int) -> None:
        self._error(400)

    def _401(self, nth: int) -> None:
        self._error(401)

    def _403(self, nth: int) -> None:
        self._error(403)

    def _529(self, nth: int) -> None:  # Anthropic: overloaded
        self._error(529)

    def _reset(self, nth: int) -> None:
        self.connection.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
        self.connection.close()
        self.close_connection = True

    def _hang(self, nth: int) -> None:
        time.sleep(30)
        with contextlib.suppress(OSError):
            self._send(200, self._ok())

    def _trickle(self, nth: int) -> None:
        data = json.dumps(self._ok()).encode()
        self.send_response(200)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(data)))
        self.end_headers()
        step = 60.0 / len(data)  # the whole body over 60 s
        with contextlib.suppress(OSError):
            for i in range(len(data)):
                self.wfile.write(data[i : i + 1])
                self.wfile.flush()
                time.sleep(step)

    def _invalid_json(self, nth: int) -> None:
        self._send(200, b'{"choices": [ this is not json')

    def _choices_string(self, nth: int) -> None:
        self._send(200, {**completion(REPLY), "choices": "lots of choices"})

    def _usage_string(self, nth: int) -> None:
        self._send(200, completion(REPLY, usage="a lot"))

    def _prompt_tokens_string(self, nth: int) -> None:
        self._send(200, completion(REPLY, usage={**USAGE, "prompt_tokens": "many"}))

    def _content_parts(self, nth: int) -> None:
        half = len(REPLY) // 2
        self._send(200, completion([{"type": "text", "text": REPLY[:half]}, {"type": "text", "text": REPLY[half:]}]))

    def _content_dict(self, nth: int) -> None:
        self._send(200, completion({"text": REPLY}))

    def _null_content(self, nth: int) -> None:
        self._send(200, completion(None))

    def _empty_choices(self, nth: int) -> None:
        self._send(200, {**completion(REPLY), "choices": []})

    def _html(self, nth: int) -> None:
        self._send(200, b"<html><body><h1>502 Bad Gateway</h1></body></html>", ctype="text/html")

    def _missing_usage(self, nth: int) -> None:
        self._send(200, completion(REPLY, usage=None))

    def _408(self, nth: int) -> None:
        self._error(408)

    def _details_string(self, nth: int) -> None:
        details = {"completion_tokens_details": {"reasoning_tokens": "some"}, "prompt_tokens_details": "cached"}
        self._send(200, completion(REPLY, usage={**USAGE, **details}))


class Server(ThreadingHTTPServer):
    daemon_threads = True
    # A real server's accept queue: with the default 5, a run opening 20 connections at once has
    # SYNs dropped and retried after 1, 2, 4 s, so a call can pass its deadline before it connects.
    request_queue_size = 128

    def handle_error(self, request: Any, client_address: Any) -> None:  # resets and broken pipes: quiet
        return


def main(port_file: str) -> None:
    handler = type("H", (Handler,), {"state": State()})
    httpd = Server(("127.0.0.1", 0), handler)
    with open(port_file + ".tmp", "w") as fh:
        fh.write(str(httpd.server_address[1]))
    import os

    os.replace(port_file + ".tmp", port_file)
    httpd.serve_forever()


if __name__ == "__main__":
    main(sys.argv[1])
