"""The `vista` argument parser: one-line errors with "did you mean", every command's parser built by its module."""

from __future__ import annotations

import argparse
import functools

from typing import Sequence

from vista_cli.common import COMMON_HELP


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


@functools.cache
def build_parser() -> argparse.ArgumentParser:
    """The command line: each command group's module registers its own subparsers."""
    from vista_cli.commands import GROUPS

    p = _Parser(prog="vista", description="VISTA pipeline: validate UMI demonstrations and build VLA training data.")
    sub = p.add_subparsers(dest="command", required=True)
    for group in GROUPS:
        group.register(sub)
    _fill_help(p)
    return p
