"""Nothing of a run outlives it: a watcher process that ends the run's descendants when the CLI dies.

A command that starts services (Prefect's temporary API server, a local Ray) marks its
environment with a fresh ``VISTA_RUN_TOKEN`` -- every process it starts inherits it -- and starts
this module as a small watcher in its own session, holding the read end of a pipe. When the CLI
process ends, however it ends (SIGKILL included), the pipe closes; the watcher then sends SIGTERM
to every process still carrying the token, waits up to 2 s, and SIGKILLs what remains. Linux only
(it reads ``/proc/<pid>/environ``); elsewhere it is a no-op.

The token is not passed to Ray's runtime environment (``flows.runners``), so workers of a cluster
the user started themselves are never touched.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import uuid

TOKEN_ENV = "VISTA_RUN_TOKEN"
_started = False


def install() -> str | None:
    """Mark this process's environment and start its watcher (once per process); returns the token."""
    global _started
    if _started or not os.path.isdir("/proc") or not sys.platform.startswith("linux"):
        return os.environ.get(TOKEN_ENV)
    token = uuid.uuid4().hex
    os.environ[TOKEN_ENV] = token
    try:
        proc = subprocess.Popen([sys.executable, "-m", "vista_cli.reaper", token, str(os.getpid())], stdin=subprocess.PIPE,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
                                env={k: v for k, v in os.environ.items() if k != TOKEN_ENV})
    except OSError:
        return token
    # keep the write end open for the rest of this process's life; the watcher reads EOF at our death
    sys.modules[__name__]._pipe = proc.stdin  # type: ignore[attr-defined]
    _started = True
    return token


def marked(token: str, exclude: set[int]) -> list[int]:
    """Pids of live processes whose environment carries ``VISTA_RUN_TOKEN=token``."""
    needle = f"{TOKEN_ENV}={token}".encode()
    out = []
    for name in os.listdir("/proc"):
        if not name.isdigit() or int(name) in exclude:
            continue
        try:
            with open(f"/proc/{name}/environ", "rb") as fh:
                if needle in fh.read().split(b"\0"):
                    out.append(int(name))
        except OSError:
            continue
    return out


def sweep(token: str, exclude: set[int], grace_s: float = 2.0) -> int:
    """SIGTERM every marked process, SIGKILL what is left after ``grace_s``; returns how many."""
    seen: set[int] = set()
    deadline = time.monotonic() + grace_s
    while True:
        pids = marked(token, exclude)
        if not pids:
            return len(seen)
        late = time.monotonic() >= deadline
        for pid in pids:
            try:
                os.kill(pid, signal.SIGKILL if late else signal.SIGTERM)
            except OSError:
                pass
            seen.add(pid)
        time.sleep(0.1)


def _watch(token: str, parent: int) -> None:
    try:
        while sys.stdin.buffer.read(1):
            pass
    except OSError:
        pass
    sweep(token, {os.getpid(), parent})


if __name__ == "__main__":
    _watch(sys.argv[1], int(sys.argv[2]))
