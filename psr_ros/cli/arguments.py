"""Argument types and options shared by the `psr` subcommands."""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

from psr_ros.core.progress import progress_wanted


def finite_float(text: str) -> float:
    """argparse type: a finite number (rejects nan and inf with the value quoted)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'{text!r} is not a number') from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f'{text!r} is not finite')
    return value


def output_folder(text: str) -> Path:
    """argparse type of every ``--out``: a folder (created when written), never a file.

    Rejects a path that exists and is not a folder, naming the fix: the commands write their
    files (JSON, CSV, YAML, PNG) under fixed names inside the folder.
    """
    path = Path(text)
    if path.exists() and not path.is_dir():
        stem = path.with_suffix('') if path.suffix else path.parent / f'{path.name}_out'
        raise argparse.ArgumentTypeError(
            f'{text} is a file, but --out names the folder the outputs go into; give a '
            f'folder (new or existing), e.g. --out {stem}')
    return path


def add_output_folder(parser: argparse.ArgumentParser, help_text: str = 'output folder',
                      **kwargs: Any) -> None:
    """Add ``--out DIR`` (see :func:`output_folder`)."""
    kwargs.setdefault('required', True)
    parser.add_argument('--out', type=output_folder, metavar='DIR', help=help_text, **kwargs)


def add_progress_arguments(parser: argparse.ArgumentParser, hidden: bool = False) -> None:
    """Add ``--quiet`` and ``--progress``; read them with :func:`show_progress`.

    Args:
        parser: The command's parser.
        hidden: Accept the options without listing them (a command with nothing to show).
    """
    group = parser.add_mutually_exclusive_group()
    group.add_argument('--quiet', action='store_true',
                       help=argparse.SUPPRESS if hidden else
                       'no progress bars (default: shown when stderr is a terminal)')
    group.add_argument('--progress', action='store_true',
                       help=argparse.SUPPRESS if hidden else
                       'progress bars on stderr even when it is not a terminal')


def show_progress(args: argparse.Namespace) -> bool:
    """Whether the command draws progress bars (``--quiet``, ``--progress``, a terminal)."""
    return progress_wanted(quiet=args.quiet, forced=args.progress)


class _RemovedOption(argparse.Action):
    """An option that is gone: using it is an error that says what replaced it."""

    def __init__(self, option_strings: list[str], dest: str, fix: str = '',
                 **kwargs: Any) -> None:
        self.fix = fix
        super().__init__(option_strings, dest, nargs='?', help=argparse.SUPPRESS, **kwargs)

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace,
                 values: Any, option_string: str | None = None) -> None:
        raise argparse.ArgumentError(self, self.fix)


def add_removed_option(parser: argparse.ArgumentParser, flag: str, fix: str) -> None:
    """Reject ``flag`` (and the value after it) with ``fix`` as the message."""
    parser.add_argument(flag, action=_RemovedOption, fix=fix, dest=f'_removed{flag}')


_DEFAULT_SUBCOMMAND = '_psr_default_subcommand'


def set_default_subcommand(parser: argparse.ArgumentParser,
                           subcommands: argparse._SubParsersAction, name: str) -> None:
    """Let the word of subcommand ``name`` (one of ``subcommands``) of a command be left out.

    argparse has no optional subcommand; :func:`insert_default_subcommand` puts the word back
    into the command line before it is parsed (``psr identify BAG`` is
    ``psr identify derivatives BAG``).
    """
    setattr(parser, _DEFAULT_SUBCOMMAND, (subcommands, name))


def insert_default_subcommand(commands: argparse._SubParsersAction,
                              argv: list[str]) -> list[str]:
    """``argv`` with the default subcommand's word inserted where the user left it out.

    Args:
        commands: The top-level subcommands of ``psr``.
        argv: The command line after ``psr``.

    Returns:
        ``argv``, or a copy with the word inserted after the command when the next word names
        none of the command's subcommands and is no request for help.
    """
    if len(argv) < 2:
        return argv
    marked = getattr(commands.choices.get(argv[0]), _DEFAULT_SUBCOMMAND, None)
    if marked is None:
        return argv
    subcommands, default = marked
    if argv[1] in subcommands.choices or argv[1] in ('-h', '--help'):
        return argv
    return [argv[0], default, *argv[1:]]
