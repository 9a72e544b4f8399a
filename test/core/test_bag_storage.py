"""The one storage layer: how a bag path resolves to its files, and what it warns about."""

from __future__ import annotations

from pathlib import Path

import pytest

from psr_ros.core.bag.storage import (
    BagError,
    BagFormatError,
    TopicError,
    find_bags,
    locate_bag,
    natural_key,
)
from psr_ros.errors import InputError

METADATA = """rosbag2_bagfile_information:
  version: 9
  storage_identifier: mcap
  relative_file_paths: [{files}]
  compression_mode: '{compression}'
"""


def _bag(path: Path, names: list[str], listed: list[str] | None = None,
         compression: str = '') -> Path:
    path.mkdir(parents=True)
    for name in names:
        (path / name).write_bytes(b'')
    if listed is not None:
        (path / 'metadata.yaml').write_text(
            METADATA.format(files=', '.join(listed), compression=compression))
    return path


def test_the_directory_is_the_truth_in_natural_order(tmp_path: Path) -> None:
    bag = _bag(tmp_path / 'b', ['b_10.mcap', 'b_2.mcap', 'b_1.mcap'],
               listed=['b_1.mcap', 'b_2.mcap', 'b_10.mcap'])
    located = locate_bag(bag)
    assert [f.name for f in located.files] == ['b_1.mcap', 'b_2.mcap', 'b_10.mcap']
    assert located.storage == 'mcap' and located.metadata == bag / 'metadata.yaml'
    assert located.warnings == []


def test_metadata_that_lists_other_files_is_a_warning_not_an_error(tmp_path: Path) -> None:
    # A recording cut short: its last file is not in the metadata yet.
    bag = _bag(tmp_path / 'b', ['b_0.mcap', 'b_1.mcap'], listed=['b_0.mcap', 'gone.mcap'])
    located = locate_bag(bag)
    assert [f.name for f in located.files] == ['b_0.mcap', 'b_1.mcap']
    assert 'missing: gone.mcap' in located.warnings[0]
    assert 'not listed: b_1.mcap' in located.warnings[0]


def test_unreadable_or_absent_metadata_reads_the_files(tmp_path: Path) -> None:
    bag = _bag(tmp_path / 'b', ['b_0.mcap'])
    (bag / 'metadata.yaml').write_text(': not yaml [')
    located = locate_bag(bag)
    assert located.files == [bag / 'b_0.mcap'] and 'not a readable' in located.warnings[0]
    bare = _bag(tmp_path / 'c', ['c_0.db3'])
    located = locate_bag(bare)
    assert located.storage == 'sqlite3' and 'no metadata.yaml' in located.warnings[0]


def test_compression_is_reported_for_the_reader_to_decide(tmp_path: Path) -> None:
    bag = _bag(tmp_path / 'b', ['b_0.mcap'], listed=['b_0.mcap'], compression='FILE')
    assert locate_bag(bag).compression == 'file'


def test_what_is_not_one_bag_says_so(tmp_path: Path) -> None:
    with pytest.raises(BagFormatError, match='does not exist'):
        locate_bag(tmp_path / 'nowhere')
    (tmp_path / 'notes.txt').write_text('x')
    with pytest.raises(BagFormatError, match='neither a bag directory'):
        locate_bag(tmp_path / 'notes.txt')
    mixed = _bag(tmp_path / 'mixed', ['a.mcap', 'a.db3'])
    with pytest.raises(BagFormatError, match='both .mcap and .db3'):
        locate_bag(mixed)
    run = tmp_path / 'run'
    for i in (2, 10, 1):
        _bag(run / f'part_{i}', [f'part_{i}_0.mcap'])
    with pytest.raises(BagFormatError, match=r'folder of 3 bags .*part_1, part_2, part_10'):
        locate_bag(run)
    assert [p.name for p in find_bags(run)] == ['part_1', 'part_2', 'part_10']


def test_bag_errors_are_input_errors() -> None:
    # The command line maps them to exit code 2 with their message: no re-wrapping needed.
    assert issubclass(BagFormatError, BagError) and issubclass(TopicError, BagError)
    assert issubclass(BagError, InputError) and BagError.exit_code == 2
    assert natural_key(Path('x_10.mcap')) > natural_key(Path('x_9.mcap'))
