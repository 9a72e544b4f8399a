"""`psr identify BAG | sensitivity | campaign | tare` through the real `psr` entry point."""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import yaml

from psr_ros.core.derivatives.delay_search import model_from_config
from psr_ros.core.derivatives.results import PARAMETER_NAMES
from psr_ros.core.emulation.excitation import impulse_record, write_record_bag
from psr_ros.core.rig.config import load_rig_config

RIG = Path(__file__).resolve().parents[1] / 'config' / 'rigs' / 'm2370_2dof.yaml'
Run = Callable[..., tuple[int, str, str]]
CONTRACT_KEYS = {'parameters', 'delay', 'cost', 'n_samples', 'correlation', 'fit',
                 'delay_profile'}
QUICK = ('--delay-min', '0.03', '--delay-max', '0.07', '--quiet')


@pytest.fixture(scope='module')
def bags(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """8 s synthetic impulse bags (+10 and +5 deg, delay 50 ms, 0.05 deg noise)."""
    model = model_from_config(load_rig_config(RIG))
    root = tmp_path_factory.mktemp('bags')
    out = {}
    for name, amp, seed in (('plus10', 10.0, 1), ('plus5', 5.0, 2)):
        rec = impulse_record(model, amplitude_deg=amp, delay=0.05, duration=8.0, seed=seed)
        out[name] = write_record_bag(rec, root / name)
    return out


def test_identify_writes_the_contract(psr: Run, bags: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / 'fit'
    code, stdout, stderr = psr('identify', bags['plus10'], '--rig', RIG, '--out', out, *QUICK,
                               '--fix', 'CLV=0', 'CmV=0')
    assert code == 0, stderr
    doc = json.loads((out / 'derivatives.json').read_text())
    assert set(doc) == CONTRACT_KEYS
    assert list(doc['parameters']) == list(PARAMETER_NAMES)
    for entry in doc['parameters'].values():
        assert set(entry) == {'value', 'std_error', 'ci95', 'at_bound'}
        assert isinstance(entry['at_bound'], bool) and len(entry['ci95']) == 2
    assert doc['parameters']['CLV'] == {'value': 0.0, 'std_error': 0.0, 'ci95': [0.0, 0.0],
                                        'at_bound': False}
    assert set(doc['delay']) == {'value', 'std_error'}
    assert abs(doc['delay']['value'] - 0.05) < 2e-3
    assert set(doc['fit']) == {'r2_theta', 'r2_gamma'}
    assert set(doc['correlation']) == {'names', 'matrix'}
    assert len(doc['correlation']['names']) == 10 == len(doc['correlation']['matrix'])
    assert doc['n_samples'] == 8001
    assert all(len(p) == 2 for p in doc['delay_profile'])
    assert doc['parameters']['Cma']['value'] == pytest.approx(-0.35, rel=0.02)
    for name in ('fit.png', 'loads.png', 'identification.json'):
        assert (out / name).is_file(), name
    assert 'delay' in stdout


@pytest.mark.parametrize('argv, needle', [
    (['identify', '{bag}missing', '--rig', RIG, '--out', '{out}'], 'does not exist'),
    (['identify', '{bag}', '--out', '{out}'], '--rig'),
    (['identify', '{bag}', '--rig', RIG, '--out', '{out}', '--fix', 'Cxx=1'],
     'unknown parameter'),
    (['identify', '{bag}', '--rig', RIG, '--out', '{out}', '--t-start', '50', '--t-end', '60'],
     'outside the record'),
    (['identify', '{bag}', '--rig', RIG, '--out', '{out}', '--delay-min', '0.3',
      '--delay-max', '0.1'], 'delay range'),
    (['identify', '{bag}', '--rig', RIG, '--out', '{out}', '--delay-max', '1e9'],
     'coarse fits'),
    (['identify', '{bag}', '--rig', RIG, '--out', '{out}', '--delay-max', '15'],
     'not below half the record'),
    (['identify', '{bag}', '--rig', RIG, '--out', '{out}', '--fraction', '0.1'],
     'does not apply'),
    (['identify', '{bag}', '--rig', RIG], '--out'),
    (['identify', 'tare', '--out', '{out}'], 'CSV'),
])
def test_bad_input_exits_2(psr: Run, bags: dict[str, Path], tmp_path: Path, argv: list,
                           needle: str) -> None:
    filled = [str(a).format(bag=bags['plus10'], out=tmp_path / 'o') for a in argv]
    code, _, stderr = psr(*filled)
    assert code == 2
    assert needle in stderr


def test_sensitivity(psr: Run, bags: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / 'sens'
    code, _, stderr = psr('identify', 'sensitivity', bags['plus10'], '--rig', RIG, '--out', out,
                          '--delay-min', '0.05', '--delay-max', '0.05', '--quiet',
                          '--variables', 'I_yy', 'alpha', '--workers', '2')
    assert code == 0, stderr
    doc = json.loads((out / 'sensitivity.json').read_text())
    assert set(doc['variables']) == {'I_yy', 'alpha'}
    plus = doc['variables']['I_yy']['plus']
    assert plus['relative']['Cma'] == pytest.approx(0.05, abs=1e-3)
    assert (out / 'sensitivity.png').is_file() and (out / 'derivatives.json').is_file()


def test_campaign(psr: Run, bags: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / 'camp'
    code, stdout, stderr = psr('identify', 'campaign', bags['plus10'], bags['plus5'], '--rig',
                               RIG, '--out', out, '--delay-min', '0.05', '--delay-max', '0.05')
    assert code == 0, stderr
    doc = json.loads((out / 'campaign.json').read_text())
    amps = [r['amplitude_deg'] for r in doc['records']]
    assert amps == pytest.approx([5.0, 10.0])
    for row in doc['records']:
        assert set(row['parameters']) == set(PARAMETER_NAMES)
        assert row['parameters']['Cme']['value'] == pytest.approx(-1.0, rel=0.02)
    assert (out / 'campaign.png').is_file()


def test_tare_fit(psr: Run, tmp_path: Path) -> None:
    cfg = load_rig_config(RIG)
    qs = cfg.air.dynamic_pressure * cfg.strut.frontal_area
    lift_poly, drag_poly = (0.844, 0.001, -0.927, -0.018), (-0.845, 0.017, 0.791)
    path = tmp_path / 'tare.csv'
    rng = np.random.default_rng(0)
    with path.open('w', newline='') as f:
        w = csv.writer(f)
        w.writerow(['gamma_deg', 'lift', 'drag'])
        for g_deg in range(-40, 41, 10):
            g = math.radians(g_deg)
            w.writerow([g_deg, np.polyval(lift_poly, g) * qs + rng.normal(0, 0.01),
                        np.polyval(drag_poly, g) * qs + rng.normal(0, 0.01)])
    out = tmp_path / 'tare'
    code, _, stderr = psr('identify', 'tare', path, '--rig', RIG, '--out', out)
    assert code == 0, stderr
    strut = yaml.safe_load((out / 'strut_tare.yaml').read_text())['strut']
    np.testing.assert_allclose(strut['lift_poly'], lift_poly, atol=5e-3)
    np.testing.assert_allclose(strut['drag_poly'], drag_poly, atol=5e-3)
    doc = json.loads((out / 'strut_tare.json').read_text())
    assert doc['n_points'] == 9 and doc['lift_rms'] < 1e-2
    assert (out / 'strut_tare.png').is_file()
    bad = tmp_path / 'bad.csv'
    bad.write_text('angle,lift,drag\n0,1,2\n')
    code, _, stderr = psr('identify', 'tare', bad, '--rig', RIG, '--out', out)
    assert code == 2 and 'gamma_deg' in stderr
