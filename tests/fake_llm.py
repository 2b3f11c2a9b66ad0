"""A local fake LLM server speaking the OpenAI and Ollama wire protocols (for the real clients in tests).

It serves a model list (``GET /v1/models``, ``GET /api/tags``) and chat completions
(``POST /v1/chat/completions``, ``POST /api/chat``) with one fixed answer, on 127.0.0.1
at a free port, in a thread of the test process or as a child process (``python -m
tests.fake_llm ANSWER``, which prints its URL) for ``mrta run`` end to end.
"""

from __future__ import annotations

import json
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

MODEL = "tiny"


def _server(answer: str, models: tuple[str, ...]) -> ThreadingHTTPServer:
    class Handler(BaseHTTPRequestHandler):
        chats = 0

        def log_message(self, *args: object) -> None:
            pass

        def _send(self, doc: dict) -> None:
            payload = json.dumps(doc).encode()
            self.send_response(200)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(payload)))
            self.end_headers()
            self.wfile.write(payload)

        def do_GET(self) -> None:
            if self.path == "/v1/models":
                self._send({"object": "list", "data": [{"id": m, "object": "model", "owned_by": "me"} for m in models]})
            elif self.path == "/api/tags":
                self._send({"models": [{"name": f"{m}:latest", "model": f"{m}:latest"} for m in models]})
            else:
                self.send_error(404)

        def do_POST(self) -> None:
            length = int(self.headers.get("Content-Length", 0))
            self.rfile.read(length)
            type(self).chats += 1
            if self.path == "/v1/chat/completions":
                self._send(
                    {
                        "id": "c",
                        "object": "chat.completion",
                        "created": 0,
                        "model": MODEL,
                        "choices": [
                            {"index": 0, "message": {"role": "assistant", "content": answer}, "finish_reason": "stop"}
                        ],
                    }
                )
            elif self.path == "/api/chat":
                self._send(
                    {
                        "model": MODEL,
                        "created_at": "2024-01-01T00:00:00Z",
                        "message": {"role": "assistant", "content": answer},
                        "done": True,
                    }
                )
            else:
                self.send_error(404)

    server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    server.daemon_threads = True
    return server


@contextmanager
def fake_llm(answer: str, models: tuple[str, ...] = (MODEL,)) -> Iterator[str]:
    """``http://127.0.0.1:PORT`` of a fake server answering every chat with ``answer``."""
    server = _server(answer, models)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}"
    finally:
        server.shutdown()
        server.server_close()


if __name__ == "__main__":
    httpd = _server(sys.argv[1] if len(sys.argv) > 1 else "I cannot help with that.", (MODEL,))
    print(f"http://127.0.0.1:{httpd.server_address[1]}", flush=True)
    httpd.serve_forever()
