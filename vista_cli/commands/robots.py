"""`vista robots list|show|render`: the target robots."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from vista_cli.common import UsageError, check_home, load_robot, number
from vista_cli.output import dumps


def cmd_robots_list(args: argparse.Namespace) -> int:
    import robots

    rows = []
    for name in robots.available():
        e = load_robot(name)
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

    emb = load_robot(args.robot)
    check_home(emb, args.home)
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
    if os.environ.pop("VISTA_MUJOCO_GL_DEFAULTED", None):  # inherited from a vista that did not render
        os.environ.pop("MUJOCO_GL", None)
    os.environ.setdefault("MUJOCO_GL", "osmesa")  # headless CPU rendering; EGL where a GPU exists
    from vista_core.render import render_pose

    e = load_robot(args.robot)
    try:
        out = render_pose(e, Path(args.out), args.pose, width=args.width, height=args.height, seed=args.seed)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    print(out)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """This module's commands on the `vista` command line."""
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
    rr.set_defaults(func=cmd_robots_render, renders=True)  # needs an OpenGL context
