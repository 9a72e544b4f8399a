"""EstimatorNode in-process, fed RigSample streams simulated by the core model at -20 deg."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from psr_interfaces.msg import ModelEstimate, RigSample
from rclpy.parameter import Parameter
from std_srvs.srv import Trigger

from psr_ros.core.limit_cycle.model import SimulationResult, predict_next, simulate
from psr_ros.core.limit_cycle.table import load_table
from psr_ros.nodes.common import SAMPLE_QOS
from psr_ros.nodes.estimator_node import EstimatorNode

REPO = Path(__file__).resolve().parent.parent
TABLE_PATH = REPO / 'config' / 'models' / 'hawk_table1.yaml'
TABLE = load_table(TABLE_PATH)
DELTA_E = math.radians(-20.0)
TRIM = math.radians(22.8)
NS = '/psr_test'
# Hawk rig: I / (1/2 rho V^2 S c).
CM_PER_THETA_DDOT = 0.0343 / (0.5 * 1.225 * 20.0**2 * 0.078 * 0.135)
TIGHT = 1e-9


def stream(theta0: float, q0: float, dt: float, n: int) -> SimulationResult:
    """n samples of the model at delta_e = -20 deg from (theta0, q0)."""
    return simulate(TABLE, theta0, q0, DELTA_E, dt, n - 1)


def sample(k: int, theta: float, q: float, dt: float, delta_e: float = DELTA_E,
           seq: int | None = None) -> RigSample:
    msg = RigSample(seq=k if seq is None else seq, theta=float(theta), q=float(q),
                    delta_e=float(delta_e), delta_e_cmd=float(delta_e), airspeed=20.0)
    t_ns = round(k * dt * 1e9) + 5_000_000_000
    msg.rig_stamp.sec, msg.rig_stamp.nanosec = divmod(t_ns, 1_000_000_000)
    # The header is ROS time: the same spacing here, on another clock's origin.
    ros_ns = t_ns + 1_765_000_000 * 1_000_000_000
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(ros_ns, 1_000_000_000)
    msg.header.frame_id = 'psr_rig'
    return msg


class Rig:
    """The node under test, a sample publisher and the collected estimates."""

    def __init__(self, ros, **parameters: object) -> None:
        self.ros = ros
        overrides = [Parameter(name, value=value) for name, value in parameters.items()]
        self.node = ros.add(EstimatorNode(context=ros.context, namespace=NS,
                                          parameter_overrides=overrides))
        self.estimates: list[ModelEstimate] = ros.collect(ModelEstimate,
                                                         f'{NS}/estimator/estimate')
        self.pub = ros.probe.create_publisher(RigSample, f'{NS}/rig/sample', SAMPLE_QOS)
        assert ros.spin_until(lambda: self.pub.get_subscription_count() > 0
                              and self.node.estimate_pub.get_subscription_count() > 0, 10.0)

    def send(self, samples: list[RigSample], expect: int) -> list[ModelEstimate]:
        """Publish samples; wait until `expect` more estimates arrived; return those."""
        before = len(self.estimates)
        for msg in samples:
            self.pub.publish(msg)
        assert self.ros.spin_until(lambda: len(self.estimates) >= before + expect, 10.0), \
            f'{len(self.estimates) - before} of {expect} estimates'
        self.ros.spin_for(0.05)
        got = self.estimates[before:]
        assert len(got) == expect
        return got


def test_one_step_predicts_the_model_stream(ros) -> None:
    dt = 0.002   # not the rig's 100 Hz: the node must measure the spacing
    sim = stream(TRIM + math.radians(5.0), 0.0, dt, 150)
    rig = Rig(ros)
    got = rig.send([sample(k, sim.theta[k], sim.q[k], dt) for k in range(150)], 150)

    for k, est in enumerate(got):
        stamp = sample(k, 0, 0, dt).header.stamp
        assert (est.header.stamp.sec, est.header.stamp.nanosec) == (stamp.sec, stamp.nanosec)
        assert est.header.frame_id == 'psr_rig'
    # The first sample predicts with the rig period (0.01 s); from the second on, the measured.
    assert abs(got[0].theta - sim.theta[1]) > 1e-4
    pred_theta = np.array([e.theta for e in got[1:-1]])
    pred_q = np.array([e.q for e in got[1:-1]])
    assert np.max(np.abs(pred_theta - sim.theta[2:150])) < TIGHT
    assert np.max(np.abs(pred_q - sim.q[2:150])) < TIGHT
    # Innovations: measured minus the previous estimate's prediction.
    assert math.isnan(got[0].innovation_theta) and math.isnan(got[0].innovation_q)
    for k in range(1, 150):
        assert got[k].innovation_theta == pytest.approx(sim.theta[k] - got[k - 1].theta,
                                                        abs=1e-15)
        assert got[k].innovation_q == pytest.approx(sim.q[k] - got[k - 1].q, abs=1e-15)
    assert max(abs(e.innovation_theta) for e in got[2:]) < TIGHT
    # Model state at the sample, and C_m from theta_ddot with the rig numbers.
    acc = np.array([e.theta_ddot for e in got])
    np.testing.assert_allclose(acc, sim.theta_ddot, rtol=0, atol=1e-9)
    for est in got:
        assert est.cm == pytest.approx(CM_PER_THETA_DDOT * est.theta_ddot, rel=1e-12)
        assert est.delta_e == DELTA_E
        assert est.theta_trim == pytest.approx(TRIM)
        assert est.amplitude_target == pytest.approx(math.radians(6.4))
        assert est.amplitude_from == pytest.approx(math.radians(3.6))
        assert (est.omega, est.k) == pytest.approx((8.6, 1.0))
        assert math.isfinite(est.tau) and math.isfinite(est.phi)
    assert rig.node.dt == pytest.approx(dt)


def test_seq_gap_non_finite_and_out_of_table_samples(ros) -> None:
    dt = 0.01
    sim = stream(TRIM + math.radians(6.4), 0.0, dt, 60)
    rig = Rig(ros, diagnostics_period=60.0)
    msgs = [sample(k, sim.theta[k], sim.q[k], dt) for k in range(60)]
    del msgs[20:25]                       # seq gap: 19 -> 25
    msgs[30].theta = math.nan             # seq 35: skipped
    msgs[40].delta_e = math.radians(10.0)  # seq 45: outside the table [-25, 0] deg
    got = rig.send(msgs, 53)
    by_seq = {k: e for k, e in zip([m.seq for m in msgs if m.seq not in (35, 45)], got)}
    assert 35 not in by_seq and 45 not in by_seq
    for seq in (25, 36, 46):              # the chain restarts after a gap or a skip
        assert math.isnan(by_seq[seq].innovation_theta)
    for seq, est in by_seq.items():
        if seq not in (0, 25, 36, 46):
            assert abs(est.innovation_theta) < TIGHT and abs(est.innovation_q) < TIGHT, seq
    counters = rig.node.counters
    assert (counters.samples, counters.estimates) == (55, 53)
    assert (counters.skipped_non_finite, counters.skipped_out_of_table) == (1, 1)
    assert counters.seq_gaps == 1

    diagnostics = ros.collect(DiagnosticArray, '/diagnostics')
    rig.node.publish_diagnostics()
    assert ros.wait_for_messages(diagnostics)
    status = diagnostics[0].status[0]
    values = {kv.key: kv.value for kv in status.values}
    assert status.level == status.WARN and 'skipped' in status.message
    assert values['mode'] == 'one_step'
    assert (values['samples'], values['estimates'], values['innovations']) == ('55', '53', '49')
    assert float(values['innovation_theta_rms']) < TIGHT
    assert float(values['innovation_q_rms']) < TIGHT
    assert float(values['processing_latency_mean_ms']) > 0.0
    assert values['total_skipped_non_finite'] == '1'
    assert values['total_skipped_out_of_table'] == '1'
    assert values['total_seq_gaps'] == '1'


def test_diagnostics_published_periodically(ros) -> None:
    dt = 0.01
    sim = stream(TRIM + math.radians(6.4), 0.0, dt, 20)
    diagnostics = ros.collect(DiagnosticArray, '/diagnostics')
    rig = Rig(ros, diagnostics_period=0.1)
    rig.send([sample(k, sim.theta[k], sim.q[k], dt) for k in range(20)], 20)
    assert ros.spin_until(lambda: len(diagnostics) >= 3, 5.0)
    reports = [{kv.key: kv.value for kv in d.status[0].values} for d in diagnostics]
    assert sum(int(r['estimates']) for r in reports) == 20
    assert all(r['total_estimates'] == '20' for r in reports[-1:])
    last = diagnostics[-1].status[0]
    assert last.level == last.STALE and last.message == 'no samples'
    assert last.hardware_id == 'hawk_1dof'


def test_a_rate_off_the_rig_config_is_a_warning(ros) -> None:
    rig = Rig(ros, diagnostics_period=60.0)
    dt = 0.02   # 50 Hz of rig time, no gaps; the rig config says 100 Hz
    sim = stream(TRIM + math.radians(6.4), 0.0, dt, 40)
    rig.send([sample(k, sim.theta[k], sim.q[k], dt) for k in range(40)], 40)
    status = rig.node.diagnostics().status[0]
    assert status.level == DiagnosticStatus.WARN and 'sample rate' in status.message
    values = {kv.key: kv.value for kv in status.values}
    assert float(values['rig_rate_hz']) == pytest.approx(50.0, rel=1e-6)


def test_sample_age_is_ros_time_since_acquisition(ros) -> None:
    dt = 0.01
    sim = stream(TRIM + math.radians(6.4), 0.0, dt, 20)
    diagnostics = ros.collect(DiagnosticArray, '/diagnostics')
    rig = Rig(ros, diagnostics_period=60.0)
    samples = [sample(k, sim.theta[k], sim.q[k], dt) for k in range(20)]
    now_ns = ros.probe.get_clock().now().nanoseconds
    for msg in samples:   # acquired "now" as the driver stamps it; rig time stays its own
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(now_ns, 1_000_000_000)
    rig.send(samples, 20)
    rig.node.publish_diagnostics()
    assert ros.wait_for_messages(diagnostics)
    values = {kv.key: kv.value for kv in diagnostics[-1].status[0].values}
    assert 0.0 <= float(values['sample_age_mean_ms']) < 2000.0


def test_free_run_and_reanchor(ros) -> None:
    dt = 0.01
    n = 80
    sim = stream(TRIM + math.radians(5.0), 0.0, dt, 2 * n)
    rig = Rig(ros, mode='free_run')
    # Measurements off the model by a bias: the free run ignores them after the anchor.
    bias = math.radians(0.5)
    got = rig.send([sample(k, sim.theta[k] + (bias if k else 0.0), sim.q[k], dt)
                    for k in range(n)], n)
    pred = np.array([e.theta for e in got])
    assert np.max(np.abs(pred - sim.theta[1:n + 1])) < TIGHT
    innov = np.array([e.innovation_theta for e in got[1:]])
    np.testing.assert_allclose(innov, bias, atol=TIGHT)

    response = ros.call(Trigger, f'{NS}/estimator/reanchor', Trigger.Request())
    assert response.success, response.message
    # After the request the model restarts from the (biased) measured state of the next sample
    # and again runs free, whatever the later measurements say.
    rng = np.random.default_rng(1)
    measured = sim.theta[n:] + bias + rng.normal(0.0, 0.01, n)
    got2 = rig.send([sample(n + i, measured[i], sim.q[n + i], dt) for i in range(n)], n)
    ref = simulate(TABLE, measured[0], sim.q[n], DELTA_E, dt, n)
    pred2 = np.array([e.theta for e in got2])
    assert np.max(np.abs(pred2 - ref.theta[1:])) < TIGHT
    assert got2[0].innovation_theta == pytest.approx(measured[0] - got[-1].theta, abs=1e-15)
    assert rig.node.counters.reanchors == 2

    # Back to one_step: the prediction follows the measurement again; re-anchoring refused.
    assert rig.node.set_parameters([Parameter('mode', value='one_step')])[0].successful
    got3 = rig.send([sample(2 * n + i, sim.theta[n + i], sim.q[n + i], dt)
                     for i in range(3)], 3)
    one = predict_next(sim.theta[n], sim.q[n], DELTA_E, dt, TABLE)
    assert got3[0].theta == pytest.approx(float(one.theta[0]), abs=TIGHT)
    assert math.isnan(got3[0].innovation_theta)
    refused = ros.call(Trigger, f'{NS}/estimator/reanchor', Trigger.Request())
    assert not refused.success and 'free_run' in refused.message


def write_table(path: Path, edit) -> Path:
    data = yaml.safe_load(TABLE_PATH.read_text())
    edit(data['limit_cycle_model'])
    path.write_text(yaml.safe_dump(data))
    return path


def test_table_and_mode_parameters_validated_and_applied(ros, tmp_path: Path) -> None:
    rig = Rig(ros)
    bad = write_table(tmp_path / 'bad.yaml', lambda m: m['rows'][1].update(k=9.0))
    result = rig.node.set_parameters([Parameter('table', value=str(bad))])[0]
    assert not result.successful
    assert 'bad.yaml' in result.reason and "'k'" in result.reason
    missing = rig.node.set_parameters([Parameter('table', value=str(tmp_path / 'no.yaml'))])[0]
    assert not missing.successful and 'no.yaml' in missing.reason
    mode = rig.node.set_parameters([Parameter('mode', value='kalman')])[0]
    assert not mode.successful and 'one_step' in mode.reason
    assert Path(rig.node.param('table')).name == 'hawk_table1.yaml'   # rejected: unchanged
    assert rig.node.mode == 'one_step'

    def shift_trim(m: dict) -> None:
        for row in m['rows']:
            row['trim_deg'] += 1.0
    shifted = write_table(tmp_path / 'shifted.yaml', shift_trim)
    assert rig.node.set_parameters([Parameter('table', value=str(shifted))])[0].successful
    assert rig.node.table.source == str(shifted)
    est = rig.send([sample(0, TRIM, 0.0, 0.01)], 1)[0]
    assert est.theta_trim == pytest.approx(TRIM + math.radians(1.0))


def test_bad_files_at_start_up_name_the_file_and_field(ros, tmp_path: Path) -> None:
    bad = write_table(tmp_path / 'bad.yaml', lambda m: m.pop('a_max_deg'))
    with pytest.raises(ValueError, match=r"bad\.yaml.*'a_max_deg'"):
        EstimatorNode(context=ros.context, parameter_overrides=[Parameter('table',
                                                                          value=str(bad))])
    rig_file = tmp_path / 'rig.yaml'
    rig_file.write_text('rig:\n  name: x\n  dof: 1\n')
    with pytest.raises(ValueError, match=r'rig\.yaml.*rig\.'):
        EstimatorNode(context=ros.context,
                      parameter_overrides=[Parameter('rig_config', value=str(rig_file))])


def test_main_exits_1_with_a_fatal_log_on_a_bad_table(ros_env: dict[str, str],
                                                      tmp_path: Path) -> None:
    bad = write_table(tmp_path / 'bad.yaml', lambda m: m['rows'][0].pop('omega'))
    process = subprocess.run(
        [sys.executable, '-m', 'psr_ros.nodes.estimator_node', '--ros-args', '-p',
         f'table:={bad}'], capture_output=True, text=True, timeout=60, env=ros_env)
    assert process.returncode == 1
    assert 'FATAL' in process.stderr and 'bad.yaml' in process.stderr
    assert "'omega'" in process.stderr and 'Traceback' not in process.stderr
