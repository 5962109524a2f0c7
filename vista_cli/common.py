"""What the `vista` commands share: the usage error, argument types, help texts written once, and the checks
every command makes the same way (a source, a robot, a catalog, weights, placement)."""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path
from typing import Any

from vista_cli.output import clean


class UsageError(Exception):
    pass


def progress(iterable, total: int | None = None, desc: str = "", unit: str = "ep"):
    """A progress bar on stderr when it is a terminal; the bare iterable otherwise."""
    from vista_core.progress import progress

    return progress(iterable, total=total, desc=desc, unit=unit)


def check_format(name: str | None) -> None:
    from vista_core.formats import FORMATS

    if name is not None and name not in FORMATS:
        raise UsageError(f"unknown format '{name}' (known: {', '.join(FORMATS)})")


def number(kind: type = float, *, positive: bool = False, minimum: float | None = None, maximum: float | None = None):
    """An argparse type: a finite number (``kind``), optionally > 0 or within [minimum, maximum]."""

    def parse(text: str):
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not {'an integer' if kind is int else 'a number'}") from None
        if isinstance(v, float) and not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
        if positive and not v > 0:
            raise argparse.ArgumentTypeError(f"{text!r} must be greater than 0")
        if minimum is not None and v < minimum:
            raise argparse.ArgumentTypeError(f"{text!r} must be at least {minimum:g}")
        if maximum is not None and v > maximum:
            raise argparse.ArgumentTypeError(f"{text!r} must be at most {maximum:g}")
        return v

    parse.__name__ = kind.__name__  # argparse names the type in its messages
    return parse


def read_options(args: argparse.Namespace, task: str = ""):
    """The reader settings the command line gave (``--fps``, ``--state-layout``, ``--task``)."""
    from vista_core.formats import ReadOptions
    from vista_core.formats.lerobot import STATE_LAYOUTS

    layout = getattr(args, "state_layout", None)
    if layout is not None and layout not in STATE_LAYOUTS:
        raise UsageError(f"unknown --state-layout '{layout}' (known: {', '.join(STATE_LAYOUTS)})")
    try:
        return ReadOptions(fps=getattr(args, "fps", None), task=task or getattr(args, "task", "") or "", state_layout=layout)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def uri(path: str) -> str:
    """A catalog or source as the flows take it: an ``s3://`` URI as given, a local path absolute."""
    from vista_core.objectstore import is_remote

    return path if is_remote(path) else str(Path(path).resolve())


def check_source(source: "Path | str", fmt: str | None) -> None:
    """A source the user named must exist and hold something a reader recognises (an ``s3://``
    source is checked on its listing mirror, which the ingest then reuses)."""
    from vista_core.formats import NothingRecognised, check_recognised
    from vista_core.objectstore import ObjectStoreError, is_remote

    if is_remote(source):
        from vista_core.formats.staging import listing_mirror

        try:
            source = listing_mirror(str(source))[0]
        except (OSError, ObjectStoreError) as exc:
            raise UsageError(clean(exc)) from None
    source = Path(source)
    if not source.exists():
        raise UsageError(f"no such file or folder: {clean(source)}")
    check_format(fmt)
    try:
        check_recognised(source, fmt)
    except NothingRecognised as exc:
        raise UsageError(clean(exc)) from None


def num(v, width: int, digits: int = 1) -> str:
    """A score right-aligned in ``width``, or "-" where there is none."""
    return f"{v:{width}.{digits}f}" if v is not None else f"{'-':>{width}}"


def load_robot(name: str):
    """The named robot, from the process's cache (the scoring path asks for it again by folder)."""
    import robots
    from vista_core.embodiment import EmbodimentError
    from vista_core.ingest import robot

    try:
        return robot(robots.resolve(name))
    except EmbodimentError as exc:
        raise UsageError(str(exc)) from None


def source_and_robot(args: argparse.Namespace):
    """(source Path, the embodiment) of a command reading raw episodes for one robot: the source and
    its ``--format`` checked, ``--embodiment`` loaded and its ``--home`` checked (usage errors)."""
    source = Path(args.source)
    check_source(source, args.format)
    emb = load_robot(args.embodiment)
    check_home(emb, args.home)
    return source, emb


def check_home(emb, home: str) -> None:
    """``home`` must be one of the robot's homes (``--home``)."""
    if home not in emb.home_names:
        raise UsageError(f"{emb.name} has no home '{home}' (known: {', '.join(emb.home_names)})")


def parse_weights(text: str | None):
    """``--weights w1,w2,w3``: w1 weighs continuity s_tc, w2 self-collision s_sr, w3 execution
    fidelity s_ef (the rule on them is :class:`ScoreParams`'s)."""
    from vista_core.scoring.aggregate import ScoreParams

    if not text:
        return ScoreParams()
    parts = [x.strip() for x in text.split(",")]
    if len(parts) != 3:
        raise UsageError(f"--weights needs three numbers w1,w2,w3 (s_tc, s_sr, s_ef), got {clean(text)!r}")
    try:
        w = tuple(float(x) for x in parts)
    except ValueError:
        raise UsageError(f"--weights: {clean(text)!r} is not three numbers") from None
    try:
        return ScoreParams(weights=w)
    except ValueError as exc:
        raise UsageError(f"--weights {clean(text)}: {str(exc).splitlines()[-1]}") from None


def verdict_params(args: argparse.Namespace):
    """Placement and retiming from ``--placement``, ``--placement-file``, ``--retime``."""
    import json

    from vista_core.replay.placement import RetimeParams
    from vista_core.replay.verdict import VerdictParams

    kw = {"placement": args.placement}
    path = getattr(args, "placement_file", None)
    if path:
        try:
            stored = json.loads(Path(path).read_text())
            kw.update(placement="fixed", fixed_offset_m=tuple(float(x) for x in stored["offset_m"]),
                      fixed_yaw_deg=float(stored["yaw_deg"]))
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise UsageError(f"--placement-file {clean(path)}: not a placement written by `vista placement --save` ({exc})") from None
    try:
        return VerdictParams(**kw, retime=RetimeParams(k_max=args.retime_max) if args.retime else None)
    except ValueError as exc:
        raise UsageError(str(exc).splitlines()[-1]) from None


def open_catalog(path: str, create: bool = False, write: tuple[str, ...] | None = None):
    """The catalog at ``path``; ``write``: the tables the command will write, checked writable
    (with a real write) before any work, so a read-only or full catalog is one line, not a failed run."""
    from vista_core.catalog.store import Catalog, CatalogError
    from vista_core.objectstore import ObjectStoreError

    p = Path(path)
    if p.exists() and not p.is_dir():
        raise UsageError(f"{clean(path)} is a file, not a catalog folder")
    try:
        cat = Catalog(path, create=create)
        if write is not None:
            cat.check_writable(write)
        return cat
    except (CatalogError, ObjectStoreError, OSError) as exc:
        raise UsageError(clean(exc)) from None


def check_prefect_api() -> None:
    """With ``PREFECT_API_URL`` set, flows report to that server: refuse at once when it is not there."""
    url = os.environ.get("PREFECT_API_URL", "").rstrip("/")
    if not url:
        return  # Prefect starts a temporary server of its own
    import httpx

    try:
        ok = httpx.get(f"{url}/health", timeout=5).status_code == 200
    except httpx.HTTPError:
        ok = False
    if not ok:
        raise UsageError(f"no Prefect server answers at PREFECT_API_URL={url}: start one with `vista server start`, "
                         "or unset PREFECT_API_URL to use a temporary one")


def quiet_services() -> None:
    """A normal run prints only what the command itself says: Prefect's telemetry off (no
    "Failed to send telemetry" ERROR offline), its INFO lines kept for the API and the UI but off
    the terminal, Ray's start-up banner off. ``VISTA_VERBOSE=1`` shows Prefect's and Ray's INFO
    lines; a user's own PREFECT_* settings win."""
    os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
    os.environ.setdefault("DO_NOT_TRACK", "1")
    if os.environ.get("VISTA_VERBOSE", "") not in ("", "0"):
        return
    os.environ.setdefault("PREFECT_LOGGING_HANDLERS_CONSOLE_LEVEL", "WARNING")
    os.environ.setdefault("VISTA_RAY_LOGGING_LEVEL", "WARNING")


_WEIGHTS_HELP = ("w1,w2,w3, the exponents of S = 100 (s_tc/100)^w1 (s_sr/100)^w2 (s_ef/100)^w3: w1 continuity, "
                "w2 self-collision risk, w3 execution fidelity; >= 0, summing to 3 (default 1,1,1)")


#: help for options that have the same meaning wherever they appear
COMMON_HELP = {
    "--json": "print standard JSON (null, never NaN) instead of text",
    "--quiet": "log warnings only",
    "--format": "force a reader instead of auto-detection (see `vista formats`)",
    "--state-layout": "LeRobot observation.state layout: quat16, quat8, rotvec14, rotvec7 (default: from names, else width)",
    "--weights": _WEIGHTS_HELP,
    "--seed": "random seed (the same seed gives the same result)",
    "--catalog": "catalog folder or s3:// URI",
    "--embodiment": "robot names or folders, comma-separated (see `vista robots list`)",
    "--retime-max": "largest slow-down factor --retime tries (default 3)",
    "--home": "which home the replay starts from: default, or 'paper' (the authors' published one)",
    "--no-collision-avoidance": "replay without the IK's self-collision constraint (to see what it prevents)",
    "--diagnostics": "keep per-tick replay diagnostics (Parquet) for plots and the report",
    "--runner": ("auto (default): this process for at most 8 episodes when no --ray-address / --ray-num-cpus is given "
                 "(a Ray start costs ~15 s), else Ray; ray or local: always that"),
    "--ray-num-cpus": "CPUs of the local Ray (default: all)",
    "--ray-address": "a Ray cluster's address (default: start a local Ray)",
    "--batch-size": "items per Ray task (default: automatic)",
    "--out": "output file or folder",
    "--config": "the deployment config (YAML)",
    "--id": "which robot or satellite of the config this process is",
    "--episodes": "how many episodes",
    "--registry": "the checkpoint registry folder",
    "--name": "the model name in the registry",
    "--version": "the version number to publish",
    "--user": "Zenoh user to announce as (the host's)",
    "--width": "image width in pixels",
    "--height": "image height in pixels",
    "--size": "image size in pixels (square)",
    "--arms": "one or two hands per episode",
    "--seconds": "how long the demo runs (s)",
    "--policy": "pretrain: threshold S_cross over every robot; finetune: threshold one robot's S (--embodiment)",
    "--score-version": "which score version to select on (default: the newest)",
    "--cron": "the nightly ingest's schedule (cron syntax, default 02:00)",
    "--no-schedule": "register the deployments without a schedule",
    "--annotator": "groundtruth: QA from the episode's own data; openai: an OpenAI-compatible VLM (--endpoint)",
    "--strength": "fisheye strength (larger: stronger barrel distortion)",
}


def add_reader_options(parser: argparse.ArgumentParser) -> None:
    """``--format``, ``--fps`` and ``--state-layout``: how a command reads raw episodes (the
    reader's settings, checked by :func:`read_options`)."""
    parser.add_argument("--format", help=COMMON_HELP["--format"])
    parser.add_argument("--fps", type=number(positive=True), help="sample rate (Hz) for files that store no timestamps")
    parser.add_argument("--state-layout", help=COMMON_HELP["--state-layout"])


def _call_by_name(target: str, *args: Any) -> Any:
    """Import ``module:function`` and call it (in the supervised child, so the parent never imports it)."""
    import importlib

    module, _, name = target.partition(":")
    return getattr(importlib.import_module(module), name)(*args)


def run_supervised(what: str, target: str, *args: Any, grace_s: float = 3.0) -> int:
    """``module:function`` called with ``args`` in a child process that this one supervises, so that
    SIGTERM or SIGINT always end the command within about ``grace_s`` + 1 s: the signal is passed on to
    the child, which may shut down gracefully, and a child still running ``grace_s`` seconds later (a
    library retrying a server that is gone) is killed. The target is imported only in the child: the
    parent holds no library whose exit handlers could wait on a server that is gone. The child's exit
    status, or 0 after a stop."""
    import multiprocessing
    import signal
    import threading

    stop = threading.Event()
    before = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGTERM, signal.SIGINT)}
    child = multiprocessing.get_context("spawn").Process(target=_call_by_name, args=(target, *args),
                                                         name=f"vista-{what}")
    try:
        child.start()
        while child.is_alive() and not stop.wait(0.1):
            pass
        if not stop.is_set():
            return child.exitcode or 0
        if child.is_alive():
            os.kill(child.pid, signal.SIGTERM)
            child.join(grace_s)
        if child.is_alive():
            child.kill()
            child.join(1.0)
        print(f"vista: {what} stopped", file=sys.stderr)
        return 0
    finally:
        for sig, handler in before.items():
            signal.signal(sig, handler)
