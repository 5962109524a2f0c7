"""`vista server start` and `vista serve`: a Prefect server, and every flow served as a deployment."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from vista_cli.common import UsageError, run_supervised


def cmd_serve(args: argparse.Namespace) -> int:
    if not os.environ.get("PREFECT_API_URL"):
        raise UsageError("set PREFECT_API_URL to a Prefect server (e.g. `prefect server start`, then http://127.0.0.1:4200/api)")
    # in a supervised child: SIGTERM / Ctrl-C end it within 5 s, whatever state the Prefect server is in
    # (Prefect's runner takes SIGTERM for a graceful shutdown that waits on the server)
    return run_supervised("serve", "deployments.serve:serve_all", str(Path(args.source).resolve()),
                          str(Path(args.catalog).resolve()), [e for e in args.embodiment.split(",") if e], None if args.no_schedule else args.cron)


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


def register(sub: argparse._SubParsersAction) -> None:
    """This module's commands on the `vista` command line."""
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
