"""The rig-clock mapping: ROS-time stamps from arrivals, continuous, monotonic, inverse."""

from __future__ import annotations

import numpy as np
import pytest

from psr_ros.core.rig.clock import NS, RigClockMapping, RigTimeMap

T0_NS = 1_765_000_000 * NS


def _arrivals(n: int, rate: float, *, slope: float = 1.0, seed: int = 0,
              batch: int = 4, floor: float = 2e-4, jitter: float = 5e-4,
              stall_every: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rig times, true acquisition host times (s) and arrival host times (ns).

    Frames come in reads of ``batch`` (all arrive with the last one), each read some
    transport latency (floor + exponential jitter) after its last frame was taken.
    """
    rng = np.random.default_rng(seed)
    rig = np.arange(n) / rate
    acquired = 3.0 + slope * rig
    last_of_read = np.minimum((np.arange(n) // batch + 1) * batch - 1, n - 1)
    latency = floor + rng.exponential(jitter, n)
    if stall_every:
        latency[::stall_every] += 0.03   # a scheduler stall now and then
    arrival = acquired[last_of_read] + latency[last_of_read]
    arrival = np.maximum.accumulate(arrival)
    return rig, acquired, T0_NS + np.round(arrival * NS).astype(np.int64)


def _stamp_all(mapping: RigClockMapping, rig: np.ndarray, arrival: np.ndarray) -> np.ndarray:
    return np.array([mapping.stamp(float(r), int(a)) for r, a in zip(rig, arrival)])


@pytest.mark.parametrize('slope', [1.0 + 80e-6, 1.0 / 12.0])
def test_stamps_follow_acquisition_within_a_millisecond_at_1_khz(slope: float) -> None:
    rig, acquired, arrival = _arrivals(30_000, 1000.0, slope=slope, stall_every=997)
    mapping = RigClockMapping()
    stamps = _stamp_all(mapping, rig, arrival)
    error = (stamps - T0_NS) / NS - acquired
    settled = rig > 2.0
    # The transport floor (0.2 ms) stays in: the stamp is the earliest the host could see it.
    assert np.abs(error[settled] - 2e-4).max() < 1e-3
    assert np.all(np.diff(stamps) > 0)
    assert np.all(stamps[settled] <= arrival[settled] + 1e-4 * NS)
    status = mapping.status()
    assert status.fitted and status.slope == pytest.approx(slope, rel=1e-4)
    assert status.latency_max_ms < 40.0


def test_a_backlog_read_at_connect_does_not_stop_the_stamps() -> None:
    # A socket link read whole: the samples the rig sent before the driver's first read come
    # in one read, so they share one arrival over several bins. A line fitted under that flat
    # step had slope 0 and stamped every later sample with one time.
    rig, acquired, arrival = _arrivals(4000, 400.0, slope=0.25, batch=2)
    arrival[:160] = arrival[160]
    mapping = RigClockMapping()
    stamps = _stamp_all(mapping, rig, arrival)
    assert mapping.status().slope == pytest.approx(0.25, rel=1e-2)
    fitted = rig > 1.0
    steps = np.diff(stamps[fitted]) / NS
    assert np.abs(steps - 0.25 / 400.0).max() < 1e-4, 'every step one sample period'
    error = (stamps[fitted] - T0_NS) / NS - acquired[fitted]
    assert np.abs(error).max() < 5e-3


def test_a_refit_never_makes_the_stamps_jump() -> None:
    rig, _, arrival = _arrivals(20_000, 1000.0, slope=1.0 + 300e-6, seed=3)
    stamps = _stamp_all(RigClockMapping(), rig, arrival)
    steps = np.diff(stamps)[5000:] / NS
    # Every step is one sample period to within the blended correction (a few µs).
    assert np.abs(steps - 1e-3 * (1.0 + 300e-6)).max() < 2e-5


def test_a_rig_reboot_restarts_the_mapping_without_going_backwards() -> None:
    rig, acquired, arrival = _arrivals(6000, 1000.0)
    mapping = RigClockMapping()
    first = _stamp_all(mapping, rig[:3000], arrival[:3000])
    # The rig reboots: its clock starts again from zero, the host clock goes on.
    rebooted = _stamp_all(mapping, rig[:3000], arrival[3000:])
    assert mapping.resets == 1
    stamps = np.concatenate([first, rebooted])
    assert np.all(np.diff(stamps) > 0)
    error = (rebooted - T0_NS) / NS - acquired[3000:]
    assert np.abs(error[1000:] - 2e-4).max() < 1e-3


def test_an_outage_of_the_rig_clock_restarts_the_mapping_a_stall_does_not() -> None:
    rig, acquired, arrival = _arrivals(8000, 1000.0)
    mapping = RigClockMapping()
    _stamp_all(mapping, rig[:4000], arrival[:4000])
    # A 0.3 s host stall: the next samples arrive late, in a burst, then on time again.
    stalled = arrival[4000:4300].copy()
    stalled[:] = np.maximum(stalled, arrival[4000] + round(0.6 * NS))
    stamps = _stamp_all(mapping, rig[4000:4300], stalled)
    assert mapping.resets == 0
    assert np.abs((stamps - T0_NS) / NS - acquired[4000:4300] - 2e-4).max() < 1e-3
    # The rig is switched off for 5 s and its clock resumes where it stopped (a reboot as the
    # link sees it): every arrival is now 5 s late.
    late = arrival[4300:] + 5 * NS
    stamps = _stamp_all(mapping, rig[4300:], late)
    assert mapping.resets == 1
    error = (stamps - T0_NS) / NS - (acquired[4300:] + 5.0)
    assert np.abs(error[-1500:] - 2e-4).max() < 1e-3


def test_a_command_stamped_ahead_lands_on_its_rig_sample_through_a_refit() -> None:
    # The transport floor drops from 20 ms to 0.2 ms: the refits then bend the stamps by
    # tens of ms over half-second blends. A sender predicting an edge 1 rig s ahead from the
    # samples it has seen, and the driver mapping the stamp back from the pairs it published
    # (a few more), still agree on the rig time.
    rig, _, arrival = _arrivals(12_000, 1000.0, seed=7)
    arrival[:6000] += round(0.02 * NS)
    arrival = np.maximum.accumulate(arrival)
    mapping = RigClockMapping()
    stamps = _stamp_all(mapping, rig, arrival)
    worst = 0.0
    for k in range(6000, 10_000, 97):
        sender, driver = RigTimeMap(), RigTimeMap()
        for r, t in zip(rig[k - 2500:k], stamps[k - 2500:k]):
            sender.add(float(r), int(t))
        for r, t in zip(rig[k - 2500:k + 5], stamps[k - 2500:k + 5]):
            driver.add(float(r), int(t))
        edge = float(rig[k]) + 1.0
        worst = max(worst, abs(driver.rig_time(sender.ros_ns(edge)) - edge))
    assert worst < 5e-4, f'{worst * 1e3:.3f} ms'   # half a sample at 1 kHz


def test_rig_time_map_predicts_the_driver_stamp_of_a_future_rig_time() -> None:
    rig, _, arrival = _arrivals(12_000, 1000.0, slope=1.0 / 12.0, seed=5)
    mapping = RigClockMapping()
    stamps = _stamp_all(mapping, rig, arrival)
    client = RigTimeMap()
    for r, s in zip(rig[:10_000], stamps[:10_000]):
        client.add(float(r), int(s))
    # 0.5 rig s ahead: the stamp the driver actually gave that sample.
    assert abs(client.ros_ns(float(rig[10_500])) - stamps[10_500]) < 1e-4 * NS / 12
    client.add(0.0, int(stamps[-1]))   # a reboot: the old pairs belong to another clock
    assert client.ros_ns(0.0) == stamps[-1]


def test_rig_time_map_is_settled_only_on_one_line_over_its_span() -> None:
    rig = np.arange(3000) / 1000.0
    on_line = T0_NS + np.round(rig * 0.25 * NS).astype(np.int64)
    time_map = RigTimeMap(span=2.0)
    for r, t in zip(rig[:1500], on_line[:1500]):
        time_map.add(float(r), int(t))
    assert not time_map.settled(), 'under its span'
    for r, t in zip(rig[1500:], on_line[1500:]):
        time_map.add(float(r), int(t))
    assert time_map.settled()
    # A driver's first fit blended in: 40 ms moved over half a second, inside the span.
    blending = RigTimeMap(span=2.0)
    shift = np.clip((rig - 1.0) / 0.5, 0.0, 1.0) * 0.04 * NS
    for r, t in zip(rig, on_line + np.round(shift).astype(np.int64)):
        blending.add(float(r), int(t))
    assert not blending.settled()
