"""`psr rig ...`: the rig emulator (and, with a running graph, rig actions)."""

from __future__ import annotations

import argparse
import math

from psr_ros import emulator
from psr_ros.errors import InputError


def _emulate(args: argparse.Namespace) -> int:
    return emulator.run_emulator(args)


def _impulse(args: argparse.Namespace) -> int:
    from psr_ros.nodes.impulse_client import EDGE_NOTICE, ImpulseRequest, run_impulse

    if args.duration <= 0 or args.record_time <= args.lead_time + args.duration:
        raise InputError('--duration must be > 0 and --record-time longer than '
                         '--lead-time + --duration')
    if args.lead_time <= EDGE_NOTICE:
        raise InputError(f'--lead-time must exceed {EDGE_NOTICE} s (the impulse edges are '
                         'scheduled that far ahead)')
    request = ImpulseRequest(
        amplitude=math.radians(args.amplitude), duration=args.duration,
        trim=None if args.trim is None else math.radians(args.trim),
        lead_time=args.lead_time, record_time=args.record_time)
    trim = run_impulse(request, namespace=args.namespace)
    print(f'impulse of {args.amplitude:+.2f} deg for {args.duration:g} s from trim '
          f'{math.degrees(trim):.2f} deg done ({args.record_time:g} rig s)')
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser('rig', help='rig emulator and rig actions',
                                   description='Rig emulator and rig actions.')
    commands = parser.add_subparsers(dest='rig_command', metavar='RIG_COMMAND', required=True)
    emulate = commands.add_parser(
        'emulate', help='run the rig emulator on a pseudo-terminal or TCP port',
        description=emulator.__doc__.split('\n\n')[0] + '.')
    emulator.add_arguments(emulate)
    emulate.set_defaults(handler=_emulate)
    impulse = commands.add_parser(
        'impulse', help='square tailplane impulse from trim on a running rig graph',
        description='Arm the rig, hold trim, step the tailplane by AMPLITUDE for DURATION s, '
                    'return to trim and hold until RECORD_TIME (rig time). Record the graph '
                    '(recorder_node or psr record) to identify derivatives from it.')
    impulse.add_argument('--amplitude', type=float, required=True, help='step, deg')
    impulse.add_argument('--duration', type=float, default=0.2, help='step length, s')
    impulse.add_argument('--trim', type=float, default=None,
                         help='trim deflection, deg (default: the measured one at the start)')
    impulse.add_argument('--lead-time', type=float, default=1.5, help='s at trim before')
    impulse.add_argument('--record-time', type=float, default=20.0, help='s of the whole test')
    impulse.add_argument('--namespace', default='psr', help='namespace of the rig graph')
    impulse.set_defaults(handler=_impulse)
