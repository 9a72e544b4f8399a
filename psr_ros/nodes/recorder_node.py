"""Recorder node: chosen topics (or every /psr topic) into a crash-safe ROS 2 bag.

Subscriptions are raw (serialized CDR straight into the bag, no Python message objects), so
1 kHz rig samples cost little. The bag is checkpointed every ~1000 messages or 0.5 s, so a
`kill -9` loses at most about a second and `psr bag recover` makes the rest readable.

Every RigSample topic's frame counter is watched as it is recorded: frames that never reached
the recorder are counted (``rig_frames_lost``; the part the driver flagged as lost on the rig
link is ``rig_frames_lost_on_link``), and the report WARNs for a period in which frames the
driver published were lost on the way to the bag (a machine too busy for the recorder).

A failing disk (ENOSPC, EIO) does not take the node down: the recording stops at the failure,
the node reports ERROR on /diagnostics naming the errno and file, and keeps counting the
messages it can no longer store (`dropped_messages`). Everything up to the last checkpoint
stays on disk; `psr bag recover` makes it a readable bag.

A managed (lifecycle) node: configure creates the bag; activate records; deactivate pauses the
recording (messages that arrive meanwhile are not stored; what was recorded is checkpointed);
activate again resumes into the same bag; cleanup and shutdown close it. With `autostart` (the
default) it configures and activates at start-up.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

from psr_ros.core.bag.sample_loss import SampleLoss, SampleLossCounter
from psr_ros.core.bag.types import RIG_SAMPLE, psr_typestore
from psr_ros.core.bag.writer import BagRecorder, BagStorageError, TopicQos
from psr_ros.nodes.common import (
    COMMAND_QOS,
    DIAGNOSTICS,
    SAMPLE_QOS,
    ParameterizedNode,
    ParameterSpec,
    diagnostic_array,
    events_executor,
    run_node,
)

STORAGES = ('mcap', 'sqlite3')


def _default_output() -> str:
    return str(Path('bags') / f'psr_{time.strftime("%Y%m%d-%H%M%S")}')


class RecorderNode(ParameterizedNode, LifecycleNode):
    """Writes topics to a bag. See the README for parameters."""

    PARAMETERS = (
        ParameterSpec('output', '', 'bag directory to create (default: bags/psr_<time>)',
                      read_only=True),
        ParameterSpec('storage', 'mcap', 'bag storage format', read_only=True,
                      choices=STORAGES),
        ParameterSpec('topics', [''], 'topics to record; empty: every topic under the '
                      "node's namespace plus /diagnostics", read_only=True),
        ParameterSpec('discovery_period', 0.5, 'wall s between looks for new topics to record',
                      minimum=0.05),
        ParameterSpec('checkpoint_messages', 1000, 'messages between checkpoints',
                      minimum=1, read_only=True),
        ParameterSpec('checkpoint_seconds', 0.5, 'wall s between checkpoints', minimum=0.01,
                      read_only=True),
        ParameterSpec('split_seconds', 0.0, 'start a new bag after this many s of receive '
                      'time (the node clock; 0: off)', minimum=0.0, read_only=True),
        ParameterSpec('split_megabytes', 0.0, 'start a new bag after this many MB (10⁶ bytes) '
                      'of messages (0: off)', minimum=0.0, read_only=True),
        ParameterSpec('diagnostics_period', 1.0, 'wall s between /diagnostics reports',
                      minimum=0.05, read_only=True),
        ParameterSpec('autostart', True, 'configure (create the bag) and activate (record) at '
                      'start-up; false: wait for the lifecycle transitions', read_only=True),
    )

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('recorder_node', **kwargs)
        self._wanted = [t for t in self.param('topics') if t]
        self._typestore = psr_typestore()
        self.recorder: BagRecorder | None = None
        self._active = False
        self._closed = False
        self._recorded: dict[str, Any] = {}
        self._skipped: set[str] = set()
        self._frame_loss: dict[str, SampleLossCounter] = {}
        self._frame_loss_reported = SampleLoss()
        self._failure_reported = False
        self.paused_messages = 0
        self.diagnostics_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS, COMMAND_QOS)
        self._discovery_timer = self.create_timer(self.param('discovery_period'), self._discover)
        self.create_timer(0.1, self._poll)
        self.create_timer(self.param('diagnostics_period'), self.publish_diagnostics)
        if self.param('autostart'):
            self.trigger_configure()
            if self.recorder is not None:
                self.trigger_activate()

    # ---- lifecycle ---------------------------------------------------------------------------

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Create the bag."""
        split_s = self.param('split_seconds') or None
        split_mb = self.param('split_megabytes')
        recorder = BagRecorder(
            self.param('output') or _default_output(), storage=self.param('storage'),
            checkpoint_messages=self.param('checkpoint_messages'),
            checkpoint_seconds=self.param('checkpoint_seconds'), split_seconds=split_s,
            split_bytes=int(split_mb * 1e6) if split_mb else None, typestore=self._typestore)
        try:
            recorder.open()
        except (BagStorageError, ValueError, OSError) as error:
            self.get_logger().error(f'configure failed: {error}')
            return TransitionCallbackReturn.FAILURE
        self.recorder, self._closed = recorder, False
        self.get_logger().info(f'bag {recorder.path} ({self.param("storage")}); topics: '
                               f'{", ".join(self._wanted) or "all under namespace"}')
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Record (or resume recording)."""
        self._active = True
        self._discover()
        self.get_logger().info('recording')
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Pause: stop storing messages and checkpoint what was recorded."""
        self._active = False
        for counter in self._frame_loss.values():
            counter.forget_last()   # the frames that pass while paused are not lost
        if self.recorder is not None:
            try:
                self.recorder.checkpoint()
            except BagStorageError as error:
                self._storage_failed(error)
        self.get_logger().info('paused: messages are not stored until activated again')
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.close()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.close()
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.close()
        return TransitionCallbackReturn.SUCCESS

    def on_parameters_changed(self, changed: dict[str, Any]) -> None:
        # The only writable parameter; a timer keeps its period, so a new one needs a new timer.
        if 'discovery_period' in changed:
            self.destroy_timer(self._discovery_timer)
            self._discovery_timer = self.create_timer(changed['discovery_period'],
                                                      self._discover)

    def _wants(self, topic: str) -> bool:
        if self._wanted:
            return topic in self._wanted or topic.lstrip('/') in {t.lstrip('/')
                                                                  for t in self._wanted}
        namespace = self.get_namespace().rstrip('/') + '/'
        return topic.startswith(namespace) or topic == '/diagnostics'

    def _storage_failed(self, error: BagStorageError) -> None:
        """Called on every refused write: the first one reports, the rest only count."""
        if not self._failure_reported:
            self._failure_reported = True
            self.get_logger().error(str(error))
            self.publish_diagnostics()

    def _poll(self) -> None:
        if self.recorder is None:
            return
        try:
            self.recorder.poll()
        except BagStorageError as error:
            self._storage_failed(error)

    def frame_loss(self) -> SampleLoss:
        """Rig frames missing from the RigSample topics recorded so far (all topics summed)."""
        return sum((counter.counts for counter in self._frame_loss.values()), SampleLoss())

    def diagnostics(self) -> DiagnosticArray:
        """The recorder's state: ERROR naming errno and file once the storage has failed, WARN
        for a period in which rig frames were lost between the driver and the bag."""
        if self.recorder is None:
            status = DiagnosticStatus(name=f'{self.get_name()}: bag', hardware_id='',
                                      level=DiagnosticStatus.OK,
                                      message='unconfigured: no bag open')
            return diagnostic_array(self, status, [('lifecycle', 'unconfigured')])
        st = self.recorder.stats
        status = DiagnosticStatus(name=f'{self.get_name()}: bag',
                                  hardware_id=str(self.recorder.path))
        values: list[tuple[str, object]] = [
            ('bag', st.bags[-1] if st.bags else self.recorder.path),
            ('storage', self.recorder.storage),
            ('messages', st.total_messages),
            ('saved_messages', st.saved_messages),
            ('unsaved_messages', st.unsaved_messages),
            ('dropped_messages', st.dropped_messages),
            ('checkpoints', st.checkpoints),
            ('topics', len(self._recorded)),
            ('lifecycle', 'active' if self._active else 'inactive'),
            ('paused_messages', self.paused_messages),
        ]
        loss = self.frame_loss()
        period = loss.since(self._frame_loss_reported)
        if self._frame_loss:
            values += [('rig_frames_received', loss.received), ('rig_frames_lost', loss.lost),
                       ('rig_frames_lost_on_link', loss.lost_on_link),
                       ('rig_frames_lost_fraction', f'{loss.lost_fraction:.4f}')]
        error = st.error
        if error is None and period.lost_after_link > 0:
            status.level = DiagnosticStatus.WARN
            status.message = (f'lost {period.lost_after_link} of {period.received + period.lost} '
                              'rig frames on the way to the bag since the last report (the '
                              'recorder or the machine cannot keep up)')
        elif error is None:
            status.level = DiagnosticStatus.OK
            status.message = 'recording' if self._active else 'paused'
        else:
            status.level = DiagnosticStatus.ERROR
            status.message = (f'{error.errno_name} writing {error.filename}: recording stopped, '
                              f'{st.dropped_messages} messages dropped; run psr bag recover '
                              f'{error.bag}')
            values += [('errno', error.errno_name), ('file', error.filename),
                       ('error', error.strerror)]
        return diagnostic_array(self, status, values)

    def publish_diagnostics(self) -> None:
        self.diagnostics_pub.publish(self.diagnostics())
        self._frame_loss_reported = self.frame_loss()

    def _discover(self) -> None:
        if not self._active or self.recorder is None or self.recorder.error is not None:
            return  # paused, or nothing more can be stored
        for topic, types in self.get_topic_names_and_types():
            if topic in self._recorded or topic in self._skipped or not self._wants(topic):
                continue
            msgtype = types[0]
            if msgtype not in self._typestore.fielddefs:
                self._skipped.add(topic)
                self.get_logger().warning(f'not recording {topic}: type {msgtype} unknown to '
                                          'the bag typestore')
                continue
            self._subscribe(topic, msgtype)

    def _subscribe(self, topic: str, msgtype: str) -> None:
        publishers = self.get_publishers_info_by_topic(topic)
        reliable = all(info.qos_profile.reliability == ReliabilityPolicy.RELIABLE
                       for info in publishers) and bool(publishers)
        # As rosbag2 does: transient local when every publisher offers it, so the messages
        # published before the recorder joined are recorded too.
        latched = all(info.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
                      for info in publishers) and bool(publishers)
        depth = max([info.qos_profile.depth for info in publishers] + [10])
        qos = QoSProfile(depth=max(depth, SAMPLE_QOS.depth), reliability=(
            ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT),
            durability=(DurabilityPolicy.TRANSIENT_LOCAL if latched
                        else DurabilityPolicy.VOLATILE))
        offered = [TopicQos(depth=info.qos_profile.depth, reliability='reliable'
                            if info.qos_profile.reliability == ReliabilityPolicy.RELIABLE
                            else 'best_effort', durability='transient_local'
                            if info.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
                            else 'volatile') for info in publishers]
        recorder = self.recorder
        assert recorder is not None
        try:
            handle = recorder.add_topic(topic, msgtype, offered or None)
        except BagStorageError as error:
            self._storage_failed(error)
            return
        module, _, name = msgtype.replace('/msg/', '/').partition('/')
        message_class = getattr(__import__(f'{module}.msg', fromlist=[name]), name)
        clock = self.get_clock()
        frame_loss = None
        if msgtype == RIG_SAMPLE:
            frame_loss = self._frame_loss[topic] = SampleLossCounter(self._typestore)

        def write(data: bytes) -> None:
            if not self._active:
                self.paused_messages += 1
                return
            if frame_loss is not None:
                frame_loss.add(data)
            try:
                recorder.write(handle, clock.now().nanoseconds, data)
            except BagStorageError as error:  # the node stays up and counts what is lost
                self._storage_failed(error)

        self._recorded[topic] = self.create_subscription(message_class, topic, write, qos,
                                                              raw=True)
        self.get_logger().info(f'recording {topic} [{msgtype}]')

    def _store_pending(self) -> None:
        """Store the messages the subscriptions hold that the executor has not delivered yet.

        A stop (Ctrl-C, the launcher's SIGINT, a lifecycle shutdown) ends the spinning with
        the last messages still in the subscriptions' queues: a sweep's last status, a
        continuation run's last point. They are taken here the way the executor takes them.
        """
        for subscription in self._recorded.values():
            while True:
                with subscription.handle:
                    taken = subscription.handle.take_message(subscription.msg_type, True)
                if taken is None:
                    break
                subscription.callback(taken[0])

    def close(self) -> None:
        """Store what has arrived, then close the bag (idempotent); the node stays up,
        unconfigured."""
        if self.recorder is None or self._closed:
            self._active = False
            return
        self._closed = True
        try:
            self._store_pending()   # stored only if active, as any message is
        except Exception as error:  # the bag must close, whatever the middleware says
            self.get_logger().warning(f'messages waiting at the stop not stored: {error}')
        self._active = False
        for subscription in self._recorded.values():
            self.destroy_subscription(subscription)
        self._recorded.clear()
        try:
            self.recorder.close()
        except BagStorageError as error:
            self._storage_failed(error)
        stats = self.recorder.stats
        loss = self.frame_loss()
        if loss.lost:
            self.get_logger().warning(
                f'{loss.lost} of {loss.received + loss.lost} rig frames '
                f'({100 * loss.lost_fraction:.1f} %) are missing from {self.recorder.path}: '
                f'{loss.lost_on_link} lost on the rig link, {loss.lost_after_link} between the '
                'driver and the bag')
        if stats.error is None:
            self.get_logger().info(f'closed {self.recorder.path}: {stats.total_messages} '
                                   f'messages, {stats.dropped_messages} dropped')
        else:
            self.get_logger().error(
                f'closed {self.recorder.path} after a storage failure ({stats.error.errno_name} '
                f'on {stats.error.filename}): {stats.saved_messages} messages saved, '
                f'{stats.dropped_messages} dropped; run psr bag recover {stats.error.bag}')


def main(args: list[str] | None = None) -> int:
    return run_node(RecorderNode, args, executor_factory=events_executor)


if __name__ == '__main__':
    raise SystemExit(main())
