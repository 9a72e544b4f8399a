"""From the experimental bifurcation diagram to the tanh-envelope model table, and back.

Davidson, Lowenberg & di Bernardo 2003, "Experimental analysis and modelling of limit cycles
in a dynamic wind-tunnel rig", Sec. V.B: the model's parameters are tabulated against δe from
the sweep analysis (Sec. IV) and from dwell records.

``build_model`` makes a ``limit_cycle_model`` table (``limit_cycle_table.load_table`` reads it):

- **Sets per row** from the attractors both sweep directions saw at that δe: a fixed point only
  ``[0 S]``; a cycle only ``[0 U] [A S]`` (theory: an unstable fixed point inside every cycle
  born at a Hopf, placed at the centre as the paper does); both (the hysteresis band)
  ``[0 S] [A_u U] [A S]`` with the unstable cycle theory demands between two attractors,
  placed by the square-root law from amplitude 0 at the subcritical Hopf to the stable cycle's
  amplitude at the fold, ``A_u = A_fold √((δe_sub − δe)/(δe_sub − δe_fold))``.
- **Events** between rows where the set structure changes, at the analysis' located points:
  supercritical Hopf (the square-root fit), subcritical Hopf (the unstable cycle's birth) and
  the cyclic fold, with the fold amplitude, so the amplitudes jump there instead of being
  interpolated across (``interpolation: sqrt_at_bifurcations``).
- **Trim** and **stable amplitudes** from the bins (local medians; near a Hopf, the square-root
  fit, which is better than a cycle hidden in turbulence); **ω** from the cycles' spectra
  (the bins' zero-crossing rate); **K** from transient envelopes: after each jump of the
  sweep, tailplane step or release, the envelope Ψ(t) is fitted by the logistic of the model,
  ``artanh((A_u − Ψ)/Δ − 1) = K (t − t0)`` (so Ψ − A decays as e^(−2Kt)), with A and A_u
  the sets the A_u rule selects there. Rows between transients interpolate K linearly in δe;
  without any transient K defaults to ``k_default``.

``validate_model`` replays records through the model: re-anchored segments (the model starts
every ``segment`` seconds from the measured θ, q and follows the measured δe), RMS θ and q
errors, amplitude and trim errors per dwell, and overlays for figures (the paper's Fig. 14).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import yaml
from scipy.ndimage import uniform_filter1d

from psr_ros.core.bifurcation_kind import BifurcationKind
from psr_ros.core.limit_cycle.model import simulate
from psr_ros.core.limit_cycle.table import LimitCycleTable, TableError
from psr_ros.core.sweep.analysis import analyze_sweep, sweep_records
from psr_ros.core.sweep.features import oscillation_features, sweep_direction
from psr_ros.core.sweep.options import SweepAnalysisOptions, SweepColumns
from psr_ros.core.sweep.results import FIXED_POINT, BinSummary, SweepAnalysis
from psr_ros.errors import AnalysisError, InputError

if TYPE_CHECKING:
    from numpy.typing import NDArray

__all__ = [
    'BuildOptions',
    'DwellComparison',
    'EnvelopeFit',
    'ModelBuild',
    'SegmentOverlay',
    'ValidationResult',
    'build_model',
    'fit_logistic_envelope',
    'validate_model',
    'write_table',
]

_DEG = math.pi / 180.0
_F, _C, _FC = 'F', 'C', 'FC'  # attractors at a δe: fixed point, cycle, both
_STEP_MIN = 1.0 * _DEG  # smallest fast command move that makes a record a step record


@dataclass(frozen=True)
class BuildOptions:
    """Model-building settings (SI units).

    Attributes:
        row_step: Spacing of the table rows, rad (extra rows go into narrow regions).
        a_max: Bounding unstable cycle, rad.
        k_default: K where no transient was fitted, 1/s.
        event_gap: Rows closer than this to an event are dropped, rad.
        smoothing: Half width of the local medians over bins, rad.
        dwell_min: Shortest stationary stretch used as a dwell, s.
        analysis: Sweep-analysis settings.
    """

    row_step: float = 1.0 * _DEG
    a_max: float = 50.0 * _DEG
    k_default: float = 1.0
    event_gap: float = 0.1 * _DEG
    smoothing: float = 0.5 * _DEG
    dwell_min: float = 20.0
    analysis: SweepAnalysisOptions = field(default_factory=SweepAnalysisOptions)


@dataclass(frozen=True)
class EnvelopeFit:
    """Logistic envelope fitted to one transient.

    Attributes:
        delta_e: Tailplane angle of the transient, rad.
        kind: ``jump`` (in a sweep), ``step`` (after a tailplane step) or ``release``.
        k: Fitted K, 1/s.
        t0: Envelope time origin, s (Ψ is midway between A_u and A at t0).
        a: Target amplitude A, rad.
        a_u: Origin amplitude A_u, rad.
        rms: Residual of artanh(T) against the line, dimensionless.
        n: Samples fitted.
        t_start: Start of the transient in the record, s.
    """

    delta_e: float
    kind: str
    k: float
    t0: float
    a: float
    a_u: float
    rms: float
    n: int
    t_start: float


@dataclass(frozen=True)
class ModelBuild:
    """A built model and what it was built from.

    Attributes:
        document: The YAML document (degrees), ``{'limit_cycle_model': {...}}``.
        table: The same, loaded (validated by ``LimitCycleTable``).
        analysis: The sweep analysis used.
        transients: Envelope fits that set K.
        rows_delta_e: Row deflections, rad.
        rows_trim: Row trims, rad.
        rows_sets: Row sets as (amplitude rad, stable) tuples.
    """

    document: dict[str, Any]
    table: LimitCycleTable
    analysis: SweepAnalysis
    transients: tuple[EnvelopeFit, ...]
    rows_delta_e: tuple[float, ...]
    rows_trim: tuple[float, ...]
    rows_sets: tuple[tuple[tuple[float, bool], ...], ...]


def fit_logistic_envelope(t: NDArray[np.float64], psi: NDArray[np.float64], a: float,
                          a_u: float, noise: float = 0.0,
                          ) -> tuple[float, float, float, int] | None:
    """Fit K and t0 of Ψ(t) = A_u − Δ(1 + tanh(K (t − t0))), Δ = (A_u − A)/2.

    T = (A_u − Ψ)/Δ − 1 = tanh(K (t − t0)), so artanh(T) is a straight line in t of slope K
    (near A it is −½ ln|Ψ − A| + const: the e^(−2Kt) decay). Samples within ``noise`` of A or
    of A_u (where noise dominates the logarithm) are left out.

    Args:
        t: Time, s.
        psi: Envelope, rad.
        a: Target amplitude, rad.
        a_u: Origin amplitude, rad.
        noise: Envelope noise level, rad.

    Returns:
        (K 1/s, t0 s, rms, samples used) or None if too few samples qualify or K ≤ 0.
    """
    delta = 0.5 * (a_u - a)
    if delta == 0.0:
        return None
    tt = (a_u - psi) / delta - 1.0
    # Only the transient: from the start to the first arrival within the noise of A (after
    # that the envelope is noise about the attractor, with no information on K).
    near = np.flatnonzero(np.abs(psi - a) <= noise)
    stop = int(near[0]) if near.size else psi.size
    ok = (np.abs(tt) < 1.0 - 1e-12) & (np.abs(psi - a) > noise) & (np.abs(psi - a_u) > noise)
    ok[stop:] = False
    if np.count_nonzero(ok) < 10:
        return None
    y = np.arctanh(tt[ok])
    t_ref = float(t[0])  # stamps are ~1e9 s: fit in time from the start
    x = t[ok] - t_ref
    c = np.polyfit(x, y, 1)
    k = float(c[0])
    if not k > 0.0:
        return None
    r = y - np.polyval(c, x)
    return k, t_ref - float(c[1]) / k, float(np.sqrt(np.mean(r * r))), int(x.size)


# ---- the diagram as regions ------------------------------------------------------------------


@dataclass(frozen=True)
class _Region:
    lo: float
    hi: float
    kind: str  # _F, _C or _FC


def _bin_kinds(analysis: SweepAnalysis) -> dict[int, str]:
    """Attractors at each bin index over both directions.

    Both an attractor of each kind only inside the analysis' hysteresis bands; elsewhere the
    directions disagree only about a small cycle hidden in the turbulence, and the bin is a
    cycle if it lies on the cycle side of a fitted supercritical Hopf nearby, else if either
    direction saw a cycle larger than the jump threshold.
    """
    w = analysis.options.bin_width
    seen: dict[int, list[BinSummary]] = {}
    for b in analysis.bins:
        seen.setdefault(b.index, []).append(b)
    fits = [e.fit for e in analysis.bifurcations
            if e.type == BifurcationKind.HOPF_SUPERCRITICAL and e.fit is not None]
    out: dict[int, str] = {}
    for i, group in seen.items():
        kinds = {_F if b.kind == FIXED_POINT else _C for b in group}
        x = i * w
        if len(kinds) == 1:
            kind = next(iter(kinds))
        elif any(h.delta_e_low <= x <= h.delta_e_high for h in analysis.hysteresis):
            kind = _FC
        else:
            kind = ''
        near = [f for f in fits if abs(x - f.delta_e) <= analysis.options.onset_window]
        if near and kind != _FC:
            f = min(near, key=lambda f: abs(x - f.delta_e))
            kind = _C if f.side * (x - f.delta_e) > 0 else _F
        if not kind:
            big = any(b.kind != FIXED_POINT and b.amplitude >= analysis.options.jump_min
                      for b in group)
            kind = _C if big else _F
        out[i] = kind
    return out


def _event_positions(analysis: SweepAnalysis) -> list[float]:
    """Distinct bifurcation locations (rad): one per supercritical Hopf (both directions
    averaged), each jump of its own."""
    out: list[float] = []
    sup = sorted(e.delta_e for e in analysis.bifurcations
                 if e.type == BifurcationKind.HOPF_SUPERCRITICAL)
    for x in sup:
        if out and abs(x - out[-1]) <= analysis.options.onset_window:
            continue
        near = [y for y in sup if abs(y - x) <= analysis.options.onset_window]
        out.append(float(np.mean(near)))
    out += [e.delta_e for e in analysis.bifurcations
            if BifurcationKind(e.type).is_jump]
    return sorted(out)


def _regions(analysis: SweepAnalysis) -> list[_Region]:
    """δe intervals of one attractor structure between the located bifurcations.

    The intervals between consecutive events take the majority structure of their bins
    (``_bin_kinds``); neighbours of the same structure merge (the event between them
    changed nothing the model can represent and is dropped).
    """
    kinds = _bin_kinds(analysis)
    w = analysis.options.bin_width
    idx = sorted(kinds)
    lo, hi = (idx[0] - 0.5) * w, (idx[-1] + 0.5) * w
    cuts = [lo] + [x for x in _event_positions(analysis) if lo < x < hi] + [hi]
    regions: list[_Region] = []
    for a, b in zip(cuts, cuts[1:]):
        inside = [kinds[i] for i in idx if a <= i * w < b]
        if not inside:
            inside = [kinds[min(idx, key=lambda i: abs(i * w - 0.5 * (a + b)))]]
        votes = {k: inside.count(k) for k in (_F, _C, _FC)}
        kind = max(votes, key=lambda k: votes[k])
        if regions and regions[-1].kind == kind:
            regions[-1] = _Region(regions[-1].lo, b, kind)
        else:
            regions.append(_Region(a, b, kind))
    return regions


def _local(x: NDArray[np.float64], v: NDArray[np.float64], at: float, half: float) -> float:
    ok = np.isfinite(v)
    x, v = x[ok], v[ok]
    if x.size == 0:
        return math.nan
    sel = np.abs(x - at) <= half
    if np.count_nonzero(sel) >= 2:
        if np.count_nonzero(sel) >= 3:
            c = np.polyfit(x[sel], v[sel], 1)
            return float(np.polyval(c, at))
        return float(np.median(v[sel]))
    j = np.argsort(np.abs(x - at))[:2]
    return float(np.mean(v[j]))


# ---- transients ------------------------------------------------------------------------------


def _pick_pair(sets: list[tuple[float, bool]], psi0: float, target: float,
               a_max: float) -> tuple[float, float]:
    """(A, A_u) the A_u rule gives for a state starting at Ψ0 and ending near target."""
    amps = sorted([s for s in sets] + [(a_max, False)])
    a = min((s[0] for s in amps if s[1]), key=lambda v: abs(v - target))
    if psi0 > a:
        above = [s[0] for s in amps if not s[1] and s[0] > a]
        return a, min(above) if above else a_max
    below = [s[0] for s in amps if not s[1] and s[0] < a]
    return a, max(below) if below else 0.0


def _transients(records: Sequence[SweepColumns], analysis: SweepAnalysis,
                sets_at: Callable[[float], list[tuple[float, bool]]],
                opts: BuildOptions) -> list[EnvelopeFit]:
    """Envelope fits after the sweep's jumps and in dwells (steps, releases)."""
    out: list[EnvelopeFit] = []
    ao = opts.analysis
    for cols in records:
        t = np.asarray(cols.stamp, float)
        fs = 1.0 / float(np.median(np.diff(t)))
        theta = np.asarray(cols.theta, float)
        q = np.asarray(cols.q, float)
        de = np.asarray(cols.delta_e, float)
        feat = oscillation_features(theta, fs, ao.band)
        env_s = uniform_filter1d(feat.envelope, size=max(1, int(fs)), mode='nearest')
        # Jumps of the sweep.
        for e in analysis.bifurcations:
            if (e.type not in (BifurcationKind.HOPF_SUBCRITICAL, BifurcationKind.CYCLIC_FOLD)
                    or not math.isfinite(e.t)):
                continue
            if not t[0] <= e.t <= t[-1]:
                continue
            # The sets just past the jump (where the state is going), and the part of the
            # transient that follows it: before a fold's midpoint the state lingers in the
            # fold's ghost, which is no envelope of the model.
            grows = e.amplitude_after > e.amplitude_before
            w = (t >= e.t - (20.0 if grows else 0.0)) & (t <= e.t + 30.0)
            jump = e.jumped_at
            # Past the model's bifurcation too: a subcritical Hopf located from its precursor
            # lies beyond the early jump, and the band of the unstable cycle reaches it.
            past = e.direction * max(e.direction * jump, e.direction * e.delta_e)
            sets = sets_at(past + e.direction * 0.3 * _DEG)
            a, a_u = _pick_pair(sets, e.amplitude_before, e.amplitude_after, opts.a_max)
            noise = 0.5 * min(e.amplitude_before, e.amplitude_after) + 0.2 * _DEG
            fit = fit_logistic_envelope(t[w], env_s[w], a, a_u, noise)
            if fit is not None:
                out.append(EnvelopeFit(jump, 'jump', *fit[:2], a, a_u, fit[2], fit[3],
                                       float(t[w][0])))
        # Dwells: stationary command for at least dwell_min.
        d = sweep_direction(t, np.asarray(cols.delta_e_cmd, float), 4.0, ao.direction_threshold)
        still = d == 0
        edges = np.flatnonzero(np.diff(still.astype(np.int8))) + 1
        starts = np.concatenate([[0], edges])
        ends = np.concatenate([edges, [t.size]])
        for s0, s1 in zip(starts, ends):
            if not still[s0] or t[s1 - 1] - t[s0] < opts.dwell_min:
                continue
            # The centred 4-s window marks the dwell 2 s after the step: start at the step.
            s0 = max(0, s0 - int(2.0 * fs))
            seg = slice(s0, s1)
            ts, th, qs = t[seg], theta[seg], q[seg]
            n = ts.size
            tail = slice(int(0.6 * n), n)
            trim = float(np.mean(th[tail]))
            a_end = float(np.median(feat.envelope[seg][tail]))
            x = float(np.median(de[seg]))
            om = float(np.interp(x, *_omega_curve(analysis)))
            psi = np.sqrt((th - trim) ** 2 + (qs / om) ** 2)
            psi = uniform_filter1d(psi, size=max(1, int(round(2.0 * math.pi / om * fs))),
                                   mode='nearest')
            head = psi[: max(2, int(3.0 * fs))]
            i0 = int(np.argmax(np.abs(head - a_end)))
            psi0 = float(psi[i0])
            noise = float(np.std(feat.envelope[seg][tail])) * 2.0 + 0.1 * _DEG
            if abs(psi0 - a_end) < max(1.0 * _DEG, 3.0 * noise):
                continue  # no transient worth fitting: the state started on its attractor
            sets = sets_at(x)
            a, a_u = _pick_pair(sets, psi0, a_end, opts.a_max)
            fit = fit_logistic_envelope(ts[i0:], psi[i0:], a, a_u, noise)
            if fit is not None:
                cmd = np.asarray(cols.delta_e_cmd, float)
                moved = abs(cmd[s0] - cmd[max(0, s0 - int(5.0 * fs))]) > 0.2 * _DEG
                kind = 'step' if s0 > 0 and moved else 'release'
                out.append(EnvelopeFit(x, kind, *fit[:2], a, a_u, fit[2], fit[3],
                                       float(ts[i0])))
    return out


def _omega_curve(analysis: SweepAnalysis) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    xs = np.array([b.delta_e for b in analysis.bins])
    om = np.array([b.omega for b in analysis.bins])
    ok = np.isfinite(om)
    o = np.argsort(xs[ok])
    return xs[ok][o], om[ok][o]


# ---- build ---------------------------------------------------------------------------------


def _row_positions(regions: list[_Region], step: float, gap: float, lo: float,
                   hi: float) -> list[float]:
    """Row deflections: a regular grid over [lo, hi], off the events, ≥ 1 row per region."""
    grid = list(np.arange(math.ceil(lo / step) * step, hi + 1e-12, step))
    grid = [x for x in grid if lo <= x <= hi] + [lo, hi]
    edges = [r.hi for r in regions[:-1]]
    rows = [x for x in grid if all(abs(x - e) > gap for e in edges)]
    for r in regions:  # every region holds at least one row (narrow hysteresis bands)
        inside = [x for x in rows if r.lo < x < r.hi]
        if len(inside) < (2 if r.kind == _FC else 1) and r.hi - r.lo > 2 * gap:
            rows += [r.lo + f * (r.hi - r.lo) for f in ((1 / 3, 2 / 3) if r.kind == _FC
                                                      else (0.5,))]
    rows = sorted(set(min(max(x, lo), hi) for x in rows))
    # Drop near-duplicates.
    out: list[float] = []
    for x in rows:
        if not out or x - out[-1] > gap:
            out.append(x)
    return out


def _fold_node_amplitude(band: tuple[_Region, float, float, float],
                         rows: Sequence[tuple[float, list[tuple[float, bool]]]],
                         ) -> tuple[float, str]:
    """Amplitude of a cyclic fold's table node, and where it comes from.

    At a fold the stable and the unstable cycle meet with a vertical tangent, so next to it
    the stable cycle is larger than the fold amplitude and the unstable one smaller. The
    stable amplitude measured at the jump is kept when it lies between the two cycles of the
    band's row nearest the fold; otherwise (sweep lag, turbulence) the node goes midway
    between them, as the table's own rule for a fold without an amplitude does. Both branches
    then turn at the node instead of meeting from one side in a cusp, which neither the
    estimator nor a continuation can pass.
    """
    reg, x_fold, _, a_measured = band
    inside = [(x, sets) for x, sets in rows if reg.lo <= x <= reg.hi and len(sets) == 3]
    if not inside:
        return a_measured, 'of the stable cycle there'
    _, sets = min(inside, key=lambda row: abs(row[0] - x_fold))
    a_u, a_s = sets[1][0], sets[2][0]
    if a_u < a_measured < a_s:
        return a_measured, 'of the stable cycle there'
    return 0.5 * (a_u + a_s), ('midway between the cycles of the nearest row (the stable '
                               'cycle measured at the jump was outside them)')


def _is_sweep(record: SweepColumns, options: SweepAnalysisOptions) -> bool:
    """Whether a record is a quasi-static sweep (for the diagram), not a step record.

    A sweep moves the command smoothly while it ramps; a record with tailplane steps is a
    transient record (its dwells give K). A fast move is a run of samples whose command changes
    by at least 0.4 bin widths each, runs within a second of each other being one move; it is a
    step if it moves the command by ``_STEP_MIN`` or more. One step is allowed (the jump to the
    start deflection when the sweep arms the rig), and the move back to the safe deflection at
    the end (within one direction window of the record's end) does not count. A smaller fast
    move is a sender catching up after a pause, not a step.
    """
    stamp = np.asarray(record.stamp, float)
    command = np.asarray(record.delta_e_cmd, float)
    if stamp.size < 2:
        return False
    d = sweep_direction(stamp, command, options.direction_window, options.direction_threshold)
    fast = np.flatnonzero((np.abs(np.diff(command)) >= 0.4 * options.bin_width)
                          & (d[1:] != 0) & (stamp[1:] < stamp[-1] - options.direction_window))
    steps = 0
    if fast.size:
        cuts = np.flatnonzero(np.diff(stamp[1:][fast]) > 1.0) + 1
        for move in np.split(fast, cuts):
            if abs(command[move[-1] + 1] - command[move[0]]) >= _STEP_MIN:
                steps += 1
    return steps <= 1 and bool(np.count_nonzero(d) > 0.2 * d.size)


def build_model(records: SweepColumns | Sequence[SweepColumns],
                options: BuildOptions | None = None, *, analysis: SweepAnalysis | None = None,
                progress: bool = False, sources: Sequence[str] = (),
                ramping: Sequence[bool | None] | None = None) -> ModelBuild:
    """Build the model table from sweep records (plus dwell / transient records).

    Args:
        records: RigSample columns; sweeps give the diagram, every record gives transients.
        options: Settings.
        analysis: A sweep analysis already made of (some of) the records (else computed).
        progress: Progress bar on the analysis.
        sources: Record names (provenance).
        ramping: Per record, whether the sweep manager reported ramping in it
            (``bag_columns.read_sweep_states``), or None where the record has no sweep
            status; such a record is a sweep if its command moves like one (``_is_sweep``).
            None: no record has a sweep status.

    Returns:
        The built model.

    Raises:
        AnalysisError: Nothing to build from, or the table does not validate.
        ValueError: ``ramping`` does not have one entry per record.
    """
    opts = options or BuildOptions()
    recs = sweep_records(records)
    said = list(ramping) if ramping is not None else [None] * len(recs)
    if len(said) != len(recs):
        raise ValueError(f'build_model: {len(said)} ramping entries for {len(recs)} records')
    if analysis is None:
        sweeps = [r for r, ramped in zip(recs, said)
                  if (_is_sweep(r, opts.analysis) if ramped is None else ramped)]
        if not sweeps:
            raise AnalysisError('no sweep among the records: model build needs at least one '
                                'quasi-static sweep for the bifurcation diagram')
        analysis = analyze_sweep(sweeps, opts.analysis, progress=progress, sources=sources)
    regions = _regions(analysis)
    xs = np.array([b.delta_e for b in analysis.bins])
    centre = np.array([b.theta_centre for b in analysis.bins])
    fixed_theta = np.array([b.theta_fixed if b.kind == FIXED_POINT else b.theta_centre
                            for b in analysis.bins])
    cyc = np.array([b.kind != FIXED_POINT for b in analysis.bins])
    amp = np.array([b.amplitude for b in analysis.bins])
    om_x, om_v = _omega_curve(analysis)
    events = list(analysis.bifurcations)
    sup = [e for e in events if e.type == BifurcationKind.HOPF_SUPERCRITICAL and e.fit is not None]
    rows_x = _row_positions(regions, opts.row_step, opts.event_gap, float(xs.min()),
                            float(xs.max()))
    h = opts.smoothing

    def region_of(x: float) -> _Region:
        return min(regions, key=lambda r: 0.0 if r.lo <= x <= r.hi else
                   min(abs(x - r.lo), abs(x - r.hi)))

    def stable_amplitude(x: float, reg: _Region) -> float:
        for e in sup:
            f = e.fit
            assert f is not None
            if f.side * (x - f.delta_e) > 0 and abs(x - f.delta_e) <= 2.5 * _DEG:
                return float(f.amplitude(np.array([x]))[0])
        sel = cyc & (xs >= reg.lo) & (xs <= reg.hi)
        if not sel.any():
            sel = cyc
        return _local(xs[sel], amp[sel], x, h)

    # Fold amplitude and subcritical Hopf of each hysteresis band.
    bands: list[tuple[_Region, float, float, float]] = []
    for j, r in enumerate(regions):
        if r.kind != _FC:
            continue
        left = regions[j - 1].kind if j else ''
        right = regions[j + 1].kind if j + 1 < len(regions) else ''
        # The fold is at the edge facing the fixed-point-only region, the Hopf at the other.
        if left == _F or right == _C:
            x_fold, x_sub = r.lo, r.hi
        else:
            x_fold, x_sub = r.hi, r.lo
        a_fold = stable_amplitude(x_fold, r)
        bands.append((r, x_fold, x_sub, a_fold))

    def sets_at(x: float) -> list[tuple[float, bool]]:
        """Invariant sets at x (rad): the structure of its region, amplitudes from the data."""
        reg = region_of(x)
        if reg.kind == _F:
            return [(0.0, True)]
        a_s = max(stable_amplitude(x, reg), 0.05 * _DEG)
        if reg.kind == _C:
            return [(0.0, False), (a_s, True)]
        _, x_fold, x_sub, a_fold = next(b for b in bands if b[0] is reg)
        frac = min(max((x_sub - x) / (x_sub - x_fold), 0.0), 1.0)
        a_u = max(min(a_fold * math.sqrt(frac), 0.95 * a_s), 0.02 * _DEG)
        return [(0.0, True), (a_u, False), (a_s, True)]

    rows = [(x, sets_at(x)) for x in rows_x]
    fold_amplitudes = [_fold_node_amplitude(band, rows) for band in bands]
    trims = [_local(xs, np.where(cyc, centre, fixed_theta), x, h) for x in rows_x]

    transients = _transients(recs, analysis, sets_at, opts)
    kx = np.array([f.delta_e for f in transients])
    kv = np.array([f.k for f in transients])
    order = np.argsort(kx)
    kx, kv = kx[order], kv[order]

    bif_docs: list[dict[str, Any]] = []
    for j in range(len(regions) - 1):
        a, b = regions[j], regions[j + 1]
        x = a.hi
        pair = (a.kind, b.kind)
        if set(pair) == {_F, _C}:
            bif_docs.append({'delta_e_deg': math.degrees(x), 'kind': 'hopf',
                             'cycles_on': 'higher' if b.kind == _C else 'lower',
                             'provenance': 'supercritical Hopf: square-root fit of the sweep'})
        elif set(pair) == {_C, _FC}:
            bif_docs.append({'delta_e_deg': math.degrees(x), 'kind': 'hopf',
                             'cycles_on': 'higher' if b.kind == _FC else 'lower',
                             'provenance': 'subcritical Hopf: where the sweep\'s fixed point '
                                           'diverges, else its jump; the unstable cycle is '
                                           'born here'})
        elif set(pair) == {_F, _FC}:
            k = next(i for i, bd in enumerate(bands) if bd[0] in (a, b))
            a_node, how = fold_amplitudes[k]
            bif_docs.append({'delta_e_deg': math.degrees(x), 'kind': 'fold',
                             'cycles_on': 'higher' if b.kind == _FC else 'lower',
                             'amplitude_deg': math.degrees(a_node),
                             'provenance': f'cyclic fold: jump of the sweep; amplitude {how}'})
    row_docs = []
    for (x, sets), trim in zip(rows, trims):
        om = float(np.interp(x, om_x, om_v)) if om_x.size else 6.0
        rate = float(np.interp(x, kx, kv)) if kx.size else opts.k_default
        rate = min(max(rate, 0.02), 0.5 * om)
        prov = ('trim/amplitudes: sweep bins; omega: zero-crossing rate; k: '
                + ('transient envelopes' if kx.size else 'default (no transient)'))
        if any(s[0] > 0 and not s[1] for s in sets):
            prov += '; unstable cycle placed by the square-root law (not measurable)'
        row_docs.append({'delta_e_deg': round(math.degrees(x), 4),
                         'trim_deg': round(math.degrees(trim), 4), 'omega': round(om, 4),
                         'k': round(rate, 4),
                         'sets': [[round(math.degrees(a), 4), 'S' if s else 'U']
                                  for a, s in sets],
                         'provenance': prov})
    doc = {'limit_cycle_model': {
        'a_max_deg': round(math.degrees(opts.a_max), 4),
        'extrapolation': 'clamp',
        'interpolation': 'sqrt_at_bifurcations',
        'provenance': 'built by psr model build from the experimental bifurcation diagram '
                      '(Davidson, Lowenberg & di Bernardo 2003, Sec. V.B) of '
                      + (', '.join(sources) if sources else 'the given records'),
        'rows': row_docs,
        'bifurcations': [{**b, 'delta_e_deg': round(b['delta_e_deg'], 4),
                          **({'amplitude_deg': round(b['amplitude_deg'], 4)}
                             if 'amplitude_deg' in b else {})} for b in bif_docs],
    }}
    try:
        table = LimitCycleTable.from_mapping(doc, source='<built table>')
    except TableError as err:
        raise AnalysisError(f'the built table does not validate: {err}') from err
    return ModelBuild(doc, table, analysis, tuple(transients), tuple(rows_x), tuple(trims),
                      tuple(tuple(s) for _, s in rows))



def build_model_from_bags(bags: Sequence[str | Path], options: BuildOptions | None = None, *,
                          topic: str | None = None, progress: bool = False,
                          on_stage: Callable[[str, int], None] | None = None) -> ModelBuild:
    """Read sweep bags and build the model table from them (as ``build_model``).

    Args:
        bags: Bag paths; each one's sweep status, if recorded, says whether it ramps.
        options: Settings.
        topic: RigSample topic (default: the bag reader's).
        progress: Progress bar on the analysis.
        on_stage: Called with ``('reading', bags read)`` before each bag is read and
            ``('building', bags read)`` before the build; it may raise to stop.

    Raises:
        BagError: A bag cannot be read (the message names it).
        AnalysisError: As ``build_model``.
    """
    from psr_ros.core.bag.columns import RigSampleColumns, read_columns, reported_ramping

    report = on_stage or (lambda stage, done: None)
    records: list[RigSampleColumns] = []
    for bag in bags:
        report('reading', len(records))
        records.append(read_columns(bag, topic))
    report('building', len(records))
    return build_model(records, options, progress=progress, sources=[str(b) for b in bags],
                       ramping=[reported_ramping(b) for b in bags])

def write_table(build: ModelBuild, path: str | Path) -> Path:
    """Write the built table as YAML (what ``load_table`` reads).

    Args:
        build: The model.
        path: Output file.

    Returns:
        The path.
    """
    p = Path(path)
    header = ('# Tanh-envelope limit-cycle model table built from sweep records by\n'
              '# `psr model build`. Angles in deg (keys ending in _deg and set amplitudes),\n'
              '# omega in rad/s, k in 1/s.\n')
    p.write_text(header + yaml.safe_dump(build.document, sort_keys=False, width=100),
                 encoding='utf-8')
    return p


# ---- validation ------------------------------------------------------------------------------


@dataclass(frozen=True)
class SegmentOverlay:
    """Measured and simulated time history of one re-anchored segment (Fig. 14 style).

    Attributes:
        delta_e: Mean δe, rad.
        t: Time from the segment start, s.
        theta_measured: rad.
        theta_model: rad.
        q_measured: rad/s.
        q_model: rad/s.
    """

    delta_e: float
    t: NDArray[np.float64]
    theta_measured: NDArray[np.float64]
    theta_model: NDArray[np.float64]
    q_measured: NDArray[np.float64]
    q_model: NDArray[np.float64]


@dataclass(frozen=True)
class DwellComparison:
    """Attractor errors of the model over one dwell (or one segment of a sweep).

    Attributes:
        delta_e: rad.
        duration: s.
        amplitude_measured: Median envelope, rad.
        amplitude_model: rad.
        trim_measured: Mean θ, rad.
        trim_model: rad.
    """

    delta_e: float
    duration: float
    amplitude_measured: float
    amplitude_model: float
    trim_measured: float
    trim_model: float


@dataclass(frozen=True)
class ValidationResult:
    """Model against a record.

    Attributes:
        rms_theta: RMS θ error over all segments, rad.
        rms_q: RMS q error, rad/s.
        segment_duration: s.
        n_segments: Segments simulated.
        segment_delta_e: Mean δe per segment, rad.
        segment_rms_theta: RMS θ error per segment, rad.
        dwells: Amplitude / trim errors per dwell (stationary command), or per segment of a
            sweep if the record has no dwell.
        overlays: Selected segments for figures.
        source: Record name.
    """

    rms_theta: float
    rms_q: float
    segment_duration: float
    n_segments: int
    segment_delta_e: NDArray[np.float64]
    segment_rms_theta: NDArray[np.float64]
    dwells: tuple[DwellComparison, ...]
    overlays: tuple[SegmentOverlay, ...]
    source: str = ''

    def to_dict(self) -> dict[str, Any]:
        """JSON document (degrees)."""
        def deg(x: float) -> float:
            return round(math.degrees(x), 4)

        amp_err = [d.amplitude_model - d.amplitude_measured for d in self.dwells]
        trim_err = [d.trim_model - d.trim_measured for d in self.dwells]
        return {
            'rms_theta_deg': deg(self.rms_theta), 'rms_q_deg_per_s': deg(self.rms_q),
            'segment_s': self.segment_duration, 'segments': self.n_segments,
            'rms_amplitude_error_deg': deg(float(np.sqrt(np.mean(np.square(amp_err)))))
            if amp_err else None,
            'rms_trim_error_deg': deg(float(np.sqrt(np.mean(np.square(trim_err)))))
            if trim_err else None,
            'dwells': [{'delta_e_deg': deg(d.delta_e), 'duration_s': round(d.duration, 2),
                        'amplitude_measured_deg': deg(d.amplitude_measured),
                        'amplitude_model_deg': deg(d.amplitude_model),
                        'trim_measured_deg': deg(d.trim_measured),
                        'trim_model_deg': deg(d.trim_model)} for d in self.dwells],
            'segments_by_delta_e': [{'delta_e_deg': deg(x), 'rms_theta_deg': deg(r)}
                                    for x, r in zip(self.segment_delta_e,
                                                    self.segment_rms_theta)],
            'source': self.source,
        }


def validate_model(table: LimitCycleTable, cols: SweepColumns, segment: float = 10.0,
                   n_overlays: int = 6, band: tuple[float, float] = (0.3, 3.0),
                   dwell_min: float = 20.0, source: str = '') -> ValidationResult:
    """Replay a record through the model from re-anchored states.

    Every ``segment`` seconds the model restarts from the measured θ and q and follows the
    measured δe sample by sample (``limit_cycle_model.simulate``, all segments at once).
    Errors are the model's θ and q against the measured ones; dwells (stationary command for
    at least ``dwell_min``) are replayed whole from their start to compare the attractor the
    model settles on (amplitude, trim) with the measured one.

    Args:
        table: The model.
        cols: RigSample columns.
        segment: Segment length, s.
        n_overlays: Segments kept for figures (spread over δe).
        band: Oscillation band for the envelopes, Hz.
        dwell_min: Shortest dwell, s.
        source: Record name.

    Returns:
        The validation.

    Raises:
        InputError: Record too short for one segment.
    """
    t = np.asarray(cols.stamp, float)
    theta = np.asarray(cols.theta, float)
    q = np.asarray(cols.q, float)
    de = np.asarray(cols.delta_e, float)
    dt = float(np.median(np.diff(t)))
    fs = 1.0 / dt
    m = int(round(segment / dt))
    n_seg = (t.size - 1) // m
    if n_seg < 1 or m < 2:
        raise InputError(f'the record ({t.size} samples) is shorter than one {segment:g}-s '
                         'validation segment')
    starts = np.arange(n_seg) * m
    idx = starts[None, :] + np.arange(m + 1)[:, None]  # (m+1, N)
    sim = simulate(table, theta[starts], q[starts], de[idx], dt, m)
    err_th = sim.theta - theta[idx]
    err_q = sim.q - q[idx]
    seg_rms = np.sqrt(np.mean(err_th ** 2, axis=0))
    seg_de = np.mean(de[idx], axis=0)
    feat = oscillation_features(theta, fs, band)
    dwells: list[DwellComparison] = []
    d = sweep_direction(t, np.asarray(cols.delta_e_cmd, float), 4.0, 0.01 * _DEG)
    still = d == 0
    edges = np.flatnonzero(np.diff(still.astype(np.int8))) + 1
    for s0, s1 in zip(np.concatenate([[0], edges]), np.concatenate([edges, [t.size]])):
        if not still[s0] or (s1 - s0) * dt < dwell_min:
            continue
        n = int(s1 - s0)
        run = simulate(table, theta[s0], q[s0], de[s0:s1], dt, n - 1)
        tail = slice(int(0.5 * n), n)
        fm = oscillation_features(np.asarray(run.theta), fs, band)
        dwells.append(DwellComparison(float(np.median(de[s0:s1])), n * dt,
                                 float(np.median(feat.envelope[s0:s1][tail])),
                                 float(np.median(fm.envelope[tail])),
                                 float(np.mean(theta[s0:s1][tail])),
                                 float(np.mean(np.asarray(run.theta)[tail]))))
    if not dwells:  # a sweep: compare the segments' attractors instead
        env_m = oscillation_features(sim.theta.T.ravel(), fs, band).envelope.reshape(n_seg, -1)
        for j in range(n_seg):
            sl = idx[:, j]
            half = slice((m + 1) // 2, m + 1)
            dwells.append(DwellComparison(float(seg_de[j]), segment,
                                     float(np.median(feat.envelope[sl][half])),
                                     float(np.median(env_m[j][half])),
                                     float(np.mean(theta[sl][half])),
                                     float(np.mean(sim.theta[half, j]))))
    # Overlays: segments spread over δe, the most oscillatory where there is a choice.
    picks: list[int] = []
    if n_overlays > 0:
        lo, hi = float(seg_de.min()), float(seg_de.max())
        targets = np.linspace(lo, hi, n_overlays) if hi > lo else [lo]
        amp_seg = np.array([np.median(feat.envelope[idx[:, j]]) for j in range(n_seg)])
        for x in targets:
            near = np.argsort(np.abs(seg_de - x))[:3]
            j = int(near[np.argmax(amp_seg[near])])
            if j not in picks:
                picks.append(j)
    tt = np.arange(m + 1, dtype=np.float64) * dt
    overlays = tuple(SegmentOverlay(float(seg_de[j]), tt, theta[idx[:, j]], sim.theta[:, j],
                                    q[idx[:, j]], sim.q[:, j]) for j in sorted(
                                        picks, key=lambda j: -seg_de[j]))
    return ValidationResult(float(np.sqrt(np.mean(err_th ** 2))),
                            float(np.sqrt(np.mean(err_q ** 2))), segment, int(n_seg), seg_de,
                            seg_rms, tuple(dwells), overlays, source)


