"""`vista demo`: the main job on the embedded defaults (sample episodes -> ingest_and_validate -> catalog + report)."""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

from vista_cli.common import num
from vista_cli.output import clean


def cmd_demo(args: argparse.Namespace) -> int:
    """Sample episodes -> ingest_and_validate (Prefect ephemeral API, local Ray) -> catalog + report."""
    from flows.ingest import IngestParameters, run_ingest
    from vista_core.catalog.query import failed_episodes, scores_by_episode
    from vista_core.catalog.select import latest_score_version
    from vista_core.catalog.store import Catalog
    from vista_core.synth.generate import make_mixed_dataset

    out = Path(args.out).resolve()
    episodes = out / "episodes"
    if episodes.exists():
        shutil.rmtree(episodes)  # deterministic: regenerating gives the same episodes (same content hashes)
    print(f"generating sample episodes in {episodes} ...", file=sys.stderr)
    plan = make_mixed_dataset(episodes, seed=args.seed)
    print("running ingest_and_validate (Prefect ephemeral API, local Ray) on rm75, acone, r1pro ...", file=sys.stderr)
    stats = run_ingest(IngestParameters(source=str(episodes), catalog=str(out / "catalog"), compute={"batch_size": 10},
                                        keep_diagnostics=True))  # the report plots the worst replays
    cat = Catalog(out / "catalog")
    sv = latest_score_version(cat) or ""
    failed, rows = failed_episodes(cat), scores_by_episode(cat, sv)
    print(f"\npre-check: {stats['listed']} episodes, {stats['precheck_failed']} failed")
    for eid, reasons, details in failed:
        print(f"  FAIL {eid:<42} {','.join(reasons)}\n       {details[0] if details else ''}")
    if rows:
        names = rows[0][2]
        width = max(len(r[0]) for r in rows)
        print(f"\n{'episode':<{width}}  {'s_tc':>6}  " + "  ".join(f"{n + ' S':>9}" for n in names) + f"  {'S_cross':>8}")
        for eid, tc, embs, Ss, cross in rows:
            print(f"{clean(eid):<{width}}  {tc:6.1f}  " + "  ".join(num(v, 9) for v in Ss) + f"  {num(cross, 8)}")
    faulty = sum(bool(v) for v in plan.expected.values())
    print(f"\nsample episodes: {episodes} ({len(plan.expected)} generated, {faulty} with injected faults)")
    print(f"replays this run: {stats['replays']} (already scored: {stats['skipped_already_scored']})")
    print(f"catalog: {stats['catalog']}   (vista catalog summary {stats['catalog']})")
    print(f"report: {stats['report']}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """This module's commands on the `vista` command line."""
    de = sub.add_parser("demo", help="the main job on the embedded defaults: sample episodes -> ingest_and_validate -> catalog + report")
    de.add_argument("--out", default="vista-out/demo", help="working folder")
    de.add_argument("--seed", type=int, default=0)
    de.set_defaults(func=cmd_demo, starts_services=True)
