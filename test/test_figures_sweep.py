"""The orbit-diagram figure of `psr analyze sweep`: what an engineer reads off it."""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers.sweep_cases import round_trip_analysis

from psr_ros.figures.sweep import bifurcation_figure


def test_orbit_diagram_runs_as_the_sweep_and_shows_the_onset_fits() -> None:
    analysis = round_trip_analysis()
    fig = bifurcation_figure(analysis)
    top, bottom = fig.axes[:2]
    # δe falls to the right on both panels, as the sweeps leave 0 deg.
    left, right = top.get_xlim()
    assert left > right
    assert bottom.get_xlim() == (left, right)
    # The onset fits (tenths of a deg²) must stand out beside cycles of tens of deg².
    assert bottom.get_yscale() == 'log'
    fits = [line for line in bottom.get_lines() if line.get_linestyle() == '-']
    # One curve per fit: a joint fit of both directions is drawn and labelled once.
    assert len(fits) == len({id(e.fit) for e in analysis.bifurcations if e.fit}) > 0
    labels = [t.get_text() for t in top.texts if t.get_text().startswith('hopf supercritical')]
    assert len(labels) == len(set(labels)) == 2
    floor = bottom.get_ylim()[0]
    for line in fits:
        assert min(line.get_ydata()) > floor


def test_the_wander_a_subcritical_hopf_was_located_from_is_drawn_up_to_it() -> None:
    analysis = round_trip_analysis()
    located = [e for e in analysis.bifurcations if e.precursor is not None]
    assert located  # the Hawk twin's fixed point slows down towards its subcritical Hopf
    bottom = bifurcation_figure(analysis).axes[1]
    dashed = [line for line in bottom.get_lines() if line.get_linestyle() == '--']
    assert len(dashed) == len(located)
    for line, e in zip(dashed, located):
        assert e.precursor is not None
        x, y = line.get_xdata(), line.get_ydata()
        # From the farthest bin fitted, on the fixed point's side, rising towards the Hopf.
        far = e.precursor.delta_e_range[0 if e.direction > 0 else 1]
        assert x[0] == pytest.approx(math.degrees(far))
        assert np.all(e.direction * (x - math.degrees(e.delta_e)) < 0.0)
        assert np.all(np.diff(y) > 0.0)
