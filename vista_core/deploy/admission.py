"""Admission of messages from the network: per-sender rate limits and plausible timestamps.

A node's own key can still send garbage (a stolen key, a buggy robot). What it sends must cost at
most the offending messages, never the real stream after them, and never other nodes' control:

* :class:`RateLimiter`: a token bucket per sender (``rate`` messages per second, ``burst`` at once),
  checked *before* a message is decoded, so a flood costs a dictionary look-up per message.
* :func:`admit`: the limiter, then decoding, for one message: the message or why it was refused.
* :func:`timestamp_problem`: a timestamp more than ``max_skew_s`` ahead of the receiver's clock, or
  older than ``max_age_s``, is refused. Nothing a message says raises the bar for the next one:
  receivers keep the most recently *received* valid message (Zenoh keeps one publisher's order),
  not the one with the largest ``seq`` or time, so a forged seq or date shadows nothing.
* :func:`seq_problem`: a process cannot have counted more messages since its ``epoch`` (its start,
  ns) than time allows at ``max_rate_hz`` (plus ``slack``); an epoch in the future is refused.

Times are integer nanoseconds since the Unix epoch (``time.time_ns()``).
"""

from __future__ import annotations

import threading
import time
from typing import Any

from vista_core.deploy import protocol as P
from vista_core.deploy.session import payload_bytes


class RateLimiter:
    """Token buckets keyed by sender: :meth:`allow` is True while the sender has a token."""

    def __init__(self, rate: float, burst: float, clock=time.monotonic):
        if not (rate > 0 and burst >= 1):
            raise ValueError(f"rate {rate} must be > 0 and burst {burst} >= 1")
        self.rate, self.burst, self.clock = float(rate), float(burst), clock
        self._buckets: dict[str, tuple[float, float]] = {}  # sender -> (tokens, last refill)
        self._lock = threading.Lock()
        self.refused: dict[str, int] = {}

    def allow(self, sender: str) -> bool:
        now = self.clock()
        with self._lock:
            tokens, last = self._buckets.get(sender, (self.burst, now))
            tokens = min(self.burst, tokens + (now - last) * self.rate)
            ok = tokens >= 1.0
            self._buckets[sender] = (tokens - 1.0 if ok else tokens, now)
            if not ok:
                self.refused[sender] = self.refused.get(sender, 0) + 1
            return ok


def timestamp_problem(t_ns: int, now_ns: int, max_skew_s: float, max_age_s: float) -> str | None:
    """Why a message dated ``t_ns`` is not plausible at ``now_ns`` (None when it is)."""
    ahead = (t_ns - now_ns) / 1e9
    if ahead > max_skew_s:
        return f"future timestamp: {ahead:.3g} s ahead (clock skew at most {max_skew_s:g} s)"
    if -ahead > max_age_s:
        return f"stale timestamp: {-ahead:.3g} s old (at most {max_age_s:g} s)"
    return None


def seq_problem(seq: int, epoch_ns: int, t_ns: int, max_rate_hz: float, max_skew_s: float, slack: int = 16) -> str | None:
    """Why ``seq`` is impossible for a stream that started at ``epoch_ns`` and sent this message at
    ``t_ns`` at no more than ``max_rate_hz`` (None when it is possible)."""
    if epoch_ns > t_ns + max_skew_s * 1e9:
        return f"future epoch: the stream starts {(epoch_ns - t_ns) / 1e9:.3g} s after the message"
    allowed = slack + int(max(0.0, (t_ns - epoch_ns) / 1e9) * max_rate_hz)
    if seq > allowed:
        return f"seq jump: seq {seq} after {max(0.0, (t_ns - epoch_ns) / 1e9):.3g} s of stream (at most {allowed})"
    if seq < 1:
        return f"seq {seq} (a stream counts from 1)"
    return None


def admit(gate: RateLimiter, sender: str, payload: Any, cls: type, what: str) -> tuple[Any, str | None]:
    """(the decoded ``cls`` message, None), or (None, why it was refused): ``sender`` over its rate
    (checked before the Zenoh ``payload`` is even copied out; ``what`` names the messages, e.g.
    "chunks"), or a malformed payload."""
    if not gate.allow(sender):
        return None, f"rate limit: more than {gate.rate:g} {what}/s"
    try:
        return P.decode(payload_bytes(payload), cls), None
    except P.ProtocolError as exc:
        return None, f"malformed: {exc}"
