"""The warm scorer: ``vista score`` and ``vista precheck`` served by a resident process that has
imported the scoring stack already (NumPy, MuJoCo, zarr, h5py, the settings records, the built-in
robots: most of a fresh run's start on a 2-core machine).

``vista warm start`` launches it in the background. While it runs, ``vista score`` and
``vista precheck`` hand it their command line, working folder, environment and umask, and their
own stdin / stdout / stderr (file descriptors passed over a Unix socket); it forks one child per
request, which runs the command exactly as the CLI would and sends back the exit code. Same
output, same errors, same exit codes; Ctrl-C reaches the child. ``VISTA_WARM=0`` bypasses it,
``vista warm stop`` ends it, and it ends itself after ``--idle-minutes`` without a request.
Environment variables that libraries read once at import (thread counts, say) are the server's.

Safety: the socket lives in a folder only this user can enter (``$VISTA_WARM_DIR``, else
``$XDG_RUNTIME_DIR/vista``, else ``/tmp/vista-<uid>``; created 0700, and refused when another user
owns it or others may enter it); the server answers only its own user (``SO_PEERCRED``); and the
socket's name carries a key of the code it runs (the interpreter and every ``.py`` file of
vista_cli, vista_core and robots: path, size, mtime), so an edited or upgraded checkout never runs
on the old code -- it simply finds no server for its key and runs cold.

Standard library only: a client that finds no server has paid a few milliseconds.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import struct
import sys
import time
from pathlib import Path
from typing import Any

#: the commands a warm scorer serves (pure: no services, no windows)
WARM_COMMANDS = ("score", "precheck")
_CODE_ROOTS = ("vista_cli", "vista_core", "robots")
_HEADER_MAX = 4 << 20  # bytes: a command line and an environment
#: requests run at once; more are turned away (their clients run cold)
MAX_RUNNING = 2 * (os.cpu_count() or 1)


_serving = False  # set in the server and its children: a command they run is never forwarded again


class WarmError(Exception):
    """The warm scorer cannot be started, reached or trusted (one line, for the CLI)."""


def runtime_dir(create: bool = False) -> Path | None:
    """The private folder of this user's warm scorers, or None when it is absent (``create``
    False) -- raises :class:`WarmError` when it exists but is not private."""
    base = os.environ.get("VISTA_WARM_DIR")
    if base:
        d = Path(base)
    elif os.environ.get("XDG_RUNTIME_DIR"):
        d = Path(os.environ["XDG_RUNTIME_DIR"]) / "vista"
    else:
        d = Path("/tmp") / f"vista-{os.getuid()}"
    if create:
        d.mkdir(mode=0o700, parents=True, exist_ok=True)
    try:
        st = d.lstat()
    except FileNotFoundError:
        return None
    import stat

    if not stat.S_ISDIR(st.st_mode) or st.st_uid != os.getuid() or st.st_mode & 0o077:
        raise WarmError(f"{d} is not a private folder of this user (owner uid {st.st_uid}, mode {stat.S_IMODE(st.st_mode):o}); "
                        "remove it or set VISTA_WARM_DIR")
    return d


def code_key() -> str:
    """A key of the code a scorer runs: the interpreter and every ``.py`` and ``.c`` file (path,
    size, mtime) of the packages it imports from this checkout."""
    from vista_core.code_key import code_key as key

    return key(_CODE_ROOTS)


def socket_path(folder: Path, key: str) -> Path:
    return folder / f"scorer-{key}.sock"


def _send_msg(sock: socket.socket, obj: dict[str, Any], fds: list[int] | None = None) -> None:
    data = json.dumps(obj).encode()
    msg = struct.pack("!I", len(data)) + data
    if fds:
        socket.send_fds(sock, [msg[:4]], fds)
        sock.sendall(msg[4:])
    else:
        sock.sendall(msg)


def _recv_exact(sock: socket.socket, n: int) -> bytes:
    buf = b""
    while len(buf) < n:
        chunk = sock.recv(n - len(buf))
        if not chunk:
            raise ConnectionError("connection closed")
        buf += chunk
    return buf


def _recv_msg(sock: socket.socket, with_fds: bool = False) -> tuple[dict[str, Any], list[int]]:
    fds: list[int] = []
    if with_fds:
        head, fds, _, _ = socket.recv_fds(sock, 4, 3)
        head += _recv_exact(sock, 4 - len(head)) if len(head) < 4 else b""
    else:
        head = _recv_exact(sock, 4)
    (n,) = struct.unpack("!I", head)
    if n > _HEADER_MAX:
        raise ConnectionError(f"message of {n} bytes refused")
    return json.loads(_recv_exact(sock, n)), fds


def _connect(path: Path, timeout: float = 2.0) -> socket.socket | None:
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(timeout)
    try:
        s.connect(str(path))
    except OSError:
        s.close()
        return None
    return s


def _ask(path: Path, request: dict[str, Any]) -> dict[str, Any] | None:
    """A control request (status, stop) to the server at ``path``; None when none answers."""
    s = _connect(path)
    if s is None:
        return None
    try:
        _send_msg(s, request)
        return _recv_msg(s)[0]
    except (OSError, ConnectionError, ValueError):
        return None
    finally:
        s.close()


def try_serve(argv: list[str]) -> int | None:
    """Run ``vista ARGV`` on this user's warm scorer for this code, if one runs; its exit code, or
    None to run it here (no server, ``VISTA_WARM=0``, a command it does not serve)."""
    if _serving or not argv or argv[0] not in WARM_COMMANDS or os.environ.get("VISTA_WARM", "") == "0":
        return None
    try:
        folder = runtime_dir()
    except WarmError:
        return None  # `vista warm start` says why; a plain run just runs cold
    if folder is None:
        return None
    path = socket_path(folder, code_key())
    if not path.exists():
        return None
    s = _connect(path)
    if s is None:
        return None
    umask = os.umask(0)
    os.umask(umask)
    try:
        sys.stdout.flush()
        sys.stderr.flush()
        _send_msg(s, {"run": list(argv), "cwd": os.getcwd(), "env": dict(os.environ), "umask": umask}, [0, 1, 2])
        s.settimeout(None)
        pid = _recv_msg(s)[0]["pid"]  # KeyError: turned away (busy)
    except (OSError, ConnectionError, ValueError, KeyError):
        s.close()
        return None  # nothing ran yet: run it here
    try:
        while True:
            try:
                code = _recv_exact(s, 4)
                return struct.unpack("!i", code)[0]
            except KeyboardInterrupt:  # the command runs in the server's child: pass Ctrl-C on
                try:
                    os.kill(pid, signal.SIGINT)
                except ProcessLookupError:
                    pass
    except (OSError, ConnectionError):
        print(f"vista: error: the warm scorer's worker (pid {pid}) ended without an exit code; run the command again "
              "with VISTA_WARM=0", file=sys.stderr)
        return 1
    finally:
        s.close()


# ------------------------------------------------------------------------------------------ server


def preload() -> None:
    """Import what ``vista score`` and ``vista precheck`` import, and run each once-per-process
    scan (the installed packages' entry points, the settings' type hints, the robot models)."""
    os.environ.setdefault("MUJOCO_GL", "disable")  # no OpenGL context for scoring
    import vista_cli.main
    import vista_core.formats.refs  # noqa: F401
    from vista_core import ingest
    from vista_core.precheck import PrecheckConfig
    from vista_core.replay.engine import ReplayParams
    from vista_core.replay.verdict import VerdictParams

    for mod in ("zarr", "numcodecs", "h5py", "cv2"):
        try:
            __import__(mod)
        except ImportError:  # pragma: no cover - an optional reader's library
            pass
    ReplayParams(), PrecheckConfig(), VerdictParams()
    from vista_core.replay import native

    native.library()  # the compiled tick loop: built if need be, loaded once for every child
    import robots

    for name in robots.available():  # compiled once here; a robot whose files change is reloaded
        ingest.robot(robots.resolve(name))
    vista_cli.main.build_parser()  # cached: each child parses with it
    import gc

    gc.collect()
    gc.freeze()  # the preloaded objects stay out of the collector's sweeps: a child's pages stay shared


def _peer_uid(conn: socket.socket) -> int:
    creds = conn.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, struct.calcsize("3i"))
    return struct.unpack("3i", creds)[1]


def _run_child(conn: socket.socket, req: dict[str, Any], fds: list[int]) -> int:
    """In the forked child: become the client's command and run it."""
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    for i, fd in enumerate(fds[:3]):
        os.dup2(fd, i)
        os.close(fd)
    enc = {"encoding": "utf-8", "errors": "backslashreplace"}
    sys.stdin = open(0, closefd=False, **enc)  # noqa: SIM115 - the process's own streams
    sys.stdout = open(1, "w", buffering=1 if os.isatty(1) else -1, closefd=False, **enc)  # noqa: SIM115
    sys.stderr = open(2, "w", buffering=1, closefd=False, **enc)  # noqa: SIM115
    os.chdir(req["cwd"])
    os.environ.clear()
    os.environ.update(req["env"])
    os.environ["VISTA_WARM"] = "0"  # the command, and any vista it starts, runs here: never forwarded again
    os.umask(int(req["umask"]))
    argv = [str(a) for a in req["run"]]
    sys.argv = ["vista", *argv]
    _send_msg(conn, {"pid": os.getpid()})
    from vista_cli.main import main

    code = 1
    try:
        code = int(main(argv) or 0)
    except SystemExit as exc:  # argparse's errors, sys.exit
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
        if exc.code is not None and not isinstance(exc.code, int):
            print(exc.code, file=sys.stderr)
    except KeyboardInterrupt:
        code = 130
    except BaseException:  # noqa: BLE001 - as an uncaught error of a cold run: traceback, exit 1
        import traceback

        traceback.print_exc()
        code = 1
    finally:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except OSError:
                pass
    try:
        conn.sendall(struct.pack("!i", code))
    except OSError:
        pass
    return code


def serve(idle_s: float = 1800.0) -> None:
    """Preload, then serve this code's requests until stopped or idle for ``idle_s`` seconds."""
    global _serving
    _serving = True
    preload()
    folder = runtime_dir(create=True)
    assert folder is not None
    key = code_key()
    path = socket_path(folder, key)
    if _ask(path, {"status": True}) is not None:
        raise WarmError(f"a warm scorer for this code already answers at {path}")
    path.unlink(missing_ok=True)  # a dead server's socket
    srv = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    srv.bind(str(path))
    os.chmod(path, 0o600)
    srv.listen(16)
    srv.settimeout(0.5)
    started, last, served, children = time.time(), time.monotonic(), 0, set()
    stop = False

    def on_term(*_):
        nonlocal stop
        stop = True

    signal.signal(signal.SIGTERM, on_term)
    signal.signal(signal.SIGINT, on_term)

    def reap() -> None:
        for pid in list(children):
            try:
                done, _ = os.waitpid(pid, os.WNOHANG)
            except ChildProcessError:
                done = pid
            if done:
                children.discard(pid)

    try:
        while not stop:
            reap()
            if not children and time.monotonic() - last > idle_s:
                break
            try:
                conn, _ = srv.accept()
            except (socket.timeout, InterruptedError):
                continue
            fds: list[int] = []
            try:
                conn.settimeout(5.0)
                if _peer_uid(conn) != os.getuid():
                    continue
                req, fds = _recv_msg(conn, with_fds=True)
                if not isinstance(req, dict):
                    continue
                if req.get("status") or req.get("stop"):
                    reap()
                    _send_msg(conn, {"pid": os.getpid(), "key": key, "served": served, "running": len(children),
                                     "started": started, "idle_s": idle_s, "socket": str(path)})
                    stop = stop or bool(req.get("stop"))
                    continue
                if "run" not in req or len(fds) != 3:
                    continue
                if len(children) >= MAX_RUNNING:  # the client runs it cold instead
                    _send_msg(conn, {"busy": len(children)})
                    continue
                served += 1
                last = time.monotonic()
                pid = os.fork()
                if pid == 0:  # the child: the client's command; it never returns into this loop
                    code = 1
                    try:
                        srv.close()
                        conn.settimeout(None)
                        code = _run_child(conn, req, fds)
                    except BaseException:  # noqa: BLE001 - reported on the client's stderr (or the log)
                        import traceback

                        traceback.print_exc()
                    finally:
                        os._exit(code)
                children.add(pid)
            except Exception:  # noqa: BLE001 - a malformed request (same user only) never ends the server
                pass
            finally:
                for fd in fds:
                    try:
                        os.close(fd)
                    except OSError:
                        pass
                conn.close()
    finally:
        srv.close()
        path.unlink(missing_ok=True)


# ------------------------------------------------------------------------------------------ control


def status(key: str | None = None) -> list[dict[str, Any]]:
    """Every warm scorer of this user that answers (the current code's first), with ``current``
    (``key``: this code's :func:`code_key`, when the caller has it already)."""
    folder = runtime_dir()
    if folder is None:
        return []
    key = key or code_key()
    mine = socket_path(folder, key).name
    out = []
    for sock in sorted(folder.glob("scorer-*.sock"), key=lambda p: p.name != mine):
        info = _ask(sock, {"status": True})
        if info is None:
            sock.unlink(missing_ok=True)  # nobody behind it
            continue
        # used only when both its key and its socket's name are this code's (the client looks up the name)
        out.append({**info, "current": info.get("key") == key and sock.name == mine})
    return out


def stop_all() -> int:
    """Stop every warm scorer of this user; how many were stopped."""
    folder = runtime_dir()
    n = 0
    for sock in sorted(folder.glob("scorer-*.sock")) if folder else ():
        if _ask(sock, {"stop": True}) is not None:
            n += 1
            for _ in range(100):  # it removes its socket as it ends
                if not sock.exists():
                    break
                time.sleep(0.05)
    return n


def start(idle_minutes: float, wait_s: float = 120.0) -> dict[str, Any]:
    """Start this code's warm scorer in the background (or find it running); its status."""
    import subprocess

    key = code_key()
    for info in status(key):
        if info["current"]:
            return {**info, "already_running": True}
    folder = runtime_dir(create=True)
    assert folder is not None
    log = folder / f"scorer-{key}.log"
    env = {**os.environ, "VISTA_WARM": "0"}
    with open(log, "wb") as out:
        proc = subprocess.Popen([sys.executable, "-m", "vista_cli.warm", "--idle-s", str(60.0 * idle_minutes)],
                                stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT, start_new_session=True,
                                cwd=str(Path(__file__).resolve().parents[1]), env=env)
    deadline = time.monotonic() + wait_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            tail = log.read_text(errors="replace").strip().splitlines()[-1:] or ["(no output)"]
            raise WarmError(f"the warm scorer exited at start ({tail[0]}; log: {log})")
        info = _ask(socket_path(folder, key), {"status": True})
        if info is not None:
            return {**info, "current": True, "already_running": False, "log": str(log)}
        time.sleep(0.1)
    proc.terminate()
    raise WarmError(f"the warm scorer did not answer within {wait_s:.0f} s (log: {log})")


def _main() -> None:
    import argparse

    ap = argparse.ArgumentParser(prog="python -m vista_cli.warm", description="the warm scorer's server (use `vista warm start`)")
    ap.add_argument("--idle-s", type=float, default=1800.0)
    args = ap.parse_args()
    if not (args.idle_s > 0):
        ap.error("--idle-s must be > 0")
    from vista_cli import warm  # this module by its own name (run as ``-m`` it is ``__main__``, a second copy)

    try:
        warm.serve(args.idle_s)
    except warm.WarmError as exc:
        print(f"vista warm: error: {exc}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    _main()
