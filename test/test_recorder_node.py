"""recorder_node: raw topics into a bag; a killed recorder loses at most about a second."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from helpers import full_disk
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState
from psr_interfaces.msg import RigSample, TailplaneCommand
from rclpy.parameter import Parameter

from psr_ros.core.bag.columns import read_columns
from psr_ros.core.bag.recover import recover_bag
from psr_ros.core.bag.sample_loss import SampleLoss
from psr_ros.nodes.common import RESULT_QOS, SAMPLE_QOS
from psr_ros.nodes.recorder_node import RecorderNode

REPO = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent


def test_records_every_message_in_process(ros, tmp_path: Path) -> None:
    out = tmp_path / 'bag'
    recorder = ros.add(RecorderNode(context=ros.context, namespace='psr', parameter_overrides=[
        Parameter('output', value=str(out)), Parameter('discovery_period', value=0.1)]))
    samples = ros.probe.create_publisher(RigSample, '/psr/rig/sample', SAMPLE_QOS)
    commands = ros.probe.create_publisher(TailplaneCommand, '/psr/tailplane/command', 10)
    unrelated = ros.probe.create_publisher(TailplaneCommand, '/elsewhere/command', 10)
    assert ros.spin_until(lambda: '/psr/rig/sample' in recorder._recorded
                          and '/psr/tailplane/command' in recorder._recorded, 10.0)
    ros.spin_for(0.3)
    for i in range(500):
        message = RigSample(seq=i, theta=0.001 * i, delta_e=-0.1)
        message.rig_stamp.sec, message.rig_stamp.nanosec = i // 100, (i % 100) * 10_000_000
        samples.publish(message)
        if i % 50 == 0:
            commands.publish(TailplaneCommand(delta_e=-0.2, source='test'))
            unrelated.publish(TailplaneCommand(delta_e=0.0, source='other'))
        ros.executor.spin_once(timeout_sec=0)
    ros.spin_for(1.0)
    recorder.close()
    columns = read_columns(out)
    np.testing.assert_array_equal(columns.seq, np.arange(500))
    np.testing.assert_allclose(columns.theta, 0.001 * np.arange(500))
    np.testing.assert_allclose(columns.stamp, np.arange(500) * 0.01)
    assert '/elsewhere/command' not in recorder._recorded
    assert recorder.frame_loss() == SampleLoss(received=500)
    from rosbags.highlevel import AnyReader
    with AnyReader([out]) as reader:
        topics = {c.topic: c.msgcount for c in reader.connections}
    assert topics['/psr/tailplane/command'] == 10


def test_a_latched_topic_is_recorded_from_before_the_recorder_joined(ros, tmp_path: Path) -> None:
    """A continuation run's first points, published before the recorder discovered the topic
    (under load), were lost; a transient-local topic is recorded from its history."""
    points = ros.probe.create_publisher(TailplaneCommand, '/psr/cbc/points', RESULT_QOS)
    for i in range(5):
        points.publish(TailplaneCommand(delta_e=0.01 * i, source='early'))
    ros.spin_for(0.3)
    out = tmp_path / 'bag'
    recorder = ros.add(RecorderNode(context=ros.context, namespace='psr', parameter_overrides=[
        Parameter('output', value=str(out)), Parameter('discovery_period', value=0.1)]))
    assert ros.spin_until(lambda: '/psr/cbc/points' in recorder._recorded, 10.0)
    ros.spin_for(1.0)
    points.publish(TailplaneCommand(delta_e=0.05, source='late'))
    ros.spin_for(0.5)
    recorder.close()
    from rosbags.highlevel import AnyReader
    with AnyReader([out]) as reader:
        (connection,) = [c for c in reader.connections if c.topic == '/psr/cbc/points']
        assert connection.msgcount == 6
        assert connection.ext.offered_qos_profiles[0].durability.name == 'TRANSIENT_LOCAL'


def test_a_stop_stores_the_messages_that_arrived_but_were_not_yet_delivered(
        ros, tmp_path: Path) -> None:
    out = tmp_path / 'bag'
    recorder = ros.add(RecorderNode(context=ros.context, namespace='psr', parameter_overrides=[
        Parameter('output', value=str(out)), Parameter('discovery_period', value=0.1)]))
    samples = ros.probe.create_publisher(RigSample, '/psr/rig/sample', SAMPLE_QOS)
    assert ros.spin_until(lambda: '/psr/rig/sample' in recorder._recorded, 10.0)
    ros.spin_for(0.5)
    for i in range(300):
        samples.publish(RigSample(seq=i))
    time.sleep(1.0)   # delivered to the recorder's queue; its executor does not spin again
    recorder.close()
    np.testing.assert_array_equal(read_columns(out).seq, np.arange(300))


def test_lifecycle_creates_records_pauses_resumes_and_closes_the_bag(ros, tmp_path: Path) -> None:
    out = tmp_path / 'bag'
    recorder = ros.add(RecorderNode(context=ros.context, namespace='psr', parameter_overrides=[
        Parameter('output', value=str(out)), Parameter('discovery_period', value=0.1),
        Parameter('autostart', value=False)]))
    samples = ros.probe.create_publisher(RigSample, '/psr/rig/sample', SAMPLE_QOS)

    def change(transition: int) -> bool:
        return ros.call(ChangeState, 'recorder_node/change_state',
                        ChangeState.Request(transition=Transition(id=transition))).success

    def publish(first: int, count: int) -> None:
        for i in range(first, first + count):
            message = RigSample(seq=i, theta=0.001 * i)
            message.rig_stamp.sec, message.rig_stamp.nanosec = i // 100, (i % 100) * 10_000_000
            samples.publish(message)
            ros.executor.spin_once(timeout_sec=0)
        ros.spin_for(0.5)

    ros.spin_for(0.3)
    assert not out.exists(), 'unconfigured: no bag yet'
    assert change(Transition.TRANSITION_CONFIGURE) and out.is_dir()
    assert change(Transition.TRANSITION_ACTIVATE)
    assert ros.spin_until(lambda: '/psr/rig/sample' in recorder._recorded, 10.0)
    ros.spin_for(0.3)
    publish(0, 100)
    assert change(Transition.TRANSITION_DEACTIVATE)
    publish(100, 50)   # paused: not stored
    assert change(Transition.TRANSITION_ACTIVATE)
    publish(150, 100)
    assert change(Transition.TRANSITION_ACTIVE_SHUTDOWN)
    columns = read_columns(out)
    np.testing.assert_array_equal(columns.seq, np.r_[np.arange(100), np.arange(150, 250)])
    assert recorder.paused_messages >= 50   # and any /diagnostics report meanwhile
    assert recorder.frame_loss() == SampleLoss(received=200), 'a pause loses no frames'


def test_lost_rig_frames_are_counted_and_a_loss_after_the_driver_warns(ros, tmp_path: Path) -> None:
    recorder = ros.add(RecorderNode(context=ros.context, namespace='psr', parameter_overrides=[
        Parameter('output', value=str(tmp_path / 'bag')), Parameter('discovery_period', value=0.1),
        Parameter('diagnostics_period', value=60.0)]))
    samples = ros.probe.create_publisher(RigSample, '/psr/rig/sample', SAMPLE_QOS)
    assert ros.spin_until(lambda: '/psr/rig/sample' in recorder._recorded, 10.0)
    ros.spin_for(0.3)
    received = 0

    def publish(seqs: list[int], flagged: int | None = None) -> None:
        nonlocal received
        for seq in seqs:
            status = RigSample.STATUS_SEQ_GAP if seq == flagged else 0
            samples.publish(RigSample(seq=seq, status=status))
        received += len(seqs)
        assert ros.spin_until(lambda: recorder.frame_loss().received >= received, 5.0)

    def report() -> DiagnosticStatus:
        status = recorder.diagnostics().status[0]
        recorder.publish_diagnostics()   # starts the next period
        return status

    def value(status: DiagnosticStatus, key: str) -> str:
        return next(v.value for v in status.values if v.key == key)

    # 5 frames lost on the link: the driver flagged the sample after them; not the recorder's.
    publish([*range(0, 50), *range(55, 100)], flagged=55)
    status = report()
    assert status.level == DiagnosticStatus.OK, status.message
    assert value(status, 'rig_frames_lost') == value(status, 'rig_frames_lost_on_link') == '5'
    # 3 frames the driver published never reached the bag: WARN for that period only.
    publish([*range(100, 120), *range(123, 150)])
    status = report()
    assert status.level == DiagnosticStatus.WARN
    assert 'lost 3 of 50 rig frames on the way to the bag' in status.message
    assert value(status, 'rig_frames_lost') == '8'
    assert value(status, 'rig_frames_lost_fraction') == f'{8 / 150:.4f}'
    publish(list(range(150, 160)))
    assert report().level == DiagnosticStatus.OK


def test_killed_recorder_loses_at_most_a_second(ros_env: dict[str, str], tmp_path: Path) -> None:
    env = {**ros_env, 'PYTHONUNBUFFERED': '1'}
    port, out = tmp_path / 'rig', tmp_path / 'bag'
    config = REPO / 'config' / 'rigs' / 'm2370_2dof.yaml'   # the 1 kHz rig
    processes = [subprocess.Popen(
        [str(BIN / 'rig_emulator'), str(config), '--port', str(port)], env=env,
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        deadline = time.monotonic() + 20
        while not port.is_symlink() and time.monotonic() < deadline:
            time.sleep(0.05)
        processes.append(subprocess.Popen(
            [str(BIN / 'daq_node'), '--ros-args', '-r', '__ns:=/psr', '-p', f'port:={port}',
             '-p', f'rig_config:={config}'], env=env, stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL))
        recorder = subprocess.Popen(
            [str(BIN / 'recorder_node'), '--ros-args', '-r', '__ns:=/psr', '-p',
             f'output:={out}', '-p', 'topics:=[/psr/rig/sample]'], env=env,
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        processes.append(recorder)
        # Wait until samples are being written, then let it record a few seconds.
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            files = list(out.glob('*.mcap'))
            if files and files[0].stat().st_size > 200_000:
                break
            time.sleep(0.1)
        assert files, 'the recorder never wrote'
        time.sleep(3.0)
        recorder.send_signal(signal.SIGKILL)
        killed_at = time.monotonic()
        recorder.wait(timeout=10)
        # How far the rig got when the recorder died, from the still-running DAQ side.
        assert not (out / 'metadata.yaml').exists()
    finally:
        for process in reversed(processes):
            if process.poll() is None:
                process.send_signal(signal.SIGINT)
        for process in processes:
            try:
                process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                process.kill()
    result = recover_bag(out)
    assert (out / 'metadata.yaml').exists()
    columns = read_columns(out)
    seq = columns.seq.astype(np.int64)
    assert np.all(np.diff(seq) == 1), 'recovered samples are contiguous'
    recorded_span = columns.stamp[-1] - columns.stamp[0]
    assert recorded_span > 3.0
    # The last recovered sample is at most ~1 s (plus delivery latency) before the kill.
    last_log = columns.log_time[-1] * 1e-9
    assert time.time() - (time.monotonic() - killed_at) - last_log < 1.5
    assert math.isfinite(float(columns.theta[-1]))
    assert result is not None
    os.sync()


def test_disk_full_keeps_the_node_up_reporting_enospc_and_dropped_messages(
        ros, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capfd: pytest.CaptureFixture[str],
) -> None:
    disks = full_disk.install(monkeypatch)
    out = tmp_path / 'bag'
    recorder = ros.add(RecorderNode(context=ros.context, namespace='psr', parameter_overrides=[
        Parameter('output', value=str(out)), Parameter('discovery_period', value=0.1),
        Parameter('topics', value=['/psr/rig/sample']),
        Parameter('checkpoint_messages', value=100), Parameter('checkpoint_seconds', value=60.0),
        Parameter('diagnostics_period', value=0.2)]))
    diagnostics = ros.collect(DiagnosticArray, '/diagnostics')
    samples = ros.probe.create_publisher(RigSample, '/psr/rig/sample', SAMPLE_QOS)
    assert ros.spin_until(lambda: '/psr/rig/sample' in recorder._recorded, 10.0)
    ros.spin_for(0.3)

    def publish(first: int, count: int) -> None:
        for i in range(first, first + count):
            samples.publish(RigSample(seq=i, theta=0.001 * i))
            ros.executor.spin_once(timeout_sec=0)

    publish(0, 250)
    assert ros.spin_until(lambda: recorder.recorder.stats.total_messages == 250, 5.0)
    assert recorder.recorder.stats.saved_messages == 200
    (disk,) = disks
    disk.free = 0  # the disk is full from here on
    publish(250, 250)  # 200..299 are pending when the checkpoint at 300 fails: all 300 lost
    assert ros.spin_until(lambda: recorder.recorder.stats.total_messages == 300
                          and recorder.recorder.stats.dropped_messages == 300, 5.0)

    def errors() -> list[object]:
        return [s for a in diagnostics for s in a.status
                if s.name == 'recorder_node: bag' and s.level == DiagnosticStatus.ERROR]

    def values(status: DiagnosticStatus) -> dict[str, str]:
        return {v.key: v.value for v in status.values}

    # The first report comes at the failure (100 pending messages lost), later ones count on.
    assert ros.spin_until(lambda: any(values(s)['dropped_messages'] == '300'
                                      for s in errors()), 5.0), 'no ERROR on /diagnostics'
    assert values(errors()[0])['dropped_messages'] == '100'
    status = errors()[-1]
    assert 'ENOSPC' in status.message and str(out / 'bag.mcap') in status.message
    assert values(status)['errno'] == 'ENOSPC' and values(status)['file'] == str(out / 'bag.mcap')
    assert values(status)['saved_messages'] == '200'
    # Still spinning, still counting: later messages are dropped, not fatal.
    publish(500, 10)
    assert ros.spin_until(lambda: recorder.recorder.stats.dropped_messages == 310, 5.0)
    recorder.close()
    assert '200 messages saved, 310 dropped' in capfd.readouterr().err
    assert not (out / 'metadata.yaml').exists()
    assert recover_bag(out).messages == {'/psr/rig/sample': 200}
    np.testing.assert_array_equal(read_columns(out).seq, np.arange(200))


def test_discovery_period_takes_effect_when_set_and_the_rest_is_read_only(
        ros, tmp_path: Path) -> None:
    recorder = ros.add(RecorderNode(context=ros.context, namespace='psr', parameter_overrides=[
        Parameter('output', value=str(tmp_path / 'bag')),
        Parameter('discovery_period', value=60.0)]))
    ros.probe.create_publisher(TailplaneCommand, '/psr/tailplane/command', 10)
    assert recorder.set_parameters([Parameter('discovery_period', value=0.05)])[0].successful
    # At the start-up period the first look would come after a minute.
    assert ros.spin_until(lambda: '/psr/tailplane/command' in recorder._recorded, 5.0)
    refused = recorder.set_parameters([Parameter('diagnostics_period', value=0.5)])[0]
    assert not refused.successful
    assert 'read-only' in recorder.describe_parameter('diagnostics_period').description
    recorder.close()

