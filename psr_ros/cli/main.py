"""`psr` entry point: builds the subcommand tree and maps errors to exit codes.

Exit codes: 0 ok, 1 failed analysis (or a failed graph), 2 bad input.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from types import ModuleType

from psr_ros import __version__
from psr_ros.errors import PsrError

Handler = Callable[[argparse.Namespace], int]


def _command_modules() -> list[ModuleType]:
    # Imported here so `psr --help` stays fast and a broken optional group cannot hide the rest.
    from psr_ros.cli import (
        analyze,
        bag,
        continuation,
        demo,
        identify,
        launch,
        model,
        model_build,
        record,
        rig,
    )

    return [launch, rig, record, bag, analyze, model, model_build, identify, continuation, demo]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='psr',
        description='Operate a pendulum support rig and analyse its records.',
    )
    parser.add_argument('--version', action='version', version=f'psr_ros {__version__}')
    subparsers = parser.add_subparsers(dest='command', metavar='COMMAND', required=True)
    for module in _command_modules():
        module.register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    handler: Handler = args.handler
    try:
        return handler(args)
    except PsrError as error:
        print(f'psr {args.command}: {error}', file=sys.stderr)
        return error.exit_code
    except KeyboardInterrupt:
        return 130


if __name__ == '__main__':
    sys.exit(main())
