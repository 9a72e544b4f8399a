"""FitNode in-process: a fit served without blocking its executor, and every bad request."""

from __future__ import annotations

import json
import math
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
import yaml
from action_msgs.msg import GoalStatus
from diagnostic_msgs.msg import DiagnosticStatus
from psr_interfaces.action import BuildModel, Identify
from psr_interfaces.srv import FitDerivatives
from rclpy.action import ActionClient
from rclpy.executors import MultiThreadedExecutor
from rclpy.parameter import Parameter
from rosbags.rosbag2 import Writer
from rosbags.rosbag2.enums import StoragePlugin

from psr_ros.core.bag.types import psr_typestore
from psr_ros.core.derivatives.delay_search import model_from_config
from psr_ros.core.derivatives.results import PARAMETER_NAMES
from psr_ros.core.emulation.excitation import impulse_record, write_record_bag
from psr_ros.core.rig.config import load_rig_config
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


@contextmanager
def fit_node_spinning(ros, tmp_path: Path) -> Iterator[FitNode]:
    """A FitNode on its own multi-threaded executor, as in main()."""
    overrides = [Parameter('report_dir', value=str(tmp_path / 'reports')),
                 Parameter('write_figures', value=False)]
    node = FitNode(context=ros.context, namespace=NS, parameter_overrides=overrides)
    executor = MultiThreadedExecutor(num_threads=2, context=ros.context)
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    try:
        yield node
    finally:
        executor.shutdown()
        spinner.join(timeout=10.0)
        node.destroy_node()


def identify_goal(bag_path: Path, **fields: float) -> Identify.Goal:
    goal = Identify.Goal(bag_path=str(bag_path), rig_config=str(RIG))
    for name, value in fields.items():
        setattr(goal, name, float(value))
    return goal


def test_identify_action_gives_typed_feedback_and_the_result(ros, bag: Path,
                                                             tmp_path: Path) -> None:
    with fit_node_spinning(ros, tmp_path):
        client = ActionClient(ros.probe, Identify, f'{NS}/fit/identify')
        assert ros.spin_until(client.server_is_ready, 10.0)
        feedback: list[Identify.Feedback] = []
        sent = client.send_goal_async(identify_goal(bag, delay_min=0.03, delay_max=0.07),
                                      feedback_callback=lambda m: feedback.append(m.feedback))
        assert ros.spin_until(sent.done, 10.0) and sent.result().accepted
        result_future = sent.result().get_result_async()
        assert ros.spin_until(lambda: bool(feedback) or result_future.done(), 60.0)
        assert not result_future.done(), 'feedback arrives while the fit is still running'
        assert ros.spin_until(result_future.done, 60.0)
        outcome = result_future.result()
    assert outcome.status == GoalStatus.STATUS_SUCCEEDED
    res = outcome.result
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
    stages = [f.stage for f in feedback]
    assert stages[-1] == 'report' and 'grid' in stages and 'refine' in stages
    grid = [f for f in feedback if f.stage == 'grid']
    assert grid[-1].done == grid[-1].total > 1 and 0.03 <= grid[0].delay <= 0.07


def test_identify_action_cancel_stops_the_search(ros, bag: Path, tmp_path: Path) -> None:
    with fit_node_spinning(ros, tmp_path) as node:
        client = ActionClient(ros.probe, Identify, f'{NS}/fit/identify')
        assert ros.spin_until(client.server_is_ready, 10.0)
        feedback: list[Identify.Feedback] = []
        sent = client.send_goal_async(identify_goal(bag),
                                      feedback_callback=lambda m: feedback.append(m.feedback))
        assert ros.spin_until(sent.done, 10.0)
        handle = sent.result()
        assert ros.spin_until(lambda: bool(feedback), 60.0)
        canceling = handle.cancel_goal_async()
        assert ros.spin_until(canceling.done, 10.0)
        result_future = handle.get_result_async()
        assert ros.spin_until(result_future.done, 30.0)
        outcome = result_future.result()
        assert node.last_result is None, 'the search stopped before it finished'
    assert outcome.status == GoalStatus.STATUS_CANCELED
    assert 'canceled' in outcome.result.message and outcome.result.report_path == ''
    assert not (tmp_path / 'reports').exists()


def test_the_service_still_identifies(ros, bag: Path, tmp_path: Path) -> None:
    with fit_node_spinning(ros, tmp_path):
        res = ros.call(FitDerivatives, SERVICE, request(bag, delay_min=0.04, delay_max=0.06),
                       timeout=60.0)
    assert res.success, res.message
    assert abs(res.delay - 0.05) < 2e-3 and Path(res.report_path).is_file()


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
    status = node.diagnostics().status[0]
    assert status.level == DiagnosticStatus.WARN and needle in status.message
    values = {kv.key: kv.value for kv in status.values}
    assert values['jobs_failed'] == '1' and values['running'] == ''


def test_limit_cycle_model_service_builds_a_loadable_table(ros, tmp_path: Path) -> None:
    from psr_interfaces.srv import BuildLimitCycleModel

    from psr_ros.core.emulation.sweep_simulation import SweepProfile, simulate_record, write_bag
    from psr_ros.core.limit_cycle.table import load_table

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

    # The same job as an action: feedback per bag, then the table.
    client = ActionClient(ros.probe, BuildModel, f'{NS}/fit/build_model')
    assert ros.spin_until(client.server_is_ready, 10.0)
    feedback: list[BuildModel.Feedback] = []
    sent = client.send_goal_async(BuildModel.Goal(
        bag_paths=[str(sweep_bag)], output_table='tables/action.yaml'),
        feedback_callback=lambda m: feedback.append(m.feedback))
    assert ros.spin_until(sent.done, 10.0)
    result_future = sent.result().get_result_async()
    assert ros.spin_until(result_future.done, 120.0)
    outcome = result_future.result()
    assert outcome.status == GoalStatus.STATUS_SUCCEEDED, outcome.result.message
    assert load_table(outcome.result.table_path).bifurcations
    assert [(f.stage, f.bags_read, f.bags_total) for f in feedback] == [
        ('reading', 0, 1), ('building', 1, 1), ('writing', 1, 1)]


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

    from psr_ros.core.emulation.sweep_simulation import SweepProfile, simulate_record, write_bag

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
