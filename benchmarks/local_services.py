"""Loopback services the benchmarks start for themselves: a free TCP port and a Prefect API server.

Imported by the scripts beside it (``python benchmarks/NAME.py`` puts this folder on ``sys.path``).
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path
from typing import Iterator

BIN = Path(sys.executable).parent


def free_port() -> int:
    """A loopback TCP port that is free right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def prefect_server(env: dict[str, str], timeout_s: float = 300.0, cwd: Path | None = None) -> Iterator[str]:
    """``prefect server start`` on a free loopback port, in its own process group; yields its API
    URL (``http://127.0.0.1:PORT/api``) once ``/health`` answers, and ends the whole group on exit.

    ``env`` is the server's environment (its ``PREFECT_HOME`` and database are the caller's choice).
    """
    port = free_port()
    url = f"http://127.0.0.1:{port}/api"
    server = subprocess.Popen([str(BIN / "prefect"), "server", "start", "--host", "127.0.0.1", "--port", str(port)],
                              env=env, cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                urllib.request.urlopen(url + "/health", timeout=2).read()
                break
            except OSError:
                if server.poll() is not None:
                    raise SystemExit(f"prefect server start exited with {server.returncode} before answering")
                if time.monotonic() > deadline:
                    raise SystemExit(f"the Prefect server did not answer in {timeout_s:.0f} s")
                time.sleep(0.5)
        yield url
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(server.pid, signal.SIGTERM)
        try:
            server.wait(30)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(server.pid, signal.SIGKILL)
            server.wait(10)
