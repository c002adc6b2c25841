"""A loopback OpenAI-compatible server, run in its own process, that misbehaves the way real ones do.

The request's `model` names the fault (see FAULTS). `POST /control {"mode": "healthy"}` switches
every model to a correct answer; `GET /calls` lists every call seen (model, headers, mode).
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
        model = str(body.get("model"))
        st = self.state
        with st.lock:
            st.seen[model] = st.seen.get(model, 0) + 1
            nth = st.seen[model]
            mode = st.mode
            st.calls.append({"model": model, "mode": mode, "headers": dict(self.headers.items()), "t": time.time()})
        if mode == "healthy" or model not in FAULTS:
            self._send(200, completion(REPLY))
            return
        getattr(self, "_" + model[2:].replace("-", "_"))(nth)

    # --- faults -------------------------------------------------------------------------

    def _error(self, code: int, **headers: str) -> None:
        self._send(code, {"error": {"message": f"fault {code}", "type": "server_error", "code": code}}, **headers)

    def _429_seconds(self, nth: int) -> None:
        if nth == 1:
            self._error(429, Retry_After="1")
        else:
            self._send(200, completion(REPLY))

    def _429_date(self, nth: int) -> None:
        if nth == 1:
            self._error(429, Retry_After=email.utils.formatdate(time.time() + 1.5, usegmt=True))
        else:
            self._send(200, completion(REPLY))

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

    def _reset(self, nth: int) -> None:
        self.connection.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
        self.connection.close()
        self.close_connection = True

    def _hang(self, nth: int) -> None:
        time.sleep(30)
        with contextlib.suppress(OSError):
            self._send(200, completion(REPLY))

    def _trickle(self, nth: int) -> None:
        data = json.dumps(completion(REPLY)).encode()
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
