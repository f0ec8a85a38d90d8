"""Paths and scenarios given on the command line.

An empty argument (an unset shell variable, say) would name the current folder: a
command would then write or read there without having been asked to. It is refused
like any other bad argument, in one line.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def path_arg(text: str) -> Path:
    """A non-empty path argument.

    Raises
    ------
    argparse.ArgumentTypeError
        If ``text`` is empty or only white space.
    """
    if not text.strip():
        raise argparse.ArgumentTypeError("an empty path (use . for the current folder)")
    return Path(text)


def scenario_arg(text: str) -> str:
    """A non-empty SCENARIO argument: a name, a ``.ssp`` path or a source folder.

    Raises
    ------
    argparse.ArgumentTypeError
        If ``text`` is empty or only white space (it would name the current folder).
    """
    if not text.strip():
        raise argparse.ArgumentTypeError("an empty scenario (use . for the current folder)")
    return text
