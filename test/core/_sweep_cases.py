"""Emulated records shared by the sweep-analysis tests (generated once per test process)."""

from __future__ import annotations

import functools
import math

from psr_ros.core.sweep_analysis import SweepAnalysis, analyze_sweep
from psr_ros.core.sweep_simulation import SweepProfile, SweepRecord, simulate_record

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
