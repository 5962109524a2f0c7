"""The OpenAI-compatible client against a real HTTP server on loopback speaking chat-completions:
valid answers, malformed JSON, 429s, slow responses, 5xx; the ledger prevents repeats across a restart."""

from __future__ import annotations

import base64
import hashlib
import json
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import numpy as np
import pytest

from vista_core.vqa.annotate.ledger import Ledger
from vista_core.vqa.annotate.openai import OpenAIAnnotator, OpenAIConfig, Request
from vista_core.vqa.build import encode_png
from vista_core.vqa.clean import clean_response

GOOD = json.dumps([{"Question": f"Q{k} about the {w}?", "Answer": f"The {w}."} for k, w in enumerate(["cup", "block", "towel", "sponge"])])


class ChatServer:
    """Behaviour per image (by SHA-256 of the decoded bytes): ok, malformed, 429x2, slow, 500."""

    def __init__(self):
        self.plan: dict[str, str] = {}
        self.calls: dict[str, int] = {}
        self.inflight = 0
        self.max_inflight = 0
        self.bad_requests = 0
        self.client_timeout_s = 0.7  # the tests' OpenAIConfig.timeout_s
        self.lock = threading.Lock()
        server = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *a):
                pass

            def _send(self, code, body, headers=None):
                data = json.dumps(body).encode()
                self.send_response(code)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(data)))
                for k, v in (headers or {}).items():
                    self.send_header(k, v)
                self.end_headers()
                self.wfile.write(data)

            def do_POST(self):
                with server.lock:
                    server.inflight += 1
                    server.max_inflight = max(server.max_inflight, server.inflight)
                    self.counted = True
                try:
                    self._handle()
                finally:
                    with server.lock:
                        if self.counted:
                            server.inflight -= 1

            def _handle(self):
                body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
                try:
                    assert self.path == "/v1/chat/completions"
                    assert body["model"] == "test-vlm"
                    parts = body["messages"][0]["content"]
                    url = next(p["image_url"]["url"] for p in parts if p["type"] == "image_url")
                    text = next(p["text"] for p in parts if p["type"] == "text")
                    assert url.startswith("data:image/png;base64,") and text
                    img = base64.b64decode(url.split(",", 1)[1])
                except (AssertionError, KeyError, StopIteration):
                    server.bad_requests += 1
                    return self._send(400, {"error": "bad request"})
                key = hashlib.sha256(img).hexdigest()
                with server.lock:
                    n = server.calls[key] = server.calls.get(key, 0) + 1
                mode = server.plan.get(key, "ok")
                time.sleep(0.05)
                if mode == "429" and n <= 2:
                    return self._send(429, {"error": "rate limited"}, {"Retry-After": "0"})
                if mode == "500":
                    return self._send(503, {"error": "overloaded"})
                if mode == "slow" and n == 1:
                    # the client gives up after its timeout and may send its next request then: from
                    # just before that moment this answer no longer counts as the client's in flight
                    time.sleep(max(0.0, server.client_timeout_s - 0.15))
                    with server.lock:
                        server.inflight -= 1
                        self.counted = False
                    time.sleep(1.5)
                content = "[{'Question': broken" if mode == "malformed" else GOOD
                self._send(200, {"id": "x", "object": "chat.completion", "model": body["model"],
                                 "choices": [{"index": 0, "message": {"role": "assistant", "content": content}, "finish_reason": "stop"}]})

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}/v1"
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)
        self.thread.start()

    def close(self):
        self.httpd.shutdown()


@pytest.fixture
def server():
    s = ChatServer()
    yield s
    s.close()


def _requests(server, modes):
    reqs = []
    for k, mode in enumerate(modes):
        img = np.full((16, 16, 3), 10 * k, np.uint8)
        data = encode_png(img)
        sha = hashlib.sha256(data).hexdigest()
        server.plan[sha] = mode
        reqs.append((sha, Request(f"r{k}", f"prompt {k}: describe", data, sha)))
    return reqs


def test_retries_timeouts_malformed_and_ledger_across_restart(server, tmp_path):
    modes = ["ok", "ok", "malformed", "429", "slow", "500", "ok", "ok"]
    reqs = _requests(server, modes)
    cfg = OpenAIConfig(endpoint=server.url, model="test-vlm", concurrency=2, timeout_s=0.7, max_retries=2, backoff_s=0.01)
    ledger = Ledger(tmp_path / "ledger.sqlite")
    client = OpenAIAnnotator(cfg, ledger)
    replies = client.annotate([r for _, r in reqs])
    by = {r.key_hint: r for r in replies}
    assert [r.key_hint for r in replies] == [f"r{k}" for k in range(len(modes))]  # request order
    assert by["r0"].text == GOOD and by["r3"].text == GOOD and by["r4"].text == GOOD
    assert by["r2"].text == "[{'Question': broken"  # delivered as is; cleaning rejects it
    assert clean_response("scene_state", by["r2"].text, 16, 16).dropped == {"malformed_json": 1}
    assert len(clean_response("scene_state", by["r0"].text, 16, 16).qa) == 4
    assert by["r5"].text is None and "HTTPStatusError" not in (by["r5"].error or "") and by["r5"].attempts == 3
    calls = {mode: server.calls[sha] for (sha, _), mode in zip(reqs, modes)}
    assert calls["429"] == 3 and calls["slow"] == 2 and calls["500"] == 3
    assert server.max_inflight <= 2 and server.bad_requests == 0
    assert len(ledger) == 7  # every success, the malformed one included (it was paid for)
    ledger.close()

    # a restarted build: a new client on the same ledger sends only the request that never succeeded
    before = dict(server.calls)
    client2 = OpenAIAnnotator(cfg, Ledger(tmp_path / "ledger.sqlite"))
    replies2 = client2.annotate([r for _, r in reqs])
    sent = {sha: server.calls[sha] - before.get(sha, 0) for sha, _ in reqs}
    assert sum(sent.values()) == 3 and sent[reqs[5][0]] == 3
    assert client2.stats.from_ledger == 7
    assert [r.text for r in replies2][:5] == [r.text for r in replies][:5]


def test_client_error_is_final(server, tmp_path):
    reqs = _requests(server, ["ok"])
    cfg = OpenAIConfig(endpoint=server.url, model="wrong-model", max_retries=3, backoff_s=0.01)
    r = OpenAIAnnotator(cfg, Ledger(tmp_path / "l.sqlite")).annotate([reqs[0][1]])[0]
    assert r.text is None and r.error.startswith("HTTP 400") and server.bad_requests == 1  # not retried
