"""`vista precheck`, `formats`, `synth`, `score`, `why`: raw episodes, checked, generated, scored and
explained (no catalog)."""

from __future__ import annotations

import argparse
import os
import sys
from collections import Counter
from pathlib import Path

from vista_cli.common import (
    UsageError, add_reader_options, check_home, check_source, load_robot, number, parse_weights,
    source_and_robot,
    progress, read_options, verdict_params,
)
from vista_cli.output import clean, dumps


def _run_precheck(source: Path, fmt: str | None, options):
    from vista_core.formats import read_source
    from vista_core.precheck import precheck

    check_source(source, fmt)
    return [precheck(item) for item in progress(read_source(source, fmt, options), desc="pre-check")]


def _print_summary(results, out=sys.stdout) -> None:
    n_fail = sum(not r.passed for r in results)
    width = max([len(clean(r.episode_id)) for r in results] + [10])
    for r in results:
        status = "ok  " if r.passed else "FAIL"
        print(f"{status} {clean(r.episode_id):<{width}}  {r.format:<16} {r.n_samples:>6} samples {r.duration_s:>7.2f}s  "
              f"{','.join(r.reasons)}", file=out)
        for d in r.details:
            print(f"       {clean(d)}", file=out)
        for note in r.notes:
            print(f"       note: {clean(note)}", file=out)
    counts = Counter(code for r in results for code in r.reasons)
    print(f"\n{len(results)} episodes: {len(results) - n_fail} passed, {n_fail} failed", file=out)
    for code, k in counts.most_common():
        print(f"  {code:<26} {k}", file=out)


def cmd_precheck(args: argparse.Namespace) -> int:
    results = _run_precheck(Path(args.source), args.format, read_options(args))
    if args.json:
        print(dumps([r.to_dict() for r in results]))
    else:
        _print_summary(results)
    return 0


def cmd_formats(args: argparse.Namespace) -> int:
    from vista_core.formats import FORMATS
    from vista_core.synth.generate import WRITERS

    for spec in FORMATS.values():
        kind = "folder" if spec.is_dir_format else "file"
        print(f"{spec.name:<16} {kind:<6} gripper={'yes' if spec.carries_gripper else 'no ':<3} video={'yes' if spec.carries_video else 'no'}")
    print(f"\nwriters (vista synth --format): {', '.join(WRITERS)}")
    return 0


def cmd_synth(args: argparse.Namespace) -> int:
    from vista_core.formats.base import NotRepresentable
    from vista_core.synth.faults import FAULTS
    from vista_core.synth.generate import MULTI_EPISODE, WRITERS, SynthConfig, arms_for, damage, inject, synth_episode, write_episodes

    if args.strained:
        return _synth_strained(args)
    if args.format not in WRITERS:
        raise UsageError(f"unknown writer '{args.format}' (known: {', '.join(WRITERS)})")
    if args.fault and args.fault not in FAULTS:
        raise UsageError(f"unknown fault '{args.fault}' (known: {', '.join(FAULTS)})")
    cfg = SynthConfig(arms=arms_for(args.format, args.arms == 2), fps=args.fps, image_size=args.size, n_waypoints=args.waypoints)
    out = Path(args.out)
    eps = []
    for k in range(args.episodes):
        ep = synth_episode(args.seed + k, cfg)
        if args.fault:
            try:
                ep = inject(ep, args.fault, args.format, seed=args.seed + k)
            except ValueError as exc:
                raise UsageError(str(exc)) from None
        eps.append(ep)
    try:
        if args.format in MULTI_EPISODE:
            paths = [write_episodes(eps, args.format, out, args.name, fps=args.fps)]
        else:
            paths = [write_episodes([ep], args.format, out, f"{args.name}_{k}", fps=args.fps) for k, ep in enumerate(eps)]
    except NotRepresentable as exc:
        raise UsageError(f"cannot write as {args.format}: {exc}") from None
    if args.fault:
        for p in paths:
            damage(p, args.fault, seed=args.seed)
    for p in paths:
        print(p)
    return 0


def _synth_strained(args: argparse.Namespace) -> int:
    from vista_core.progress import progress
    from vista_core.synth.strained import write_corpus

    emb = load_robot(args.strained)
    if not 0.0 <= args.share <= 1.0:
        raise UsageError(f"--share must be in [0, 1], got {args.share:g}")
    out = Path(args.out)
    if (out / "ground_truth.json").exists():
        raise UsageError(f"{out} already holds a corpus (ground_truth.json); write into a new folder")
    bar = iter(progress(range(args.episodes), total=args.episodes, desc="demonstrations", unit="ep"))
    truth = write_corpus(emb, out, args.episodes, share=args.share, seed=args.seed, fps=args.fps, image_size=args.size,
                         on_episode=lambda i: next(bar, None))
    kinds: dict[str, int] = {}
    for s in truth["episodes"].values():
        kinds[s["kind"]] = kinds.get(s["kind"], 0) + 1
    print(f"{args.episodes} demonstrations for {emb.name} in {out / truth['container']} "
          f"({', '.join(f'{k} {v}' for k, v in sorted(kinds.items()))}); ground truth: {out / 'ground_truth.json'}")
    return 0


def cmd_score(args: argparse.Namespace) -> int:
    from vista_core.formats.refs import list_refs
    from vista_core.ingest import score_refs_parallel
    from vista_core.replay.engine import ReplayParams
    from vista_core.replay.ik import IKParams

    source = Path(args.source)
    check_source(source, args.format)
    options = read_options(args)
    params = parse_weights(args.weights)
    embs = [load_robot(n) for n in args.embodiment.split(",") if n]
    if not embs:
        raise UsageError("--embodiment needs at least one robot")
    for e in embs:
        check_home(e, args.home)
    replay = ReplayParams(control_hz=args.control_hz, home=args.home, ik=IKParams(collision_avoidance=not args.no_collision_avoidance))
    rows = score_refs_parallel(list_refs(source, args.format, options), [str(e.root) for e in embs], replay, params,
                               verdict_params(args), options, args.diagnostics, jobs=args.jobs or os.cpu_count() or 1,
                               progress=lambda it, total, desc: progress(it, total=total, desc=desc, unit="batch"))
    if args.json:
        print(dumps(rows))
    else:
        for r in rows:
            if r["S"] is None:
                why = clean(r["details"][0]) if r.get("details") else ",".join(r["reasons"]) or clean(r.get("error"))
                more = f" (+{len(r['details']) - 1} more: `vista precheck` lists them)" if len(r.get("details") or ()) > 1 else ""
                print(f"{clean(r['episode_id']):<40} {r['embodiment']:<7} not scored: {why}{more}")
                continue
            extra = ""
            if r["placement_mode"] == "search":
                off = r["placement_offset_m"]
                extra += (f"  S_home {r['S_home']:6.2f} -> S_placed {r['S_placed']:6.2f} at ({off[0]:+.2f}, {off[1]:+.2f}, "
                          f"{off[2]:+.2f}) m, {r['placement_yaw_deg']:+.0f} deg")
            if args.retime:
                extra += (f"  retime x{r['retime_factor']:.2f} -> S {r['S_retimed']:6.2f}" if r["retime_factor"] is not None
                          else "  retime: none reaches the target")
            print(f"{clean(r['episode_id']):<40} {r['embodiment']:<7} s_tc {r['s_tc']:6.2f}  s_sr {r['s_sr']:6.2f}  "
                  f"s_ef {r['s_ef']:6.2f}  S {r['S']:6.2f}  ({clean(r['cause'])}){extra}")
    return 0


def cmd_why(args: argparse.Namespace) -> int:
    from vista_core.formats import read_source
    from vista_core.episode import LoadFailure
    from vista_core.precheck import precheck
    from vista_core.replay.engine import ReplayParams
    from vista_core.replay.why import explain

    source, emb = source_and_robot(args)
    items = [it for it in read_source(source, args.format, read_options(args))
             if args.episode is None or it.episode_id == args.episode]
    if not items:
        raise UsageError(f"{source}: no episode {clean(args.episode)!r} (`vista precheck {source}` lists them)" if args.episode
                         else f"{source}: no episode found")
    if len(items) > 1:
        raise UsageError(f"{source} holds {len(items)} episodes; pick one with --episode (e.g. {clean(items[0].episode_id)!r})")
    item = items[0]
    pre = precheck(item)
    if isinstance(item, LoadFailure) or not pre.passed:
        detail = "; ".join(pre.details) or ",".join(pre.reasons)
        print(f"{clean(pre.episode_id)} is not replayed: it fails the pre-check ({clean(detail)})")
        return 0
    out = explain(item, emb, ReplayParams(control_hz=args.control_hz, home=args.home), parse_weights(args.weights),
                  fixes=not args.no_fixes)
    if args.json:
        print(dumps({"episode_id": out.episode_id, "embodiment": out.embodiment, "scores": out.scores, "limit": out.limit,
                     "lines": out.lines, "fix": out.fix}))
    else:
        for line in out.lines:
            print(clean(line))
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """This module's commands on the `vista` command line."""
    pc = sub.add_parser("precheck", help="completeness pre-check of raw episodes (file or folder)")
    pc.add_argument("source", help="episode file or folder (searched recursively)")
    add_reader_options(pc)
    pc.add_argument("--task", default="", help="task text for files that carry none")
    pc.add_argument("--json", action="store_true", help="print one JSON array, one object per episode")
    pc.set_defaults(func=cmd_precheck)

    fm = sub.add_parser("formats", help="list the supported raw formats and writers")
    fm.set_defaults(func=cmd_formats)

    sy = sub.add_parser("synth", help="generate synthetic UMI episodes")
    sy.add_argument("out", help="output folder")
    sy.add_argument("--format", default="fastumi_hdf5", help="writer (see `vista formats`)")
    sy.add_argument("--episodes", type=number(int, minimum=1), default=4)
    sy.add_argument("--seed", type=int, default=0)
    sy.add_argument("--arms", type=int, choices=(1, 2), default=2)
    sy.add_argument("--fps", type=number(positive=True), default=30.0, help="sample rate (Hz)")
    sy.add_argument("--size", type=number(int, minimum=8, maximum=4096), default=96, help="image size in pixels (square)")
    sy.add_argument("--waypoints", type=number(int, minimum=1, maximum=100), default=3, help="waypoints per hand")
    sy.add_argument("--fault", help="inject a fault (e.g. time_gap, non_finite, truncated_file)")
    sy.add_argument("--name", default="episode", help="container name stem")
    sy.add_argument("--strained", metavar="ROBOT", help="a pick-and-place corpus with a known share strained for ROBOT "
                    "(out of reach, too fast or near self-collision, by a measured amount) in one UMI zarr, with its "
                    "ground truth (ground_truth.json); --size and --fps apply, --format does not")
    sy.add_argument("--share", type=float, default=0.5, help="--strained: the share of strained demonstrations")
    sy.set_defaults(func=cmd_synth)

    sc = sub.add_parser("score", help="pre-check, then replay and score every episode on each embodiment")
    sc.add_argument("source")
    sc.add_argument("--embodiment", required=True, help="robot names or folders, comma-separated")
    add_reader_options(sc)
    sc.add_argument("--weights")
    sc.add_argument("--control-hz", type=number(positive=True, maximum=10000), default=50.0, help="replay control rate (Hz)")
    sc.add_argument("--no-collision-avoidance", action="store_true")
    sc.add_argument("--jobs", type=number(int, minimum=1), help="worker processes (default: every core)")
    sc.add_argument("--placement", choices=("home", "search"), default="home",
                    help="home: the demonstration's start at the robot's home TCP (the paper's rule); search: the best rigid "
                         "placement within +-0.25 m and +-60 deg (S_home, S_placed and the placement are reported)")
    sc.add_argument("--home", default="default", help="which home the placement starts from ('paper': the authors')")
    sc.add_argument("--placement-file", help="one stored dataset placement for every episode (from `vista placement --save`)")
    sc.add_argument("--retime", action="store_true", help="find the smallest slow-down (1..--retime-max) that makes s_ef reach 90")
    sc.add_argument("--retime-max", type=number(minimum=1, maximum=20), default=3.0)
    sc.add_argument("--diagnostics", help="folder for per-tick Parquet diagnostics")
    sc.add_argument("--json", action="store_true")
    sc.set_defaults(func=cmd_score)

    wy = sub.add_parser("why", help="explain one episode's verdict on one robot: what limited it, where, by how much, "
                                    "and what would fix it")
    wy.add_argument("source", help="an episode file or folder (with --episode when it holds several)")
    wy.add_argument("--embodiment", required=True, help="one robot name or folder")
    wy.add_argument("--episode", help="the episode id within SOURCE (as `vista precheck` lists it)")
    add_reader_options(wy)
    wy.add_argument("--weights")
    wy.add_argument("--control-hz", type=number(positive=True, maximum=10000), default=50.0, help="replay control rate (Hz)")
    wy.add_argument("--home", default="default", help="which home the placement starts from ('paper': the authors')")
    wy.add_argument("--no-fixes", action="store_true", help="one replay only: skip the placement search and the retiming")
    wy.add_argument("--json", action="store_true")
    wy.set_defaults(func=cmd_why)
