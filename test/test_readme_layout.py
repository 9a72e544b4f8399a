"""The README's layout table names every part of the tree, and only parts that exist."""

from __future__ import annotations

import re
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
PACKAGE = REPO / 'psr_ros'
IGNORED = {'__init__.py', '__pycache__'}
TOP_LEVEL = ('psr_ros', 'msg_defs', 'config', 'launch', 'docs', 'tools', 'test', 'bench')


def _table_paths() -> set[str]:
    text = (REPO / 'README.md').read_text(encoding='utf-8')
    table = text.split('<!-- layout:', 1)[1].split('\n\n', 1)[0]
    paths: set[str] = set()
    for row in table.splitlines():
        if not row.startswith('| `'):
            continue
        cell = row.split('|')[1]
        names = re.findall(r'`([^`]+)`', cell)
        base = ''
        for name in names:
            # `psr_ros/core/x.py`, `y.py`: later names of a cell share the first one's folder.
            if '/' in name:
                base = name.rsplit('/', 1)[0] + '/' if not name.endswith('/') else ''
                paths.add(name.rstrip('/'))
            else:
                paths.add(base + name)
    return paths


def test_every_listed_path_exists() -> None:
    missing = sorted(p for p in _table_paths() if not (REPO / p).exists())
    assert not missing, f'the README layout lists paths that do not exist: {missing}'


def test_every_part_of_the_package_is_listed() -> None:
    listed = _table_paths()
    parts = [f'psr_ros/{p.name}' for p in PACKAGE.iterdir() if p.name not in IGNORED]
    parts += [f'psr_ros/core/{p.name}' for p in (PACKAGE / 'core').iterdir()
              if p.name not in IGNORED]
    parts += list(TOP_LEVEL)
    unlisted = sorted(p for p in parts
                      if p not in listed and not any(q.startswith(p + '/') for q in listed))
    assert not unlisted, f'add these to the README layout table: {unlisted}'
