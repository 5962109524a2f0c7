"""Nothing of a run outlives it: a watcher process that ends the run's descendants when the CLI dies.

A command that starts services (Prefect's temporary API server, a local Ray) marks its
environment with a fresh ``VISTA_RUN_TOKEN`` -- every process it starts inherits it -- and starts
this module as a small watcher in its own session, holding the read end of a pipe. When the CLI
process ends, however it ends (SIGKILL included), the pipe closes; the watcher then sends SIGTERM
to every process still carrying the token, waits up to 2 s, and SIGKILLs what remains. Linux only
(it reads ``/proc``); elsewhere it is a no-op.

A token is not enough on its own: a process may overwrite its environment block (Ray's agents
set their process title over it, and ``/proc/<pid>/environ`` then reads as zeros). So while the CLI
lives the watcher also records its descendants every :data:`POLL_S` (pid and start time, from
``/proc/<pid>/stat``), and ends those still alive -- the same pid with the same start time, never a
reused pid -- with the marked ones.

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
POLL_S = 0.25  # how often the watcher records the CLI's descendants
_started = False


def install() -> str | None:
    """Mark this process's environment and start its watcher (once per process); returns the token."""
    global _started
    if _started or not os.path.isdir("/proc") or not sys.platform.startswith("linux"):
        return os.environ.get(TOKEN_ENV)
    token = uuid.uuid4().hex
    os.environ[TOKEN_ENV] = token
    try:
        watch(token)
    except OSError:
        return token
    _started = True
    return token


_pipes: list = []


def watch(token: str) -> None:
    """Start a watcher that ends every process carrying ``token`` (and this process's recorded
    descendants) when this process ends, however it ends. The pipe's write end stays open for the
    rest of this process's life; the watcher reads EOF at its death."""
    proc = subprocess.Popen([sys.executable, "-m", "vista_cli.reaper", token, str(os.getpid())], stdin=subprocess.PIPE,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
                            env={k: v for k, v in os.environ.items() if k != TOKEN_ENV})
    _pipes.append(proc.stdin)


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


def _stat(pid: int) -> tuple[int, int] | None:
    """(parent pid, start time in clock ticks) of a live process, from ``/proc/<pid>/stat``; None for
    a process that has ended (a zombie waiting for its parent to reap it holds nothing but its pid)."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as fh:
            text = fh.read()
    except OSError:
        return None
    fields = text[text.rfind(b")") + 2:].split()  # after the command name, which may hold spaces and ')'
    if fields[:1] in ([b"Z"], [b"X"]):
        return None
    try:
        return int(fields[1]), int(fields[19])
    except (IndexError, ValueError):
        return None


def descendants(root: int) -> dict[int, int]:
    """Every live descendant of ``root``: pid -> start time."""
    stats = {int(n): st for n in os.listdir("/proc") if n.isdigit() and (st := _stat(int(n))) is not None}
    children: dict[int, list[int]] = {}
    for pid, (ppid, _) in stats.items():
        children.setdefault(ppid, []).append(pid)
    out, todo = {}, list(children.get(root, []))
    while todo:
        pid = todo.pop()
        if pid in out:
            continue
        out[pid] = stats[pid][1]
        todo.extend(children.get(pid, []))
    return out


def alive(recorded: dict[int, int]) -> list[int]:
    """Those of ``recorded`` (pid -> start time) still running: the same pid started at the same time."""
    return [pid for pid, start in recorded.items() if (st := _stat(pid)) is not None and st[1] == start]


def sweep(token: str, exclude: set[int], grace_s: float = 2.0, recorded: dict[int, int] | None = None) -> int:
    """SIGTERM every marked or recorded live process, SIGKILL what is left after ``grace_s``;
    returns how many."""
    seen: set[int] = set()
    deadline = time.monotonic() + grace_s
    recorded = {p: t for p, t in (recorded or {}).items() if p not in exclude}
    while True:
        pids = sorted(set(marked(token, exclude)) | set(alive(recorded)))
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
    import select

    recorded: dict[int, int] = {}
    me = os.getpid()
    fd = sys.stdin.fileno()
    try:
        while True:
            ready, _, _ = select.select([fd], [], [], POLL_S)
            if ready and not os.read(fd, 4096):
                break  # EOF: the CLI is gone
            if not ready:
                recorded.update({p: t for p, t in descendants(parent).items() if p != me})
    except OSError:
        pass
    sweep(token, {me, parent}, recorded=recorded)


if __name__ == "__main__":
    _watch(sys.argv[1], int(sys.argv[2]))
