"""`vista deploy up|satellite|robot-sim|keys|certs|status|demo`: the deployment service over Zenoh."""

from __future__ import annotations

import argparse
from pathlib import Path

from vista_cli.common import UsageError, number
from vista_cli.output import dumps


def cmd_deploy(args: argparse.Namespace) -> int:
    if getattr(args, "config", None) and not Path(args.config).is_file():
        raise UsageError(f"no such deployment config: {args.config}")
    if getattr(args, "config", None):  # a config that does not validate, or a user without a key: one line
        from pydantic import ValidationError

        from vista_core.deploy.config import load_deploy_config

        try:
            cfg = load_deploy_config(args.config)
            if args.deploy_cmd == "up":
                cfg.security_model()  # every user's secret, each file checked
                if cfg.tls is not None:
                    from vista_core.deploy.tls import check_router_tls

                    if not (cfg.tls.cert and cfg.tls.key):
                        raise ValueError("tls: the host needs tls.cert and tls.key (vista deploy certs --out DIR makes them)")
                    check_router_tls(cfg.tls.cert, cfg.tls.key, cfg.tls.ca)
                cfg.runtime_dir()
            elif args.deploy_cmd == "status":
                cfg.credentials(args.user or cfg.status_user())
            elif args.deploy_cmd == "satellite":
                cfg.credentials(cfg.satellite_user(cfg.satellite(args.id)))
            elif args.deploy_cmd == "robot-sim":
                cfg.credentials(cfg.robot_user(cfg.robot(args.id)))
            if cfg.tls is not None and args.deploy_cmd in ("up", "status", "satellite", "robot-sim") \
                    and not Path(cfg.tls.ca).is_file():
                raise ValueError(f"tls.ca {cfg.tls.ca} does not exist")
        except ValidationError as exc:
            err = exc.errors()[0]
            where = ".".join(str(p) for p in err.get("loc", ()))
            raise UsageError(f"{args.config}: {where + ': ' if where else ''}{err.get('msg', '').removeprefix('Value error, ')}") from None
        except OSError as exc:  # a file the config names (its model, a key, a certificate): args are (errno, text)
            raise UsageError(f"{args.config}: {exc.filename}: {exc.strerror}" if exc.filename else
                             f"{args.config}: {exc.strerror or exc}") from None
        except (ValueError, KeyError) as exc:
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

        try:
            files = generate_keys(load_deploy_config(args.config), args.out, overwrite=args.force)
        except (ValueError, OSError) as exc:
            raise UsageError(str(exc)) from None
        print(f"{len(files)} keys in {args.out} (mode 0600; existing ones kept{'' if not args.force else ' -- replaced: --force'}):")
        for user, path in files.items():
            print(f"  {user:<16} {path}")
        print(f"set `security: {{keys_dir: {Path(args.out).resolve()}}}` in the config; give each node only its own key "
              "(the host needs all of them)")
        return 0
    try:
        if args.deploy_cmd == "up":
            deploy.exit_service(deploy.run_host(args.config, verbose=not args.quiet))
        if args.deploy_cmd == "satellite":
            deploy.exit_service(deploy.run_satellite(args.config, args.id, verbose=not args.quiet))
        if args.deploy_cmd == "robot-sim":
            deploy.exit_service(deploy.run_robot_sim(args.config, args.id, verbose=not args.quiet))
    except deploy.Unreachable as exc:
        raise UsageError(f"cannot connect: {exc}") from None
    if args.deploy_cmd == "status":
        try:
            if args.watch:
                return deploy.watch_status(args.config, interval=args.interval, timeout=args.timeout, user=args.user)
            st = deploy.fetch_status(args.config, timeout=args.timeout, user=args.user)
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


def register(sub: argparse._SubParsersAction) -> None:
    """This module's commands on the `vista` command line."""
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
    dst.add_argument("--timeout", type=number(positive=True), default=3.0, help="seconds to wait for the host (connecting included)")
    dst.add_argument("--user", help="the identity to ask as (default: the operator's when its key is there, else the host's)")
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
