"""The storage layer under every bag reader: find a bag's files, walk MCAP records, decompress.

`locate_bag` resolves a bag directory or a single storage file to its storage files (the
metadata's ``relative_file_paths`` when they all exist, else the directory's files in natural
order), its storage plugin and compression, with a warning for anything it had to work
around. `mcap_records` walks the top-level records of an MCAP file and `decompress` opens a
chunk. The column reader, the info/recover/export tools and the analyses all start here.
"""

from __future__ import annotations

import io
import re
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from psr_ros.errors import InputError

MCAP_MAGIC = b'\x89MCAP0\r\n'
_STORAGE_SUFFIXES = {'.mcap': 'mcap', '.db3': 'sqlite3'}


class BagError(InputError):
    """A bag cannot be read as asked; the message says what is wrong and the fix."""


class BagFormatError(BagError):
    """A bag file is missing, not a bag, or corrupted."""


class TopicError(BagError):
    """The requested topic is absent, empty, ambiguous or of another type."""


class TruncatedRecord(Exception):
    """An MCAP file ends inside the record at byte ``offset`` (a recording cut short)."""

    def __init__(self, offset: int) -> None:
        super().__init__(offset)
        self.offset = offset


@dataclass
class LocatedBag:
    """A bag's storage files and what its metadata says.

    Attributes:
        path: What was given: the bag directory or one storage file.
        directory: The bag directory (the file's folder when a file was given).
        storage: ``'mcap'`` or ``'sqlite3'``.
        files: Storage files, in recording order.
        metadata: ``metadata.yaml`` if the bag has one.
        compression: The metadata's compression mode (``'none'``, ``'file'``, ``'message'``).
        warnings: What was worked around (no or unreadable metadata, files it lists missing).
    """

    path: Path
    directory: Path
    storage: str
    files: list[Path]
    metadata: Path | None = None
    compression: str = 'none'
    warnings: list[str] = field(default_factory=list)


def natural_key(path: Path) -> list[object]:
    """Sort key of a storage file name with its numbers as numbers (``bag_10`` after ``bag_9``)."""
    return [int(t) if t.isdigit() else t for t in re.split(r'(\d+)', path.name)]


def storage_files(directory: Path) -> list[Path]:
    """The .mcap and .db3 files directly in ``directory``, in natural order."""
    return sorted([*directory.glob('*.mcap'), *directory.glob('*.db3')], key=natural_key)


def is_bag_dir(directory: Path) -> bool:
    """Whether ``directory`` holds a bag (an interrupted recovery counts: it can be resumed)."""
    return bool(storage_files(directory) or (directory / 'metadata.yaml').is_file()
                or any(directory.glob('*.mcap.damaged')))


def find_bags(path: str | Path) -> list[Path]:
    """Bags at ``path``: itself if it is a bag, else the bags directly inside it (a split run).

    Raises:
        BagFormatError: If ``path`` does not exist or holds no bag.
    """
    p = Path(path)
    if not p.exists():
        raise BagFormatError(f'bag {p} does not exist; check the path')
    if p.is_file() or is_bag_dir(p):
        return [p]
    inner = sorted((d for d in p.iterdir() if d.is_dir() and is_bag_dir(d)), key=natural_key)
    if not inner:
        raise BagFormatError(f'{p} is not a rosbag2 bag: it holds no .mcap or .db3 file, nor '
                             'bags')
    return inner


def locate_bag(path: str | Path) -> LocatedBag:
    """The storage files of the bag at ``path`` (a bag directory or one storage file).

    A directory's files are its .mcap (or .db3) files in natural order; the metadata, when it
    lists others, only adds a warning.

    Raises:
        BagFormatError: If there is no bag there, both storage kinds are mixed, or ``path``
            is a folder of bags (the message lists some of them).
    """
    p = Path(path)
    if not p.exists():
        raise BagFormatError(f'bag {p} does not exist; check the path')
    if p.is_file():
        if p.suffix not in _STORAGE_SUFFIXES:
            raise BagFormatError(f'{p} is neither a bag directory nor a .mcap / .db3 storage '
                                 'file')
        return LocatedBag(p, p.parent, _STORAGE_SUFFIXES[p.suffix], [p])
    meta = p / 'metadata.yaml'
    warnings: list[str] = []
    compression = 'none'
    listed: list[Path] | None = None
    if meta.is_file():
        try:
            info = yaml.safe_load(meta.read_text(encoding='utf-8'))['rosbag2_bagfile_information']
            listed = [p / f for f in info.get('relative_file_paths', [])]
            compression = str(info.get('compression_mode', '') or 'none').lower()
        except Exception as err:  # malformed YAML or missing keys: the files still tell
            warnings.append(f'{meta} is not a readable rosbag2 metadata file ({err}); read the '
                            'storage files in the directory')
    else:
        warnings.append(f'{p} has no metadata.yaml (crashed recording?); read its storage files')
    mcaps = sorted(p.glob('*.mcap'), key=natural_key)
    db3s = sorted(p.glob('*.db3'), key=natural_key)
    if mcaps and db3s:
        raise BagFormatError(f'{p} holds both .mcap and .db3 files; pass one file explicitly')
    if not (mcaps or db3s):
        bags = sorted((d.name for d in p.iterdir() if d.is_dir() and storage_files(d)),
                      key=lambda n: natural_key(Path(n)))
        if bags:
            raise BagFormatError(
                f'{p} is a folder of {len(bags)} bags (a split recording: '
                f'{", ".join(bags[:5])}{", ..." if len(bags) > 5 else ""}); pass one of them')
        raise BagFormatError(f'{p} holds no .mcap or .db3 storage file: not a rosbag2 bag')
    files = mcaps or db3s
    # The directory is the truth: a recording cut short may have files its metadata lacks.
    if listed is not None and set(listed) != set(files):
        missing = [f.name for f in listed if f not in files]
        unlisted = [f.name for f in files if f not in listed]
        warnings.append(f'{meta} does not list the storage files present (missing: '
                        f'{", ".join(missing) or "none"}; not listed: '
                        f'{", ".join(unlisted) or "none"}); read the directory\'s files')
    return LocatedBag(p, p, 'mcap' if mcaps else 'sqlite3', files,
                      meta if meta.is_file() else None, compression, warnings)


def mcap_records(f: io.BufferedReader, size: int) -> Iterator[tuple[int, int, bytes]]:
    """Top-level (offset, opcode, body) records of an MCAP file, up to its Footer.

    Raises:
        TruncatedRecord: Where the file ends inside a record.
        BagFormatError: If the file does not start with the MCAP magic.
    """
    magic = f.read(8)
    if len(magic) < 8:
        raise TruncatedRecord(0)
    if magic != MCAP_MAGIC:
        raise BagFormatError(f'{f.name} is not an MCAP file (bad magic {magic!r})')
    pos = 8
    while True:
        head = f.read(9)
        if len(head) < 9:
            raise TruncatedRecord(pos)
        op, length = struct.unpack('<BQ', head)
        if pos + 9 + length > size:
            raise TruncatedRecord(pos)
        body = f.read(length)
        yield pos, op, body
        pos += 9 + length
        if op == 0x02:  # footer: the closing magic follows
            return


def decompress(data: bytes, compression: str, size: int, where: Path | str) -> bytes:
    """An MCAP chunk's records from its ``data`` (``compression`` '' | 'zstd' | 'lz4').

    Raises:
        BagFormatError: On an unsupported compression or a chunk that does not decompress.
    """
    if compression == '':
        return data
    try:
        if compression == 'zstd':
            import zstandard

            return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
        if compression == 'lz4':
            import lz4.frame

            return bytes(lz4.frame.decompress(data))
    except Exception as err:  # decompressor errors on a corrupted chunk
        raise BagFormatError(f'{where}: a chunk cannot be decompressed: {err}') from err
    raise BagFormatError(f'{where}: MCAP chunk compression {compression!r} is not supported '
                         '(zstd, lz4)')
