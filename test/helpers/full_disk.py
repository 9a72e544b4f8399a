"""A full disk for tests: MCAP files whose writes fail with ENOSPC once their free space is up."""

from __future__ import annotations

import errno
import os
from pathlib import Path

import pytest


class FullDisk:
    """A file on a disk with ``free`` bytes left (None: unlimited). A write that does not fit
    writes what fits, then fails with ENOSPC, as write(2) does on a full file system."""

    def __init__(self, raw: object) -> None:
        self._raw = raw
        self.free: int | None = None

    def write(self, data: bytes | memoryview) -> int:
        if self.free is not None and len(data) > self.free:
            self._raw.write(bytes(data[: self.free]))  # type: ignore[attr-defined]
            self._raw.flush()  # type: ignore[attr-defined]
            self.free = 0
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        if self.free is not None:
            self.free -= len(data)
        return self._raw.write(data)  # type: ignore[attr-defined,no-any-return]

    def __getattr__(self, name: str) -> object:
        return getattr(self._raw, name)


def install(monkeypatch: pytest.MonkeyPatch) -> list[FullDisk]:
    """Every .mcap file created from now on goes through a FullDisk; returns them as opened."""
    opened: list[FullDisk] = []
    real_open = Path.open

    def open_(self: Path, mode: str = 'r', *args: object, **kwargs: object) -> object:
        f = real_open(self, mode, *args, **kwargs)  # type: ignore[arg-type]
        if self.suffix == '.mcap' and 'x' in mode:
            f = FullDisk(f)
            opened.append(f)
        return f

    monkeypatch.setattr(Path, 'open', open_)
    return opened
