"""Many identifications in worker processes (or on a Dask cluster, through a :class:`JobMap`):
campaigns over records of several impulse amplitudes, and the sensitivity analysis."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace
from typing import Any, Protocol, TypeVar

import numpy as np

from psr_ros.core.derivatives.delay_search import identify
from psr_ros.core.derivatives.psr2dof import (
    Psr2DofConstants,
    Psr2DofModel,
)
from psr_ros.core.derivatives.records import IdentificationError, RigRecord
from psr_ros.core.derivatives.results import (
    PARAMETER_NAMES,
    IdentificationOptions,
    IdentificationResult,
    _num,
)
from psr_ros.errors import AnalysisError, InputError

__all__ = [
    'SENSITIVITY_VARIABLES', 'CampaignEntry', 'CampaignResult', 'Job', 'JobMap', 'JobResult',
    'ModelSpec', 'SensitivityCase', 'SensitivityResult', 'identify_campaign',
    'impulse_amplitude', 'process_job_map', 'sensitivity_analysis',
]


@dataclass(frozen=True)
class ModelSpec:
    """What a worker process needs to rebuild a model (the model itself holds closures).

    Attributes:
        constants: Rig constants.
        aero: Aerodynamic parameters (starting values).
        tare_speed: Dynamic pressure of the strut tare, one of ``psr2dof.TARE_SPEEDS``.
    """

    constants: Psr2DofConstants
    aero: Mapping[str, float]
    tare_speed: str = 'model'

    @classmethod
    def of(cls, model: Psr2DofModel) -> ModelSpec:
        """The spec of a built model."""
        return cls(model.constants, dict(model.aero), model.tare_speed)

    def build(self) -> Psr2DofModel:
        """The model."""
        return Psr2DofModel(self.constants, self.aero, tare_speed=self.tare_speed)


def impulse_amplitude(record: RigRecord) -> float:
    """Signed peak tailplane deflection from its initial (trim) value, rad."""
    dev = record.delta_e - record.delta_e[0]
    return float(dev[int(np.argmax(np.abs(dev)))])


@dataclass(frozen=True)
class CampaignEntry:
    """One record of a campaign.

    Attributes:
        source: The record's source.
        amplitude: Impulse amplitude (signed peak η deviation from trim), rad.
        result: Its identification, or None if it failed.
        error: Why it failed ('' if not).
    """

    source: str
    amplitude: float
    result: IdentificationResult | None
    error: str = ''


@dataclass(frozen=True)
class CampaignResult:
    """Derivatives of many records against impulse amplitude (Gatto Figs. 7-8).

    Attributes:
        entries: One per record, sorted by amplitude.
        elapsed: Wall time, s.
    """

    entries: tuple[CampaignEntry, ...]
    elapsed: float

    def to_dict(self) -> dict[str, Any]:
        """JSON document: per record amplitude, delay and every derivative with its error."""
        rows = []
        for e in self.entries:
            row: dict[str, Any] = {'source': e.source, 'amplitude_deg': math.degrees(e.amplitude),
                                   'error': e.error}
            if e.result is not None:
                doc = e.result.to_dict()
                row.update({'parameters': doc['parameters'], 'delay': doc['delay'],
                            'cost': doc['cost'], 'fit': doc['fit'],
                            'success': e.result.success})
            rows.append(row)
        return {'records': rows, 'parameter_names': list(PARAMETER_NAMES),
                'elapsed_s': self.elapsed}


def _identify_job(args: tuple[RigRecord, ModelSpec, IdentificationOptions]) -> CampaignEntry:
    record, spec, options = args
    try:
        result = identify(record, spec.build(), options)
        return CampaignEntry(record.source, impulse_amplitude(record), result)
    except (InputError, AnalysisError) as err:
        return CampaignEntry(record.source, impulse_amplitude(record), None, str(err))


Job = TypeVar('Job')
JobResult = TypeVar('JobResult')


class JobMap(Protocol):
    """How campaigns and sensitivity analyses run their jobs: called like the builtin ``map``
    (``map_jobs(fn, jobs)``), it yields ``fn(job)`` for every job in job order. The builtin
    ``map`` runs them here, :func:`process_job_map` in local worker processes (the default),
    and ``psr_ros.dask_jobs.dask_job_map`` on a Dask cluster. ``fn`` and the jobs are
    picklable."""

    def __call__(self, fn: Callable[[Job], JobResult], jobs: Sequence[Job], /,
                 ) -> Iterable[JobResult]: ...


def process_job_map(workers: int) -> JobMap:
    """A JobMap over up to ``workers`` spawned local processes (in-process for 1 job or worker).

    Args:
        workers: Most worker processes.

    Returns:
        The JobMap.
    """

    def run(fn: Callable[[Job], JobResult], jobs: Sequence[Job]) -> Iterator[JobResult]:
        count = max(1, min(int(workers), len(jobs)))
        if count == 1:
            yield from map(fn, jobs)
            return
        import multiprocessing

        # 'spawn': a forked copy of a process holding ROS threads or locks can deadlock.
        with ProcessPoolExecutor(max_workers=count,
                                 mp_context=multiprocessing.get_context('spawn')) as pool:
            yield from pool.map(fn, jobs)

    return run


def identify_campaign(records: Sequence[RigRecord], model: Psr2DofModel,
                      options: IdentificationOptions | None = None, *,
                      map_jobs: JobMap | None = None) -> CampaignResult:
    """Identify many records in parallel worker processes (or on a cluster).

    Args:
        records: The records (e.g. impulses of several amplitudes).
        model: The rig model (starting values).
        options: Settings; ``max_workers`` local processes are used unless ``map_jobs`` is
            given.
        map_jobs: Runs the per-record identifications (default: ``process_job_map``);
            the results do not depend on which.

    Returns:
        The campaign, entries sorted by impulse amplitude. A record that fails is kept with
        its error message.

    Note:
        Workers are *spawned* (a forked copy of a process holding ROS or BLAS threads can
        deadlock), so a script calling this must guard its entry with
        ``if __name__ == '__main__':``.
    """
    started = time.perf_counter()
    opts = (options or IdentificationOptions()).validated()
    if not records:
        raise IdentificationError('a campaign needs at least one record')
    spec = ModelSpec.of(model)
    run = map_jobs or process_job_map(opts.max_workers)
    entries = list(run(_identify_job, [(r, spec, opts) for r in records]))
    entries.sort(key=lambda e: e.amplitude)
    return CampaignResult(tuple(entries), time.perf_counter() - started)


SENSITIVITY_VARIABLES: tuple[str, ...] = (
    'r', 'M_mod', 'I_yy', 'V_o', 'M_cb', 'x', 'r_st_cg', 'r_st_cp', 'gamma', 'delta_e', 'alpha',
)
"""Variables perturbed in the sensitivity analysis (Gatto Fig. 12)."""

_CONSTANT_FIELDS = {
    'r': 'r', 'M_mod': 'mass_model', 'I_yy': 'pitch_inertia', 'V_o': 'speed',
    'M_cb': 'mass_cb', 'x': 'cb_x', 'r_st_cg': 'r_st', 'r_st_cp': 'r_cp',
}


@dataclass(frozen=True)
class SensitivityCase:
    """One perturbed re-identification.

    Attributes:
        variable: Perturbed variable (``SENSITIVITY_VARIABLES``).
        fraction: Signed relative perturbation (e.g. -0.05).
        perturbation: Absolute change applied (SI unit of the variable; rad for signals).
        values: Re-identified parameters by name.
        delay: Delay used or re-identified, s.
        changes: values - base values, by name.
        relative: changes / base value, i.e. new/base - 1 (nan where the base is 0).
        success: Whether the re-identification converged.
        error: Why it failed ('' if not).
    """

    variable: str
    fraction: float
    perturbation: float
    values: Mapping[str, float]
    delay: float
    changes: Mapping[str, float]
    relative: Mapping[str, float]
    success: bool
    error: str = ''


@dataclass(frozen=True)
class SensitivityResult:
    """Sensitivity of the derivatives to ±fraction changes of rig variables and signals.

    Attributes:
        base: The unperturbed identification.
        fraction: Relative perturbation size (0.05 = ±5 %).
        cases: Two per variable (minus, plus), in ``variables`` order.
        variables: Variables analysed.
        refine_delay: Whether each case re-searched the delay near the base delay.
        elapsed: Wall time, s.
    """

    base: IdentificationResult
    fraction: float
    cases: tuple[SensitivityCase, ...]
    variables: tuple[str, ...]
    refine_delay: bool
    elapsed: float

    def to_dict(self) -> dict[str, Any]:
        """JSON document: base values and, per variable, the changes at -/+ fraction."""
        out: dict[str, Any] = {
            'fraction': self.fraction,
            'refine_delay': self.refine_delay,
            'base': {'parameters': self.base.values(), 'delay': self.base.delay},
            'variables': {},
            'elapsed_s': self.elapsed,
        }
        for case in self.cases:
            key = 'minus' if case.fraction < 0 else 'plus'
            entry = out['variables'].setdefault(case.variable, {})
            entry[key] = {'perturbation': case.perturbation, 'delay': _num(case.delay),
                          'changes': {k: _num(v) for k, v in case.changes.items()},
                          'relative': {k: _num(v) for k, v in case.relative.items()},
                          'success': case.success, 'error': case.error}
        return out


def _sensitivity_job(args: tuple[str, float, float, RigRecord, ModelSpec,
                                 IdentificationOptions, Mapping[str, float]]) -> SensitivityCase:
    variable, fraction, amount, record, spec, options, base_values = args
    constants = spec.constants
    rec = record
    if variable in _CONSTANT_FIELDS:
        name = _CONSTANT_FIELDS[variable]
        constants = replace(constants, **{name: getattr(constants, name) + amount})
    elif variable == 'gamma':
        rec = record.with_bias(gamma=amount)
    elif variable == 'delta_e':
        rec = record.with_bias(delta_e=amount)
    else:
        # α is not measured; at rest α = θ, so a bias on α is a bias on the measured θ.
        rec = record.with_bias(theta=amount)
    model = Psr2DofModel(constants, {**spec.aero, **base_values}, tare_speed=spec.tare_speed)
    try:
        res = identify(rec, model, options)
    except (InputError, AnalysisError) as err:
        nan = {n: math.nan for n in PARAMETER_NAMES}
        return SensitivityCase(variable, fraction, amount, nan, math.nan, nan, nan, False,
                               str(err))
    values = res.values()
    changes = {n: values[n] - base_values[n] for n in PARAMETER_NAMES}
    relative = {n: changes[n] / base_values[n] if base_values[n] != 0 else math.nan
                for n in PARAMETER_NAMES}
    return SensitivityCase(variable, fraction, amount, values, res.delay, changes, relative,
                           res.success)


def sensitivity_analysis(record: RigRecord, model: Psr2DofModel,
                         base: IdentificationResult | None = None, *,
                         fraction: float = 0.05,
                         variables: Sequence[str] = SENSITIVITY_VARIABLES,
                         options: IdentificationOptions | None = None,
                         refine_delay: bool = False,
                         map_jobs: JobMap | None = None) -> SensitivityResult:
    """Re-identify with each variable perturbed by ±fraction (Gatto Sec. IV.B.4, Fig. 12).

    Rig constants (r, M_mod, I_yy, V_o, M_cb, x, r_st,cg, r_st,cp) are scaled by
    (1 ± fraction). The signals γ, δe and α get a constant bias of ± fraction times the mean
    magnitude of the measured signal over the record (α through θ: α is not measured and
    equals θ at rest), which is how a calibration offset would enter.

    Args:
        record: The record.
        model: The rig model.
        base: The unperturbed identification (run here if None).
        fraction: Relative perturbation.
        variables: Which of ``SENSITIVITY_VARIABLES`` to perturb.
        options: Identification settings of the base run; the perturbed runs keep its delay
            fixed (or search ± one grid step around it with ``refine_delay``) and start from
            its values.
        refine_delay: Re-search the delay near the base delay for every case.
        map_jobs: Runs the perturbed identifications (default: ``process_job_map`` over
            ``options.max_workers``); the results do not depend on which.

    Returns:
        The analysis.

    Raises:
        IdentificationError: For an unknown variable or unusable options.
    """
    started = time.perf_counter()
    opts = (options or IdentificationOptions()).validated()
    unknown = sorted(set(variables) - set(SENSITIVITY_VARIABLES))
    if unknown:
        raise IdentificationError(f'unknown sensitivity variable(s) {", ".join(unknown)}: '
                                  f'choose from {", ".join(SENSITIVITY_VARIABLES)}')
    if not 0.0 < fraction < 1.0:
        raise IdentificationError('fraction must lie in (0, 1), e.g. 0.05 for ±5 %')
    if base is None:
        base = identify(record, model, opts)
    base_values = base.values()
    if refine_delay:
        half = opts.delay_step
        case_opts = replace(opts, delay_min=max(base.delay - half, 0.0),
                            delay_max=base.delay + half, delay_step=half)
    else:
        case_opts = replace(opts, delay_min=base.delay, delay_max=base.delay)
    case_opts = replace(case_opts, fix={**opts.fix})
    c = model.constants
    spec = ModelSpec(replace(c, delay=base.delay), dict(model.aero), model.tare_speed)
    jobs = []
    for variable in variables:
        for sign in (-1.0, 1.0):
            if variable in _CONSTANT_FIELDS:
                amount = sign * fraction * getattr(c, _CONSTANT_FIELDS[variable])
            else:
                signal = {'gamma': record.gamma, 'delta_e': record.delta_e,
                          'alpha': record.theta}[variable]
                amount = sign * fraction * float(np.mean(np.abs(signal)))
            jobs.append((variable, sign * fraction, amount, record, spec, case_opts,
                         base_values))
    run = map_jobs or process_job_map(opts.max_workers)
    cases = list(run(_sensitivity_job, jobs))
    return SensitivityResult(base=base, fraction=fraction, cases=tuple(cases),
                             variables=tuple(variables), refine_delay=refine_delay,
                             elapsed=time.perf_counter() - started)
