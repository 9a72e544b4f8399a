"""The psr_interfaces message types in a rosbags typestore, loaded from their .msg files."""

from __future__ import annotations

import functools
import os
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from psr_ros.errors import PsrError

if TYPE_CHECKING:
    from numpy.typing import NDArray
    from rosbags.typesys.store import Typestore

PACKAGE = 'psr_interfaces'
RIG_SAMPLE = 'psr_interfaces/msg/RigSample'
"""Type name of one DAQ sample."""
SWEEP_STATUS = 'psr_interfaces/msg/SweepStatus'
"""Type name of the sweep manager's state reports."""
RIG_SAMPLE_VALUES = ('seq', 'theta', 'q', 'gamma', 'gamma_dot', 'delta_e', 'delta_e_cmd',
                     'airspeed', 'status')
"""RigSample's fields after its header and rig stamp, in message order."""

# Source tree first (editable installs, tests), then the installed share dirs.
_SOURCE_MSG_DIR = Path(__file__).resolve().parents[3] / 'msg_defs' / PACKAGE / 'msg'


class BagTypesError(PsrError, RuntimeError):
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


def rig_sample(stamp_ns: int = 0, frame_id: str = 'rig', *, rig_stamp_ns: int | None = None,
               **values: float) -> Any:
    """A RigSample of the typestore; fields not given are 0.

    Args:
        stamp_ns: Header stamp (ROS time of acquisition), ns.
        frame_id: Header frame.
        rig_stamp_ns: The rig's own sample time, ns (default: ``stamp_ns``, as in records
            simulated offline, where the two clocks are one).
        values: Any of RIG_SAMPLE_VALUES.

    Raises:
        TypeError: On a field RigSample does not have.
    """
    unknown = set(values) - set(RIG_SAMPLE_VALUES)
    if unknown:
        raise TypeError(f'RigSample has no field(s) {sorted(unknown)}')
    types = psr_typestore().types
    time_type = types['builtin_interfaces/msg/Time']
    rig_ns = stamp_ns if rig_stamp_ns is None else rig_stamp_ns
    fields = {name: type(0 if name in ('seq', 'status') else 0.0)(values.get(name, 0))
              for name in RIG_SAMPLE_VALUES}
    return types[RIG_SAMPLE](
        header=types['std_msgs/msg/Header'](
            stamp=time_type(sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9), frame_id=frame_id),
        rig_stamp=time_type(sec=rig_ns // 10**9, nanosec=rig_ns % 10**9), **fields)


def rig_sample_cdr(stamp_ns: int = 0, frame_id: str = 'rig', *, rig_stamp_ns: int | None = None,
                   **values: float) -> bytes:
    """The CDR payload of ``rig_sample(stamp_ns, frame_id, rig_stamp_ns=..., **values)``."""
    return bytes(psr_typestore().serialize_cdr(
        rig_sample(stamp_ns, frame_id, rig_stamp_ns=rig_stamp_ns, **values), RIG_SAMPLE))


def encode_rig_samples(stamp_ns: NDArray[np.int64], values: Mapping[str, NDArray[Any]],
                       rig_stamp_ns: NDArray[np.int64] | None = None) -> NDArray[np.uint8]:
    """CDR payloads of many RigSamples (frame_id 'rig') at once: (n, size) uint8.

    Much faster than serializing message by message (a one-hour 1 kHz record is 3.6 million
    samples). Fields not given are 0.

    Args:
        stamp_ns: Header stamps, ns, shape (n,).
        values: Arrays (n,) for any of RIG_SAMPLE_VALUES.
        rig_stamp_ns: Rig stamps, ns, shape (n,) (default: the header stamps).
    """
    raw = rig_sample_cdr()
    # After the 4-byte encapsulation header: stamp at 4, frame_id 'rig' (length word and 4
    # bytes with its NUL) at 12..20, rig_stamp at 20, seq at 28, the float64s 8-aligned in
    # the body from 36.
    dtype = np.dtype({'names': ['sec', 'nanosec', 'rig_sec', 'rig_nanosec', *RIG_SAMPLE_VALUES],
                      'formats': ['<i4', '<u4', '<i4', '<u4', '<u4', *['<f8'] * 7, '<u2'],
                      'offsets': [4, 8, 20, 24, 28, 36, 44, 52, 60, 68, 76, 84, 92],
                      'itemsize': len(raw)})
    stamp_ns = np.asarray(stamp_ns, np.int64)
    rig_ns = stamp_ns if rig_stamp_ns is None else np.asarray(rig_stamp_ns, np.int64)
    n = stamp_ns.size
    # A bytearray, not a structured copy: copying may drop the bytes between the fields (the
    # string, the padding).
    arr = np.frombuffer(bytearray(raw * n), dtype=dtype)
    arr['sec'] = stamp_ns // 1_000_000_000
    arr['nanosec'] = stamp_ns % 1_000_000_000
    arr['rig_sec'] = rig_ns // 1_000_000_000
    arr['rig_nanosec'] = rig_ns % 1_000_000_000
    for name, column in values.items():
        if name not in RIG_SAMPLE_VALUES:
            raise TypeError(f'RigSample has no field {name!r}')
        arr[name] = column
    return arr.view(np.uint8).reshape(n, len(raw))
