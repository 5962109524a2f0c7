"""`vista vqa build|fisheye` and `vista train stage1|stage2|finetune|example-data|publish`: data and models."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from vista_cli.common import UsageError, number
from vista_cli.output import dumps


def cmd_vqa_build(args: argparse.Namespace) -> int:
    if not Path(args.source).exists():
        raise UsageError(f"no such file or folder: {args.source}")
    from flows.vqa import VQAParameters, run_vqa
    from vista_core.vqa.build import OpenAIParams, VQAConfig

    if args.annotator == "openai" and not args.endpoint:
        raise UsageError("--annotator openai needs --endpoint URL (an OpenAI-compatible server, e.g. http://localhost:8000/v1)")
    try:
        openai = OpenAIParams(**{k: v for k, v in {"endpoint": args.endpoint, "model": args.model, "coords": args.coords,
                                                   "concurrency": args.concurrency}.items() if v is not None})
        cfg = VQAConfig(frames_per_view=args.frames, seed=args.seed, max_hamming=args.max_hamming, annotator=args.annotator,
                        openai=openai, convert_to_fisheye=args.convert_fisheye)
    except ValueError as exc:
        raise UsageError(str(exc).splitlines()[-1]) from None
    if args.supplement and not Path(args.supplement).is_file():
        raise UsageError(f"no such supplement file: {args.supplement}")
    m = run_vqa(VQAParameters(source=str(Path(args.source).resolve()), out=str(Path(args.out).resolve()), format=args.format,
                                    supplement=str(Path(args.supplement).resolve()) if args.supplement else None,
                                    vqa=cfg, batch_size=args.batch_size, runner=args.runner, ray_address=args.ray_address,
                                    ray_num_cpus=args.ray_num_cpus))
    if args.json:
        print(dumps({k: v for k, v in m.items() if k != "config"}))
        return 0
    print(f"{m['n_episodes']} episodes, {m['n_frames_sampled']} frames sampled, {m['n_frames_after_dedup']} after de-duplication "
          f"(removed: {', '.join(f'{k} {v}' for k, v in m['dedup_removed'].items())})")
    print(f"{m['n_qa']} QA pairs from {m['n_responses']} replies ({m['annotator']}, {m['model']})")
    for name, n in m["subsets"].items():
        print(f"  {name:<24} {n}")
    if m["dropped"]:
        print("dropped:")
        for reason, n in m["dropped"].items():
            print(f"  {reason:<24} {n} ({m['dropped_units'][reason]})")
    for f in m["episode_failures"]:
        print(f"  skipped {f['episode_id']}: {f['reason']}")
    print(f"shards: {len(m['shards'])} in {args.out}")
    return 0


def cmd_vqa_fisheye(args: argparse.Namespace) -> int:
    import cv2

    from vista_core.vqa.fisheye import AnalyticFisheye

    img = cv2.imread(args.input, cv2.IMREAD_COLOR)
    if img is None:
        raise UsageError(f"cannot read an image from {args.input}")
    if args.strength <= 0 or args.size < 8:
        raise UsageError("--strength must be positive and --size at least 8")
    out = AnalyticFisheye(strength=args.strength, size=args.size).convert(cv2.cvtColor(img, cv2.COLOR_BGR2RGB))
    if not cv2.imwrite(args.output, cv2.cvtColor(out, cv2.COLOR_RGB2BGR)):
        raise UsageError(f"cannot write {args.output} (unknown image extension?)")
    print(args.output)
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    from flows.train import FLOWS
    from vista_core.learn.config import load_config

    if args.config and not Path(args.config).is_file():
        raise UsageError(f"no such config file: {args.config}")
    try:
        cfg = load_config(args.config, args.stage, args.set)  # fail here, with a readable message, not inside the flow
    except ValueError as exc:
        raise UsageError(str(exc).splitlines()[-1] if "validation error" in str(exc) else str(exc)) from None
    # what will run, every default included (the checkpoint stores the same as train_config)
    print(f"effective config: {json.dumps(cfg.model_dump(mode='json'), sort_keys=True)}", file=sys.stderr)
    import logging

    train_log = logging.getLogger("vista.train")  # the loss every log_every steps, at the terminal
    train_log.setLevel(logging.INFO)
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(message)s"))
    train_log.addHandler(handler)
    summary = FLOWS[args.stage](config=str(Path(args.config).resolve()) if args.config else None, overrides=args.set)
    if args.json:
        print(dumps(summary, indent=None))
        return 0
    print(f"{summary['stage']}: {summary['steps']} steps, loss {summary['loss_first']:.4f} -> {summary['loss_last']:.4f}"
          + (" (re-used the finished run)" if summary.get("reused") else ""))
    if summary.get("samples_per_s"):
        print(f"  {summary['samples_per_s']:.1f} samples/s on {summary['device']} x {summary['workers']}")
    if summary.get("backbone_unchanged") is not None:
        print(f"  backbone bit-identical after stage 2: {summary['backbone_unchanged']}")
    print(f"checkpoint v{summary['version']}: {summary['checkpoint']} (loss curve: loss.csv, loss.png)")
    return 0


def cmd_train_example_data(args: argparse.Namespace) -> int:
    from vista_core.learn.example_data import make_example_data

    s = make_example_data(args.out, n_episodes=args.episodes, seed=args.seed)
    if args.json:
        print(dumps(s, indent=None))
        return 0
    print(f"{s['episodes']} episodes ({s['frames']} frames) in {s['lerobot']}; {s['qa_pairs']} QA pairs in {s['vqa']}")
    print("next: vista train stage1 --config examples/train/tiny.yaml"
          + ("" if Path(args.out).resolve() == (Path.cwd() / "example-data").resolve()
             else f" --set data.lerobot={s['lerobot']} --set data.vqa={s['vqa']}"))
    return 0


def cmd_train_publish(args: argparse.Namespace) -> int:
    from flows.publish import publish_checkpoint

    out = publish_checkpoint(registry=args.registry, name=args.name, version=args.version, connect=args.connect or None,
                             user=args.user, password=args.password or os.environ.get("VISTA_ZENOH_PASSWORD"))
    print(dumps(out, indent=None) if args.json else f"published {out['name']} v{out['version']}: {out['path']}"
          + (" (announced)" if out["announced"] else ""))
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """This module's commands on the `vista` command line."""
    vq = sub.add_parser("vqa", help="UMI-VQA: build the fisheye VQA dataset, convert images")
    vsub = vq.add_subparsers(dest="vqa_cmd", required=True)
    vb = vsub.add_parser("build", help="run the build_umi_vqa flow (Prefect; Ray beyond 8 episodes): frames -> de-dup -> annotate -> clean -> shards")
    vb.add_argument("source")
    vb.add_argument("--out", required=True)
    vb.add_argument("--annotator", choices=("groundtruth", "openai"), default="groundtruth")
    vb.add_argument("--endpoint", help="OpenAI-compatible base URL, e.g. http://localhost:8000/v1")
    vb.add_argument("--model", help="model name at the endpoint")
    vb.add_argument("--coords", choices=("absolute", "relative1000"), help="the model's coordinate convention (default relative1000)")
    vb.add_argument("--concurrency", type=number(int, minimum=1), help="requests in flight at once (default 16)")
    vb.add_argument("--frames", type=number(int, minimum=1), default=4, help="frames per wrist view and episode")
    vb.add_argument("--seed", type=int, default=0)
    vb.add_argument("--max-hamming", type=number(int, minimum=0, maximum=64), default=8, help="near-duplicate threshold (bits of 64)")
    vb.add_argument("--convert-fisheye", action="store_true", help="episode cameras are perspective: convert frames to fisheye")
    vb.add_argument("--supplement", help="JSONL of perspective images with QA (converted; pixel-coordinate answers dropped)")
    vb.add_argument("--format")
    vb.add_argument("--batch-size", type=number(int, minimum=1), default=25)
    vb.add_argument("--runner", choices=("auto", "ray", "local"), default="auto")
    vb.add_argument("--ray-address", default="")
    vb.add_argument("--ray-num-cpus", type=number(int, minimum=1))
    vb.add_argument("--json", action="store_true")
    vb.set_defaults(func=cmd_vqa_build, starts_services=True)
    vf = vsub.add_parser("fisheye", help="convert one perspective image with the paper's fisheye mapping")
    vf.add_argument("input")
    vf.add_argument("output")
    vf.add_argument("--strength", type=number(positive=True), default=1.8)
    vf.add_argument("--size", type=number(int, minimum=8, maximum=8192), default=224)
    vf.set_defaults(func=cmd_vqa_fisheye)

    tr = sub.add_parser("train", help="training: Stage 1 / Stage 2 / fine-tune (Prefect flows), example data, publishing")
    tsub = tr.add_subparsers(dest="train_cmd", required=True)
    for stage, text in (("stage1", "autoregressive co-training on UMI-VQA + FAST action tokens"),
                        ("stage2", "flow-matching action expert on the frozen backbone"),
                        ("finetune", "the whole model on a strictly validated export")):
        ts = tsub.add_parser(stage, help=text)
        ts.add_argument("--config", help="training YAML (e.g. examples/train/tiny.yaml)")
        ts.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a config key (repeatable)")
        ts.add_argument("--json", action="store_true", help="print the summary as one JSON line")
        ts.set_defaults(func=cmd_train, stage=stage, starts_services=True)
    te = tsub.add_parser("example-data", help="generate the tiny example dataset (LeRobot + UMI-VQA)")
    te.add_argument("out")
    te.add_argument("--episodes", type=number(int, minimum=1), default=4)
    te.add_argument("--seed", type=int, default=0)
    te.add_argument("--json", action="store_true")
    te.set_defaults(func=cmd_train_example_data)
    tp = tsub.add_parser("publish", help="publish a registry version (publish_checkpoint flow)")
    tp.add_argument("--registry", required=True)
    tp.add_argument("--name", required=True)
    tp.add_argument("--version", type=number(int, minimum=1))
    tp.add_argument("--connect", action="append", help="Zenoh endpoint of a running deployment, e.g. tcp/127.0.0.1:7447")
    tp.add_argument("--user", default="host")
    tp.add_argument("--password", help="Zenoh password (or $VISTA_ZENOH_PASSWORD)")
    tp.add_argument("--json", action="store_true")
    tp.set_defaults(func=cmd_train_publish, starts_services=True)
