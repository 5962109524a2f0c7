"""The command line as a stranger meets it: every option explains itself, a typo gets a suggestion."""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

from vista_cli.main import build_parser

VISTA = str(Path(sys.executable).parent / "vista")


def test_every_option_of_every_command_has_help():
    missing = []

    def walk(parser: argparse.ArgumentParser, path: str) -> None:
        for a in parser._actions:
            if isinstance(a, argparse._SubParsersAction):
                for name, sp in a.choices.items():
                    walk(sp, f"{path} {name}")
            elif a.option_strings and not isinstance(a, argparse._HelpAction) and not a.help:
                missing.append(f"{path} {a.option_strings[-1]}")

    walk(build_parser(), "vista")
    assert not missing, missing
    ingest = build_parser()._subparsers._group_actions[0].choices["ingest"]
    weights = next(a for a in ingest._actions if "--weights" in a.option_strings)
    assert all(w in weights.help for w in ("continuity", "self-collision", "execution fidelity"))


def test_a_mistyped_command_or_choice_gets_one_line_with_a_suggestion():
    for argv, want in ((["scor", "x"], "did you mean 'score'?"), (["deploy", "stauts"], "did you mean 'status'?"),
                       (["export", "c", "--out", "o", "--policy", "pretrian"], "did you mean 'pretrain'?")):
        p = subprocess.run([VISTA, *argv], capture_output=True, text=True, timeout=60)
        assert p.returncode == 2 and want in p.stderr and len(p.stderr.strip().splitlines()) == 1, (argv, p.stderr)


def test_an_unknown_option_is_reported_by_its_command_with_a_hint_for_another_commands_spelling():
    # ingest takes --catalog; export and catalog summary take the catalog as their first argument
    for argv, prog, what, hint in (
            (["export", "--catalog", "c", "--out", "o"], "vista export", "unrecognized arguments: --catalog", "`vista export CATALOG ...`"),
            (["catalog", "summary", "--catalog=c"], "vista catalog summary", "the following arguments are required: catalog",
             "`vista catalog summary CATALOG ...`"),
            (["score", "x", "--embodiment", "rm75", "--bogus", "1"], "vista score", "unrecognized arguments: --bogus 1", None)):
        p = subprocess.run([VISTA, *argv], capture_output=True, text=True, timeout=60)
        (line,) = p.stderr.strip().splitlines()
        assert p.returncode == 2 and line.startswith(f"{prog}: error: {what}"), (argv, line)
        assert line.endswith(f"(see `{prog} --help`)") and (hint is None or hint in line), (argv, line)


def test_a_misspelt_option_gets_the_option_it_most_likely_means():
    # a required option misspelt is reported as the misspelling, not as the missing option
    for argv, prog, want in (
            (["score", "x", "--embodment", "rm75"], "vista score", "unrecognized option '--embodment'; did you mean '--embodiment'?"),
            (["ingest", "x", "--catlog", "c"], "vista ingest", "unrecognized option '--catlog'; did you mean '--catalog'?"),
            (["score", "x", "--embodiment", "rm75", "--jsn"], "vista score", "unrecognized arguments: --jsn; did you mean '--json'"),
            (["score", "x", "--embodiment", "rm75", "--jsn=1"], "vista score", "did you mean '--json' (for '--jsn')?")):
        p = subprocess.run([VISTA, *argv], capture_output=True, text=True, timeout=60)
        (line,) = p.stderr.strip().splitlines()
        assert p.returncode == 2 and line.startswith(f"{prog}: error: ") and want in line, (argv, line)
    # nothing close: no guess
    p = subprocess.run([VISTA, "score", "x", "--embodiment", "rm75", "--zzz"], capture_output=True, text=True, timeout=60)
    assert "did you mean" not in p.stderr and "unrecognized arguments: --zzz" in p.stderr
