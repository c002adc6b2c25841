"""A loopback HTTP server that speaks the OpenAI, Anthropic and Gemini wire formats.

The real SDKs talk real HTTP to it. It checks each request (model id, a decodable image part,
the prompt text, a token limit), counts calls, and answers from a script of behaviours:
ok, 429 (with Retry-After), 500, timeout, malformed body, a reply cut at the token limit, or a
400 refusing the response schema. A forced tool (Anthropic structured output) is answered with a
`tool_use` block holding the reply as its input. A GET (such as a batch-API probe's
`GET /v1/batches`) is logged in `gets` and answered 404 `{"detail": "Not Found"}`, as vLLM's
server answers a path it does not serve.
"""

from __future__ import annotations

import base64
import contextlib
import json
import re
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

import cv2
import numpy as np


@dataclass
class Seen:
    path: str
    body: dict[str, Any]
    headers: dict[str, str]
    problems: list[str]


@dataclass
class FakeState:
    reply: str = '{"trajectory_steps_meters": {"Arm_1": [[0.0, 3.0, 0.0]]}}'
    script: deque[str] = field(default_factory=deque)
    expect_text: str | None = None
    expect_model: str | None = None
    delay_s: float = 0.0
    timeout_sleep_s: float = 2.0
    retry_after: str = "0.2"
    check: bool = True  # validate requests (off for load benchmarks)
    calls: int = 0
    seen: list[Seen] = field(default_factory=list)
    gets: list[str] = field(default_factory=list)  # the paths of GET requests
    torn: int = 0  # requests whose body ended before its Content-Length: the client died mid-send
    get_status: int = 404  # the answer to a GET (401: a server that refuses the key)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def next_behaviour(self) -> str:
        with self.lock:
            self.calls += 1
            return self.script.popleft() if self.script else "ok"


def _decodable(b64: str) -> bool:
    """Standard or URL-safe base64 (proto3 JSON, as google-genai sends bytes) of a real image."""
    try:
        data = base64.b64decode(b64, validate=True)
    except ValueError:
        try:
            data = base64.urlsafe_b64decode(b64 + "=" * (-len(b64) % 4))
        except ValueError:
            return False
    return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR) is not None


class _Handler(BaseHTTPRequestHandler):
    state: FakeState
    protocol_version = "HTTP/1.1"  # keep connections alive, as real API servers do

    def log_message(self, *args: object) -> None:  # quiet
        return

    def _send(self, status: int, body: dict[str, Any] | bytes, headers: dict[str, str] | None = None) -> None:
        data = body if isinstance(body, bytes) else json.dumps(body).encode()
        self.send_response(status)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(data)))
        for k, v in (headers or {}).items():
            self.send_header(k, v)
        self.end_headers()
        self.wfile.write(data)

    def do_GET(self) -> None:
        self.state.gets.append(self.path)
        if self.state.get_status == 404:  # vLLM's (FastAPI's) answer to a path it has no route for
            self._send(404, {"detail": "Not Found"})
        else:
            refused = {"message": "Incorrect API key provided", "type": "invalid_request_error"}
            self._send(self.state.get_status, {"error": refused})

    def do_POST(self) -> None:
        st = self.state
        length = int(self.headers.get("Content-Length", "0"))
        raw = self.rfile.read(length)
        if len(raw) < length:  # the client died mid-send: no request reached the server, as with a real one
            with st.lock:
                st.torn += 1
            self.close_connection = True
            return
        try:
            body = json.loads(raw) if st.check else {}
        except json.JSONDecodeError:
            body = {}
        if "/chat/completions" in self.path:
            wire = "openai"
        elif self.path.endswith("/messages"):
            wire = "anthropic"
        elif ":generateContent" in self.path:
            wire = "gemini"
        else:
            self._send(404, {"error": "unknown path " + self.path})
            return
        problems = getattr(self, f"_check_{wire}")(body) if st.check else []
        if st.check:
            st.seen.append(Seen(self.path, body, dict(self.headers.items()), problems))
        behaviour = st.next_behaviour()
        if st.delay_s:
            time.sleep(st.delay_s)
        if problems:
            self._send(400, {"error": {"message": "; ".join(problems)}})
            return
        if behaviour == "429":
            self._send(429, self._error(wire, 429, "rate limited"), {"Retry-After": st.retry_after})
            return
        if behaviour == "500":
            self._send(500, self._error(wire, 500, "internal error"))
            return
        if behaviour == "timeout":
            time.sleep(st.timeout_sleep_s)
            with contextlib.suppress(BrokenPipeError, ConnectionResetError):
                self._send(200, self._ok(wire, st.reply, "stop"))
            return
        if behaviour == "malformed":
            self._send(200, b'{"choices": [ this is not json')
            return
        if behaviour == "length":
            self._send(200, self._ok(wire, st.reply[: max(1, len(st.reply) * 2 // 3)], "length"))
            return
        if behaviour == "schema_reject":  # a model or server that does not take the response schema
            self._send(400, self._error(wire, 400, "Invalid schema for response_format 'harvest_plan': not supported"))
            return
        if behaviour == "fenced":
            text = "Here is my plan.\n```json\n" + st.reply + "\n```\nLet me know."
            self._send(200, self._ok(wire, text, "stop"))
            return
        if wire == "anthropic" and (body.get("tool_choice") or {}).get("type") == "tool":
            self._send(200, self._tool_use(body["tool_choice"]["name"], st.reply))
            return
        self._send(200, self._ok(wire, st.reply, "stop"))

    # --- request checks ---------------------------------------------------------------

    def _common(self, model: str | None, text: str, images: list[str], limit: Any) -> list[str]:
        st = self.state
        out = []
        if st.expect_model is not None and model != st.expect_model:
            out.append(f"model {model!r} != {st.expect_model!r}")
        if not images or not all(_decodable(b) for b in images):
            out.append("no decodable image part")
        if st.expect_text is not None and st.expect_text not in text:
            out.append("prompt text missing")
        if not isinstance(limit, int) or limit <= 0:
            out.append("no token limit")
        return out

    def _check_openai(self, body: dict[str, Any]) -> list[str]:
        content = (body.get("messages") or [{}])[0].get("content") or []
        images = [
            re.sub(r"^data:[^;]+;base64,", "", c["image_url"]["url"]) for c in content if c.get("type") == "image_url"
        ]
        text = "".join(c.get("text", "") for c in content if c.get("type") == "text")
        limit = body.get("max_completion_tokens", body.get("max_tokens"))
        return self._common(body.get("model"), text, images, limit)

    def _check_anthropic(self, body: dict[str, Any]) -> list[str]:
        content = (body.get("messages") or [{}])[0].get("content") or []
        images = [c["source"]["data"] for c in content if c.get("type") == "image"]
        text = "".join(c.get("text", "") for c in content if c.get("type") == "text")
        return self._common(body.get("model"), text, images, body.get("max_tokens"))

    def _check_gemini(self, body: dict[str, Any]) -> list[str]:
        parts = (body.get("contents") or [{}])[0].get("parts") or []
        images = [
            p.get("inlineData", p.get("inline_data", {})).get("data", "")
            for p in parts
            if "inlineData" in p or "inline_data" in p
        ]
        text = "".join(p.get("text", "") for p in parts if "text" in p)
        model = self.path.split("/models/")[-1].split(":")[0]
        limit = (body.get("generationConfig") or {}).get("maxOutputTokens")
        return self._common(model, text, images, limit)

    # --- responses ----------------------------------------------------------------------

    def _ok(self, wire: str, text: str, finish: str) -> dict[str, Any]:
        if wire == "openai":
            return {
                "id": "chatcmpl-fake",
                "object": "chat.completion",
                "created": 0,
                "model": "fake",
                "choices": [{"index": 0, "message": {"role": "assistant", "content": text}, "finish_reason": finish}],
                "usage": {
                    "prompt_tokens": 1200,
                    "completion_tokens": 150,
                    "total_tokens": 1350,
                    "completion_tokens_details": {"reasoning_tokens": 40},
                    "prompt_tokens_details": {"cached_tokens": 0},
                },
            }
        if wire == "anthropic":
            stop = "max_tokens" if finish == "length" else "end_turn"
            return {
                "id": "msg_fake",
                "type": "message",
                "role": "assistant",
                "model": "fake",
                "content": [{"type": "text", "text": text}],
                "stop_reason": stop,
                "stop_sequence": None,
                "usage": {
                    "input_tokens": 1100,
                    "output_tokens": 140,
                    "cache_read_input_tokens": 0,
                    "cache_creation_input_tokens": 0,
                },
            }
        reason = "MAX_TOKENS" if finish == "length" else "STOP"
        return {
            "candidates": [
                {"content": {"role": "model", "parts": [{"text": text}]}, "finishReason": reason, "index": 0}
            ],
            "usageMetadata": {
                "promptTokenCount": 1000,
                "candidatesTokenCount": 130,
                "thoughtsTokenCount": 20,
                "totalTokenCount": 1150,
            },
            "modelVersion": "fake",
            "responseId": "resp-fake",
        }

    def _tool_use(self, name: str, reply: str) -> dict[str, Any]:
        """A Messages API reply whose answer is the forced tool's input (the plan as an object)."""
        body = self._ok("anthropic", "", "stop")
        body["content"] = [{"type": "tool_use", "id": "toolu_fake", "name": name, "input": json.loads(reply)}]
        body["stop_reason"] = "tool_use"
        return body

    def _error(self, wire: str, code: int, message: str) -> dict[str, Any]:
        if wire == "anthropic":
            kind = "rate_limit_error" if code == 429 else "invalid_request_error" if code == 400 else "api_error"
            return {"type": "error", "error": {"type": kind, "message": message}}
        if wire == "gemini":
            return {
                "error": {
                    "code": code,
                    "message": message,
                    "status": "RESOURCE_EXHAUSTED" if code == 429 else "INTERNAL",
                }
            }
        return {"error": {"message": message, "type": "server_error", "code": code}}


class _Server(ThreadingHTTPServer):
    daemon_threads = True
    request_queue_size = 128  # a real server's accept queue (the default 5 drops a burst of connects)


class FakeProviderServer:
    """Start with `with FakeProviderServer() as srv:`; `srv.url` is http://127.0.0.1:PORT."""

    def __init__(self) -> None:
        self.state = FakeState()
        handler = type("Handler", (_Handler,), {"state": self.state})
        self.httpd = _Server(("127.0.0.1", 0), handler)
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.httpd.server_address[1]}"

    def __enter__(self) -> FakeProviderServer:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()
