"""Habits every `psr` command shares: progress bars on a terminal only, `--out` is a folder,
per-form help of `psr identify`, and the same numbers from local processes and a Dask cluster.
"""

from __future__ import annotations

import io
import json
import socket
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from psr_ros.cli import main as cli_main
from psr_ros.core.derivatives.delay_search import model_from_config
from psr_ros.core.emulation.excitation import impulse_record, write_record_bag
from psr_ros.core.progress import progress_wanted
from psr_ros.core.rig.config import load_rig_config

RIG = Path(__file__).resolve().parents[1] / 'config' / 'rigs' / 'm2370_2dof.yaml'
# A fixed delay makes one identification a single inner fit (about a second).
FIXED_DELAY = ('--delay-min', '0.05', '--delay-max', '0.05')
Run = Callable[..., tuple[int, str, str]]


class FakeTerminal(io.StringIO):
    """A stderr that says it is a terminal and keeps what was drawn on it."""

    def isatty(self) -> bool:
        return True


@pytest.fixture(scope='module')
def bags(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """4 s synthetic impulse bags (+10 and +5 deg, delay 50 ms)."""
    model = model_from_config(load_rig_config(RIG))
    root = tmp_path_factory.mktemp('bags')
    return {name: write_record_bag(impulse_record(model, amplitude_deg=amp, delay=0.05,
                                                  duration=4.0, seed=seed), root / name)
            for name, amp, seed in (('plus10', 10.0, 1), ('plus5', 5.0, 2))}


@pytest.fixture
def on_terminal(monkeypatch: pytest.MonkeyPatch) -> Run:
    """Run `psr ARGS...` in-process with stderr a terminal; returns (code, stdout, stderr)."""

    def run(*argv: object) -> tuple[int, str, str]:
        out, err = io.StringIO(), FakeTerminal()
        monkeypatch.setattr(sys, 'stdout', out)
        monkeypatch.setattr(sys, 'stderr', err)
        try:
            code = cli_main.main([str(a) for a in argv])
        except SystemExit as stop:
            code = int(stop.code or 0)
        finally:
            monkeypatch.undo()
        return code, out.getvalue(), err.getvalue()

    return run


@pytest.fixture(scope='module')
def scheduler() -> Iterator[str]:
    """A Dask cluster of threads in this process (no worker start-up), kept for the module."""
    from distributed import LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=2, processes=False,
                      dashboard_address=None) as cluster:
        yield cluster.scheduler_address


# -- progress ---------------------------------------------------------------------------------


def test_progress_is_shown_on_a_terminal_only(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(sys, 'stderr', FakeTerminal())
    assert progress_wanted() and not progress_wanted(quiet=True)
    monkeypatch.setattr(sys, 'stderr', io.StringIO())  # a pipe or a file
    assert not progress_wanted() and progress_wanted(forced=True)


def test_identify_draws_progress_on_a_terminal_and_not_quiet(
        on_terminal: Run, psr: Run, bags: dict[str, Path], tmp_path: Path) -> None:
    argv = ('identify', bags['plus10'], '--rig', RIG, '--out', tmp_path / 'fit', *FIXED_DELAY,
            '--no-figures')
    code, _, err = on_terminal(*argv)
    assert code == 0, err
    assert 'delay refinement' in err and 'delay 50.00 ms' in err
    code, _, err = on_terminal(*argv, '--quiet')
    assert code == 0 and err == ''
    code, _, err = psr(*argv)  # stderr captured: not a terminal
    assert code == 0 and err == ''
    code, _, err = psr(*argv, '--progress')
    assert code == 0 and 'delay refinement' in err


def test_campaign_and_sensitivity_count_their_fits(on_terminal: Run, bags: dict[str, Path],
                                                   tmp_path: Path) -> None:
    code, _, err = on_terminal('identify', 'campaign', bags['plus10'], bags['plus5'], '--rig',
                               RIG, '--out', tmp_path / 'camp', *FIXED_DELAY, '--workers', '1',
                               '--no-figures')
    assert code == 0, err
    assert 'campaign' in err and '2/2' in err
    code, _, err = on_terminal('identify', 'sensitivity', bags['plus10'], '--rig', RIG,
                               '--out', tmp_path / 'sens', *FIXED_DELAY, '--variables', 'I_yy',
                               '--workers', '1', '--no-figures')
    assert code == 0, err
    assert 'perturbed fits' in err and '2/2' in err


# -- --out ------------------------------------------------------------------------------------


@pytest.mark.parametrize('argv', [
    ['identify', 'BAG', '--rig', str(RIG)],
    ['identify', 'sensitivity', 'BAG', '--rig', str(RIG)],
    ['identify', 'campaign', 'BAG', '--rig', str(RIG)],
    ['identify', 'tare', 'CSV'],
    ['analyze', 'sweep', 'BAG'],
    ['analyze', 'phase', 'BAG', '--delta-e', '-15'],
    ['analyze', 'dwells', 'BAG'],
    ['model', 'simulate', '--delta-e', '-20', '--theta0', '25', '--t-end', '1'],
    ['model', 'cm-surface', '--delta-e', '-20'],
    ['model', 'build', 'BAG'],
    ['model', 'validate', '--table', 'T', '--bag', 'BAG'],
    ['continue', '--model', 'estimator', '--from', '-3', '--to', '-1'],
    ['record'],
    ['demo'],
    ['bag', 'export', 'BAG'],
], ids=lambda argv: ' '.join(w for w in argv[:2] if not w.startswith('-')))
def test_out_is_a_folder_and_a_file_is_refused(psr: Run, tmp_path: Path,
                                               argv: list[str]) -> None:
    existing = tmp_path / 'result.json'
    existing.write_text('{}')
    code, _, err = psr(*argv, '--out', existing)
    assert code == 2
    assert f'{existing} is a file' in err and f'--out {tmp_path / "result"}' in err
    assert existing.read_text() == '{}'


def test_removed_plot_option_says_where_the_figure_goes(psr: Run, tmp_path: Path) -> None:
    code, _, err = psr('model', 'build', 'BAG', '--out', tmp_path, '--plot', tmp_path / 'x.png')
    assert code == 2 and 'DIR/table.png' in err and '--no-figures' in err


def test_bag_export_takes_its_folder_once(psr: Run, tmp_path: Path) -> None:
    code, _, err = psr('bag', 'export', tmp_path / 'bag')
    assert code == 2 and '--out DIR' in err
    code, _, err = psr('bag', 'export', tmp_path / 'bag', tmp_path / 'a', '--out', tmp_path)
    assert code == 2 and 'once' in err


# -- identify forms ---------------------------------------------------------------------------


def help_of(psr: Run, *argv: str) -> str:
    code, out, _ = psr(*argv, '--help')
    assert code == 0
    return out


@pytest.mark.parametrize(('form', 'listed', 'absent'), [
    ('derivatives', {'--fix', '--delay-min', '--quiet'},
     {'--fraction', '--workers', '--scheduler', '--area'}),
    ('sensitivity', {'--fraction', '--variables', '--refine-delay', '--workers', '--scheduler'},
     {'--area', '--dynamic-pressure'}),
    ('campaign', {'--workers', '--scheduler', '--fix'}, {'--fraction', '--area'}),
    ('tare', {'--dynamic-pressure', '--area', '--rig'},
     {'--fraction', '--workers', '--fix', '--quiet'}),
])
def test_each_identify_form_lists_only_its_options(psr: Run, form: str, listed: set[str],
                                                   absent: set[str]) -> None:
    text = help_of(psr, 'identify', form)
    assert text.startswith(f'usage: psr identify {form}')
    assert all(flag in text for flag in listed), listed
    assert not [flag for flag in absent if flag in text]


def test_identify_help_lists_the_forms(psr: Run) -> None:
    text = help_of(psr, 'identify')
    assert all(form in text for form in ('derivatives', 'sensitivity', 'campaign', 'tare'))
    assert text.split('options:')[1].split() == ['-h,', '--help', 'show', 'this', 'help',
                                                 'message', 'and', 'exit']


def test_misplaced_words_are_named(psr: Run, bags: dict[str, Path], tmp_path: Path) -> None:
    code, _, err = psr('identify', bags['plus10'], '--rig', RIG, '--out', tmp_path,
                       '--workers', '2')
    assert code == 2
    assert ('--workers does not apply to `psr identify BAG`; it is an option of '
            '`psr identify sensitivity` or `psr identify campaign`') in err
    code, _, err = psr('identify', '--rig', RIG, 'campaign', bags['plus10'], '--out', tmp_path)
    assert code == 2 and 'put the form first' in err


# -- Dask -------------------------------------------------------------------------------------


def without_timing(doc: Any) -> Any:
    """The document less its wall times (the only numbers allowed to differ)."""
    if isinstance(doc, dict):
        return {k: without_timing(v) for k, v in doc.items() if k not in ('elapsed_s', 'elapsed')}
    if isinstance(doc, list):
        return [without_timing(v) for v in doc]
    return doc


@pytest.mark.parametrize(('form', 'inputs', 'local_workers', 'document'), [
    ('campaign', ('plus10', 'plus5'), '2', 'campaign.json'),
    ('sensitivity', ('plus10', '--variables', 'I_yy', 'alpha'), '1', 'sensitivity.json'),
])
def test_a_cluster_gives_the_numbers_of_local_processes(
        psr: Run, scheduler: str, bags: dict[str, Path], tmp_path: Path, form: str,
        inputs: tuple[str, ...], local_workers: str, document: str) -> None:
    common = ('identify', form, *(bags.get(word, word) for word in inputs), '--rig', RIG,
              *FIXED_DELAY, '--no-figures')
    code, _, err = psr(*common, '--out', tmp_path / 'local', '--workers', local_workers)
    assert code == 0, err
    code, _, err = psr(*common, '--out', tmp_path / 'dask', '--scheduler', scheduler)
    assert code == 0, err
    local, dask = (json.loads((tmp_path / name / document).read_text())
                   for name in ('local', 'dask'))
    assert without_timing(dask) == without_timing(local)  # bit for bit
    assert dask != without_timing(dask)  # the wall time was there to leave out


def test_unreachable_scheduler_is_bad_input(psr: Run, bags: dict[str, Path], tmp_path: Path,
                                            monkeypatch: pytest.MonkeyPatch) -> None:
    import psr_ros.dask_jobs

    monkeypatch.setattr(psr_ros.dask_jobs, 'CONNECT_TIMEOUT', 0.5)
    with socket.socket() as probe:  # a port nobody listens on
        probe.bind(('127.0.0.1', 0))
        address = f'tcp://127.0.0.1:{probe.getsockname()[1]}'
    code, _, err = psr('identify', 'campaign', bags['plus10'], '--rig', RIG, '--out', tmp_path,
                       *FIXED_DELAY, '--scheduler', address)
    assert code == 2
    assert f'--scheduler {address}: no Dask scheduler answered' in err
    assert 'leave --scheduler out' in err


def test_without_scheduler_distributed_is_not_imported() -> None:
    import subprocess

    script = ('import sys; import psr_ros.core.derivatives.campaigns; '
              'from psr_ros.cli.main import build_parser; build_parser(); '
              'print(sorted(m for m in ("dask", "distributed") if m in sys.modules))')
    done = subprocess.run([sys.executable, '-c', script], capture_output=True, text=True,
                          timeout=60)
    assert done.stdout.strip() == '[]', done.stderr
