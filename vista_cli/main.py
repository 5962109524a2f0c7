"""The ``vista`` command: parses arguments and calls the library or a flow, nothing else.

Exit codes: 0 when the command ran (episodes may still fail their pre-check), 2 for usage errors
(one line on stderr), 1 for unexpected internal errors.
"""

from __future__ import annotations

import argparse
import functools
import math
import os
import shutil
import sys
from collections import Counter
from pathlib import Path
from typing import Sequence

from vista_cli.output import clean, dumps


class UsageError(Exception):
    pass


def _progress(iterable, total: int | None = None, desc: str = "", unit: str = "ep"):
    """A progress bar on stderr when it is a terminal; the bare iterable otherwise."""
    from vista_core.progress import progress

    return progress(iterable, total=total, desc=desc, unit=unit)


def _check_format(name: str | None) -> None:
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


def _read_options(args: argparse.Namespace, task: str = ""):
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


def _uri(path: str) -> str:
    """A catalog or source as the flows take it: an ``s3://`` URI as given, a local path absolute."""
    from vista_core.objectstore import is_remote

    return path if is_remote(path) else str(Path(path).resolve())


def _check_source(source: "Path | str", fmt: str | None) -> None:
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
    _check_format(fmt)
    try:
        check_recognised(source, fmt)
    except NothingRecognised as exc:
        raise UsageError(clean(exc)) from None


def _run_precheck(source: Path, fmt: str | None, options):
    from vista_core.formats import read_source
    from vista_core.precheck import precheck

    _check_source(source, fmt)
    return [precheck(item) for item in _progress(read_source(source, fmt, options), desc="pre-check")]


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
    results = _run_precheck(Path(args.source), args.format, _read_options(args))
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


def cmd_demo(args: argparse.Namespace) -> int:
    """Sample episodes -> ingest_and_validate (Prefect ephemeral API, local Ray) -> catalog + report."""
    from flows.ingest import IngestParameters, run_ingest
    from vista_core.catalog.query import using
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
    stats = run_ingest(IngestParameters(source=str(episodes), catalog=str(out / "catalog"), batch_size=10,
                                        diagnostics=True))  # the report plots the worst replays
    cat = Catalog(out / "catalog")
    sv = latest_score_version(cat) or ""
    failed, rows = using(cat, lambda con: (
        con.execute("SELECT episode_id, reasons, details FROM episodes WHERE NOT precheck_passed ORDER BY 1").fetchall(),
        con.execute("""SELECT s.episode_id, any_value(s.s_tc), list(s.embodiment ORDER BY s.embodiment),
                              list(s."S" ORDER BY s.embodiment), avg(s."S") FROM scores s WHERE s.score_version = ?
                       GROUP BY 1 ORDER BY 1""", [sv]).fetchall()))
    print(f"\npre-check: {stats['listed']} episodes, {stats['precheck_failed']} failed")
    for eid, reasons, details in failed:
        print(f"  FAIL {eid:<42} {','.join(reasons)}\n       {details[0] if details else ''}")
    if rows:
        names = rows[0][2]
        width = max(len(r[0]) for r in rows)
        print(f"\n{'episode':<{width}}  {'s_tc':>6}  " + "  ".join(f"{n + ' S':>9}" for n in names) + f"  {'S_cross':>8}")
        for eid, tc, embs, Ss, cross in rows:
            print(f"{clean(eid):<{width}}  {tc:6.1f}  " + "  ".join(_num(v, 9) for v in Ss) + f"  {_num(cross, 8)}")
    faulty = sum(bool(v) for v in plan.expected.values())
    print(f"\nsample episodes: {episodes} ({len(plan.expected)} generated, {faulty} with injected faults)")
    print(f"replays this run: {stats['replays']} (already scored: {stats['skipped_already_scored']})")
    print(f"catalog: {stats['catalog']}   (vista catalog summary {stats['catalog']})")
    print(f"report: {stats['report']}")
    return 0


def _num(v, width: int, digits: int = 1) -> str:
    """A score right-aligned in ``width``, or "-" where there is none."""
    return f"{v:{width}.{digits}f}" if v is not None else f"{'-':>{width}}"


def _load_robot(name: str):
    """The named robot, from the process's cache (the scoring path asks for it again by folder)."""
    import robots
    from vista_core.embodiment import EmbodimentError
    from vista_core.ingest import robot

    try:
        return robot(robots.resolve(name))
    except EmbodimentError as exc:
        raise UsageError(str(exc)) from None


def cmd_robots_list(args: argparse.Namespace) -> int:
    import robots

    rows = []
    for name in robots.available():
        e = _load_robot(name)
        rows.append({"name": name, "description": e.spec.description, "dof": e.dof, "arms": list(e.arms),
                     "n_collision_pairs": len(e.collision_pairs), "root": str(e.root)})
    if args.json:
        print(dumps(rows))
    else:
        for r in rows:
            print(f"{r['name']:<8} {r['dof']:>3} dof  arms={','.join(r['arms']):<11} {r['description']}")
    return 0


def cmd_robots_show(args: argparse.Namespace) -> int:
    from vista_core.replay.room import room

    emb = _load_robot(args.robot)
    if args.home not in emb.home_names:
        raise UsageError(f"{emb.name} has no home '{args.home}' (known: {', '.join(emb.home_names)})")
    emb = emb.with_home(args.home)
    d = emb.describe()
    d["home"], d["homes"] = args.home, emb.home_names
    d["room_step_m"] = args.room_step
    for arm in d["arms"]:
        r = room(emb, arm["name"], step_m=args.room_step, max_m=0.30)
        arm["room_m"] = {k: round(v, 4) for k, v in r.room_m.items()}
        arm["room_limit"] = r.limit
    if args.json:
        print(dumps(d))
        return 0
    print(f"{d['name']}: {d['description']}\n  folder: {d['root']}\n  {d['dof']} actuated joints, "
          f"{d['n_collision_pairs']} self-collision geom pairs; at home the closest pair is "
          f"{' - '.join(d['home_closest_pair'] or ['none'])} at {1000 * d['home_min_pair_distance_m']:.0f} mm")
    for arm in d["arms"]:
        p, q = arm["home_tcp_pos"], arm["home_tcp_quat"]
        print(f"  arm {arm['name']}: ee_site {arm['ee_site']}; home TCP ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m, "
              f"quat wxyz ({q[0]:.3f}, {q[1]:.3f}, {q[2]:.3f}, {q[3]:.3f})")
        print("    room to move at home orientation (m): " + "  ".join(
            f"{k} {v:.3f}{'+' if arm['room_limit'][k] == 'max' else ''}" for k, v in arm["room_m"].items())
            + f"   (limits: {', '.join(sorted(set(arm['room_limit'].values())))})")
    print(f"  {'joint':<30} {'range':>20} {'vel':>7} {'force':>7} {'kp':>7}")
    for j in d["joints"]:
        print(f"  {j['name']:<30} [{j['range'][0]:>8.4f}, {j['range'][1]:>8.4f}] {j['velocity_limit']:>7.2f} {j['force_limit']:>7.1f} {j['kp']:>7.0f}")
    return 0


def cmd_robots_render(args: argparse.Namespace) -> int:
    import os

    if os.environ.pop("VISTA_MUJOCO_GL_DEFAULTED", None):  # inherited from a vista that did not render
        os.environ.pop("MUJOCO_GL", None)
    os.environ.setdefault("MUJOCO_GL", "osmesa")  # headless CPU rendering; EGL where a GPU exists
    from vista_core.render import render_pose

    e = _load_robot(args.robot)
    try:
        out = render_pose(e, Path(args.out), args.pose, width=args.width, height=args.height, seed=args.seed)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    print(out)
    return 0


def _parse_weights(text: str | None):
    """``--weights w1,w2,w3``: w1 weighs continuity s_tc, w2 self-collision s_sr, w3 execution
    fidelity s_ef; each finite and >= 0, summing to 3."""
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
    if not all(math.isfinite(x) and x >= 0 for x in w) or abs(sum(w) - 3.0) > 1e-9:
        raise UsageError(f"--weights must be three finite numbers >= 0 that sum to 3 (s_tc, s_sr, s_ef), got {clean(text)!r}")
    return ScoreParams(weights=w)


def _verdict_params(args: argparse.Namespace):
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


def _ref_chunks(refs: list, jobs: int) -> list[list]:
    """Refs in order, in chunks of about len/(4 jobs) (at least 1): enough chunks to balance the
    workers, each a few episodes (a container's episodes stay together where they fall)."""
    size = max(1, len(refs) // (4 * jobs))
    return [refs[i:i + size] for i in range(0, len(refs), size)]


def cmd_score(args: argparse.Namespace) -> int:
    from functools import partial

    from vista_core.formats.refs import list_refs
    from vista_core.ingest import score_refs
    from vista_core.replay.engine import ReplayParams
    from vista_core.replay.ik import IKParams

    source = Path(args.source)
    _check_source(source, args.format)
    options = _read_options(args)
    params = _parse_weights(args.weights)
    embs = [_load_robot(n) for n in args.embodiment.split(",") if n]
    if not embs:
        raise UsageError("--embodiment needs at least one robot")
    for e in embs:
        if args.home not in e.home_names:
            raise UsageError(f"{e.name} has no home '{args.home}' (known: {', '.join(e.home_names)})")
    replay = ReplayParams(control_hz=args.control_hz, home=args.home, ik=IKParams(collision_avoidance=not args.no_collision_avoidance))
    vp = _verdict_params(args)
    refs = list_refs(source, args.format, options)
    folders = [str(e.root) for e in embs]
    jobs = max(1, min(args.jobs or os.cpu_count() or 1, len(refs)))
    chunks = _ref_chunks(refs, jobs)
    work = partial(score_refs, robot_folders=folders, replay=replay, score_params=params, verdict_params=vp, options=options,
                   diagnostics_dir=args.diagnostics)
    results: list[list[dict]] = [[] for _ in chunks]
    if jobs == 1:
        for i in _progress(range(len(chunks)), total=len(chunks), desc="score", unit="batch"):
            results[i] = work(chunks[i])
    else:  # worker processes, forked from this one (models and imports already loaded)
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor, as_completed

        with ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("fork")) as pool:
            futures = {pool.submit(work, c): i for i, c in enumerate(chunks)}
            for f in _progress(as_completed(futures), total=len(futures), desc=f"score ({jobs} jobs)", unit="batch"):
                results[futures[f]] = f.result()
    rows = [r for part in results for r in part]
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


def cmd_placement(args: argparse.Namespace) -> int:
    """One placement for a whole set of episodes: the one passing the most at ``--threshold``."""
    from vista_core.episode import Episode
    from vista_core.formats import read_source
    from vista_core.precheck import precheck
    from vista_core.replay.engine import ReplayParams
    from vista_core.replay.placement import PlacementParams, dataset_placement

    source = Path(args.source)
    _check_source(source, args.format)
    emb = _load_robot(args.embodiment)
    if args.home not in emb.home_names:
        raise UsageError(f"{emb.name} has no home '{args.home}' (known: {', '.join(emb.home_names)})")
    episodes = [item for item in read_source(source, args.format, _read_options(args))
                if isinstance(item, Episode) and precheck(item).passed]
    if not episodes:
        raise UsageError(f"no episode under {clean(source)} passes the pre-check")
    try:
        pp = PlacementParams(box_m=args.box, yaw_deg=args.yaw)
    except ValueError as exc:
        raise UsageError(str(exc).splitlines()[-1]) from None
    bar = _progress(range(len(episodes)), total=len(episodes), desc="replay at home and placed")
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

    _check_source(src, args.format)
    emb = _load_robot(args.embodiment) if args.embodiment else None
    if emb is not None and args.home not in emb.home_names:
        raise UsageError(f"{emb.name} has no home '{args.home}' (known: {', '.join(emb.home_names)})")
    weights = _parse_weights(args.weights)
    found, item, others = None, None, 0
    for it in read_source(src, args.format, _read_options(args)):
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
    from vista_core.catalog.query import using
    from vista_core.catalog.select import latest_score_version
    from vista_core.episode import Episode
    from vista_core.formats.refs import EpisodeRef, load_refs
    from vista_core.ingest import options_from_json
    from vista_core.precheck import precheck
    from vista_core.replay.alignment import Placement
    from vista_core.replay.engine import ReplayParams, score_episode

    cat = _open_catalog(str(cat_dir))
    weights = _parse_weights(args.weights)
    sv = latest_score_version(cat)
    if sv is None:
        raise UsageError(f"{clean(cat_dir)} has no scores yet")
    where = "AND s.embodiment = ?" if args.embodiment else ""
    rows = using(cat, lambda con: con.execute(f"""
        SELECT s.episode_id, s.embodiment, s."S", e.source, e.format, e.read_options, s.placement_offset_m, s.placement_yaw_deg
        FROM scores s JOIN (SELECT DISTINCT ON (content_hash) * FROM episodes) e USING (content_hash)
        WHERE s.score_version = ? AND s."S" IS NOT NULL {where} ORDER BY s."S", s.episode_id, s.embodiment LIMIT ?""",
        [sv, *([args.embodiment] if args.embodiment else []), args.worst]).fetchall())
    if not rows:
        raise UsageError(f"no scored replays in {clean(cat_dir)}" + (f" on {clean(args.embodiment)}" if args.embodiment else ""))
    recs, names = [], []
    for k, (eid, emb_name, S, source, fmt, opts, off, yaw) in enumerate(_progress(rows, total=len(rows), desc="replay"), 1):
        emb = _load_robot(emb_name)
        (_, item), = list(load_refs([EpisodeRef(source, fmt, eid)], options_from_json(opts)))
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
    print(plot_replay(src, Path(args.out), _parse_weights(args.weights)))
    return 0


def _scoring(args: argparse.Namespace):
    return _parse_weights(getattr(args, "weights", None))


def cmd_ingest(args: argparse.Namespace) -> int:
    _check_source(args.source, args.format)
    embs = [e for e in args.embodiment.split(",") if e]
    for e in embs:
        _load_robot(e)  # fail fast on an unknown robot, before Prefect and Ray start
    opts = _read_options(args)
    scoring = _scoring(args)
    _open_catalog(args.catalog, create=True)
    from flows.ingest import IngestParameters, run_ingest
    from vista_core.catalog.store import CatalogLocked

    vp = _verdict_params(args)
    if args.diagnostics and args.catalog.startswith("s3://"):
        raise UsageError("--diagnostics writes local files beside the catalog: use a local catalog folder with it")
    params = IngestParameters(source=_uri(args.source), catalog=_uri(args.catalog), embodiments=embs,
                              format=args.format, fps=opts.fps, state_layout=opts.state_layout, scoring=scoring,
                              runner=args.runner, batch_size=args.batch_size, ray_address=args.ray_address,
                              ray_num_cpus=args.ray_num_cpus, warm_workers_min=args.warm_workers,
                              diagnostics=args.diagnostics, lock_wait_s=args.wait_lock, verdict=vp)
    try:
        stats = run_ingest(params)
    except CatalogLocked as exc:
        raise UsageError(f"{exc}; try again later or pass --wait-lock SECONDS") from None
    why = ", ".join(f"{code} {n}" for code, n in stats.get("precheck_failed_by_reason", {}).items())
    warm = stats.get("warm_workers") or {}
    on = f" on {warm['actors']} warm Ray workers ({warm['reused']} kept from an earlier run)" if warm.get("actors") else ""
    print(dumps(stats) if args.json else
          f"catalog {stats['catalog']}: {stats['listed']} episodes listed, {stats['precheck_failed']} failed the pre-check"
          f"{f' ({why}; `vista precheck` says where)' if why else ''}, "
          f"{stats['replays']} replays run{on}, {stats['skipped_already_scored']} already scored")
    return 0


def cmd_warm_start(args: argparse.Namespace) -> int:
    from vista_cli import warm

    info = warm.start(args.idle_minutes)
    if args.json:
        print(dumps(info))
    else:
        state = "already running" if info["already_running"] else "ready"
        print(f"warm scorer {state}: pid {info['pid']}; `vista score` and `vista precheck` now run in it "
              f"(VISTA_WARM=0 bypasses it, `vista warm stop` ends it; it ends itself after {info['idle_s'] / 60:g} idle minutes)")
    return 0


def cmd_warm_status(args: argparse.Namespace) -> int:
    from vista_cli import warm

    infos = warm.status()
    if args.json:
        print(dumps(infos))
        return 0
    if not infos:
        print("no warm scorer runs (`vista warm start` starts one)")
    for i in infos:
        print(f"pid {i['pid']}: {i['served']} requests served, {i['running']} running, "
              + ("runs this code" if i["current"] else "runs other code (an older checkout): not used; `vista warm stop`"))
    return 0


def cmd_warm_stop(args: argparse.Namespace) -> int:
    from vista_cli import warm

    n = warm.stop_all()
    print(f"stopped {n} warm scorer{'s' if n != 1 else ''}")
    return 0


def cmd_rescore(args: argparse.Namespace) -> int:
    _open_catalog(args.catalog)
    from flows.rescore import RescoreParameters, run_rescore

    stats = run_rescore(RescoreParameters(catalog=_uri(args.catalog), scoring=_scoring(args)))
    print(dumps(stats) if args.json else f"re-scored {stats['rescored']} rows as score version {stats['score_version']} (no replay)")
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    _open_catalog(args.catalog)
    if Path(args.out).exists():
        raise UsageError(f"{args.out} exists; export into a new folder")
    from flows.export import ExportParameters, run_export
    from vista_core.catalog.select import SelectionPolicy

    try:
        policy = SelectionPolicy(policy=args.policy, threshold=args.threshold, embodiment=args.embodiment,
                                 score_version=args.score_version, score="S_retimed" if args.retime and args.score == "S" else args.score)
    except ValueError as exc:
        raise UsageError(str(exc).splitlines()[-1]) from None
    stats = run_export(ExportParameters(catalog=_uri(args.catalog), out=str(Path(args.out).resolve()),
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


def cmd_serve(args: argparse.Namespace) -> int:
    import os

    if not os.environ.get("PREFECT_API_URL"):
        raise UsageError("set PREFECT_API_URL to a Prefect server (e.g. `prefect server start`, then http://127.0.0.1:4200/api)")
    from deployments.serve import serve_all

    serve_all(str(Path(args.source).resolve()), str(Path(args.catalog).resolve()),
              [e for e in args.embodiment.split(",") if e], None if args.no_schedule else args.cron)
    return 0


def cmd_server_start(args: argparse.Namespace) -> int:
    """``prefect server start`` whose UI calls its own API (PREFECT_UI_API_URL set to the same port)."""
    import socket

    ui_host = "127.0.0.1" if args.host in ("0.0.0.0", "::") else args.host  # where this machine reaches it
    with socket.socket() as probe:
        if probe.connect_ex((ui_host, args.port)) == 0:
            raise UsageError(f"port {args.port} is in use (a Prefect server already running? then export "
                             f"PREFECT_API_URL=http://127.0.0.1:{args.port}/api); or pick another with --port")
    api = args.ui_api_url or f"http://{ui_host}:{args.port}/api"
    env = {**os.environ, "PREFECT_UI_API_URL": api, "PREFECT_SERVER_ANALYTICS_ENABLED": "false", "DO_NOT_TRACK": "1"}
    print(f"Prefect UI  http://{ui_host}:{args.port}   (its API: {api})\n"
          f"In another terminal:  export PREFECT_API_URL={api}\n"
          f"then `vista serve --source DIR --catalog DIR` registers the deployments, and vista ingest/rescore/export/"
          f"train report their runs here.", file=sys.stderr)
    prefect = str(Path(sys.executable).with_name("prefect"))
    os.execve(prefect, [prefect, "server", "start", "--host", args.host, "--port", str(args.port)], env)
    return 0  # not reached


def _check_prefect_api() -> None:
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


def _open_catalog(path: str, create: bool = False):
    from vista_core.catalog.store import Catalog, CatalogError
    from vista_core.objectstore import ObjectStoreError

    p = Path(path)
    if p.exists() and not p.is_dir():
        raise UsageError(f"{clean(path)} is a file, not a catalog folder")
    try:
        return Catalog(path, create=create)
    except (CatalogError, ObjectStoreError, OSError) as exc:
        raise UsageError(clean(exc)) from None


def cmd_catalog_summary(args: argparse.Namespace) -> int:
    from vista_core.catalog.query import summary

    s = summary(_open_catalog(args.catalog))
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
    from vista_core.catalog.query import QueryRefused, query

    cat = _open_catalog(args.catalog)
    try:
        table = query(cat, args.sql)
    except QueryRefused as exc:
        raise UsageError(f"query refused: {exc}") from None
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
    return 0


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


def cmd_train(args: argparse.Namespace) -> int:
    from flows.train import FLOWS
    from vista_core.learn.config import load_config

    if args.config and not Path(args.config).is_file():
        raise UsageError(f"no such config file: {args.config}")
    try:
        cfg = load_config(args.config, args.stage, args.set)  # fail here, with a readable message, not inside the flow
    except ValueError as exc:
        raise UsageError(str(exc).splitlines()[-1] if "validation error" in str(exc) else str(exc)) from None
    import json as _json

    # what will run, every default included (the checkpoint stores the same as train_config)
    print(f"effective config: {_json.dumps(cfg.model_dump(mode='json'), sort_keys=True)}", file=sys.stderr)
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


def cmd_deploy(args: argparse.Namespace) -> int:
    if getattr(args, "config", None) and not Path(args.config).is_file():
        raise UsageError(f"no such deployment config: {args.config}")
    if getattr(args, "config", None):  # a config that does not validate, or a user without a key: one line
        from pydantic import ValidationError

        from vista_core.deploy.config import load_deploy_config

        try:
            cfg = load_deploy_config(args.config)
            if args.deploy_cmd in ("up", "status"):
                cfg.credentials(cfg.security.host_user)
            elif args.deploy_cmd == "satellite":
                cfg.credentials(cfg.satellite_user(cfg.satellite(args.id)))
            elif args.deploy_cmd == "robot-sim":
                cfg.credentials(cfg.robot_user(cfg.robot(args.id)))
        except ValidationError as exc:
            raise UsageError(f"{args.config}: {str(exc).splitlines()[0]}: {exc.errors()[0].get('msg')}") from None
        except (ValueError, KeyError, OSError) as exc:
            raise UsageError(f"{args.config}: {exc.args[0] if exc.args else exc}") from None
    return _deploy(args)


def _deploy(args: argparse.Namespace) -> int:
    from vista_cli import deploy

    if args.deploy_cmd == "certs":
        from vista_core.deploy.tls import make_certificates

        paths = make_certificates(args.out, args.name or [])
        print(f"CA {paths['ca']} (every node), router certificate {paths['cert']} and key {paths['key']} (the host only, 0600)")
        print(f"use tls/HOST:PORT endpoints and `tls: {{ca: {paths['ca']}, cert: {paths['cert']}, key: {paths['key']}}}`")
        return 0

    if args.deploy_cmd == "keys":
        from vista_core.deploy.config import generate_keys, load_deploy_config

        files = generate_keys(load_deploy_config(args.config), args.out, overwrite=args.force)
        print(f"{len(files)} keys in {args.out} (mode 0600; existing ones kept{'' if not args.force else ' -- replaced: --force'}):")
        for user, path in files.items():
            print(f"  {user:<16} {path}")
        print(f"set `security: {{keys_dir: {Path(args.out).resolve()}}}` in the config; give each node only its own key "
              "(the host needs all of them)")
        return 0
    if args.deploy_cmd == "up":
        deploy.exit_service(deploy.run_host(args.config, verbose=not args.quiet))
    if args.deploy_cmd == "satellite":
        deploy.exit_service(deploy.run_satellite(args.config, args.id, verbose=not args.quiet))
    if args.deploy_cmd == "robot-sim":
        deploy.exit_service(deploy.run_robot_sim(args.config, args.id, verbose=not args.quiet))
    if args.deploy_cmd == "status":
        try:
            if args.watch:
                return deploy.watch_status(args.config, interval=args.interval, timeout=args.timeout)
            st = deploy.fetch_status(args.config, timeout=args.timeout)
        except TimeoutError as exc:
            raise UsageError(str(exc)) from None
        if args.json:
            print(dumps(st, indent=None))
            return 0
        print(deploy.status_table(st))
        return 0
    if args.deploy_cmd == "demo":
        out = deploy.run_demo(args.seconds, args.config)
        if args.json:
            print(dumps(out, indent=None))
            return 0
        print(f"ran {out['seconds']:.1f} s with {len(out['robots'])} robots and {len(out['satellites'])} satellites (logs: {out['logs']})")
        for rid, r in out["robots"].items():
            print(f"  {rid:<10} {r['embodiment']:<6} {r['control_hz']:6.1f} Hz  sent {r['commands_sent']:>5}  rejected "
                  f"{r['commands_rejected']:>3}  late {r['commands_late']:>3}  stale dropped {r['stale_dropped']}  model {r['model_version']}")
        return 0
    raise UsageError(f"unknown deploy command {args.deploy_cmd}")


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


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors: ``vista CMD: error: ...`` (and where to find help), and
    "did you mean" for a mistyped command or choice."""

    def error(self, message: str):  # type: ignore[override]
        import difflib
        import re

        m = re.search(r"invalid choice: '([^']*)' \(choose from (.*)\)", message)
        if m:
            choices = re.findall(r"'([^']*)'", m.group(2))
            close = difflib.get_close_matches(m.group(1), choices, n=1, cutoff=0.6)
            hint = f"; did you mean '{close[0]}'?" if close else f" (one of: {', '.join(choices)})"
            message = f"{message[:m.start()]}invalid choice '{m.group(1)}'{hint}"
        m = re.match(r"the following arguments are required: (.*)", message)
        if m:  # an argument given as an option (``--catalog C`` where the catalog is the first argument)
            given = {_option_dest(a) for a in self.argv}
            for name in (n.strip() for n in m.group(1).split(",")):
                if name in given and not name.startswith("-"):
                    message += f"; {_as_argument(self, name)}"
                    break
                spellings = name.split("/")  # argparse names an option by all its strings: -e/--embodiment
                typo = [(a, c) for a in self.argv if (c := _closest_option(self, a)) in spellings]
                if typo:  # ``--embodment rm75``: the required option was given, misspelt
                    message = f"unrecognized option '{typo[0][0].split('=', 1)[0]}'; did you mean '{typo[0][1]}'?"
                    break
        self.exit(2, f"{self.prog}: error: {message} (see `{self.prog} --help`)\n")

    #: the command line being parsed (for hints)
    argv: Sequence[str] = ()


def _option_dest(arg: str) -> str | None:
    """The name an argument would have as an option (``--catalog=C`` -> ``catalog``), else None."""
    return arg[2:].split("=", 1)[0].replace("-", "_") if arg.startswith("--") else None


def _closest_option(parser: argparse.ArgumentParser, arg: str) -> str | None:
    """The option of ``parser`` that ``arg`` (an option it does not take: ``--embodment``) most
    likely misspells, else None."""
    import difflib

    if not arg.startswith("--"):
        return None
    opt = arg.split("=", 1)[0]
    known = [o for a in parser._actions for o in a.option_strings if o.startswith("--")]
    if opt in known:
        return None
    close = difflib.get_close_matches(opt, known, n=1, cutoff=0.75)
    return close[0] if close else None


def _as_argument(parser: argparse.ArgumentParser, name: str) -> str:
    return f"{name.upper()} is an argument of `{parser.prog}`, not an option: `{parser.prog} {name.upper()} ...`"


WEIGHTS_HELP = ("w1,w2,w3, the exponents of S = 100 (s_tc/100)^w1 (s_sr/100)^w2 (s_ef/100)^w3: w1 continuity, "
                "w2 self-collision risk, w3 execution fidelity; >= 0, summing to 3 (default 1,1,1)")
#: help for options that have the same meaning wherever they appear
COMMON_HELP = {
    "--json": "print standard JSON (null, never NaN) instead of text",
    "--quiet": "log warnings only",
    "--format": "force a reader instead of auto-detection (see `vista formats`)",
    "--fps": "sample rate (Hz) for files that store no timestamps",
    "--state-layout": "LeRobot observation.state layout: quat16, quat8, rotvec14, rotvec7 (default: from names, else width)",
    "--weights": WEIGHTS_HELP,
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


def _fill_help(parser: argparse.ArgumentParser) -> None:
    """Every option gets its help text (the common ones from :data:`COMMON_HELP`); every command
    knows its own parser (``_parser``: an unknown option is reported by the command it was given to)."""
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            for sp in a.choices.values():
                sp.set_defaults(_parser=sp)
                _fill_help(sp)
        elif a.option_strings and not a.help:
            a.help = COMMON_HELP.get(a.option_strings[-1])


@functools.cache
def build_parser() -> argparse.ArgumentParser:
    """The command line (built once per process: a warm scorer builds it before it forks)."""
    p = _Parser(prog="vista", description="VISTA pipeline: validate UMI demonstrations and build VLA training data.")
    sub = p.add_subparsers(dest="command", required=True)

    pc = sub.add_parser("precheck", help="completeness pre-check of raw episodes (file or folder)")
    pc.add_argument("source", help="episode file or folder (searched recursively)")
    pc.add_argument("--format", help="force a reader instead of auto-detection (see `vista formats`)")
    pc.add_argument("--fps", type=number(positive=True), help="sample rate (Hz) for files that store no timestamps")
    pc.add_argument("--state-layout", help="LeRobot observation.state layout: quat16, quat8, rotvec14, rotvec7 (default: from names, else width)")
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
    sy.set_defaults(func=cmd_synth)

    sc = sub.add_parser("score", help="pre-check, then replay and score every episode on each embodiment")
    sc.add_argument("source")
    sc.add_argument("--embodiment", required=True, help="robot names or folders, comma-separated")
    sc.add_argument("--format")
    sc.add_argument("--fps", type=number(positive=True), help="sample rate (Hz) for files that store no timestamps")
    sc.add_argument("--state-layout", help="LeRobot observation.state layout (see `vista precheck --help`)")
    sc.add_argument("--weights", help=WEIGHTS_HELP)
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

    pl = sub.add_parser("placement", help="one placement of the demonstrations for a whole dataset (a fixed robot-and-table layout)")
    pl.add_argument("source")
    pl.add_argument("--embodiment", required=True, help="the robot")
    pl.add_argument("--threshold", type=number(minimum=0, maximum=100), default=80.0, help="S an episode must reach to pass")
    pl.add_argument("--box", type=number(minimum=0, maximum=1), default=0.25, help="search the start within +-BOX m of home")
    pl.add_argument("--yaw", type=number(minimum=0, maximum=180), default=60.0, help="search yaw within +-YAW deg")
    pl.add_argument("--home", default="default")
    pl.add_argument("--format")
    pl.add_argument("--fps", type=number(positive=True))
    pl.add_argument("--state-layout")
    pl.add_argument("--save", help="write the placement as JSON (for vista ingest --placement-file)")
    pl.add_argument("--json", action="store_true")
    pl.set_defaults(func=cmd_placement)

    vw = sub.add_parser("view", help="look at an episode, its replay on a robot, or a catalog's worst replays (rerun viewer)")
    vw.add_argument("source", help="an episode file or folder, or a catalog folder (with --worst)")
    vw.add_argument("--embodiment", default=None, help="replay the episode on this robot and show the replay (catalog: "
                                                       "only this robot's replays)")
    vw.add_argument("--out", default=None, help="write FILE.rrd (a folder for several replays) instead of opening the "
                                                "viewer; open it later with `rerun FILE.rrd`")
    vw.add_argument("--worst", type=number(int, minimum=1), default=3, help="catalog: how many of the lowest-S replays to show")
    vw.add_argument("--episode", default=None, help="which episode of a folder or container (default: the first)")
    vw.add_argument("--format", default=None, help="force a reader (see `vista formats`)")
    vw.add_argument("--fps", type=float, default=None, help="sample rate (Hz) for files that store no timestamps")
    vw.add_argument("--state-layout", default=None, help="LeRobot observation.state layout (default: from names, else width)")
    vw.add_argument("--home", default="default", help="which home of the robot the demonstration is placed at")
    vw.add_argument("--weights", default=None, help="w1,w2,w3 for S = 100 (s_tc/100)^w1 (s_sr/100)^w2 (s_ef/100)^w3 "
                                                    "(continuity, self-collision, fidelity; sum 3)")
    vw.set_defaults(func=cmd_view)

    pr = sub.add_parser("plot-replay", help="plot a replay's diagnostics: desired vs reached, errors, scores")
    pr.add_argument("diagnostics", help="a Parquet file written by `vista score --diagnostics`")
    pr.add_argument("--out", required=True)
    pr.add_argument("--weights")
    pr.set_defaults(func=cmd_plot_replay)

    ig = sub.add_parser("ingest", help="run the ingest_and_validate flow (Prefect; Ray beyond 8 episodes) into a catalog")
    ig.add_argument("source")
    ig.add_argument("--catalog", required=True)
    ig.add_argument("--embodiment", default="rm75,acone,r1pro")
    ig.add_argument("--format")
    ig.add_argument("--fps", type=number(positive=True), help="sample rate (Hz) for files that store no timestamps")
    ig.add_argument("--state-layout", help="LeRobot observation.state layout (see `vista precheck --help`)")
    ig.add_argument("--weights")
    ig.add_argument("--batch-size", type=number(int, minimum=1), default=None,
                    help="episodes per Ray task (default: large tasks first, about 4 per worker CPU and at most 200 "
                         "each, then ever smaller ones so the workers finish together)")
    ig.add_argument("--runner", choices=("auto", "ray", "local"), default="auto")
    ig.add_argument("--ray-address", default="", help="Ray cluster address (default: a local Ray)")
    ig.add_argument("--ray-num-cpus", type=number(int, minimum=1))
    ig.add_argument("--warm-workers", type=number(float, minimum=0, maximum=1440), default=5.0, metavar="MIN",
                    help=("with --ray-address: the workers stay on the cluster, imports done and robots loaded, for the "
                          "next run, until MIN minutes pass without a task (default 5; 0: fresh workers every run)"))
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

    sv = sub.add_parser("serve", help="serve every flow as a Prefect deployment (nightly ingest; UI-triggered re-runs)")
    sv.add_argument("--source", required=True, help="the raw-episode folder the nightly ingest reads")
    sv.add_argument("--catalog", required=True)
    sv.add_argument("--embodiment", default="rm75,acone,r1pro")
    sv.add_argument("--cron", default="0 2 * * *")
    sv.add_argument("--no-schedule", action="store_true")
    sv.set_defaults(func=cmd_serve, starts_services=True)

    srv = sub.add_parser("server", help="a Prefect server whose UI talks to its own API")
    srvsub = srv.add_subparsers(dest="server_command", required=True)
    sst = srvsub.add_parser("start", help="run `prefect server start` with PREFECT_UI_API_URL set to the same port")
    sst.add_argument("--host", default="127.0.0.1", help="address to listen on (0.0.0.0: every interface)")
    sst.add_argument("--port", type=int, default=4200, help="port of the UI and its API (default 4200)")
    sst.add_argument("--ui-api-url", default=None, help="the API URL the UI calls, when browsers reach this machine by "
                                                        "another name (default http://HOST:PORT/api)")
    sst.set_defaults(func=cmd_server_start)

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
    cq.set_defaults(func=cmd_catalog_query)

    wm = sub.add_parser("warm", help="a resident scorer: `vista score` and `vista precheck` start without the ~1.4 s of imports")
    wsub = wm.add_subparsers(dest="warm_command", required=True)
    ws = wsub.add_parser("start", help="start it in the background (or find it running)")
    ws.add_argument("--idle-minutes", type=number(positive=True), default=30.0, help="it ends after this long without a request")
    ws.add_argument("--json", action="store_true")
    ws.set_defaults(func=cmd_warm_start)
    wst = wsub.add_parser("status", help="the warm scorers of this user: pid, requests served, whether they run this code")
    wst.add_argument("--json", action="store_true")
    wst.set_defaults(func=cmd_warm_status)
    wsp = wsub.add_parser("stop", help="stop every warm scorer of this user")
    wsp.set_defaults(func=cmd_warm_stop)

    rb = sub.add_parser("robots", help="the target robots (embodiments)")
    rsub = rb.add_subparsers(dest="robots_command", required=True)
    rl = rsub.add_parser("list", help="the robots on the search path")
    rl.add_argument("--json", action="store_true")
    rl.set_defaults(func=cmd_robots_list)
    rs = rsub.add_parser("show", help="arms, joints, limits, home TCP poses and the room to move around them, collision pairs")
    rs.add_argument("robot", help="a robot name or a robot folder")
    rs.add_argument("--home", default="default", help="which home ('paper': the authors' published one)")
    rs.add_argument("--room-step", type=number(minimum=0.001, maximum=0.05), default=0.005,
                    help="step (m) of the room sweep (up to 0.30 m per direction; 0.001 is the tests' resolution)")
    rs.add_argument("--json", action="store_true")
    rs.set_defaults(func=cmd_robots_show)
    rr = rsub.add_parser("render", help="render the whole robot from the front at three-quarters to a PNG (offscreen)")
    rr.add_argument("robot", help="a robot name (`vista robots list`) or folder")
    rr.add_argument("--out", required=True, help="the PNG to write")
    rr.add_argument("--pose", default="home", help="home, random, another home's name, or comma-separated arm joint "
                                                   "angles in rad (`vista robots show` order)")
    rr.add_argument("--seed", type=int, default=0, help="random seed for --pose random")
    rr.add_argument("--width", type=number(int, minimum=16, maximum=8192), default=960, help="image width (pixels)")
    rr.add_argument("--height", type=number(int, minimum=16, maximum=8192), default=720, help="image height (pixels)")
    rr.set_defaults(func=cmd_robots_render)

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

    dp = sub.add_parser("deploy", help="the deployment service over Zenoh: host, satellites, simulated robots")
    dsub = dp.add_subparsers(dest="deploy_cmd", required=True)
    du = dsub.add_parser("up", help="run the host: router, orchestration, ensembling and routing")
    du.add_argument("config")
    ds = dsub.add_parser("satellite", help="run a compute node (idle until the host configures it)")
    dr = dsub.add_parser("robot-sim", help="run a MuJoCo simulated robot from the config's robots")
    for x in (ds, dr):
        x.add_argument("--config", required=True)
        x.add_argument("--id", required=True)
    dk = dsub.add_parser("keys", help="generate a random key per user of a fleet (host, each robot, each satellite)")
    dk.add_argument("config")
    dk.add_argument("--out", required=True, help="folder for the <user>.key files (mode 0600)")
    dk.add_argument("--force", action="store_true", help="replace existing keys")
    dc = dsub.add_parser("certs", help="make a local CA and the router's TLS certificate (for tls/ endpoints)")
    dc.add_argument("--out", required=True, help="folder for ca.pem, router.pem, router.key")
    dc.add_argument("--name", action="append", help="a host name or address the router is reached at (repeatable)")
    dst = dsub.add_parser("status", help="the host's per-robot and per-satellite statistics")
    dst.add_argument("--config", required=True)
    dst.add_argument("--timeout", type=number(positive=True), default=3.0, help="seconds to wait for the host")
    dst.add_argument("--json", action="store_true")
    dst.add_argument("--watch", action="store_true", help="refresh the table until Ctrl-C")
    dst.add_argument("--interval", type=number(positive=True), default=1.0, help="seconds between refreshes (--watch)")
    dd = dsub.add_parser("demo", help="3 simulated robots + 2 satellites + the host on loopback, for N seconds")
    dd.add_argument("--seconds", type=number(positive=True), default=10.0)
    dd.add_argument("--config", help="deployment config (default examples/deploy/demo.yaml)")
    dd.add_argument("--json", action="store_true")
    for x in (du, ds, dr, dst, dd, dk, dc):
        x.add_argument("--quiet", action="store_true")
        x.set_defaults(func=cmd_deploy)

    de = sub.add_parser("demo", help="the main job on the embedded defaults: sample episodes -> ingest_and_validate -> catalog + report")
    de.add_argument("--out", default="vista-out/demo", help="working folder")
    de.add_argument("--seed", type=int, default=0)
    de.set_defaults(func=cmd_demo, starts_services=True)
    _fill_help(p)
    return p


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


def _unknown_arguments(parser: argparse.ArgumentParser, extra: list[str]) -> str:
    """The message for arguments ``parser`` (a command's own) does not take, with a hint where a
    careless user might have reached for another command's spelling (``--catalog`` where the
    catalog is the command's first argument)."""
    msg = f"unrecognized arguments: {' '.join(extra)}"
    positionals = {a.dest for a in parser._actions if not a.option_strings}
    for opt in extra:
        name = _option_dest(opt)
        if name in positionals:
            msg += f"; {_as_argument(parser, name)}"
            break
        close = _closest_option(parser, opt)
        if close:
            msg += f"; did you mean '{close}' (for '{opt.split('=', 1)[0]}')?"
            break
    return msg


#: set by :func:`main` for the short-lived scoring commands: :func:`cli` may then end the process
#: without the interpreter's teardown
_fast_exit = False


def cli() -> None:
    """The ``vista`` console script: :func:`main` on the command line, then its exit status.

    After ``vista score`` and ``vista precheck`` (``warm.WARM_COMMANDS``) the process ends without
    the interpreter's teardown -- freeing every module of NumPy, MuJoCo and zarr one by one, ~25 ms
    of a run whose answer is already printed -- once its output streams are flushed and the exit
    handlers have run (logging's, multiprocessing's, temporary files'), as mypy's fast exit does.
    Every other command exits normally."""
    code = main()
    if not _fast_exit:
        sys.exit(code)
    import atexit
    import warnings

    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (BrokenPipeError, OSError, ValueError):  # a closed pipe (`| head`): nothing more to say
            pass
    with warnings.catch_warnings():  # numcodecs registers a deprecated function as its exit handler
        warnings.simplefilter("ignore")
        atexit._run_exitfuncs()
    os._exit(code)


def main(argv: Sequence[str] | None = None) -> int:
    global _fast_exit
    from vista_cli import warm

    argv = list(sys.argv[1:] if argv is None else argv)
    served = warm.try_serve(argv)  # a running warm scorer for this code takes `score` and `precheck`
    if served is not None:
        return served
    parser = build_parser()
    _Parser.argv = argv
    args, extra = parser.parse_known_args(argv)
    if extra:
        own = getattr(args, "_parser", parser)
        own.error(_unknown_arguments(own, extra))
    if args.command in warm.WARM_COMMANDS:  # the short-lived scoring commands; not the servers
        from vista_cli import entry_point_scan

        entry_point_scan.install()  # MuJoCo, numcodecs and fsspec each scan them at import
        _fast_exit = True
    if args.func is not cmd_robots_render and "MUJOCO_GL" not in os.environ:
        # no OpenGL context needed: skip loading MuJoCo's windowing backend (a user's MUJOCO_GL wins)
        os.environ.update(MUJOCO_GL="disable", VISTA_MUJOCO_GL_DEFAULTED="1")
    if getattr(args, "starts_services", False):  # Prefect's API server, a local Ray: none may outlive us
        from vista_cli import reaper

        reaper.install()
        # Prefect's temporary API server can take longer than its default 20 s on a loaded machine
        os.environ.setdefault("PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS", "120")
        quiet_services()
    try:
        if getattr(args, "starts_services", False):
            _check_prefect_api()
        return int(args.func(args) or 0)
    except (UsageError, warm.WarmError) as exc:  # a warm scorer's folder or start: as a usage error, one line
        print(f"vista: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        return 0


if __name__ == "__main__":
    cli()
