"""Emulated records shared by the sweep-analysis tests (generated once per test process)."""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from psr_ros.core.bag.columns import RigSampleColumns
from psr_ros.core.bag.types import (
    RIG_SAMPLE,
    RIG_SAMPLE_VALUES,
    SWEEP_STATUS,
    encode_rig_samples,
    psr_typestore,
    rig_sample,
)
from psr_ros.core.emulation.sweep_simulation import SweepProfile, SweepRecord, simulate_record
from psr_ros.core.sweep.analysis import analyze_sweep
from psr_ros.core.sweep.results import SweepAnalysis

DEG = math.pi / 180.0
PAPER_RATE = 25.0 * DEG / 3600.0
"""The paper's quasi-static rate: one 25-deg leg in 60 min, rad/s."""
SEED = 7  # one realisation; the report gives the spread over 12 seeds


@functools.cache
def round_trip() -> SweepRecord:
    """0 -> -25 -> 0 deg at the paper's rate, 100 Hz, turbulence and sensors (~2 rig hours;
    ~4 s to simulate)."""
    profile = SweepProfile.round_trip(0.0, -25.0 * DEG, PAPER_RATE)
    return simulate_record(profile, seed=SEED)


@functools.cache
def round_trip_analysis() -> SweepAnalysis:
    """The sweep analysis of ``round_trip``."""
    return analyze_sweep(round_trip().columns())


@functools.cache
def steps_record() -> SweepRecord:
    """Tailplane steps with 40-s dwells across the range (transients, dwells)."""
    levels = [x * DEG for x in (-5.0, -10.0, -15.0, -17.5, -20.0, -22.0, -12.0, -3.0, 0.0)]
    return simulate_record(SweepProfile.steps(levels, 40.0), seed=7)


def write_bag_with_sweep_status(columns: RigSampleColumns, path: Path,
                                states: Sequence[str]) -> Path:
    """A bag of the record's RigSamples plus the sweep manager's SweepStatus topic, the given
    states spread evenly over the record (as the sweep node publishes them, a few Hz)."""
    from rosbags.rosbag2 import Writer

    store = psr_typestore()
    status_type = store.types[SWEEP_STATUS]
    payloads = encode_rig_samples(columns.stamp_ns, {name: getattr(columns, name)
                                                     for name in RIG_SAMPLE_VALUES})
    times = np.linspace(columns.log_time[0], columns.log_time[-1], len(states)).astype(int)
    with Writer(path, version=9) as writer:
        samples = writer.add_connection('/psr/rig/sample', RIG_SAMPLE, typestore=store)
        status = writer.add_connection('/psr/sweep/status', SWEEP_STATUS, typestore=store)
        pending = list(zip(times.tolist(), states))
        for ts_ns, row in zip(columns.log_time.tolist(), payloads):
            while pending and pending[0][0] <= ts_ns:
                t, state = pending.pop(0)
                header = rig_sample(t).header  # the same stamp layout as the samples'
                msg = status_type(header=header, state=state, delta_e=0.0, delta_e_target=0.0,
                                  direction=0, progress=0.0, run_id='test', dwell_index=-1,
                                  doublet_index=-1)
                writer.write(status, t, store.serialize_cdr(msg, SWEEP_STATUS))
            writer.write(samples, ts_ns, row.tobytes())
    return path
