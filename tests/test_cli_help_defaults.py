"""Every option of every subcommand whose default is a value says it in its ``--help``.

The README lists defaults (``analyze [--out analysis/]``, ``bench [--out bench/]``, the
30 s step timeout); ``--help`` is where a user checks them, so an option with a default
other than "not given" names it there.
"""

from __future__ import annotations

import argparse

import pytest

from capsule_cosim.harness.cli import main as cli


def _options(parser: argparse.ArgumentParser, prefix: str) -> list[tuple[str, argparse.Action]]:
    found: list[tuple[str, argparse.Action]] = []
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                found += _options(sub, f"{prefix} {name}")
        elif action.option_strings and not isinstance(action, argparse._HelpAction):
            found.append((prefix, action))
    return found


@pytest.mark.parametrize("command", sorted(cli.SUBCOMMANDS))
def test_help_names_every_default(command: str) -> None:
    missing = [
        f"{where} {action.option_strings[0]} (default {action.default!r})"
        for where, action in _options(cli.build_parser(command), "capsule-cosim")
        if action.default not in (None, False, [], argparse.SUPPRESS)
        and "default" not in (action.help or "")
        and command in where.split()
    ]
    assert not missing, missing


def test_output_folder_defaults_are_the_readme_ones() -> None:
    for command, folder in (("analyze", "analysis/"), ("bench", "bench/")):
        parser = cli.build_parser(command)
        (sub,) = (a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        (out,) = (a for a in sub.choices[command]._actions if "--out" in a.option_strings)
        shown = sub.choices[command].format_help()
        assert f"{out.default}/" == folder and f"(default {folder})" in shown
