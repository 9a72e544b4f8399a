"""`psr` entry point: builds the subcommand tree and maps errors to exit codes.

Exit codes: 0 ok, 1 failed analysis (or a failed graph), 2 bad input. Warnings of psr_ros
(``PsrWarning``) are printed as ``psr COMMAND: warning: ...`` on stderr, each distinct one once
per run however often the command meets it.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from types import ModuleType

from psr_ros import __version__
from psr_ros.cli.arguments import insert_default_subcommand
from psr_ros.errors import PsrError, PsrWarning

Handler = Callable[[argparse.Namespace], int]


def _command_modules() -> list[ModuleType]:
    # Imported here so `psr --help` stays fast and a broken optional group cannot hide the rest.
    from psr_ros.cli import (
        analyze,
        bag,
        cbc,
        continuation,
        demo,
        identify,
        launch,
        model,
        model_build,
        record,
        rig,
    )

    return [launch, rig, record, bag, analyze, model, model_build, identify, continuation, cbc,
            demo]


class PsrParser(argparse.ArgumentParser):
    """The `psr` parser, holding its subcommands for the default-subcommand rewrite."""

    commands: argparse._SubParsersAction[PsrParser]


def build_parser() -> PsrParser:
    """The `psr` parser; its subcommands are in ``parser.commands``."""
    parser = PsrParser(
        prog='psr',
        description='Operate a pendulum support rig and analyse its records.',
    )
    parser.add_argument('--version', action='version', version=f'psr_ros {__version__}')
    subparsers = parser.add_subparsers(dest='command', metavar='COMMAND', required=True)
    for module in _command_modules():
        module.register(subparsers)
    parser.commands = subparsers
    return parser


@contextmanager
def _warnings_once(prefix: str) -> Iterator[None]:
    # Python's own filters show a warning once per code location and process, so a second run
    # in the same process (tests, a shell) would hide it, and its format carries a source line.
    shown: set[str] = set()
    other = warnings.showwarning

    def show(message: Warning | str, category: type[Warning], filename: str, lineno: int,
             file: object = None, line: str | None = None) -> None:
        if not issubclass(category, PsrWarning):
            # `file` is whatever stream warnings passed in, handed back unchanged.
            other(message, category, filename, lineno, file, line)  # type: ignore[arg-type]
            return
        text = str(message)
        if text not in shown:
            shown.add(text)
            print(f'{prefix}: warning: {text}', file=sys.stderr, flush=True)

    with warnings.catch_warnings():
        warnings.simplefilter('always', PsrWarning)
        warnings.showwarning = show
        yield


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    words = list(sys.argv[1:] if argv is None else argv)
    args, extras = parser.parse_known_args(insert_default_subcommand(parser.commands, words))
    if extras:
        # As parse_args would, with a note from the command on where such options belong.
        hint: Callable[[list[str]], str] | None = getattr(args, 'unrecognized_hint', None)
        note = hint(extras) if hint is not None else ''
        parser.error(f'unrecognized arguments: {" ".join(extras)}' + (f' ({note})' if note else ''))
    handler: Handler = args.handler
    with _warnings_once(f'psr {args.command}'):
        try:
            return handler(args)
        except PsrError as error:
            print(f'psr {args.command}: {error}', file=sys.stderr)
            return error.exit_code
        except KeyboardInterrupt:
            return 130


if __name__ == '__main__':
    sys.exit(main())
