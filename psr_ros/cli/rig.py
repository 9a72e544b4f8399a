"""`psr rig ...`: the rig emulator (and, with a running graph, rig actions)."""

from __future__ import annotations

import argparse

from psr_ros import emulator


def _emulate(args: argparse.Namespace) -> int:
    return emulator.run_emulator(args)


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser('rig', help='rig emulator and rig actions',
                                   description='Rig emulator and rig actions.')
    commands = parser.add_subparsers(dest='rig_command', metavar='RIG_COMMAND', required=True)
    emulate = commands.add_parser(
        'emulate', help='run the rig emulator on a pseudo-terminal or TCP port',
        description=emulator.__doc__.split('\n\n')[0] + '.')
    emulator.add_arguments(emulate)
    emulate.set_defaults(handler=_emulate)
