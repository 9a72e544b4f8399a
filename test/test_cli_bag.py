"""Tests of `psr bag info|recover|export`: output, JSON and exit codes."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from psr_ros.cli import bag as bag_cli
from psr_ros.cli import main as cli_main
from psr_ros.core.bag.types import RIG_SAMPLE, rig_sample_cdr
from psr_ros.core.bag.writer import BagRecorder

T0 = 1_700_000_000_000_000_000
RIG = '/psr/rig/sample'


@pytest.fixture(autouse=True)
def bag_command(monkeypatch: pytest.MonkeyPatch) -> None:
    # Only the bag group, whether or not main.py registers it yet.
    monkeypatch.setattr(cli_main, '_command_modules', lambda: [bag_cli])


def psr(*argv: str) -> int:
    return cli_main.main(list(argv))


def payload(i: int) -> bytes:
    return rig_sample_cdr(T0 + i * 1_000_000, seq=i, theta=0.1, q=0.2, delta_e=0.01,
                          delta_e_cmd=0.02, airspeed=12.0, status=1)


def crashed_bag(root: Path) -> Path:
    """A recorder killed after 250 messages, checkpointing every 100 (files copied live)."""
    live = root / 'live'
    rec = BagRecorder(live, checkpoint_messages=100, checkpoint_seconds=None)
    rec.open()
    h = rec.add_topic(RIG, RIG_SAMPLE)
    for i in range(250):
        rec.write(h, T0 + i * 1_000_000, payload(i))
    bag = root / 'crashed'
    bag.mkdir()
    for f in live.iterdir():
        (bag / f.name).write_bytes(f.read_bytes())
    rec.abort()
    return bag


def test_help_everywhere(capsys: pytest.CaptureFixture[str]) -> None:
    for argv in (
        ['bag', '--help'],
        ['bag', 'info', '--help'],
        ['bag', 'recover', '--help'],
        ['bag', 'export', '--help'],
    ):
        with pytest.raises(SystemExit) as exc:
            psr(*argv)
        assert exc.value.code == 0
        assert 'usage: psr bag' in capsys.readouterr().out


def test_missing_bag_is_exit_2_naming_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    missing = tmp_path / 'no_such_bag'
    for action in ('info', 'recover'):
        assert psr('bag', action, str(missing)) == 2
        err = capsys.readouterr().err
        assert f'psr bag: bag {missing} does not exist' in err
    assert psr('bag', 'export', str(missing), str(tmp_path / 'out')) == 2
    assert str(missing) in capsys.readouterr().err


def test_info_recover_export(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bag = crashed_bag(tmp_path)
    assert psr('bag', 'info', str(bag)) == 0
    out = capsys.readouterr().out
    assert 'Metadata:     missing; needs recovery' in out and RIG in out
    assert psr('bag', 'info', '--json', str(bag)) == 0
    info = json.loads(capsys.readouterr().out)
    assert info['needs_recovery'] and info['topics'][0]['count'] == 200
    assert info['topics'][0]['seq']['gaps'] == 0

    assert psr('bag', 'recover', str(bag)) == 0
    out = capsys.readouterr().out
    assert 'recovered 200 messages' in out and 'live.mcap.damaged' in out
    assert psr('bag', 'recover', '--json', str(bag)) == 0
    again = json.loads(capsys.readouterr().out)
    assert again['recovered'] is False and again['messages'] == {RIG: 200}

    out_dir = tmp_path / 'csv'
    assert psr('bag', 'export', str(bag), str(out_dir), '--format', 'csv') == 0
    assert 'psr.rig.sample.csv' in capsys.readouterr().out
    assert (out_dir / 'psr.rig.sample.csv').read_text().count('\n') == 201
    assert psr('bag', 'export', str(bag), str(out_dir), '--format', 'csv') == 2
    assert 'exists already' in capsys.readouterr().err
    assert psr('bag', 'export', str(bag), str(out_dir), '--topic', '/nope') == 2
    assert 'topics present: /psr/rig/sample' in capsys.readouterr().err


def test_split_folder_is_shown_bag_by_bag(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with BagRecorder(tmp_path / 'run', split_seconds=0.1) as rec:
        h = rec.add_topic(RIG, RIG_SAMPLE)
        for i in range(150):
            rec.write(h, T0 + i * 1_000_000, payload(i))
    assert psr('bag', 'info', '--json', '--no-seq', str(tmp_path / 'run')) == 0
    infos = json.loads(capsys.readouterr().out)
    assert [i['message_count'] for i in infos] == [100, 50]
    assert psr('bag', 'recover', str(tmp_path / 'run')) == 0
    assert capsys.readouterr().out.count('nothing to do') == 2


def test_info_exits_1_naming_a_damaged_chunk_and_recover_drops_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import struct

    bag = tmp_path / 'bag'
    with BagRecorder(bag, checkpoint_messages=100, checkpoint_seconds=None) as rec:
        h = rec.add_topic(RIG, RIG_SAMPLE)
        for i in range(300):
            rec.write(h, T0 + i * 1_000_000, rig_sample_cdr(T0 + i * 1_000_000, seq=i,
                                                             theta=0.002 * i))
    mcap = bag / 'bag.mcap'
    data = bytearray(mcap.read_bytes())
    at = data.find(struct.pack('<d', 0.002 * 150))  # in chunk 1
    data[at + 7] ^= 0x40
    mcap.write_bytes(bytes(data))

    assert psr('bag', 'info', '--no-seq', str(bag)) == 1
    out = capsys.readouterr().out
    assert re.search(rf'Damage: +{re.escape(str(mcap))}: chunk 1 at byte \d+: CRC mismatch', out)
    assert 'it holds 100 message(s) (/psr/rig/sample: 100)' in out
    assert f'run psr bag recover {bag}' in out
    assert psr('bag', 'info', '--json', '--no-seq', str(bag)) == 1
    (damage,) = json.loads(capsys.readouterr().out)['damage']
    assert damage['chunk'] == 1 and damage['file'] == str(mcap)

    assert psr('bag', 'recover', str(bag)) == 0
    out = capsys.readouterr().out
    assert 'recovered 200 messages' in out and 'lost /psr/rig/sample: 100 messages' in out
    assert 'dropped ' in out and 'chunk 1 at byte' in out
    assert psr('bag', 'info', '--no-seq', str(bag)) == 0
    assert 'Damage:' not in capsys.readouterr().out
