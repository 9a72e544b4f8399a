"""Rewrite README.md's parameter tables and config/params/*.yaml from the ParameterSpecs.

    python tools/parameter_docs.py           # rewrite them in place
    python tools/parameter_docs.py --check   # exit 1 if any is out of date

The specs in psr_ros/nodes/*_node.py are the one source of every default, range and meaning;
edit those and re-run this rather than editing the tables or the parameter files.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from psr_ros.nodes.parameter_docs import (
    PARAMETER_FILES,
    ParameterDocsError,
    parameter_file,
    render_readme,
)

REPO = Path(__file__).resolve().parent.parent


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--check', action='store_true',
                        help='only report whether the files are current')
    args = parser.parse_args(argv)
    readme = REPO / 'README.md'
    try:
        wanted = {readme: render_readme(readme.read_text(encoding='utf-8'))}
    except ParameterDocsError as error:
        print(f'{readme}: {error}', file=sys.stderr)
        return 1
    for node in PARAMETER_FILES:
        wanted[REPO / 'config' / 'params' / f'{node}.yaml'] = parameter_file(node)
    stale = [path for path, text in wanted.items()
             if not path.exists() or path.read_text(encoding='utf-8') != text]
    for path in stale:
        if args.check:
            print(f'{path}: out of date; run tools/parameter_docs.py', file=sys.stderr)
        else:
            path.write_text(wanted[path], encoding='utf-8')
            print(f'{path}: rewritten')
    return 1 if args.check and stale else 0

if __name__ == '__main__':
    raise SystemExit(main())
