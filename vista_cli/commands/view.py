"""`vista view` and `vista plot-replay`: an episode, its replay or a catalog's worst replays, to look at."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from vista_cli.common import (
    UsageError, add_reader_options, check_home, check_source, load_robot, number, open_catalog, parse_weights,
    progress, read_options,
)
from vista_cli.output import clean


def _show_or_save(recs: list, out: str | None, names: list[str]) -> list[Path]:
    """Save each recording (``out``: a .rrd file for one, a folder for several) or spawn the viewer."""
    from vista_core import view

    if out is None:
        hint = "write a file with --out FILE.rrd and open it with `rerun FILE.rrd` where there is a display"
        if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            raise UsageError(f"no display here to open the rerun viewer on; {hint}")
        # the viewer binary ships in the environment's bin folder (rerun-sdk), which need not be on PATH
        os.environ["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}"
        try:
            for rec in recs:
                rec.spawn()
        except Exception as exc:  # the viewer cannot start
            raise UsageError(f"cannot start the rerun viewer ({clean(str(exc).splitlines()[0])}); {hint}") from None
        return []
    target = Path(out)
    if len(recs) == 1 and target.suffix == ".rrd":
        return [view.save(recs[0], target)]
    if target.suffix == ".rrd":
        raise UsageError(f"{len(recs)} recordings: give --out a folder (one .rrd per replay), not {clean(out)}")
    return [view.save(rec, target / f"{name}.rrd") for rec, name in zip(recs, names)]


def cmd_view(args: argparse.Namespace) -> int:
    """An episode (and its replay on a robot) or a catalog's worst replays, in rerun."""
    from vista_core.replay.diagnostics import safe_name

    src = Path(args.source)
    if not src.exists():
        raise UsageError(f"no such file or folder: {clean(src)}")
    if (src / "catalog.json").is_file():
        recs, names = _view_worst(src, args)
    else:
        recs, names = _view_episode(src, args)
    for path in _show_or_save(recs, args.out, [safe_name(n) for n in names]):
        print(path)
    return 0


def _view_episode(src: Path, args: argparse.Namespace):
    from vista_core import view
    from vista_core.episode import Episode
    from vista_core.formats import read_source
    from vista_core.precheck import precheck
    from vista_core.replay.engine import ReplayParams, score_episode

    check_source(src, args.format)
    emb = load_robot(args.embodiment) if args.embodiment else None
    if emb is not None:
        check_home(emb, args.home)
    weights = parse_weights(args.weights)
    found, item, others = None, None, 0
    for it in read_source(src, args.format, read_options(args)):
        if args.episode is None or it.episode_id == args.episode:
            if found is None:
                found, item = it.episode_id, it
                continue
        others += 1
    if item is None:
        raise UsageError(f"no episode {clean(args.episode)} under {clean(src)}")
    if others and args.episode is None:
        print(f"viewing {clean(found)} ({others} more under {clean(src)}: pick one with --episode ID)", file=sys.stderr)
    pc = precheck(item)
    if not isinstance(item, Episode):
        raise UsageError(f"{clean(found)} cannot be read: {'; '.join(pc.details) or ', '.join(pc.reasons)}")
    result = None
    if emb is not None:
        if not pc.passed:
            raise UsageError(f"{clean(found)} fails the pre-check ({', '.join(pc.reasons)}): there is no replay to view; "
                             "drop --embodiment to view the episode and its findings")
        result = score_episode(item, emb, ReplayParams(keep_diagnostics=True, home=args.home), weights)
        print(f"{clean(found)} on {emb.name}: s_tc {result.s_tc:.1f}  s_sr {result.s_sr:.1f}  s_ef {result.s_ef:.1f}  "
              f"S {result.S:.1f}  ({clean(result.cause)})", file=sys.stderr)
    name = f"{found}__{emb.name}" if emb is not None else found
    return [view.record(item, pc, emb, result, weights, name=name)], [name]


def _view_worst(cat_dir: Path, args: argparse.Namespace):
    """The catalog's ``--worst`` lowest-S replays (latest score version), replayed again with
    diagnostics at the placement they were scored at."""
    from vista_core import view
    from vista_core.catalog.query import worst_replays
    from vista_core.catalog.select import latest_score_version
    from vista_core.episode import Episode
    from vista_core.formats.refs import EpisodeRef, load_refs
    from vista_core.ingest import options_from_json
    from vista_core.precheck import precheck
    from vista_core.replay.alignment import Placement
    from vista_core.replay.engine import ReplayParams, score_episode

    cat = open_catalog(str(cat_dir))
    weights = parse_weights(args.weights)
    sv = latest_score_version(cat)
    if sv is None:
        raise UsageError(f"{clean(cat_dir)} has no scores yet")
    rows = worst_replays(cat, sv, args.worst, args.embodiment)
    if not rows:
        raise UsageError(f"no scored replays in {clean(cat_dir)}" + (f" on {clean(args.embodiment)}" if args.embodiment else ""))
    recs, names = [], []
    for k, row in enumerate(progress(rows, total=len(rows), desc="replay"), 1):
        eid, emb_name, S, source = row["episode_id"], row["embodiment"], row["S"], row["source"]
        off, yaw = row["placement_offset_m"], row["placement_yaw_deg"]
        emb = load_robot(emb_name)
        (_, item), = list(load_refs([EpisodeRef(source, row["format"], eid)], options_from_json(row["read_options"])))
        if not isinstance(item, Episode):
            print(f"skipped {clean(eid)}: its source cannot be read now ({clean(source)})", file=sys.stderr)
            continue
        placement = Placement(tuple(off), float(yaw or 0.0)) if off is not None else None
        result = score_episode(item, emb, ReplayParams(keep_diagnostics=True), weights, placement=placement)
        name = f"{k:02d}-{emb_name}-{eid}"
        print(f"{k}. {clean(eid)} on {emb_name}: S {S:.1f} in the catalog, {result.S:.1f} replayed now ({clean(result.cause)})",
              file=sys.stderr)
        recs.append(view.record(item, precheck(item), emb, result, weights, name=name))
        names.append(name)
    return recs, names


def cmd_plot_replay(args: argparse.Namespace) -> int:
    from vista_core.replay.diagnostics import plot_replay

    src = Path(args.diagnostics)
    if not src.is_file():
        raise UsageError(f"no such diagnostics file: {src}")
    print(plot_replay(src, Path(args.out), parse_weights(args.weights)))
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """This module's commands on the `vista` command line."""
    vw = sub.add_parser("view", help="look at an episode, its replay on a robot, or a catalog's worst replays (rerun viewer)")
    vw.add_argument("source", help="an episode file or folder, or a catalog folder (with --worst)")
    vw.add_argument("--embodiment", default=None, help="replay the episode on this robot and show the replay (catalog: "
                                                       "only this robot's replays)")
    vw.add_argument("--out", default=None, help="write FILE.rrd (a folder for several replays) instead of opening the "
                                                "viewer; open it later with `rerun FILE.rrd`")
    vw.add_argument("--worst", type=number(int, minimum=1), default=3, help="catalog: how many of the lowest-S replays to show")
    vw.add_argument("--episode", default=None, help="which episode of a folder or container (default: the first)")
    add_reader_options(vw)
    vw.add_argument("--home", default="default", help="which home of the robot the demonstration is placed at")
    vw.add_argument("--weights", default=None)  # help: COMMON_HELP, like every command's --weights
    vw.set_defaults(func=cmd_view)

    pr = sub.add_parser("plot-replay", help="plot a replay's diagnostics: desired vs reached, errors, scores")
    pr.add_argument("diagnostics", help="a Parquet file written by `vista score --diagnostics`")
    pr.add_argument("--out", required=True)
    pr.add_argument("--weights")
    pr.set_defaults(func=cmd_plot_replay)
