"""`vista ingest`, `rescore`, `export`, `catalog summary|query` and `placement`: the scored catalog and what it selects."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from vista_cli.common import (
    UsageError, add_reader_options, check_source, load_robot, number, open_catalog, parse_weights,
    progress, read_options, source_and_robot, uri, verdict_params,
)
from vista_cli.output import clean, dumps


def cmd_ingest(args: argparse.Namespace) -> int:
    check_source(args.source, args.format)
    embs = [e for e in args.embodiment.split(",") if e]
    for e in embs:
        load_robot(e)  # fail fast on an unknown robot, before Prefect and Ray start
    opts = read_options(args)
    scoring = parse_weights(getattr(args, "weights", None))
    open_catalog(args.catalog, create=True, write=("episodes", "scores", "reports"))
    from flows.forms import AdvancedSettings, ComputeSettings, ReaderSettings, Weights
    from flows.ingest import IngestParameters, run_ingest
    from vista_core.catalog.store import CatalogLocked

    vp = verdict_params(args)
    if args.diagnostics and args.catalog.startswith("s3://"):
        raise UsageError("--diagnostics writes local files beside the catalog: use a local catalog folder with it")
    advanced = AdvancedSettings(fixed_offset_m=vp.fixed_offset_m, fixed_yaw_deg=vp.fixed_yaw_deg,
                                **({"retime_search": vp.retime} if vp.retime is not None else {}))
    params = IngestParameters(
        source=uri(args.source), catalog=uri(args.catalog), embodiments=embs, weights=Weights.of(scoring.weights),
        placement=vp.placement, retime=vp.retime is not None, keep_diagnostics=args.diagnostics,
        reader=ReaderSettings(format=args.format, fps=opts.fps, state_layout=opts.state_layout),
        compute=ComputeSettings(runner=args.runner, batch_size=args.batch_size, ray_address=args.ray_address,
                                ray_num_cpus=args.ray_num_cpus, lock_wait_s=args.wait_lock),
        advanced=advanced)
    try:
        stats = run_ingest(params)
    except CatalogLocked as exc:
        raise UsageError(f"{exc}; try again later or pass --wait-lock SECONDS") from None
    why = ", ".join(f"{code} {n}" for code, n in stats.get("precheck_failed_by_reason", {}).items())
    print(dumps(stats) if args.json else
          f"catalog {stats['catalog']}: {stats['listed']} episodes listed, {stats['precheck_failed']} failed the pre-check"
          f"{f' ({why}; `vista precheck` says where)' if why else ''}, "
          f"{stats['replays']} replays run, {stats['skipped_already_scored']} already scored")
    if stats.get("failed_batches"):
        print(f"vista: {stats['failed_batches']} batch(es) failed, the rest were written; re-run to retry them "
              f"({clean(stats['batch_errors'][0])})", file=sys.stderr)
        return 1
    return 0


def cmd_rescore(args: argparse.Namespace) -> int:
    open_catalog(args.catalog, write=("scores",))
    from flows.forms import Weights
    from flows.rescore import RescoreParameters, run_rescore

    weights = Weights.of(parse_weights(args.weights).weights)
    stats = run_rescore(RescoreParameters(catalog=uri(args.catalog), weights=weights))
    print(dumps(stats) if args.json else f"re-scored {stats['rescored']} rows as score version {stats['score_version']} (no replay)")
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    open_catalog(args.catalog, write=("selections",))
    if Path(args.out).exists():
        raise UsageError(f"{args.out} exists; export into a new folder")
    from flows.export import ExportParameters, run_export
    from vista_core.catalog.select import SelectionPolicy, UnknownSelection, check_policy

    if args.policy == "finetune" and not args.embodiment:
        raise UsageError("--policy finetune needs --embodiment ROBOT (the robot the selection is for)")
    try:
        policy = SelectionPolicy(policy=args.policy, threshold=args.threshold, embodiment=args.embodiment,
                                 score_version=args.score_version, score="S_retimed" if args.retime and args.score == "S" else args.score)
    except ValueError as exc:
        errors = getattr(exc, "errors", None)
        raise UsageError("; ".join(e["msg"].removeprefix("Value error, ") for e in errors()) if errors else str(exc)) from None
    try:
        check_policy(open_catalog(args.catalog), policy)
    except UnknownSelection as exc:
        raise UsageError(str(exc)) from None
    stats = run_export(ExportParameters(catalog=uri(args.catalog), out=str(Path(args.out).resolve()),
                                        selection=policy, fps=args.fps, retime=args.retime))
    if args.json:
        print(dumps(stats))
        return 0
    print(f"selected {stats['selected']} episodes, exported {stats['exported']}")
    for arms, where in stats["datasets"].items():
        print(f"  {arms:<11} -> {clean(where)}")
    for eid, why in stats["skipped"].items():
        print(f"  skipped {clean(eid)}: {clean(why)}")
    return 0


def cmd_catalog_summary(args: argparse.Namespace) -> int:
    from vista_core.catalog.query import summary

    s = summary(open_catalog(args.catalog))
    if args.json:
        print(dumps(s))
        return 0
    print(f"{clean(s['catalog'])}: {s['episodes']} episodes, {s['precheck_passed']} passed the pre-check, {s['precheck_failed']} failed")
    for code, n in s["reasons"].items():
        print(f"  {code:<26} {n}")
    for r in s["scores"]:
        if not r["n"]:
            continue
        print(f"  [{r['score_version']}] {r['embodiment']:<8} n={r['n']:<4} S mean {r['mean_S']:.1f}  median {r['median_S']:.1f}  "
              f"min {r['min_S']:.1f}  max {r['max_S']:.1f}")
    for r in s["cross"]:
        if r["n"]:
            print(f"  [{r['score_version']}] S_cross  n={r['n']:<4} mean {r['mean_S_cross']:.1f}  median {r['median_S_cross']:.1f}")
    if s["replay_errors"]:
        print(f"  replays that could not run: {len(s['replay_errors'])}")
        for r in s["replay_errors"][:10]:
            print(f"    {clean(r['episode_id'])} on {r['embodiment']}: {clean(r['error'])}")
    if s["quarantined"]:
        print(f"  quarantined parts: {len(s['quarantined'])} (their rows are scored again by the next ingest)")
        for q in s["quarantined"]:
            print(f"    {q['table']}/{clean(q['part'])}: {clean(q['reason'])}")
    return 0


def cmd_catalog_query(args: argparse.Namespace) -> int:
    from vista_core.catalog.query import QueryLimits, QueryRefused, QueryStopped, run_query

    try:
        limits = QueryLimits(timeout_s=args.timeout, memory_bytes=int(args.memory * 2**20), max_rows=args.max_rows)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    cat = open_catalog(args.catalog)
    try:
        table, truncated = run_query(cat, args.sql, limits)
    except QueryRefused as exc:
        raise UsageError(f"query refused: {exc}") from None
    except QueryStopped as exc:
        raise UsageError(f"query {exc}") from None
    except Exception as exc:
        text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        if "disabled by configuration" in text or "Permission Error" in text:
            raise UsageError(f"query refused: it reads only the catalog's views ({clean(text)})") from None
        raise UsageError(f"query failed: {clean(text)}") from None
    if args.json:
        print(dumps(table.to_pylist()))
    else:
        cols = table.column_names
        print("\t".join(clean(c) for c in cols))
        for row in table.to_pylist():
            print("\t".join(clean(row[c]) for c in cols))
    if truncated:
        print(f"vista: the first {limits.max_rows} rows of more (--max-rows N for more, or LIMIT in the query)", file=sys.stderr)
    return 0


def cmd_placement(args: argparse.Namespace) -> int:
    """One placement for a whole set of episodes: the one passing the most at ``--threshold``."""
    from vista_core.episode import Episode
    from vista_core.formats import read_source
    from vista_core.precheck import precheck
    from vista_core.replay.engine import ReplayParams
    from vista_core.replay.placement import PlacementParams, dataset_placement

    source, emb = source_and_robot(args)
    episodes = [item for item in read_source(source, args.format, read_options(args))
                if isinstance(item, Episode) and precheck(item).passed]
    if not episodes:
        raise UsageError(f"no episode under {clean(source)} passes the pre-check")
    try:
        pp = PlacementParams(box_m=args.box, yaw_deg=args.yaw)
    except ValueError as exc:
        raise UsageError(str(exc).splitlines()[-1]) from None
    bar = progress(range(len(episodes)), total=len(episodes), desc="replay at home and placed")
    it = iter(bar) if bar is not None else None
    res = dataset_placement(episodes, emb, args.threshold, ReplayParams(home=args.home), params=pp,
                            progress=(lambda _: next(it, None)) if it is not None else None)
    out = {"embodiment": emb.name, "home": args.home, **res.to_dict()}
    if args.save:
        Path(args.save).write_text(dumps(out))
    if args.json:
        print(dumps(out))
        return 0
    off = res.placement.offset_m
    print(f"{res.n_episodes} episodes on {emb.name}, threshold S >= {args.threshold:g}")
    print(f"  at home:        {res.pass_home} pass ({100 * res.pass_home / res.n_episodes:.0f} %)")
    print(f"  at the placement ({off[0]:+.3f}, {off[1]:+.3f}, {off[2]:+.3f}) m, yaw {res.placement.yaw_deg:+.1f} deg: "
          f"{res.pass_placed} pass ({100 * res.pass_placed / res.n_episodes:.0f} %)")
    if args.save:
        print(f"  saved to {clean(args.save)} (vista ingest --placement-file {clean(args.save)})")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """This module's commands on the `vista` command line."""
    ig = sub.add_parser("ingest", help="run the ingest_and_validate flow (Prefect; Ray beyond 8 episodes) into a catalog")
    ig.add_argument("source")
    ig.add_argument("--catalog", required=True)
    ig.add_argument("--embodiment", default="rm75,acone,r1pro")
    add_reader_options(ig)
    ig.add_argument("--weights")
    ig.add_argument("--batch-size", type=number(int, minimum=1), default=None,
                    help="episodes per Ray task (default: large tasks first, about 4 per worker CPU and at most 200 "
                         "each, then ever smaller ones so the workers finish together)")
    ig.add_argument("--runner", choices=("auto", "ray", "local"), default="auto")
    ig.add_argument("--ray-address", default="", help="Ray cluster address (default: a local Ray)")
    ig.add_argument("--ray-num-cpus", type=number(int, minimum=1))
    ig.add_argument("--diagnostics", action="store_true")
    ig.add_argument("--placement", choices=("home", "search"), default="home",
                    help="home (the paper's rule) or search: the best rigid placement per episode (S_home and S_placed kept)")
    ig.add_argument("--placement-file", help="one stored dataset placement for every episode (from `vista placement --save`)")
    ig.add_argument("--retime", action="store_true", help="also find each episode's retime factor (smallest slow-down to s_ef 90)")
    ig.add_argument("--retime-max", type=number(minimum=1, maximum=20), default=3.0)
    ig.add_argument("--wait-lock", type=number(minimum=0), default=600.0,
                    help="seconds to wait while another run writes the same catalog (default 600)")
    ig.add_argument("--json", action="store_true")
    ig.set_defaults(func=cmd_ingest, starts_services=True)

    rs_ = sub.add_parser("rescore", help="new weights over a catalog from its raw measures (no replay)")
    rs_.add_argument("catalog")
    rs_.add_argument("--weights", required=True)
    rs_.add_argument("--json", action="store_true")
    rs_.set_defaults(func=cmd_rescore, starts_services=True)

    ex = sub.add_parser("export", help="select episodes by a threshold policy and export them as a LeRobot v3 dataset")
    ex.add_argument("catalog")
    ex.add_argument("--out", required=True)
    ex.add_argument("--policy", choices=("pretrain", "finetune"), default="pretrain")
    ex.add_argument("--threshold", type=number(minimum=0, maximum=100), help="default 40 on S_cross (pretrain) / 80 on S (finetune)")
    ex.add_argument("--embodiment", help="target robot (finetune)")
    ex.add_argument("--score-version")
    ex.add_argument("--score", choices=("S", "S_home", "S_placed", "S_retimed"), default="S",
                    help="which score the threshold applies to (default S: the placement asked for at ingest)")
    ex.add_argument("--retime", action="store_true",
                    help="write each episode slowed by its retime factor (needs an ingest with --retime; thresholds S_retimed)")
    ex.add_argument("--fps", type=number(int, minimum=1, maximum=1000), default=30, help="frame rate (Hz) of the exported dataset")
    ex.add_argument("--json", action="store_true")
    ex.set_defaults(func=cmd_export, starts_services=True)

    ca = sub.add_parser("catalog", help="inspect a scored catalog (DuckDB)")
    csub = ca.add_subparsers(dest="catalog_command", required=True)
    cs = csub.add_parser("summary")
    cs.add_argument("catalog")
    cs.add_argument("--json", action="store_true")
    cs.set_defaults(func=cmd_catalog_summary)
    cq = csub.add_parser("query", help="SQL over the views episodes, scores, cross_scores")
    cq.add_argument("catalog")
    cq.add_argument("sql")
    cq.add_argument("--json", action="store_true")
    cq.add_argument("--timeout", type=number(positive=True, maximum=86_400), default=60.0, help="stop the query after S seconds (default 60)")
    cq.add_argument("--memory", type=number(minimum=16, maximum=1 << 20), default=2048.0,
                    help="DuckDB's memory limit in MiB (default 2048; it never spills to disk)")
    cq.add_argument("--max-rows", type=number(int, minimum=1), default=10_000, help="print at most N rows (default 10000)")
    cq.set_defaults(func=cmd_catalog_query)

    pl = sub.add_parser("placement", help="one placement of the demonstrations for a whole dataset (a fixed robot-and-table layout)")
    pl.add_argument("source")
    pl.add_argument("--embodiment", required=True, help="the robot")
    pl.add_argument("--threshold", type=number(minimum=0, maximum=100), default=80.0, help="S an episode must reach to pass")
    pl.add_argument("--box", type=number(minimum=0, maximum=1), default=0.25, help="search the start within +-BOX m of home")
    pl.add_argument("--yaw", type=number(minimum=0, maximum=180), default=60.0, help="search yaw within +-YAW deg")
    pl.add_argument("--home", default="default")
    add_reader_options(pl)
    pl.add_argument("--save", help="write the placement as JSON (for vista ingest --placement-file)")
    pl.add_argument("--json", action="store_true")
    pl.set_defaults(func=cmd_placement)
