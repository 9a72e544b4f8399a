"""FitNode in-process: a fit served without blocking its executor, and every bad request."""

from __future__ import annotations

import json
import math
import threading
import time
from pathlib import Path

import pytest
import yaml
from psr_interfaces.srv import FitDerivatives
from rclpy.executors import MultiThreadedExecutor
from rclpy.parameter import Parameter
from rosbags.rosbag2 import Writer
from rosbags.rosbag2.enums import StoragePlugin
from std_msgs.msg import String

from psr_ros.core.bag_types import psr_typestore
from psr_ros.core.excitation import impulse_record, write_record_bag
from psr_ros.core.identification import PARAMETER_NAMES, model_from_config
from psr_ros.core.rig_config import load_rig_config
from psr_ros.nodes.fit_node import FitNode

RIG = Path(__file__).resolve().parents[1] / 'config' / 'rigs' / 'm2370_2dof.yaml'
NS = '/psr_test'
SERVICE = f'{NS}/fit/derivatives'


@pytest.fixture(scope='module')
def bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    model = model_from_config(load_rig_config(RIG))
    rec = impulse_record(model, delay=0.05, duration=8.0, seed=7)
    return write_record_bag(rec, tmp_path_factory.mktemp('fitnode') / 'impulse')


def request(bag_path: Path | str, rig: Path | str = RIG, **fields: float) -> object:
    req = FitDerivatives.Request()
    req.bag_path = str(bag_path)
    req.rig_config = str(rig)
    for name, value in fields.items():
        setattr(req, name, float(value))
    return req


def test_fit_runs_off_the_executor_and_reports(ros, bag: Path, tmp_path: Path) -> None:
    overrides = [Parameter('report_dir', value=str(tmp_path / 'reports')),
                 Parameter('write_figures', value=False)]
    node = FitNode(context=ros.context, namespace=NS, parameter_overrides=overrides)
    # The node's own multi-threaded executor, as in main(): the probe keeps spinning the
    # harness executor and sees progress while the request is still pending.
    executor = MultiThreadedExecutor(num_threads=2, context=ros.context)
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    try:
        progress = ros.collect(String, f'{NS}/fit/progress')
        client = ros.probe.create_client(FitDerivatives, SERVICE)
        assert ros.spin_until(client.service_is_ready, 10.0)
        future = client.call_async(request(bag, delay_min=0.03, delay_max=0.07))
        assert ros.spin_until(lambda: len(progress) > 0 or future.done(), 60.0)
        assert not future.done(), 'progress should arrive while the fit is still running'
        assert ros.spin_until(future.done, 60.0)
        res = future.result()
    finally:
        executor.shutdown()
        spinner.join(timeout=10.0)
        node.destroy_node()
    assert res.success, res.message
    assert list(res.names) == list(PARAMETER_NAMES)
    assert len(res.values) == len(res.std_errors) == 12
    values = dict(zip(res.names, res.values))
    assert values['Cma'] == pytest.approx(-0.35, rel=0.02)
    assert abs(res.delay - 0.05) < 2e-3 and 0.0 < res.delay_std_error < 1e-3
    assert math.isfinite(res.cost) and res.cost > 0
    report = Path(res.report_path)
    assert report.is_file() and report.parent.parent == tmp_path / 'reports'
    assert json.loads(report.read_text())['parameters']['Cma']['value'] == values['Cma']
    stages = [json.loads(m.data)['stage'] for m in progress]
    assert stages[-1] == 'done' and 'grid' in stages and 'refine' in stages


def _bag_without_rig_samples(path: Path) -> Path:
    ts = psr_typestore()
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection('/chatter', 'std_msgs/msg/String', typestore=ts)
        msg = ts.types['std_msgs/msg/String'](data='hello')
        w.write(conn, 1, ts.serialize_cdr(msg, 'std_msgs/msg/String'))
    return path


def _rig_with_unknown_key(path: Path) -> Path:
    doc = yaml.safe_load(RIG.read_text())
    doc['rig']['aero']['Cxx'] = 1.0
    path.write_text(yaml.safe_dump(doc))
    return path


@pytest.mark.parametrize('case, needle', [
    ('missing bag', 'does not exist'),
    ('no rig samples', 'RigSample'),
    ('window outside', 'outside the record'),
    ('unknown config key', 'rig.aero.Cxx'),
    ('no rig config', 'rig_config'),
    ('bad delay range', 'delay range'),
])
def test_bad_requests_fail_with_a_fix(ros, bag: Path, tmp_path: Path, case: str,
                                      needle: str) -> None:
    node = ros.add(FitNode(context=ros.context, namespace=NS, parameter_overrides=[
        Parameter('report_dir', value=str(tmp_path / 'reports'))]))
    req = {
        'missing bag': lambda: request(tmp_path / 'nope'),
        'no rig samples': lambda: request(_bag_without_rig_samples(tmp_path / 'chatter')),
        'window outside': lambda: request(bag, t_start=100.0, t_end=120.0),
        'unknown config key': lambda: request(bag, _rig_with_unknown_key(tmp_path / 'r.yaml')),
        'no rig config': lambda: request(bag, ''),
        'bad delay range': lambda: request(bag, delay_min=0.3, delay_max=0.1),
    }[case]()
    res = ros.call(FitDerivatives, SERVICE, req, timeout=20.0)
    assert not res.success
    assert needle in res.message, res.message
    assert list(res.values) == [] and res.report_path == ''
    assert node.last_result is None
    assert not (tmp_path / 'reports').exists()


def test_limit_cycle_model_service_builds_a_loadable_table(ros, tmp_path: Path) -> None:
    from psr_interfaces.srv import BuildLimitCycleModel

    from psr_ros.core.limit_cycle_table import load_table
    from psr_ros.core.sweep_simulation import SweepProfile, simulate_record, write_bag

    deg = math.pi / 180
    profile = SweepProfile.round_trip(0.0, -25.0 * deg, 2 * 25.0 * deg / 3600.0)
    sweep_bag = write_bag(simulate_record(profile, seed=7), tmp_path / 'sweep')
    ros.add(FitNode(context=ros.context, namespace=NS, parameter_overrides=[
        Parameter('report_dir', value=str(tmp_path / 'reports'))]))
    service = f'{NS}/fit/limit_cycle_model'
    table = (tmp_path / 'reports' / 'tables' / 'table.yaml').resolve()
    response = ros.call(BuildLimitCycleModel, service, BuildLimitCycleModel.Request(
        bag_paths=[str(sweep_bag)], output_table='tables/table.yaml'), timeout=120)
    assert response.success, response.message
    assert response.table_path == str(table)
    model = load_table(table)
    assert any(b.kind == 'fold' for b in model.bifurcations)
    bad = ros.call(BuildLimitCycleModel, service, BuildLimitCycleModel.Request(
        bag_paths=[str(tmp_path / 'nowhere')], output_table=str(table)))
    assert not bad.success and 'not found' in bad.message
    empty = ros.call(BuildLimitCycleModel, service, BuildLimitCycleModel.Request())
    assert not empty.success and 'bag_paths' in empty.message


@pytest.mark.parametrize('output_table, needle', [
    ('../escaped.yaml', 'outside the report folder'),
    ('created/by/../../../a/t.yaml', 'outside the report folder'),
    ('/etc/psr_table.yaml', 'outside the report folder'),
    ('table.txt', 'must end in'),
    ('existing.yaml', 'exists'),
])
def test_limit_cycle_model_output_stays_in_report_dir(ros, tmp_path: Path, output_table: str,
                                                      needle: str) -> None:
    from psr_interfaces.srv import BuildLimitCycleModel

    from psr_ros.core.sweep_simulation import SweepProfile, simulate_record, write_bag

    deg = math.pi / 180
    sweep_bag = write_bag(simulate_record(SweepProfile.round_trip(0.0, -2 * deg, 0.01 * deg),
                                          seed=1), tmp_path / 'sweep')
    reports = tmp_path / 'reports'
    reports.mkdir()
    (reports / 'existing.yaml').write_text('kept: true\n')
    ros.add(FitNode(context=ros.context, namespace=NS, parameter_overrides=[
        Parameter('report_dir', value=str(reports))]))
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob('*'))
    response = ros.call(BuildLimitCycleModel, f'{NS}/fit/limit_cycle_model',
                        BuildLimitCycleModel.Request(bag_paths=[str(sweep_bag)],
                                                     output_table=output_table), timeout=60)
    assert not response.success and needle in response.message, response.message
    assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob('*')) == before, \
        'nothing was created or overwritten'
    assert (reports / 'existing.yaml').read_text() == 'kept: true\n'
    assert not Path('/etc/psr_table.yaml').exists()


def test_a_delay_range_beyond_the_record_is_refused_at_once(ros, bag: Path,
                                                           tmp_path: Path) -> None:
    ros.add(FitNode(context=ros.context, namespace=NS, parameter_overrides=[
        Parameter('report_dir', value=str(tmp_path / 'reports'))]))
    started = time.monotonic()
    res = ros.call(FitDerivatives, SERVICE, request(bag, delay_min=0.01, delay_max=1e9),
                   timeout=20.0)
    assert not res.success and 'more than 1000 coarse fits' in res.message, res.message
    assert time.monotonic() - started < 5.0
