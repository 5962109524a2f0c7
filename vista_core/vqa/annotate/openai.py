"""Client for an OpenAI-compatible chat-completions endpoint with image input (vLLM, SGLang, ...).

``POST {endpoint}/chat/completions`` with one user message holding the image (a base64 PNG/JPEG
``data:`` URL in an ``image_url`` part) and the prompt text; the reply is
``choices[0].message.content``. Requests run concurrently up to ``concurrency``; each has a
``timeout_s``; HTTP 429 and 5xx, timeouts and connection errors are retried up to
``max_retries`` times with exponential backoff (``backoff_s * 2**attempt``, capped at
``max_backoff_s``; a ``Retry-After`` header in seconds is honoured), other 4xx are final. Every
successful reply goes into the :class:`~vista_core.vqa.annotate.ledger.Ledger` first, and a
request whose key is already there is never sent again.
"""

from __future__ import annotations

import asyncio
import base64
import random
from dataclasses import dataclass, field
from typing import Any

import httpx

from vista_core.vqa.annotate.ledger import Ledger, request_key
from vista_core.vqa.prompts import PROMPT_VERSION


@dataclass(frozen=True)
class OpenAIConfig:
    endpoint: str = "http://localhost:8000/v1"
    model: str = "Qwen/Qwen3-VL-235B-A22B-Instruct"
    api_key: str | None = None
    coords: str = "relative1000"  # Qwen3-VL answers on a 0-1000 grid; "absolute" for pixel models
    concurrency: int = 16
    timeout_s: float = 120.0
    max_retries: int = 5
    backoff_s: float = 1.0
    max_backoff_s: float = 60.0
    temperature: float = 0.2
    max_tokens: int = 2048


@dataclass(frozen=True)
class Request:
    """One image x prompt. ``image``: encoded bytes; ``mime``: ``image/png`` or ``image/jpeg``."""

    key_hint: str  # caller's id (e.g. image id + subset), returned with the reply
    prompt: str
    image: bytes
    image_sha256: str
    mime: str = "image/png"


@dataclass
class Reply:
    key_hint: str
    text: str | None  # None when the request finally failed
    from_ledger: bool = False
    attempts: int = 0
    error: str | None = None


@dataclass
class ClientStats:
    sent: int = 0
    from_ledger: int = 0
    retried: int = 0
    failed: int = 0
    by_status: dict[int, int] = field(default_factory=dict)


class RetryableError(RuntimeError):
    pass


class OpenAIAnnotator:
    """Async, concurrency-limited, retrying, ledgered chat-completions client."""

    name = "openai"

    def __init__(self, config: OpenAIConfig, ledger: Ledger, transport: httpx.AsyncBaseTransport | None = None):
        self.config = config
        self.ledger = ledger
        self.coords = config.coords
        self.stats = ClientStats()
        self._transport = transport

    def _settings(self) -> dict[str, Any]:
        return {"temperature": self.config.temperature, "max_tokens": self.config.max_tokens}

    def key(self, req: Request) -> str:
        return request_key(self.config.model, PROMPT_VERSION, req.prompt, req.image_sha256, self._settings())

    def payload(self, req: Request) -> dict[str, Any]:
        url = f"data:{req.mime};base64,{base64.b64encode(req.image).decode()}"
        return {"model": self.config.model,
                "messages": [{"role": "user", "content": [{"type": "image_url", "image_url": {"url": url}},
                                                          {"type": "text", "text": req.prompt}]}],
                **self._settings()}

    async def _one(self, client: httpx.AsyncClient, sem: asyncio.Semaphore, req: Request) -> Reply:
        key = self.key(req)
        cached = self.ledger.get(key)
        if cached is not None:
            self.stats.from_ledger += 1
            return Reply(req.key_hint, cached, from_ledger=True)
        headers = {"Authorization": f"Bearer {self.config.api_key}"} if self.config.api_key else {}
        last = ""
        for attempt in range(self.config.max_retries + 1):
            if attempt:
                self.stats.retried += 1
            try:
                async with sem:
                    self.stats.sent += 1
                    resp = await client.post(f"{self.config.endpoint.rstrip('/')}/chat/completions", json=self.payload(req),
                                             headers=headers, timeout=self.config.timeout_s)
                self.stats.by_status[resp.status_code] = self.stats.by_status.get(resp.status_code, 0) + 1
                if resp.status_code == 429 or resp.status_code >= 500:
                    raise RetryableError(f"HTTP {resp.status_code}", resp.headers.get("retry-after"))
                if resp.status_code >= 400:
                    self.stats.failed += 1
                    return Reply(req.key_hint, None, attempts=attempt + 1, error=f"HTTP {resp.status_code}: {resp.text[:200]}")
                try:
                    text = resp.json()["choices"][0]["message"]["content"]
                except (ValueError, KeyError, IndexError, TypeError) as exc:
                    raise RetryableError(f"unexpected response body: {type(exc).__name__}") from None
                if not isinstance(text, str):
                    raise RetryableError("reply content is not text")
                self.ledger.put(key, text, resp.status_code)
                return Reply(req.key_hint, text, attempts=attempt + 1)
            except (RetryableError, httpx.TimeoutException, httpx.TransportError) as exc:
                last = f"{type(exc).__name__}: {exc.args[0] if exc.args else exc}"
                if attempt == self.config.max_retries:
                    break
                delay = min(self.config.max_backoff_s, self.config.backoff_s * (2 ** attempt))
                retry_after = exc.args[1] if isinstance(exc, RetryableError) and len(exc.args) > 1 else None
                if retry_after:
                    try:
                        delay = min(self.config.max_backoff_s, max(delay, float(retry_after)))
                    except ValueError:
                        pass
                await asyncio.sleep(delay * (0.9 + 0.2 * random.random()))
        self.stats.failed += 1
        return Reply(req.key_hint, None, attempts=self.config.max_retries + 1, error=last)

    async def annotate_async(self, requests: list[Request]) -> list[Reply]:
        sem = asyncio.Semaphore(max(1, self.config.concurrency))
        limits = httpx.Limits(max_connections=max(1, self.config.concurrency))
        async with httpx.AsyncClient(limits=limits, transport=self._transport) as client:
            return list(await asyncio.gather(*(self._one(client, sem, r) for r in requests)))

    def annotate(self, requests: list[Request]) -> list[Reply]:
        """Blocking wrapper: run all requests, return replies in request order."""
        return asyncio.run(self.annotate_async(requests))
