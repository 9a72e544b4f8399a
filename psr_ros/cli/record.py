"""`psr record`: record /psr topics into a crash-safe bag (the recorder node, in-process)."""

from __future__ import annotations

import argparse

from psr_ros.cli.arguments import add_output_folder


def _record(args: argparse.Namespace) -> int:
    from rclpy.parameter import Parameter

    from psr_ros.nodes.common import run_node
    from psr_ros.nodes.recorder_node import RecorderNode

    overrides = [Parameter('output', value=str(args.out)),
                 Parameter('storage', value=args.storage),
                 Parameter('topics', value=args.topics or ['']),
                 Parameter('split_seconds', value=float(args.split_seconds)),
                 Parameter('split_megabytes', value=float(args.split_megabytes))]
    return run_node(lambda: RecorderNode(namespace=args.namespace,
                                         parameter_overrides=overrides), args=[])


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        'record', help='record topics to a ROS 2 bag (MCAP or sqlite3)',
        description='Record topics to a crash-safe ROS 2 bag until Ctrl-C. With no topics, '
                    'every topic under the namespace (default /psr) and /diagnostics.')
    parser.add_argument('topics', nargs='*', metavar='TOPIC', help='topics to record')
    add_output_folder(parser, 'bag folder to create')
    parser.add_argument('--storage', choices=('mcap', 'sqlite3'), default='mcap')
    parser.add_argument('--namespace', default='psr', help='namespace of the recorded graph')
    parser.add_argument('--split-seconds', type=float, default=0.0,
                        help='start a new bag every N seconds (0: one bag)')
    parser.add_argument('--split-megabytes', type=float, default=0.0,
                        help='start a new bag every N MB (0: one bag)')
    parser.set_defaults(handler=_record)
