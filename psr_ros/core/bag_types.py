"""The psr_interfaces message types in a rosbags typestore, loaded from their .msg files."""

from __future__ import annotations

import functools
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from rosbags.typesys import Stores, get_types_from_msg, get_typestore

if TYPE_CHECKING:
    from rosbags.typesys.store import Typestore

PACKAGE = 'psr_interfaces'
RIG_SAMPLE = 'psr_interfaces/msg/RigSample'
"""Type name of one DAQ sample."""

# Source tree first (editable installs, tests), then the installed share dirs.
_SOURCE_MSG_DIR = Path(__file__).resolve().parents[2] / 'msg_defs' / PACKAGE / 'msg'


class BagTypesError(RuntimeError):
    """The psr_interfaces message definitions cannot be found or parsed."""


def msg_dirs() -> list[Path]:
    """Candidate directories holding the psr_interfaces ``.msg`` files, in search order.

    The repository's ``msg_defs/psr_interfaces/msg`` next to this package, then
    ``share/psr_interfaces/msg`` under the Python prefix and under each ``AMENT_PREFIX_PATH``
    entry (where a colcon / CMake install puts them).
    """
    ament = os.environ.get('AMENT_PREFIX_PATH', '')
    prefixes = [sys.prefix, *filter(None, ament.split(os.pathsep))]
    return [_SOURCE_MSG_DIR, *(Path(p) / 'share' / PACKAGE / 'msg' for p in prefixes)]


def find_msg_dir() -> Path:
    """Return the first directory of :func:`msg_dirs` that holds ``.msg`` files.

    Raises:
        BagTypesError: If none does; the message lists every place searched.
    """
    for d in msg_dirs():
        if d.is_dir() and any(d.glob('*.msg')):
            return d
    tried = ', '.join(str(d) for d in msg_dirs())
    raise BagTypesError(
        f'no {PACKAGE} .msg files found (searched {tried}); run from the source tree or '
        f'install {PACKAGE} and source its setup so AMENT_PREFIX_PATH includes it'
    )


@functools.cache
def psr_typestore() -> Typestore:
    """A ROS 2 Jazzy typestore with every psr_interfaces message registered (cached).

    The same object is returned on every call: register nothing into it that could conflict.

    Raises:
        BagTypesError: If the .msg files cannot be found or parsed.
    """
    msg_dir = find_msg_dir()
    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for path in sorted(msg_dir.glob('*.msg')):
        name = f'{PACKAGE}/msg/{path.stem}'
        try:
            types.update(get_types_from_msg(path.read_text(encoding='utf-8'), name))
        except Exception as err:  # rosbags raises several parser error types
            raise BagTypesError(f'cannot parse {path} as {name}: {err}') from err
    store.register(types)
    return store
