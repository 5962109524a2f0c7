"""`vista experiment score-controlled`: the paper's closed loop, from a scored catalog."""

from __future__ import annotations

import argparse
from pathlib import Path

from vista_cli.common import UsageError, load_robot, number, open_catalog, uri
from vista_cli.output import clean, dumps


def cmd_score_controlled(args: argparse.Namespace) -> int:
    from flows.experiment import ScoreControlledParameters, run_score_controlled
    from vista_core.experiment.subsets import ExperimentInputError, require_single_arm, scored_on

    cat = open_catalog(args.catalog)
    load_robot(args.embodiment)
    others = [r for r in args.other_robots.split(",") if r] if args.other_robots is not None else None
    for r in others or ():
        load_robot(r)
    if args.preset == "pi05" and not args.weights:
        raise UsageError("--preset pi05 needs --weights DIR (PaliGemma / pi0.5 weights; a GPU with --device cuda)")
    eps, _ = scored_on(cat, args.embodiment)
    if not eps:
        raise UsageError(f"{clean(args.catalog)} has no scores on {args.embodiment} (run `vista ingest ... --embodiment "
                         f"{args.embodiment}` first)")
    try:
        require_single_arm(cat, eps)
    except ExperimentInputError as exc:
        raise UsageError(str(exc)) from None
    if len(eps) < 2 * args.n + args.rollouts:
        raise UsageError(f"{len(eps)} scored episodes on {args.embodiment}; the experiment needs 2 x --n ({args.n}) + --rollouts "
                         f"({args.rollouts}) = {2 * args.n + args.rollouts}")
    try:
        params = ScoreControlledParameters(
            catalog=uri(args.catalog), out=str(Path(args.out).resolve()), embodiment=args.embodiment, n=args.n,
            rollouts=args.rollouts, seed=args.seed, replicates=args.replicates, preset=args.preset, weights=args.weights, steps=args.steps,
            batch_size=args.batch_size, lr=args.lr, device=args.device, fps=args.fps, rollout_s=args.rollout_s,
            replan_every=args.replan_every, other_robots=others, runner=args.runner, ray_address=args.ray_address,
            ray_num_cpus=args.ray_num_cpus)
    except ValueError as exc:
        errors = getattr(exc, "errors", None)
        raise UsageError("; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in errors()) if errors else str(exc)) from None
    import logging
    import sys

    train_log = logging.getLogger("vista.train")  # each training run's loss, at the terminal (as `vista train`)
    train_log.setLevel(logging.INFO)
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(message)s"))
    train_log.addHandler(handler)
    try:
        s = run_score_controlled(params)
    except ExperimentInputError as exc:
        raise UsageError(str(exc)) from None
    if args.json:
        print(dumps({k: v for k, v in s.items() if k != "rollouts"}, indent=None))
        return 0
    print(s["verdict"])
    t = s["result"]["table"]
    print(f"{'subset':<10} {'train S':>8} {'pos err mm [95 %]':>24} {'rot err deg':>12} {'within':>7} {'S desired':>10} {'clamps':>7}")
    for k, row in t.items():
        pe = row["pos_err_mm"]
        print(f"{k:<10} {s['subsets'][k]['S_mean']:>8.1f} {pe['mean']:>8.1f} [{pe['lo']:>6.1f}, {pe['hi']:>6.1f}] "
              f"{row['rot_err_deg']['mean']:>12.2f} {row['within_share']['mean']:>7.2f} {row['S']['mean']:>10.1f} "
              f"{row['clamps']['mean']:>7.1f}")
    for robot, by in s["cross_embodiment"].items():
        print(f"re-scored on {robot}: " + ", ".join(f"{k} mean S {sum(v) / len(v):.1f}" for k, v in by.items() if v))
    print(f"report: {s['report']}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """This module's commands on the `vista` command line."""
    ex = sub.add_parser("experiment", help="experiments on a scored catalog (the paper's score-controlled closed loop)")
    exs = ex.add_subparsers(dest="experiment", required=True)
    sc = exs.add_parser("score-controlled", help="train on the lowest-S, highest-S and two random subsets, roll each policy "
                        "out in closed loop on the robot's simulation, report desired vs reached")
    sc.add_argument("catalog", help="a scored catalog")
    sc.add_argument("--out", required=True, help="the experiment's folder (re-run it to resume)")
    sc.add_argument("--embodiment", default="rm75", help="the robot whose S selects and whose simulation runs the policies")
    sc.add_argument("--n", type=number(int, minimum=1), default=50, help="episodes per subset (the paper: 50)")
    sc.add_argument("--rollouts", type=number(int, minimum=2), default=20, help="held-out episodes = rollouts per policy")
    sc.add_argument("--seed", type=number(int, minimum=0), default=0)
    sc.add_argument("--replicates", type=number(int, minimum=1, maximum=100), default=3,
                    help="training runs per subset, the random subsets drawn afresh in each (default 3); the intervals are "
                         "over them (1: over one policy's rollouts, which holds no training-run spread)")
    sc.add_argument("--preset", choices=("tiny", "pi05"), default="tiny", help="tiny (CPU) or pi05 (GPU, with --weights)")
    sc.add_argument("--weights", help="pi05: PaliGemma / pi0.5 weights folder")
    sc.add_argument("--steps", type=number(int, minimum=1), default=400, help="training steps per subset")
    sc.add_argument("--batch-size", type=number(int, minimum=1), default=16)
    sc.add_argument("--lr", type=number(positive=True), help="peak learning rate (default 1e-3 tiny, 5e-5 pi05)")
    sc.add_argument("--device", default="cpu", help="cpu | cuda | auto")
    sc.add_argument("--fps", type=number(int, minimum=1), default=30, help="export and control rate (Hz)")
    sc.add_argument("--rollout-s", type=number(positive=True), default=6.0, help="length of each rollout (s)")
    sc.add_argument("--replan-every", type=number(int, minimum=1), default=3, help="control ticks between policy calls")
    sc.add_argument("--other-robots", help="robots to re-score the low and high subsets on, comma-separated (default: every "
                    "other installed robot; '' for none)")
    sc.add_argument("--runner", choices=("auto", "ray", "local"), default="auto",
                    help="auto (default): a local Ray on a machine with more than one CPU (exports, training runs and "
                         "rollout sets in parallel), else this process; ray or local: always that")
    sc.add_argument("--ray-address", default="", help="Ray cluster address (default: a local Ray)")
    sc.add_argument("--ray-num-cpus", type=number(int, minimum=1))
    sc.add_argument("--json", action="store_true")
    sc.set_defaults(func=cmd_score_controlled, starts_services=True)
