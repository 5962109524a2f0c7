"""The ``vista`` command: parses arguments and calls the library or a flow, nothing else. The
commands live in :mod:`vista_cli.commands`, one module per command group.

Exit codes: 0 when the command ran (episodes may still fail their pre-check), 2 for usage errors
(one line on stderr), 1 for unexpected internal errors.
"""

from __future__ import annotations

import os
import sys
from typing import Sequence

from vista_cli.common import UsageError, check_prefect_api, quiet_services
from vista_cli.parser import _Parser, _unknown_arguments, build_parser

__all__ = ["build_parser", "cli", "main"]


def cli() -> None:
    """The ``vista`` console script: :func:`main` on the command line, then its exit status."""
    sys.exit(main())


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    _Parser.argv = argv
    args, extra = parser.parse_known_args(argv)
    if extra:
        own = getattr(args, "_parser", parser)
        own.error(_unknown_arguments(own, extra))
    if not getattr(args, "renders", False) and "MUJOCO_GL" not in os.environ:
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
            check_prefect_api()
        return int(args.func(args) or 0)
    except UsageError as exc:  # a user's mistake: one line
        print(f"vista: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        return 0


if __name__ == "__main__":
    cli()
