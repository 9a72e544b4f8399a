"""`psr bag info|recover|export`: inspect, repair and export rosbag2 recordings (no ROS needed)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from psr_ros.cli.arguments import add_output_folder, output_folder
from psr_ros.core.bag.export import export_bag
from psr_ros.core.bag.info import bag_info, format_info
from psr_ros.core.bag.recover import recover_bag
from psr_ros.core.bag.storage import find_bags
from psr_ros.errors import InputError


def handle_info(args: argparse.Namespace) -> int:
    # A folder of split bags is shown bag by bag, in recording order.
    bags = [b for p in args.bag for b in find_bags(p)]
    infos = [bag_info(b, seq_gaps=not args.no_seq) for b in bags]
    if args.json:
        data = [i.to_dict() for i in infos]
        print(json.dumps(data[0] if len(data) == 1 else data, indent=2))
    else:
        print('\n\n'.join(format_info(i) for i in infos))
    # Damage is a failed check, not bad input: exit 1 so scripts stop before analysing it.
    return 1 if any(i.has_damage for i in infos) else 0


def handle_recover(args: argparse.Namespace) -> int:
    results = [
        recover_bag(b, humble_compatible=args.humble_compatible)
        for p in args.bag
        for b in find_bags(p)
    ]
    if args.json:
        data = [r.to_dict() for r in results]
        print(json.dumps(data[0] if len(data) == 1 else data, indent=2))
        return 0
    for r in results:
        print(r.message)
        for topic, n in r.messages.items():
            print(f'  {topic}: {n} messages')
        if r.last_message_ns is not None:
            print(f'  last message at {r.last_message_ns / 1e9:.6f} s')
        for d in r.dropped:
            print(f'  dropped {d.describe()}')
        for topic, n in r.lost.items():
            print(f'  lost {topic}: {n} messages')
        for m in r.metadata_corrected:
            print(f'  metadata corrected: {m}')
        for old in r.damaged:
            print(f'  damaged original kept as {old}')
        for w in r.warnings:
            print(f'  warning: {w}')
    return 0


def handle_export(args: argparse.Namespace) -> int:
    formats = tuple(dict.fromkeys(args.format or ('csv', 'npz')))
    if (args.out is None) == (args.out_dir is None):
        raise InputError('psr bag export: give the output folder once, as --out DIR (or as '
                         'the second argument)')
    result = export_bag(
        args.bag,
        args.out or args.out_dir,
        topics=args.topic or None,
        formats=formats,
        overwrite=args.overwrite,
    )
    for t in result.topics:
        files = ', '.join(str(f) for f in t.files)
        print(f'{t.topic}: {t.rows} rows -> {files}')
        if t.skipped:
            print(f'  skipped (arrays of messages): {", ".join(t.skipped)}')
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        'bag',
        help='inspect, recover and export rosbag2 recordings',
        description='Work on rosbag2 bags (MCAP or sqlite3) without ROS. Exit codes: 0 ok, '
        '1 the operation failed or info found damage, 2 bad input (missing or unreadable bag, '
        '...).',
    )
    sub = parser.add_subparsers(dest='bag_command', metavar='ACTION', required=True)

    info = sub.add_parser(
        'info',
        help='topics, counts, rates, spans and seq gaps of a bag; checks its integrity',
        description='Describe a bag from its storage files, so crashed recordings (no '
        'metadata.yaml, truncated MCAP) are shown too. Every MCAP CRC is checked (chunks, '
        'data section, summary) and metadata.yaml\'s counts are compared with the storage; '
        'damage is reported naming the file and chunk, with exit code 1. A folder of split '
        'bags is shown bag by bag.',
    )
    info.add_argument(
        'bag',
        nargs='+',
        type=Path,
        help='bag directory, .mcap / .db3 file, or folder of split bags',
    )
    info.add_argument('--json', action='store_true', help='print the result as JSON')
    info.add_argument(
        '--no-seq',
        action='store_true',
        help='do not read RigSample topics to count seq gaps (faster)',
    )
    info.set_defaults(handler=handle_info)

    recover = sub.add_parser(
        'recover',
        help='make a crashed recording a valid bag again',
        description='Rebuild a bag left by a crash or damaged: sqlite3 is rolled back to its last '
        'commit, a truncated or damaged MCAP is rebuilt from its sound chunks (chunks failing '
        'their CRC are dropped and the messages lost with them counted per topic; the '
        'original is kept as <file>.mcap.damaged), and metadata.yaml is written from what the '
        'storage holds (also when its counts disagree with the storage). A healthy bag is '
        'left alone.',
    )
    recover.add_argument('bag', nargs='+', type=Path, help='bag directory, or folder of split bags')
    recover.add_argument(
        '--humble-compatible',
        action='store_true',
        help='write metadata version 8 (ROS 2 Humble) instead of 9 (Jazzy)',
    )
    recover.add_argument('--json', action='store_true', help='print the result as JSON')
    recover.set_defaults(handler=handle_recover)

    export = sub.add_parser(
        'export',
        help='write topics to CSV and/or NPZ files',
        description='One file per topic and format, named after the topic (/psr/rig/sample -> '
        'psr.rig.sample.csv). RigSample columns are SI with units in the CSV header; '
        'other topics are flattened (nested fields as dotted names, number arrays '
        'joined with ";", arrays of messages skipped).',
    )
    export.add_argument('bag', type=Path, help='bag directory or .mcap / .db3 file')
    export.add_argument('out_dir', type=output_folder, nargs='?', metavar='OUT_DIR',
                        help='the same as --out DIR')
    add_output_folder(export, 'folder for the exported files', required=False)
    export.add_argument(
        '--topic',
        action='append',
        metavar='TOPIC',
        help='topic to export (repeat; default: every topic with messages)',
    )
    export.add_argument(
        '--format',
        action='append',
        choices=('csv', 'npz'),
        help='output format (repeat; default: csv and npz)',
    )
    export.add_argument('--overwrite', action='store_true', help='replace existing files')
    export.set_defaults(handler=handle_export)
