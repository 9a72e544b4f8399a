"""Tabulated bifurcation data of the tanh-envelope limit-cycle model, interpolated in delta_e.

The model of Davidson, Lowenberg & di Bernardo, "Experimental analysis and modelling of limit
cycles in a dynamic wind-tunnel rig" (2003), Sec. V.B, tabulates against the tailplane angle
delta_e: the trim angle, the frequency omega, the envelope rate K, and the amplitude and
stability of every invariant set (the trim fixed point, further limit cycles, and a bounding
unstable cycle ``a_max``).

Between rows the paper interpolates linearly, which is wrong wherever a cycle ends. Here the
cycles of adjacent rows are matched into *branches*; a branch ends either at a row at the edge
of the table, at a Hopf bifurcation (amplitude -> 0 continuously) or at a cyclic fold (two
branches meet at a common amplitude and vanish; nothing is interpolated across it). The
locations of these events are listed in the YAML under ``bifurcations`` (optional).

Where the number of cycles changes between two consecutive rows and no event is declared
between them, the loader infers the one event that explains the change alone, places it at the
midpoint of the two rows' delta_e (the table only says it lies between them; the midpoint
halves the worst-case error), and warns (``TableWarning``, naming both rows, the event and the
``bifurcations`` entry that declares it and silences the warning):

- one cycle more on one side: a Hopf bifurcation of the fixed point; the innermost cycle of the
  row with more cycles ends there at amplitude 0 and the fixed point changes stability.
  Supercritical if that cycle is stable (the fixed point is unstable beside it), subcritical
  if it is unstable;
- two cycles more on one side and none on the other: a cyclic fold; the inner (unstable) and
  outer (stable) cycle meet midway between their amplitudes at that row and vanish.

Any other change (two cycles more with cycles on both sides, so which pair folds is open; three
or more, so several events in an unknown order) is refused with a message naming both rows and
the ``bifurcations`` entries to add. Rows with declared events between them are never
completed: the declared events must explain the change themselves.

YAML format (degrees only in keys ending in ``_deg``; every value returned is SI / radians)::

    limit_cycle_model:
      a_max_deg: 50.0
      extrapolation: error            # or clamp
      interpolation: linear           # or sqrt_at_bifurcations
      rows:
        - {delta_e_deg: 0.0, trim_deg: 5.3, omega: 5.8, k: 0.8, sets: [[0.0, U], [2.0, S]]}
      bifurcations:
        - {delta_e_deg: -2.5, kind: hopf, cycles_on: higher}
"""

from __future__ import annotations

import bisect
import math
import sys
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import yaml

from psr_ros.core.yaml_strict import load_yaml
from psr_ros.errors import InputError, PsrWarning

if TYPE_CHECKING:
    from collections.abc import Mapping, Sequence

    from numpy.typing import ArrayLike, NDArray

__all__ = [
    'Bifurcation',
    'CycleBranch',
    'InferredBifurcation',
    'InvariantSets',
    'LimitCycleTable',
    'ModelParameters',
    'TableError',
    'TableGrid',
    'TableRow',
    'TableWarning',
    'load_table',
    'stability_from_count',
]

_ROOT_KEY = 'limit_cycle_model'
_EXTRAPOLATION = ('error', 'clamp')
_INTERPOLATION = ('linear', 'sqrt_at_bifurcations')
_KINDS = ('hopf', 'fold')
_SIDES = ('lower', 'higher')
# Branch ends; 'edge' means the branch reaches the first or last row of the table.
_EDGE = 'edge'
# Segment shapes: 0 linear, 1 sqrt law singular at the left node, 2 singular at the right node.
_LINEAR, _SQRT_LEFT, _SQRT_RIGHT = 0, 1, 2


class TableError(InputError):
    """A limit-cycle table is invalid or is asked for a delta_e it does not cover.

    The message names the file, the row (by delta_e in degrees) and the field, and says how to
    fix it. Subclass of ``ValueError`` (through ``InputError``).
    """


class TableWarning(PsrWarning):
    """A limit-cycle table was completed by an inferred bifurcation.

    The message names the file, the two rows, the inferred event and its delta_e, and the
    ``bifurcations`` entry that declares it explicitly (which silences the warning).
    """


def _fail(source: str, where: str, field: str, problem: str, fix: str) -> TableError:
    return TableError(f'{source}: {where}: field {field!r}: {problem}; fix: {fix}')


def _row_name(delta_e_deg: float) -> str:
    return f'row delta_e_deg={delta_e_deg:g}'


@dataclass(frozen=True)
class TableRow:
    """One tabulated row, in SI units.

    Attributes:
        delta_e: Tailplane angle (rad).
        theta_trim: Trim pitch angle (rad).
        omega: Oscillation frequency (rad/s).
        k: Envelope growth/decay rate K (1/s).
        amplitudes: Amplitudes of the invariant sets but the bounding one, ascending, the first
            being the trim fixed point (0) (rad).
        stable: Stability of each of those sets.
        provenance: Free text: which values were read from a source and which inferred.
    """

    delta_e: float
    theta_trim: float
    omega: float
    k: float
    amplitudes: tuple[float, ...]
    stable: tuple[bool, ...]
    provenance: str = ''

    @property
    def n_cycles(self) -> int:
        """Number of limit cycles in the row besides the fixed point and the bounding cycle."""
        return len(self.amplitudes) - 1


@dataclass(frozen=True)
class Bifurcation:
    """A Hopf or cyclic-fold bifurcation between two rows.

    Attributes:
        delta_e: Location (rad).
        kind: ``'hopf'`` (one cycle ends at amplitude 0 on the fixed point, whose stability
            flips) or ``'fold'`` (two adjacent cycles meet at ``amplitude`` and vanish).
        cycles_on: ``'lower'`` or ``'higher'``: side in delta_e on which the cycle(s) exist.
        amplitude: Common amplitude of the two cycles at a fold (rad); ``nan`` for a Hopf.
        pair: For a fold, index (1 = innermost) of the inner cycle of the pair, counted from the
            fixed point on the side where the cycles exist.
        provenance: Free text.
    """

    delta_e: float
    kind: str
    cycles_on: str
    amplitude: float = math.nan
    pair: int = 1
    provenance: str = ''


@dataclass(frozen=True)
class InferredBifurcation:
    """A bifurcation the loader inferred between two rows that declare none.

    Attributes:
        bifurcation: The event, as if declared (it is also in ``LimitCycleTable.bifurcations``).
        lower_row: delta_e of the row below it (rad).
        upper_row: delta_e of the row above it (rad).
        description: ``'supercritical Hopf'``, ``'subcritical Hopf'`` or ``'cyclic fold'``.
        message: The warning text.
    """

    bifurcation: Bifurcation
    lower_row: float
    upper_row: float
    description: str
    message: str


@dataclass(frozen=True)
class CycleBranch:
    """A limit-cycle branch: amplitude as a function of delta_e over an interval.

    Attributes:
        stable: Stability of the cycle along the whole branch.
        delta_e: Node locations, strictly increasing (rad).
        amplitude: Amplitude at each node (rad).
        segment_shape: Per segment: 0 linear, 1 square-root law singular at its left node,
            2 singular at its right node.
        start_event: ``'edge'``, ``'hopf'`` or ``'fold'`` at ``delta_e[0]``.
        end_event: The same at ``delta_e[-1]``.
    """

    stable: bool
    delta_e: NDArray[np.float64]
    amplitude: NDArray[np.float64]
    segment_shape: NDArray[np.int64]
    start_event: str
    end_event: str
    if TYPE_CHECKING:
        # Set by __post_init__; declared to the checker only, so that they stay out of the
        # dataclass's fields (its constructor, equality and asdict).
        _nodes: list[float] = field(init=False)
        _values: list[float] = field(init=False)
        _shapes: list[int] = field(init=False)

    def evaluate(self, delta_e: NDArray[np.float64]) -> NDArray[np.float64]:
        """Amplitude at each delta_e (rad), ``inf`` where the branch does not exist.

        The branch is open at a bifurcation end (the cycle does not exist at the event itself)
        and closed at a table edge.

        Args:
            delta_e: Tailplane angles (rad), 1-D.

        Returns:
            Amplitudes (rad), same shape.
        """
        xs = self.delta_e
        ys = self.amplitude
        i = np.clip(np.searchsorted(xs, delta_e, side='right') - 1, 0, xs.size - 2)
        x0 = xs[i]
        u = (delta_e - x0) / (xs[i + 1] - x0)
        w = u
        if np.any(self.segment_shape != _LINEAR):
            shape = self.segment_shape[i]
            uc = np.clip(u, 0.0, 1.0)
            w = np.where(
                shape == _SQRT_LEFT,
                np.sqrt(uc),
                np.where(shape == _SQRT_RIGHT, 1.0 - np.sqrt(1.0 - uc), u),
            )
        a = ys[i] + (ys[i + 1] - ys[i]) * w
        lo_ok = delta_e >= xs[0] if self.start_event == _EDGE else delta_e > xs[0]
        hi_ok = delta_e <= xs[-1] if self.end_event == _EDGE else delta_e < xs[-1]
        return np.where(lo_ok & hi_ok, a, np.inf)

    def evaluate_scalar(self, delta_e: float) -> float:
        """Amplitude at one delta_e (rad), ``inf`` where absent; same law as ``evaluate``.

        Args:
            delta_e: Tailplane angle (rad).

        Returns:
            Amplitude (rad).
        """
        xs = self._nodes
        x_lo, x_hi = xs[0], xs[-1]
        if not (delta_e >= x_lo if self.start_event == _EDGE else delta_e > x_lo):
            return math.inf
        if not (delta_e <= x_hi if self.end_event == _EDGE else delta_e < x_hi):
            return math.inf
        i = min(max(bisect.bisect_right(xs, delta_e) - 1, 0), len(xs) - 2)
        x0, x1 = xs[i], xs[i + 1]
        y0, y1 = self._values[i], self._values[i + 1]
        u = (delta_e - x0) / (x1 - x0)
        shape = self._shapes[i]
        if shape == _SQRT_LEFT:
            u = math.sqrt(min(max(u, 0.0), 1.0))
        elif shape == _SQRT_RIGHT:
            u = 1.0 - math.sqrt(min(max(1.0 - u, 0.0), 1.0))
        amplitude: float = y0 + (y1 - y0) * u
        return amplitude

    def __post_init__(self) -> None:
        """Cache plain-Python copies of the nodes for the scalar path."""
        object.__setattr__(self, '_nodes', [float(v) for v in self.delta_e])
        object.__setattr__(self, '_values', [float(v) for v in self.amplitude])
        object.__setattr__(self, '_shapes', [int(v) for v in self.segment_shape])


@dataclass(frozen=True)
class InvariantSets:
    """Invariant sets at N values of delta_e.

    Attributes:
        amplitudes: (N, M) amplitudes, each row ascending: the fixed point (0), the cycles, the
            bounding cycle ``a_max``, then ``inf`` padding (rad).
        count: (N,) number of sets in each row, the fixed point and bounding cycle included.
    """

    amplitudes: NDArray[np.float64]
    count: NDArray[np.int64]

    @property
    def stable(self) -> NDArray[np.bool_]:
        """(N, M) stability flags (``False`` in the padding), from alternation."""
        return stability_from_count(self.count, self.amplitudes.shape[1])


@dataclass(frozen=True)
class ModelParameters:
    """Everything the estimator needs at N values of delta_e.

    Attributes:
        theta_trim: Trim pitch angle (rad), (N,).
        omega: Frequency (rad/s), (N,).
        k: Envelope rate K (1/s), (N,).
        sets: The invariant sets, see ``InvariantSets``.
    """

    theta_trim: NDArray[np.float64]
    omega: NDArray[np.float64]
    k: NDArray[np.float64]
    sets: InvariantSets


def stability_from_count(count: NDArray[np.int64], m: int) -> NDArray[np.bool_]:
    """Stability of each of M sorted set slots given the number of sets present.

    Alternation with an unstable bounding cycle fixes every stability from the count.

    Args:
        count: (N,) number of sets present (fixed point and bounding cycle included).
        m: Number of slots per row.

    Returns:
        (N, M) flags, ``False`` beyond the sets present.
    """
    j = np.arange(m)[None, :]
    c = count[:, None]
    stable: NDArray[np.bool_] = (j < c) & ((c - 1 - j) % 2 == 1)
    return stable


def _sets_from_columns(columns: NDArray[np.float64]) -> InvariantSets:
    amps = np.sort(columns, axis=1)
    count = np.count_nonzero(np.isfinite(amps), axis=1)
    return InvariantSets(amps, count)


@dataclass(frozen=True)
class TableGrid:
    """The table sampled on a regular delta_e grid, looked up by nearest node (as the paper).

    Attributes:
        delta_e: Grid (rad), ascending, regular.
        parameters: Model parameters at each grid node.
        extrapolation: ``'error'`` or ``'clamp'``.
        source: Name of the table it was made from, for messages.
    """

    delta_e: NDArray[np.float64]
    parameters: ModelParameters
    extrapolation: str
    source: str

    def parameters_at(self, delta_e: ArrayLike) -> ModelParameters:
        """Parameters of the nearest grid node.

        Args:
            delta_e: Tailplane angles (rad), scalar or 1-D.

        Returns:
            Model parameters, arrays of length N.

        Raises:
            TableError: delta_e outside the grid and extrapolation is ``'error'``.
        """
        x = np.atleast_1d(np.asarray(delta_e, dtype=float))
        lo, hi = self.delta_e[0], self.delta_e[-1]
        if self.extrapolation == 'error':
            _check_range(x, lo, hi, self.source)
        step = (hi - lo) / max(self.delta_e.size - 1, 1)
        i = np.clip(np.rint((x - lo) / step), 0, self.delta_e.size - 1).astype(np.intp)
        p = self.parameters
        sets = InvariantSets(p.sets.amplitudes[i], p.sets.count[i])
        return ModelParameters(p.theta_trim[i], p.omega[i], p.k[i], sets)


def _caller_stacklevel() -> int:
    # The warning points at the first frame outside this module (load_table's caller, or the
    # caller of from_mapping or of the constructor), whichever way the table was built.
    frame = sys._getframe(1)
    level = 1
    while frame.f_back is not None and frame.f_code.co_filename == __file__:
        frame = frame.f_back
        level += 1
    return level


def _check_range(x: NDArray[np.float64], lo: float, hi: float, source: str) -> None:
    tol = 1e-12
    bad = ~((x >= lo - tol) & (x <= hi + tol))
    if np.any(bad):
        worst = float(x[bad][0])
        raise _fail(
            source,
            f'delta_e_deg={math.degrees(worst):g}',
            'extrapolation',
            f'delta_e is outside the table [{math.degrees(lo):g}, {math.degrees(hi):g}] deg',
            "add rows covering it, or set 'extrapolation: clamp' to hold the edge rows",
        )


class LimitCycleTable:
    """The limit-cycle model table: rows, bifurcations, and the branches built from them.

    Build with ``load_table(path)`` or ``LimitCycleTable.from_mapping(data)``. Every argument
    and result is in SI units and radians.

    Attributes:
        source: File name (or a label) used in error messages.
        a_max: Amplitude of the bounding unstable cycle (rad).
        rows: Rows sorted by delta_e.
        bifurcations: Events between rows, declared and inferred, sorted by delta_e.
        inferred: The events the loader inferred (see the module docstring), sorted by delta_e.
        branches: The limit-cycle branches.
        extrapolation: ``'error'`` or ``'clamp'``.
        interpolation: ``'linear'`` or ``'sqrt_at_bifurcations'``.
        provenance: Free text of the table as a whole.
    """

    def __init__(
        self,
        rows: Sequence[TableRow],
        a_max: float,
        bifurcations: Sequence[Bifurcation] = (),
        *,
        extrapolation: str = 'error',
        interpolation: str = 'linear',
        source: str = '<table>',
        provenance: str = '',
    ) -> None:
        """Validate the rows and events, infer missing events, and build the branches.

        Each inferred event is reported by one ``TableWarning`` once the table is valid.

        Args:
            rows: Table rows (any order).
            a_max: Bounding unstable cycle amplitude (rad).
            bifurcations: Hopf and fold events between rows.
            extrapolation: ``'error'`` (raise outside the table) or ``'clamp'``.
            interpolation: ``'linear'`` (the paper) or ``'sqrt_at_bifurcations'`` (square-root
                law on the segments that end at a Hopf or a fold).
            source: Label for error messages.
            provenance: Free text.

        Raises:
            TableError: Invalid table.
        """
        self.source = source
        self.provenance = provenance
        if extrapolation not in _EXTRAPOLATION:
            raise _fail(source, 'table', 'extrapolation', f'unknown policy {extrapolation!r}',
                        f'use one of {", ".join(_EXTRAPOLATION)}')
        if interpolation not in _INTERPOLATION:
            raise _fail(source, 'table', 'interpolation', f'unknown scheme {interpolation!r}',
                        f'use one of {", ".join(_INTERPOLATION)}')
        if not (math.isfinite(a_max) and a_max > 0.0):
            raise _fail(source, 'table', 'a_max_deg', f'must be finite and > 0, got '
                        f'{math.degrees(a_max):g}', 'give the bounding unstable cycle amplitude')
        self.extrapolation = extrapolation
        self.interpolation = interpolation
        self.a_max = float(a_max)
        self.rows = tuple(sorted(rows, key=lambda r: r.delta_e))
        if len(self.rows) < 2:
            raise _fail(source, 'table', 'rows', f'{len(self.rows)} row(s) given',
                        'give at least two rows')
        for prev, row in zip(self.rows, self.rows[1:]):
            if row.delta_e == prev.delta_e:
                raise _fail(source, _row_name(math.degrees(row.delta_e)), 'delta_e_deg',
                            'duplicate delta_e', 'merge or remove one of the rows')
        for row in self.rows:
            self._validate_row(row)
        declared = tuple(bifurcations)
        self.inferred = self._infer_bifurcations(declared)
        events = [*declared, *(i.bifurcation for i in self.inferred)]
        self.bifurcations = tuple(sorted(events, key=lambda b: b.delta_e))
        self.branches = self._build_branches()
        self._row_delta_e = np.array([r.delta_e for r in self.rows])
        self._trim = np.array([r.theta_trim for r in self.rows])
        self._omega = np.array([r.omega for r in self.rows])
        self._k = np.array([r.k for r in self.rows])
        self._rows_x = [r.delta_e for r in self.rows]
        self._rows_cols = ([r.theta_trim for r in self.rows], [r.omega for r in self.rows],
                           [r.k for r in self.rows])
        self._fill_fold_amplitudes()
        self._check_branch_order()
        for item in self.inferred:
            warnings.warn(TableWarning(item.message), stacklevel=_caller_stacklevel())

    # -- construction ------------------------------------------------------------------------

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], source: str = '<mapping>') -> LimitCycleTable:
        """Build from the parsed YAML document (degrees converted to radians here).

        Args:
            data: The document; its ``limit_cycle_model`` key holds the table.
            source: Label for error messages (the file name).

        Returns:
            The table.

        Raises:
            TableError: Missing or invalid fields.
        """
        if not isinstance(data, dict) or _ROOT_KEY not in data:
            raise _fail(source, 'document', _ROOT_KEY, 'missing top-level key',
                        f'put the table under {_ROOT_KEY!r}')
        model = data[_ROOT_KEY]
        if not isinstance(model, dict):
            raise _fail(source, 'document', _ROOT_KEY, 'must be a mapping',
                        'give a_max_deg and rows under it')
        a_max_deg = _number(model, 'a_max_deg', source, 'table',
                            'give the bounding unstable cycle amplitude in deg, e.g. 50.0')
        raw_rows = model.get('rows')
        if not isinstance(raw_rows, list) or not raw_rows:
            raise _fail(source, 'table', 'rows', 'missing or empty list',
                        'give a list of rows {delta_e_deg, trim_deg, omega, k, sets}')
        rows = [_parse_row(r, i, source) for i, r in enumerate(raw_rows)]
        raw_bif = model.get('bifurcations', [])
        if not isinstance(raw_bif, list):
            raise _fail(source, 'table', 'bifurcations', 'must be a list',
                        'give a list of {delta_e_deg, kind, cycles_on}')
        bifs = [_parse_bifurcation(b, i, source) for i, b in enumerate(raw_bif)]
        return cls(
            rows,
            math.radians(a_max_deg),
            bifs,
            extrapolation=str(model.get('extrapolation', 'error')),
            interpolation=str(model.get('interpolation', 'linear')),
            source=source,
            provenance=str(model.get('provenance', '')),
        )

    def _validate_row(self, row: TableRow) -> None:
        where = _row_name(math.degrees(row.delta_e))
        src = self.source
        for name, value in (('delta_e_deg', row.delta_e), ('trim_deg', row.theta_trim)):
            if not math.isfinite(value):
                raise _fail(src, where, name, 'not finite', 'give a number')
        if not (math.isfinite(row.omega) and row.omega > 0.0):
            raise _fail(src, where, 'omega', f'must be > 0 rad/s, got {row.omega:g}',
                        'give the oscillation frequency in rad/s')
        if not (math.isfinite(row.k) and row.k > 0.0):
            raise _fail(src, where, 'k', f'must be > 0 1/s, got {row.k:g}',
                        'give the envelope growth/decay rate in 1/s')
        if row.k >= row.omega:
            raise _fail(src, where, 'k', f'K = {row.k:g} 1/s is not below omega = '
                        f'{row.omega:g} rad/s, so the envelope root is not unique',
                        'reduce k below omega')
        amps = row.amplitudes
        if not amps or amps[0] != 0.0:
            raise _fail(src, where, 'sets', 'the first set must be the trim fixed point '
                        '(amplitude 0)', 'start sets with [0.0, S] or [0.0, U]')
        for a, b in zip(amps, amps[1:]):
            if not b > a:
                raise _fail(src, where, 'sets', f'amplitudes must increase strictly, got '
                            f'{math.degrees(a):g} then {math.degrees(b):g} deg',
                            'sort the sets by amplitude and remove duplicates')
        if not amps[-1] < self.a_max:
            raise _fail(src, where, 'sets', f'amplitude {math.degrees(amps[-1]):g} deg is not '
                        f'below a_max_deg = {math.degrees(self.a_max):g}',
                        'raise a_max_deg or correct the amplitude')
        for i, (s0, s1) in enumerate(zip(row.stable, row.stable[1:])):
            if s0 == s1:
                raise _fail(src, where, 'sets', f'stabilities must alternate when sorted by '
                            f'amplitude, but sets {i + 1} and {i + 2} are both '
                            f'{"S" if s0 else "U"}', 'correct the S/U flags')
        if not row.stable[-1]:
            raise _fail(src, where, 'sets', 'the largest set must be S because the bounding '
                        'cycle a_max is U', 'add the missing stable cycle or correct the flag')

    def _infer_bifurcations(
        self, declared: Sequence[Bifurcation]
    ) -> tuple[InferredBifurcation, ...]:
        found = []
        for lower, upper in zip(self.rows, self.rows[1:]):
            if lower.n_cycles == upper.n_cycles:
                continue
            if any(lower.delta_e < b.delta_e < upper.delta_e for b in declared):
                continue  # declared events must explain the change; _build_branches checks
            found.append(self._infer_between(lower, upper))
        return tuple(found)

    def _infer_between(self, lower: TableRow, upper: TableRow) -> InferredBifurcation:
        lo, hi = math.degrees(lower.delta_e), math.degrees(upper.delta_e)
        where = f'rows delta_e_deg={lo:g} and delta_e_deg={hi:g}'
        change = upper.n_cycles - lower.n_cycles
        more, fewer = (upper, lower) if change > 0 else (lower, upper)
        side = 'higher' if change > 0 else 'lower'
        mid = 0.5 * (lower.delta_e + upper.delta_e)
        mid_deg = f'{math.degrees(mid):g}'
        at_more = f'delta_e_deg={math.degrees(more.delta_e):g}'
        seen = (f'{lower.n_cycles} cycle(s) at delta_e_deg={lo:g} and {upper.n_cycles} at '
                f'delta_e_deg={hi:g}, and no bifurcation is declared between them')
        amps = [math.degrees(a) for a in more.amplitudes]
        if abs(change) == 1:
            stable = more.stable[1]
            description = f'{"supercritical" if stable else "subcritical"} Hopf'
            entry = f'{{delta_e_deg: {mid_deg}, kind: hopf, cycles_on: {side}}}'
            what = (f'the {amps[1]:g} deg {"S" if stable else "U"} cycle of the row at '
                    f'{at_more} shrinks to amplitude 0 on the fixed point, which is '
                    f'{"S" if stable else "U"} beyond it')
            bif = Bifurcation(mid, 'hopf', side, provenance=f'inferred midway between {where}')
        elif abs(change) == 2 and fewer.n_cycles == 0:
            description = 'cyclic fold'
            entry = f'{{delta_e_deg: {mid_deg}, kind: fold, cycles_on: {side}}}'
            what = (f'the {amps[1]:g} deg U and {amps[2]:g} deg S cycles of the row at '
                    f'{at_more} meet at {0.5 * (amps[1] + amps[2]):g} deg and vanish')
            bif = Bifurcation(mid, 'fold', side, provenance=f'inferred midway between {where}')
        else:
            raise self._ambiguous(where, seen, change, fewer.n_cycles, mid_deg, side)
        message = (f'{self.source}: {where}: {seen}; inferred a {description} at '
                   f'delta_e_deg={mid_deg} (midway between the rows): {what}. To place it '
                   f'yourself and silence this warning, add under bifurcations: {entry}')
        return InferredBifurcation(bif, lower.delta_e, upper.delta_e, description, message)

    def _ambiguous(self, where: str, seen: str, change: int, n_fewer: int, mid_deg: str,
                   side: str) -> TableError:
        if abs(change) == 2:
            problem = (f'{seen}; a cyclic fold explains it, but not which pair of the '
                       f'{n_fewer + 2} cycles folds')
            fix = (f'add under bifurcations {{delta_e_deg: {mid_deg}, kind: fold, cycles_on: '
                   f'{side}, pair: P}} at the real fold location between the rows, P = 1 to '
                   f'{n_fewer + 1} the pair that folds (1 = innermost), or two hopf entries '
                   f'if it is not a fold')
        else:
            problem = (f'{seen}; that takes at least {(abs(change) + 1) // 2} events (a Hopf '
                       f'adds or removes one cycle, a fold two) in an order the rows do not fix')
            fix = (f'add the events under bifurcations between the rows, e.g. {{delta_e_deg: '
                   f'{mid_deg}, kind: hopf, cycles_on: {side}}} and {{delta_e_deg: ..., kind: '
                   f'fold, cycles_on: {side}, pair: P}}')
        return _fail(self.source, where, 'bifurcations', problem, fix)

    def _build_branches(self) -> tuple[CycleBranch, ...]:
        src = self.source
        rows = self.rows
        for b in self.bifurcations:
            where = f'bifurcation delta_e_deg={math.degrees(b.delta_e):g}'
            if not rows[0].delta_e < b.delta_e < rows[-1].delta_e:
                raise _fail(src, where, 'delta_e_deg', 'outside the table',
                            'place it strictly between two rows')
            if any(b.delta_e == r.delta_e for r in rows):
                raise _fail(src, where, 'delta_e_deg', 'coincides with a row',
                            'move it off the row or drop the row')
        # Open branches, innermost first: lists of nodes (delta_e, amplitude | None, singular),
        # and the event at their start.
        open_nodes: list[list[tuple[float, float | None, bool]]] = [
            [(rows[0].delta_e, a, False)] for a in rows[0].amplitudes[1:]
        ]
        open_start = [_EDGE] * len(open_nodes)
        done: list[tuple[list[tuple[float, float | None, bool]], str, str]] = []
        for left, right in zip(rows, rows[1:]):
            events = [b for b in self.bifurcations if left.delta_e < b.delta_e < right.delta_e]
            n = len(open_nodes)
            for b in events:
                where = f'bifurcation delta_e_deg={math.degrees(b.delta_e):g}'
                born = b.cycles_on == 'higher'
                amp: float | None = None if math.isnan(b.amplitude) else b.amplitude
                if b.kind == 'hopf':
                    if born:
                        open_nodes.insert(0, [(b.delta_e, 0.0, True)])
                        open_start.insert(0, 'hopf')
                    else:
                        if not open_nodes:
                            raise _fail(src, where, 'cycles_on', 'no cycle exists below it to '
                                        'end here', "set 'cycles_on: higher' or fix the rows")
                        open_nodes[0].append((b.delta_e, 0.0, True))
                        done.append((open_nodes.pop(0), open_start.pop(0), 'hopf'))
                else:
                    j = b.pair - 1
                    if born:
                        if not 0 <= j <= len(open_nodes):
                            raise _fail(src, where, 'pair', f'{b.pair} is out of range',
                                        'count the pair from the fixed point, 1 = innermost')
                        for _ in range(2):
                            open_nodes.insert(j, [(b.delta_e, amp, True)])
                            open_start.insert(j, 'fold')
                    else:
                        if not 0 <= j <= len(open_nodes) - 2:
                            raise _fail(src, where, 'pair', f'no cycle pair {b.pair} exists '
                                        'below the fold', 'check the rows and the pair index')
                        for _ in range(2):
                            open_nodes[j].append((b.delta_e, amp, True))
                            done.append((open_nodes.pop(j), open_start.pop(j), 'fold'))
            if len(open_nodes) != right.n_cycles:
                raise _fail(
                    src, _row_name(math.degrees(right.delta_e)), 'bifurcations',
                    f'{n} cycle(s) at delta_e_deg={math.degrees(left.delta_e):g} and the events '
                    f'between the rows leave {len(open_nodes)}, but this row has '
                    f'{right.n_cycles}', 'add or correct the Hopf/fold events between the rows')
            for nodes, a in zip(open_nodes, right.amplitudes[1:]):
                nodes.append((right.delta_e, a, False))
        done.extend((nodes, start, _EDGE) for nodes, start in zip(open_nodes, open_start))
        return tuple(self._make_branch(nodes, start, end) for nodes, start, end in done)

    def _make_branch(
        self, nodes: list[tuple[float, float | None, bool]], start: str, end: str
    ) -> CycleBranch:
        x = np.array([n[0] for n in nodes])
        row_amps = [n[1] for n in nodes if not n[2]]
        if not row_amps and any(n[1] is None for n in nodes):
            raise _fail(self.source, f'bifurcation delta_e_deg={math.degrees(x[0]):g}',
                        'amplitude_deg', 'fold amplitude cannot be inferred: the cycle appears '
                        'in no row', 'give amplitude_deg for the fold')
        # A fold without a given amplitude stays nan until _fill_fold_amplitudes.
        amps = [math.nan if n[1] is None else n[1] for n in nodes]
        y = np.array(amps, dtype=float)
        sing = np.array([n[2] for n in nodes])
        shape = np.zeros(x.size - 1, dtype=np.int64)
        if self.interpolation == 'sqrt_at_bifurcations':
            shape[sing[:-1] & ~sing[1:]] = _SQRT_LEFT
            shape[~sing[:-1] & sing[1:]] = _SQRT_RIGHT
        stable = self._branch_stability(x, y, sing)
        return CycleBranch(stable, x, y, shape, start, end)

    def _branch_stability(
        self, x: NDArray[np.float64], y: NDArray[np.float64], sing: NDArray[np.bool_]
    ) -> bool:
        flags = set()
        for xi, yi, si in zip(x, y, sing):
            if si:
                continue
            row = next(r for r in self.rows if r.delta_e == xi)
            flags.add(row.stable[row.amplitudes.index(yi)])
        if len(flags) != 1:
            raise _fail(self.source, _row_name(math.degrees(x[0])), 'sets', 'a cycle branch '
                        'changes stability between rows', 'check the S/U flags and the events')
        return flags.pop()

    def _fill_fold_amplitudes(self) -> None:
        # Without a given amplitude the two cycles of a fold meet midway between their
        # amplitudes at the nearest row.
        by_fold: dict[tuple[float, str], list[int]] = {}
        for i, b in enumerate(self.branches):
            for end, x0 in (('start', b.delta_e[0]), ('end', b.delta_e[-1])):
                event = b.start_event if end == 'start' else b.end_event
                if event == 'fold':
                    by_fold.setdefault((float(x0), end), []).append(i)
        branches = list(self.branches)
        for (x0, end), idx in by_fold.items():
            bif = next(f for f in self.bifurcations if f.delta_e == x0 and f.kind == 'fold')
            if not math.isnan(bif.amplitude):
                continue
            node = 0 if end == 'start' else -1
            near = 1 if end == 'start' else -2
            mid = 0.5 * sum(branches[i].amplitude[near] for i in idx)
            for i in idx:
                y = branches[i].amplitude.copy()
                y[node] = mid
                b = branches[i]
                branches[i] = CycleBranch(b.stable, b.delta_e, y, b.segment_shape, b.start_event,
                                     b.end_event)
        self.branches = tuple(branches)

    def _check_branch_order(self) -> None:
        # Sorted by amplitude, the branches present at any delta_e must alternate in stability
        # with the outermost stable and all below a_max; otherwise the interpolated branches
        # cross, and the count-based stabilities of sets_at would be wrong.
        lo, hi = self._row_delta_e[0], self._row_delta_e[-1]
        nodes = np.concatenate([b.delta_e for b in self.branches] + [self._row_delta_e])
        eps = 1e-9 * max(hi - lo, 1.0)
        grid = np.concatenate([np.linspace(lo, hi, 2001), nodes - eps, nodes + eps])
        grid = grid[(grid >= lo) & (grid <= hi)]
        if not self.branches:
            return
        cols = np.stack([b.evaluate(grid) for b in self.branches], axis=1)
        stab = np.array([b.stable for b in self.branches])
        order = np.argsort(cols, axis=1)
        sorted_amps = np.take_along_axis(cols, order, axis=1)
        sorted_stab = stab[order]
        count = np.count_nonzero(np.isfinite(cols), axis=1)
        expect = stability_from_count(count + 2, cols.shape[1] + 2)[:, 1:-1]
        present = np.isfinite(sorted_amps)
        bad = np.any(present & (sorted_stab != expect), axis=1)
        bad |= np.any(present & (sorted_amps >= self.a_max), axis=1)
        bad |= np.any(present & (sorted_amps <= 0.0), axis=1)
        if np.any(bad):
            x = float(grid[bad][0])
            raise _fail(self.source, f'near delta_e_deg={math.degrees(x):.3g}', 'bifurcations',
                        'interpolated cycle branches cross each other or a_max',
                        'check the fold amplitudes and event locations')

    # -- evaluation --------------------------------------------------------------------------

    @property
    def delta_e_range(self) -> tuple[float, float]:
        """First and last row delta_e (rad)."""
        return float(self._row_delta_e[0]), float(self._row_delta_e[-1])

    def _prepare(self, delta_e: ArrayLike) -> NDArray[np.float64]:
        x = np.atleast_1d(np.asarray(delta_e, dtype=float))
        if x.ndim != 1:
            x = x.ravel()
        lo, hi = self._row_delta_e[0], self._row_delta_e[-1]
        if self.extrapolation == 'error':
            _check_range(x, lo, hi, self.source)
        else:
            x = np.clip(x, lo, hi)
        return x

    def sets_at(self, delta_e: ArrayLike) -> InvariantSets:
        """Invariant sets (fixed point, cycles, bounding cycle) at each delta_e.

        Args:
            delta_e: Tailplane angles (rad), scalar or 1-D of length N.

        Returns:
            The sets, arrays of N rows.

        Raises:
            TableError: delta_e outside the table and extrapolation is ``'error'``.
        """
        return self._sets(self._prepare(delta_e))

    def _sets(self, x: NDArray[np.float64]) -> InvariantSets:
        cols = np.empty((x.size, len(self.branches) + 2))
        cols[:, 0] = 0.0
        for i, b in enumerate(self.branches):
            cols[:, i + 1] = b.evaluate(x)
        cols[:, -1] = self.a_max
        return _sets_from_columns(cols)

    def parameters_at(self, delta_e: ArrayLike) -> ModelParameters:
        """Trim, omega, K (linear in delta_e) and the invariant sets at each delta_e.

        Args:
            delta_e: Tailplane angles (rad), scalar or 1-D of length N.

        Returns:
            Model parameters, arrays of length N.

        Raises:
            TableError: delta_e outside the table and extrapolation is ``'error'``.
        """
        x = self._prepare(delta_e)
        if x.size == 1:
            return self._parameters_scalar(float(x[0]))
        xs = self._row_delta_e
        return ModelParameters(
            np.interp(x, xs, self._trim),
            np.interp(x, xs, self._omega),
            np.interp(x, xs, self._k),
            self._sets(x),
        )

    def _parameters_scalar(self, x: float) -> ModelParameters:
        # At 1 kHz with one sample the numpy call overhead dominates; plain floats are ~10x
        # faster and give the same numbers.
        xs = self._rows_x
        i = min(max(bisect.bisect_right(xs, x) - 1, 0), len(xs) - 2)
        u = (x - xs[i]) / (xs[i + 1] - xs[i])
        trim, omega, k = (c[i] + (c[i + 1] - c[i]) * u for c in self._rows_cols)
        amps = sorted([0.0, self.a_max] + [b.evaluate_scalar(x) for b in self.branches])
        count = sum(1 for a in amps if a != math.inf)
        return ModelParameters(np.array([trim]), np.array([omega]), np.array([k]),
                               InvariantSets(np.array([amps]), np.array([count])))

    def tabulate(self, step: float = math.radians(0.1)) -> TableGrid:
        """Sample the table on a regular grid (the paper tabulated every 0.1 deg).

        Args:
            step: Grid spacing (rad); the grid spans the table.

        Returns:
            The grid, usable as a model through its nearest-node ``parameters_at``.
        """
        lo, hi = self.delta_e_range
        n = max(int(round((hi - lo) / step)), 1) + 1
        grid = np.linspace(lo, hi, n)
        return TableGrid(grid, self.parameters_at(grid), self.extrapolation, self.source)


def _number(m: Mapping[str, Any], key: str, source: str, where: str, fix: str) -> float:
    if key not in m:
        raise _fail(source, where, key, 'missing', fix)
    v = m[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise _fail(source, where, key, f'must be a finite number, got {v!r}', fix)
    return float(v)


def _parse_row(raw: Any, index: int, source: str) -> TableRow:
    if not isinstance(raw, dict):
        raise _fail(source, f'rows[{index}]', 'rows', 'each row must be a mapping',
                    'write {delta_e_deg: ..., trim_deg: ..., omega: ..., k: ..., sets: [...]}')
    where = f'rows[{index}]'
    d = _number(raw, 'delta_e_deg', source, where, 'give the tailplane angle in deg')
    where = _row_name(d)
    trim = _number(raw, 'trim_deg', source, where, 'give the trim pitch angle in deg')
    omega = _number(raw, 'omega', source, where, 'give the frequency in rad/s')
    k = _number(raw, 'k', source, where, 'give the envelope rate K in 1/s')
    sets = raw.get('sets')
    if not isinstance(sets, list) or not sets:
        raise _fail(source, where, 'sets', 'missing or empty',
                    'give [[0.0, S|U], [amplitude_deg, S|U], ...] without the bounding cycle')
    amps: list[float] = []
    stab: list[bool] = []
    for s in sets:
        ok = isinstance(s, list) and len(s) == 2 and isinstance(s[0], (int, float)) \
            and not isinstance(s[0], bool) and math.isfinite(s[0]) and s[1] in ('S', 'U')
        if not ok:
            raise _fail(source, where, 'sets', f'entry {s!r} is not [amplitude_deg, S|U]',
                        'write each set as [amplitude in deg, S or U]')
        amps.append(math.radians(float(s[0])))
        stab.append(s[1] == 'S')
    return TableRow(
        math.radians(d), math.radians(trim), omega, k, tuple(amps), tuple(stab),
        str(raw.get('provenance', '')),
    )


def _parse_bifurcation(raw: Any, index: int, source: str) -> Bifurcation:
    where = f'bifurcations[{index}]'
    if not isinstance(raw, dict):
        raise _fail(source, where, 'bifurcations', 'each entry must be a mapping',
                    'write {delta_e_deg: ..., kind: hopf|fold, cycles_on: lower|higher}')
    d = _number(raw, 'delta_e_deg', source, where, 'give the location in deg')
    where = f'bifurcation delta_e_deg={d:g}'
    kind = raw.get('kind')
    if kind not in _KINDS:
        raise _fail(source, where, 'kind', f'got {kind!r}', 'use hopf or fold')
    side = raw.get('cycles_on')
    if side not in _SIDES:
        raise _fail(source, where, 'cycles_on', f'got {side!r}',
                    'say on which side in delta_e the cycle(s) exist: lower or higher')
    amp = math.nan
    if 'amplitude_deg' in raw:
        if kind != 'fold':
            raise _fail(source, where, 'amplitude_deg', 'only a fold has an amplitude',
                        'remove it (a Hopf cycle ends at amplitude 0)')
        amp = math.radians(_number(raw, 'amplitude_deg', source, where,
                                   'give the common amplitude of the two cycles in deg'))
    pair = raw.get('pair', 1)
    if isinstance(pair, bool) or not isinstance(pair, int) or pair < 1:
        raise _fail(source, where, 'pair', f'got {pair!r}', 'give a positive integer')
    return Bifurcation(math.radians(d), kind, side, amp, pair, str(raw.get('provenance', '')))


def load_table(path: str | Path) -> LimitCycleTable:
    """Load and validate a limit-cycle table from YAML.

    Args:
        path: YAML file with a ``limit_cycle_model`` mapping.

    Returns:
        The table.

    Raises:
        TableError: Unreadable file, bad YAML, or an invalid table.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding='utf-8')
    except OSError as exc:
        raise _fail(str(p), 'file', _ROOT_KEY, f'cannot read ({exc.strerror})',
                    'check the path') from exc
    try:
        data = load_yaml(text)
    except yaml.YAMLError as exc:
        raise _fail(str(p), 'file', _ROOT_KEY, f'invalid YAML ({exc})',
                    'fix the syntax') from exc
    return LimitCycleTable.from_mapping(data, source=str(p))
