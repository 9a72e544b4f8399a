"""`psr continue`: the JSON contract, the figure, the overlay and the exit codes."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from psr_ros.cli import continuation
from psr_ros.core.continuation.diagram import bifurcation_diagram
from psr_ros.core.continuation.problems import estimator_problem
from psr_ros.core.limit_cycle.table import load_table
from psr_ros.errors import InputError, PsrError
from psr_ros.figures.continuation import continuation_figure
from psr_ros.paths import config_directory

TABLE = str(config_directory() / 'models' / 'hawk_table1.yaml')
RIG2 = str(config_directory() / 'rigs' / 'm2370_2dof.yaml')


def run(argv: list[str]) -> int:
    """Parse and run like `psr` does (exit code from the handler or the error)."""
    parser = argparse.ArgumentParser(prog='psr')
    sub = parser.add_subparsers(dest='command', required=True)
    continuation.register(sub)
    args = parser.parse_args(['continue', *argv])
    try:
        return args.handler(args)
    except PsrError as error:
        return error.exit_code


def test_estimator_json_figure_overlay(tmp_path: Path):
    sweep = tmp_path / 'sweep'
    sweep.mkdir()
    (sweep / 'bifurcation.json').write_text(json.dumps({'points': [
        {'delta_e_deg': -20.0, 'theta_deg': 29.0, 'kind': 'cycle_max', 'direction': 'down'},
        {'delta_e_deg': -22.0, 'theta_deg': 26.0, 'kind': 'fixed_point', 'direction': 'up'}]}))
    out = tmp_path / 'out'
    code = run(['--model', 'estimator', '--table', TABLE, '--from', '-25', '--to', '0',
                '--out', str(out), '--overlay', str(sweep)])
    assert code == 0
    doc = json.loads((out / 'continuation.json').read_text())
    kinds = [b['kind'] for b in doc['branches']]
    assert kinds[0] == 'equilibrium' and kinds.count('cycle') == 2
    for b in doc['branches']:
        for p in b['points']:
            assert {'delta_e_deg', 'theta_deg', 'amplitude_deg', 'stable'} <= set(p)
    types = sorted(s['type'] for s in doc['special_points'])
    assert types == ['cyclic_fold', 'hopf_subcritical', 'hopf_supercritical',
                     'hopf_supercritical']
    hopf = next(s for s in doc['special_points'] if s['type'] == 'hopf_subcritical')
    assert hopf['delta_e_deg'] == pytest.approx(-19.5, abs=0.05)
    assert (out / 'continuation.png').stat().st_size > 10_000


def test_figure_title_names_the_table_and_delta_e_falls_to_the_right() -> None:
    setup = estimator_problem(load_table(TABLE))
    assert setup.description == f'tanh-envelope model of {Path(TABLE).name}'
    result = bifurcation_diagram(setup.problem, setup.equilibrium_guess(-0.1), -0.1, (-0.12, -0.08))
    ax = continuation_figure(result, title=setup.description).axes[0]
    left, right = ax.get_xlim()
    assert left > right
    assert ax.get_title() == setup.description


def test_psr2dof_with_derivatives(tmp_path: Path):
    deriv = tmp_path / 'id.json'
    deriv.write_text(json.dumps({'parameters': {'Cma': {'value': -0.4}, 'Cmq': {'value': -6.0}}}))
    out = tmp_path / 'out'
    code = run(['--model', 'psr2dof', '--rig', RIG2, '--derivatives', str(deriv),
                '--from', '-3', '--to', '-1', '--out', str(out)])
    assert code == 0
    doc = json.loads((out / 'continuation.json').read_text())
    eq = doc['branches'][0]
    assert eq['kind'] == 'equilibrium' and all(p['stable'] for p in eq['points'])
    assert eq['points'][0]['delta_e_deg'] == pytest.approx(-3.0)


@pytest.mark.parametrize('argv', [
    ['--model', 'estimator', '--from', '-25', '--to', '0'],                    # no --table
    ['--model', 'estimator', '--table', TABLE, '--from', '-40', '--to', '0'],  # out of range
    ['--model', 'estimator', '--table', TABLE, '--from', '-5', '--to', '-5'],
    ['--model', 'estimator', '--table', TABLE, '--param', 'speed', '--from', '-5', '--to', '0'],
    ['--model', 'estimator', '--table', 'nope.yaml', '--from', '-5', '--to', '0'],
    ['--model', 'emulator', '--from', '-5', '--to', '0'],                      # no --rig
])
def test_bad_input_exits_2(tmp_path: Path, argv: list[str]):
    assert run([*argv, '--out', str(tmp_path / 'o')]) == 2


def test_bad_derivatives_and_overlay(tmp_path: Path):
    bad = tmp_path / 'bad.json'
    bad.write_text('{"parameters": {"Cma": {"value": "x"}}}')
    assert run(['--model', 'psr2dof', '--rig', RIG2, '--derivatives', str(bad), '--from', '-3',
                '--to', '-1', '--out', str(tmp_path / 'o')]) == 2
    assert run(['--model', 'estimator', '--table', TABLE, '--from', '-5', '--to', '0',
                '--overlay', str(tmp_path), '--out', str(tmp_path / 'o')]) == 2
    with pytest.raises(InputError):
        continuation._load_overlay(tmp_path / 'missing')
