"""`psr demo`: the whole chain on an emulated rig (see psr_ros/demo.py)."""

from __future__ import annotations

import argparse
from pathlib import Path

from psr_ros import demo
from psr_ros.cli.arguments import add_output_folder
from psr_ros.demo import DemoOptions, run_demo


def handle(args: argparse.Namespace) -> int:
    return run_demo(DemoOptions(args.out, args.time_scale, args.rate_deg,
                                settle_time=args.settle_time))


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser('demo', help='emulated sweep, recording and analysis',
                                   description=demo.__doc__.split('\n\n')[0])
    add_output_folder(parser, 'folder for the run folder (default demo_output)',
                      required=False, default=Path('demo_output'))
    parser.add_argument('--time-scale', type=float, default=8.0,
                        help='Hawk rig seconds per wall second (default %(default)g); halved, '
                             f'down to {demo.MIN_TIME_SCALE:g}, while the sweep record loses more '
                             f'than {100 * demo.MAX_FRAME_LOSS:g} %% of its frames')
    parser.add_argument('--rate-deg', type=float, default=0.0139,
                        help='sweep rate, deg per rig second (default 0.0139: twice the '
                             "paper's 25 deg per hour)")
    parser.add_argument('--settle-time', type=float, default=30.0,
                        help='rig seconds at the start deflection before the ramp')
    parser.set_defaults(handler=handle)
