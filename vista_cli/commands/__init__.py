"""The `vista` commands, one module per command group; each registers its own subparsers
(:func:`register`) beside the handlers they call."""

from vista_cli.commands import catalog, demo, deploy, episodes, experiment, learn, robots, server, view

#: in the order `vista --help` lists them
GROUPS = (episodes, view, catalog, server, robots, learn, experiment, deploy, demo)
