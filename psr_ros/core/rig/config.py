"""Rig configuration: load and validate a rig YAML file into frozen dataclasses.

One file describes one rig (``config/rigs/*.yaml``): the 1-DOF Hawk rig of Davidson,
Lowenberg & di Bernardo 2003, "Experimental analysis and modelling of limit cycles in a
dynamic wind-tunnel rig", or the 2-DOF pendulum support rig of Gatto 2009, "Application of a
pendulum support test rig for aircraft stability derivative estimation". Everything here is SI
with angles in radians; the file's comments show degrees for the reader.

Layout (all keys under a single top-level ``rig:``)::

    rig:
      name: hawk_1dof            # identifier, [A-Za-z0-9_-]
      dof: 1                     # 1 (pitch) or 2 (heave + pitch)
      sample_rate_hz: 100        # Hz
      air:    {density, speed}                             # kg/m^3, m/s
      model:  {mass, pitch_inertia, wing_area, chord}      # kg, kg m^2, m^2, m
      strut:  {pivot_to_model, mass, cg_from_pivot, cp_from_pivot, frontal_area,
               lift_poly, drag_poly}                       # dof 2 only; m, kg, m^2; polys in γ/rad
      counterbalance: {mass | weight, x, z}                # dof 2 only; kg or N (one), m, m
      aero:   {CL0, CLV, CLa, CLq, CLe, Cm0, CmV, Cma, Cmq, Cme, CD0, k,
               alpha_ref, delta_e_ref}                     # derivatives per rad; refs in rad
      servo:  {delay, rate_limit, min, max, [safe], [overshoot], [time_constant]}
      sensors: {theta_noise, q_noise, gamma_noise, adc_bits,
                [theta_range], [q_range], [gamma_range]}
      limits: {theta, gamma}                               # rad, gimbal stops (±)
      turbulence: {intensity, bandwidth, [alpha_gust]}     # optional
      plant_1dof: {...}                                    # optional, dof 1 only
      damping_dwells: {amplitude_deg, half_period, spacing,
                       doublets_per_dwell}                 # optional; deg, s, s, count
      site:   {gravity}                                    # optional; m/s^2 (9.80665 if absent)
      cbc:    {design_damping, added_damping, added_stiffness,
               effectiveness_min, effectiveness_max, phase_margin_deg, gain_margin_db,
               max_control_deg, max_tracking_error_deg}   # optional; control-based continuation

Keys in brackets are optional. Any other key, a missing key, a value of the wrong type or a
physically meaningless value raises ``RigConfigError``, whose message names the file, the key
path (``rig.servo.rate_limit``), the expected unit and the fix.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, fields
from dataclasses import replace as _dc_replace
from pathlib import Path
from types import MappingProxyType
from typing import Any, TypedDict, Unpack

import yaml

from psr_ros.core.yaml_strict import load_yaml
from psr_ros.errors import InputError

__all__ = [
    'AERO_NAMES',
    'AeroConfig',
    'AirConfig',
    'CbcConfig',
    'CounterbalanceConfig',
    'DampingDwellsConfig',
    'LimitsConfig',
    'ModelConfig',
    'RigConfig',
    'RigConfigError',
    'SensorConfig',
    'STANDARD_GRAVITY',
    'ServoConfig',
    'SiteConfig',
    'StrutConfig',
    'TurbulenceConfig',
    'freeze',
    'load_rig_config',
    'rig_config_from_dict',
]

AERO_NAMES: tuple[str, ...] = (
    'CL0', 'CLV', 'CLa', 'CLq', 'CLe',
    'Cm0', 'CmV', 'Cma', 'Cmq', 'Cme',
    'CD0', 'k',
)
"""Aerodynamic derivatives of Gatto's Eq. 14 in order (dimensionless, per rad where angular)."""

STANDARD_GRAVITY = 9.80665
"""Standard gravity, m/s²: the site's g when the configuration has no ``site`` section."""

_NAME_RE = re.compile(r'^[A-Za-z0-9_-]+$')


class RigConfigError(InputError):
    """A rig configuration is missing a key or holds a value that makes no sense.

    Attributes:
        key_path: Dotted path of the offending key, e.g. ``rig.servo.rate_limit``.
        source: File the configuration came from, or None for an in-memory dict.
    """

    def __init__(self, key_path: str, problem: str, *, source: Path | str | None = None,
                 expected: str = '', fix: str = '') -> None:
        where = str(source) if source is not None else '<dict>'
        text = f'{where}: {key_path}: {problem}'
        if expected:
            text += f' (expected {expected})'
        if fix:
            text += f'. Fix: {fix}'
        super().__init__(text)
        self.key_path = key_path
        self.source = source


# ---- dataclasses -------------------------------------------------------------------------------


@dataclass(frozen=True)
class AirConfig:
    """Tunnel air.

    Attributes:
        density: Air density ρ, kg/m^3.
        speed: Nominal tunnel speed V_o, m/s.
    """

    density: float
    speed: float

    @property
    def dynamic_pressure(self) -> float:
        """q̄ = ½ ρ V_o², Pa."""
        return 0.5 * self.density * self.speed**2


@dataclass(frozen=True)
class SiteConfig:
    """Where the rig stands.

    Attributes:
        gravity: Local gravitational acceleration g, m/s²; the one value every weight of the
            rig is converted with.
    """

    gravity: float = STANDARD_GRAVITY


@dataclass(frozen=True)
class ModelConfig:
    """Wind-tunnel model.

    Attributes:
        mass: Model mass (without gimbal), kg.
        pitch_inertia: Pitch moment of inertia about the model gimbal, kg m^2.
        wing_area: Reference (wing) area S, m^2.
        chord: Mean aerodynamic chord c̄, m.
    """

    mass: float
    pitch_inertia: float
    wing_area: float
    chord: float


@dataclass(frozen=True)
class StrutConfig:
    """Pendulum support strut (2-DOF rig only).

    Attributes:
        pivot_to_model: r, roof pivot to model gimbal, m.
        mass: Strut mass M_st, kg.
        cg_from_pivot: r_st, pivot to strut centre of gravity, m.
        cp_from_pivot: r_cp, pivot to the strut's centre of pressure, m.
        frontal_area: S_st, reference area of the strut tare coefficients, m^2.
        lift_poly: C_L,st(γ) coefficients, highest power first, γ in rad.
        drag_poly: C_D,st(γ) coefficients, highest power first, γ in rad.
    """

    pivot_to_model: float
    mass: float
    cg_from_pivot: float
    cp_from_pivot: float
    frontal_area: float
    lift_poly: tuple[float, ...]
    drag_poly: tuple[float, ...]


@dataclass(frozen=True)
class CounterbalanceConfig:
    """Counterbalance above the roof pivot (2-DOF rig only), at (-x, z) when γ = 0.

    The file gives either its ``mass`` (kg) or its ``weight`` (N, as the paper quotes it);
    the other follows with the site's g, so the two always agree.

    Attributes:
        mass: Counterbalance mass M_cb, kg.
        x: Distance aft of the strut axis, m.
        z: Height above the roof pivot, m.
        weight: Its weight M_cb g, N.
    """

    mass: float
    x: float
    z: float
    weight: float


@dataclass(frozen=True)
class AeroConfig:
    """Linear aerodynamic model (Gatto 2009, Eq. 14) about a reference condition.

    ``C = C0 + CV ΔV/V_o + Ca Δα + Cq (q + α̇) c̄/(2V) + Ce Δδe`` for C_L and C_m,
    ``C_D = CD0 + k C_L²``, with ``Δα = α - alpha_ref`` and ``Δδe = δe - delta_e_ref``.

    Attributes:
        CL0, CLV, CLa, CLq, CLe: Lift coefficient and its derivatives (per rad where angular).
        Cm0, CmV, Cma, Cmq, Cme: Pitching-moment coefficient and its derivatives.
        CD0: Zero-lift drag coefficient.
        k: Induced-drag factor.
        alpha_ref: Reference angle of attack, rad.
        delta_e_ref: Reference tailplane angle, rad.
    """

    CL0: float
    CLV: float
    CLa: float
    CLq: float
    CLe: float
    Cm0: float
    CmV: float
    Cma: float
    Cmq: float
    Cme: float
    CD0: float
    k: float
    alpha_ref: float
    delta_e_ref: float

    def as_dict(self) -> dict[str, float]:
        """All fields by name: the derivatives in ``AERO_NAMES`` order, then the references."""
        return {f.name: float(getattr(self, f.name)) for f in fields(self)}

    def derivatives(self) -> dict[str, float]:
        """Only the derivatives, in ``AERO_NAMES`` order."""
        return {n: float(getattr(self, n)) for n in AERO_NAMES}

    def replace(self, **changes: float) -> AeroConfig:
        """Copy with some fields replaced.

        Raises:
            RigConfigError: If a name is not a field.
        """
        names = {f.name for f in fields(self)}
        unknown = sorted(set(changes) - names)
        if unknown:
            raise RigConfigError(f'rig.aero.{unknown[0]}', 'not an aerodynamic parameter',
                                 expected=f'one of {", ".join(sorted(names))}')
        return _dc_replace(self, **{k: float(v) for k, v in changes.items()})


@dataclass(frozen=True)
class ServoConfig:
    """Tailplane servo.

    Attributes:
        delay: Transport delay from command to surface motion, s.
        rate_limit: Maximum surface rate, rad/s.
        min: Lower deflection limit, rad.
        max: Upper deflection limit, rad.
        safe: Deflection commanded when the rig is made safe, rad (within [min, max]).
        overshoot: Peak overshoot of the servo after a 10 deg step, rad (0 = none); it sets
            the damping of the emulated servo's second-order response.
        time_constant: Servo lag, s: the emulated servo's bandwidth is 1/time_constant
            (0 = no lag, only the rate limit).
    """

    delay: float
    rate_limit: float
    min: float
    max: float
    safe: float = 0.0
    overshoot: float = 0.0
    time_constant: float = 0.0


@dataclass(frozen=True)
class SensorConfig:
    """Rig sensors and their acquisition.

    Noise values are 1-σ of white noise added before quantisation. The ADC quantises each
    channel over a symmetric full scale ``±range`` with ``adc_bits`` bits.

    Attributes:
        theta_noise: Pitch-angle noise σ, rad.
        q_noise: Pitch-rate noise σ, rad/s.
        gamma_noise: Heave-angle noise σ, rad.
        adc_bits: ADC resolution, bits.
        theta_range: Pitch-angle full scale (±), rad.
        q_range: Pitch-rate full scale (±), rad/s.
        gamma_range: Heave-angle full scale (±), rad.
    """

    theta_noise: float
    q_noise: float
    gamma_noise: float
    adc_bits: int
    theta_range: float = math.pi / 2
    q_range: float = math.pi
    gamma_range: float = math.pi / 2


@dataclass(frozen=True)
class LimitsConfig:
    """Gimbal stops (symmetric, ±).

    Attributes:
        theta: Pitch stop, rad.
        gamma: Heave stop, rad (0 for a rig without heave freedom).
    """

    theta: float
    gamma: float


@dataclass(frozen=True)
class TurbulenceConfig:
    """Tunnel turbulence, as first-order Gauss-Markov (low-pass) processes.

    Attributes:
        intensity: σ_u / V_o of the airspeed fluctuation (e.g. 0.02 for 2 %), dimensionless.
        bandwidth: Corner frequency of the processes, Hz.
        alpha_gust: σ of the angle-of-attack gust (vertical gust / V_o), rad.
    """

    intensity: float
    bandwidth: float
    alpha_gust: float = 0.0


@dataclass(frozen=True)
class DampingDwellsConfig:
    """Tailplane doublets of a damping-dwell plan (``psr_ros.core.sweep.plan``).

    At each held level the plan waits ``spacing``, then repeats ``doublets_per_dwell`` times: a
    doublet (+amplitude for ``half_period``, -amplitude for ``half_period``, back to the level)
    and ``spacing`` of free response, whose decay ``psr_ros.core.sweep.damping_dwells`` measures.

    Attributes:
        amplitude: Doublet amplitude about the held level, rad.
        half_period: Duration of each of the two excursions, s.
        spacing: Hold at the level after each doublet (and before the first), s: the free
            response, long enough for it to decay to the turbulence level.
        doublets_per_dwell: Doublets at each level.
    """

    amplitude: float
    half_period: float
    spacing: float
    doublets_per_dwell: int

    @property
    def duration(self) -> float:
        """Time at one level: the first settle and every doublet with its free response, s."""
        return self.spacing + self.doublets_per_dwell * (2.0 * self.half_period + self.spacing)


@dataclass(frozen=True)
class CbcConfig:
    """Feedback design and safety limits of control-based continuation (``psr_ros.core.cbc``).

    The controller ``δe = δe₀ + K_p (θ* − θ) + K_d (θ̇* − θ̇)`` is designed from the linear
    model of the rig (``aero``, ``model``, ``air``) and the servo; these keys state what it must
    achieve and the margins it must keep.

    Attributes:
        design_damping: Most negative open-loop pitch damping D (θ̈ contains −D θ̇) the loop
            must stabilise: the unstable trims and cycles of the range to be explored, 1/s.
        added_damping: Damping the derivative gain adds at nominal effectiveness, 1/s.
        added_stiffness: Increase of the pitch stiffness ω² by the proportional gain, as a
            fraction of the model's ω², dimensionless.
        effectiveness_min: Lowest factor on the model's tailplane effectiveness (C_mδe, trim
            slope) over the explored range; the loop must keep its margins down to it.
        effectiveness_max: Highest such factor.
        phase_margin: Least phase margin the loop must keep, rad.
        gain_margin: Least gain margin the loop must keep (each way), as a factor > 1.
        max_control: Largest feedback deflection |δe − δe₀| before a run aborts, rad.
        max_tracking_error: Largest |θ − θ*| before a run aborts (loss of lock), rad.
    """

    design_damping: float
    added_damping: float
    added_stiffness: float
    effectiveness_min: float
    effectiveness_max: float
    phase_margin: float
    gain_margin: float
    max_control: float
    max_tracking_error: float


@dataclass(frozen=True)
class RigConfig:
    """A validated rig configuration.

    Attributes:
        name: Rig identifier.
        dof: Degrees of freedom, 1 (pitch) or 2 (heave + pitch).
        sample_rate_hz: Acquisition and control rate, Hz.
        air: Tunnel air.
        model: Wind-tunnel model.
        strut: Pendulum strut (dof 2), else None.
        counterbalance: Counterbalance (dof 2), else None.
        aero: Linear aerodynamic model.
        servo: Tailplane servo.
        sensors: Sensors and ADC.
        limits: Gimbal stops.
        turbulence: Tunnel turbulence, or None (none modelled).
        source: File the configuration was read from, or None.
        plant: The ``plant_1dof`` section as a read-only mapping (dof 1 only), or None; its
            contents are validated by ``psr_ros.core.emulation.plant_energy_radius``.
        site: Where the rig stands (its gravity).
        damping_dwells: Doublets of the damping-dwell plans, or None (no such plans).
        cbc: Control-based continuation design and limits, or None (no CBC on this rig).
    """

    name: str
    dof: int
    sample_rate_hz: float
    air: AirConfig
    model: ModelConfig
    strut: StrutConfig | None
    counterbalance: CounterbalanceConfig | None
    aero: AeroConfig
    servo: ServoConfig
    sensors: SensorConfig
    limits: LimitsConfig
    turbulence: TurbulenceConfig | None = None
    source: Path | None = None
    plant: Mapping[str, Any] | None = None
    site: SiteConfig = SiteConfig()
    damping_dwells: DampingDwellsConfig | None = None
    cbc: CbcConfig | None = None

    @property
    def sample_period(self) -> float:
        """1 / sample_rate_hz, s."""
        return 1.0 / self.sample_rate_hz


# ---- validation machinery ----------------------------------------------------------------------

# A check says whether an already finite float is physically meaningful for its key.
_Check = Callable[[float], bool]


@dataclass(frozen=True)
class _Num:
    """Specification of one numeric key."""

    unit: str
    ok: _Check
    want: str
    required: bool = True
    default: float | None = None
    integer: bool = False


class _NumOptions(TypedDict, total=False):
    """The optional fields of a _Num, as keywords of the helpers below."""

    required: bool
    default: float | None
    integer: bool


def _positive(unit: str, **kw: Unpack[_NumOptions]) -> _Num:
    return _Num(unit, lambda v: v > 0.0, f'a number > 0 [{unit}]', **kw)


def _non_negative(unit: str, **kw: Unpack[_NumOptions]) -> _Num:
    return _Num(unit, lambda v: v >= 0.0, f'a number >= 0 [{unit}]', **kw)


def _finite(unit: str, **kw: Unpack[_NumOptions]) -> _Num:
    return _Num(unit, lambda v: True, f'a finite number [{unit}]', **kw)


_AIR = {
    'density': _Num('kg/m^3', lambda v: 0.1 < v < 5.0, 'a density in (0.1, 5) [kg/m^3]'),
    'speed': _Num('m/s', lambda v: 0.0 < v < 200.0, 'a tunnel speed in (0, 200) [m/s]'),
}
_MODEL = {
    'mass': _positive('kg'),
    'pitch_inertia': _positive('kg m^2'),
    'wing_area': _positive('m^2'),
    'chord': _positive('m'),
}
_STRUT = {
    'pivot_to_model': _positive('m'),
    'mass': _positive('kg'),
    'cg_from_pivot': _non_negative('m'),
    'cp_from_pivot': _non_negative('m'),
    'frontal_area': _positive('m^2'),
}
_COUNTERBALANCE = {
    'x': _finite('m'),
    'z': _finite('m'),
}
_COUNTERBALANCE_LOAD = {
    'mass': _non_negative('kg'),
    'weight': _non_negative('N'),
}
_SITE = {
    'gravity': _Num('m/s^2', lambda v: 9.7 < v < 9.9,
                    'a gravitational acceleration in (9.7, 9.9) [m/s^2]'),
}
_AERO = {
    **{n: _finite('per rad' if n[-1] in 'aqe' else 'dimensionless') for n in AERO_NAMES},
    'CD0': _non_negative('dimensionless'),
    'k': _non_negative('dimensionless'),
    'alpha_ref': _Num('rad', lambda v: abs(v) < math.pi / 2, 'an angle in (-pi/2, pi/2) [rad]'),
    'delta_e_ref': _Num('rad', lambda v: abs(v) < math.pi / 2,
                        'an angle in (-pi/2, pi/2) [rad]'),
}
_SERVO = {
    'delay': _Num('s', lambda v: 0.0 <= v < 5.0, 'a delay in [0, 5) [s]'),
    'rate_limit': _positive('rad/s'),
    'min': _Num('rad', lambda v: abs(v) < math.pi / 2, 'an angle in (-pi/2, pi/2) [rad]'),
    'max': _Num('rad', lambda v: abs(v) < math.pi / 2, 'an angle in (-pi/2, pi/2) [rad]'),
    'safe': _Num('rad', lambda v: abs(v) < math.pi / 2, 'an angle in (-pi/2, pi/2) [rad]',
                 required=False, default=0.0),
    'overshoot': _non_negative('rad', required=False, default=0.0),
    'time_constant': _non_negative('s', required=False, default=0.0),
}
_SENSORS = {
    'theta_noise': _non_negative('rad'),
    'q_noise': _non_negative('rad/s'),
    'gamma_noise': _non_negative('rad'),
    'adc_bits': _Num('bits', lambda v: 1 <= v <= 32, 'an integer in [1, 32] [bits]',
                     integer=True),
    'theta_range': _positive('rad', required=False, default=math.pi / 2),
    'q_range': _positive('rad/s', required=False, default=math.pi),
    'gamma_range': _positive('rad', required=False, default=math.pi / 2),
}
_LIMITS = {
    'theta': _Num('rad', lambda v: 0.0 < v <= math.pi, 'a stop angle in (0, pi] [rad]'),
    'gamma': _Num('rad', lambda v: 0.0 <= v <= math.pi / 2, 'a stop angle in [0, pi/2] [rad]'),
}
_TURBULENCE = {
    'intensity': _Num('dimensionless', lambda v: 0.0 <= v < 0.5,
                      'a fraction sigma_u/V in [0, 0.5) [dimensionless]'),
    'bandwidth': _positive('Hz'),
    'alpha_gust': _Num('rad', lambda v: 0.0 <= v < 0.5, 'a gust sigma in [0, 0.5) [rad]',
                       required=False, default=0.0),
}

_DWELLS = {
    'amplitude_deg': _positive('deg'),
    'half_period': _positive('s'),
    'spacing': _positive('s'),
    'doublets_per_dwell': _Num('count', lambda v: v >= 3, 'an integer >= 3 [count] (the '
                               'analysis estimates each level\'s error from its doublets)',
                               integer=True),
}

_CBC = {
    'design_damping': _finite('1/s'),
    'added_damping': _positive('1/s'),
    'added_stiffness': _non_negative('dimensionless'),
    'effectiveness_min': _Num('dimensionless', lambda v: 0.0 < v <= 1.0,
                              'a factor in (0, 1] [dimensionless]'),
    'effectiveness_max': _Num('dimensionless', lambda v: 1.0 <= v < 10.0,
                              'a factor in [1, 10) [dimensionless]'),
    'phase_margin_deg': _Num('deg', lambda v: 0.0 < v < 90.0, 'an angle in (0, 90) [deg]'),
    'gain_margin_db': _Num('dB', lambda v: 0.0 < v < 40.0, 'a margin in (0, 40) [dB]'),
    'max_control_deg': _positive('deg'),
    'max_tracking_error_deg': _positive('deg'),
}

_SECTIONS = ('name', 'dof', 'sample_rate_hz', 'air', 'model', 'strut', 'counterbalance', 'aero',
             'servo', 'sensors', 'limits', 'turbulence', 'plant_1dof', 'site', 'damping_dwells',
             'cbc')


class _Ctx:
    """Carries the source file into every error."""

    def __init__(self, source: Path | None) -> None:
        self.source = source

    def error(self, path: str, problem: str, expected: str = '', fix: str = '') -> RigConfigError:
        return RigConfigError(path, problem, source=self.source, expected=expected, fix=fix)

    def mapping(self, value: Any, path: str, what: str) -> Mapping[str, Any]:
        if not isinstance(value, Mapping):
            raise self.error(path, f'is {type(value).__name__}, not a mapping', what,
                             f'write {path.rsplit(".", 1)[-1]}: as a block of key: value lines')
        for key in value:
            if not isinstance(key, str):
                raise self.error(f'{path}.{key}', 'key is not a string', 'string keys')
        return value

    def unknown(self, data: Mapping[str, Any], allowed: tuple[str, ...] | list[str],
                path: str) -> None:
        extra = [k for k in data if k not in allowed]
        if extra:
            raise self.error(f'{path}.{extra[0]}' if path else str(extra[0]), 'unknown key',
                             f'one of {", ".join(allowed)}',
                             'remove it or correct its spelling')

    def number(self, data: Mapping[str, Any], key: str, spec: _Num, path: str) -> float:
        full = f'{path}.{key}'
        if key not in data or data[key] is None:
            if spec.required:
                raise self.error(full, 'missing', spec.want, f'add {key}: <value in {spec.unit}>')
            assert spec.default is not None
            return spec.default
        value = data[key]
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.error(full, f'{value!r} is not a number', spec.want,
                             f'write a plain number in {spec.unit} (no units, no quotes)')
        if spec.integer and not (isinstance(value, int) or float(value).is_integer()):
            raise self.error(full, f'{value!r} is not an integer', spec.want)
        v = float(value)
        if not math.isfinite(v):
            raise self.error(full, f'{value!r} is not finite', spec.want)
        if not spec.ok(v):
            raise self.error(full, f'{value!r} is out of range', spec.want,
                             f'give {key} in {spec.unit}; angles in radians, not degrees')
        return v

    def section(self, data: Mapping[str, Any], specs: Mapping[str, _Num], path: str,
                extra: tuple[str, ...] = ()) -> dict[str, float]:
        self.unknown(data, list(specs) + list(extra), path)
        return {k: self.number(data, k, s, path) for k, s in specs.items()}

    def poly(self, data: Mapping[str, Any], key: str, path: str) -> tuple[float, ...]:
        full = f'{path}.{key}'
        want = 'a list of coefficients, highest power of γ [rad] first'
        if key not in data:
            raise self.error(full, 'missing', want, f'add {key}: [c_n, ..., c_0]')
        value = data[key]
        if not isinstance(value, list | tuple) or not value:
            raise self.error(full, f'{value!r} is not a non-empty list', want)
        out = []
        for i, c in enumerate(value):
            if isinstance(c, bool) or not isinstance(c, int | float) or not math.isfinite(c):
                raise self.error(f'{full}[{i}]', f'{c!r} is not a finite number', want)
            out.append(float(c))
        return tuple(out)


def freeze(value: Any) -> Any:
    """Read-only deep copy of parsed YAML: mappings become mappingproxies, lists tuples."""
    if isinstance(value, Mapping):
        return MappingProxyType({k: freeze(v) for k, v in value.items()})
    if isinstance(value, list | tuple):
        return tuple(freeze(v) for v in value)
    return value


# ---- public API ----------------------------------------------------------------------------


def rig_config_from_dict(data: Mapping[str, Any], source: Path | str | None = None) -> RigConfig:
    """Validate parsed YAML (the whole document, with its top-level ``rig:``).

    Args:
        data: The parsed document.
        source: File it came from, quoted in error messages.

    Returns:
        The validated configuration.

    Raises:
        RigConfigError: On a missing, unknown or meaningless key; the message names the file,
            the key path, the expected unit and the fix.
    """
    src = Path(source) if source is not None else None
    ctx = _Ctx(src)
    top = ctx.mapping(data, 'rig', 'a document with a single top-level key rig:')
    if 'rig' not in top:
        raise ctx.error('rig', 'missing', 'a top-level key rig:', 'put the rig keys under rig:')
    ctx.unknown(top, ('rig',), '')
    rig = ctx.mapping(top['rig'], 'rig', 'a mapping of rig sections')
    ctx.unknown(rig, _SECTIONS, 'rig')

    name = rig.get('name')
    if not isinstance(name, str) or not _NAME_RE.match(name):
        raise ctx.error('rig.name', f'{name!r} is not a valid name',
                        'an identifier of letters, digits, _ and -', 'e.g. name: hawk_1dof')
    dof = rig.get('dof')
    if isinstance(dof, bool) or dof not in (1, 2):
        raise ctx.error('rig.dof', f'{dof!r} is not supported', '1 or 2 [degrees of freedom]',
                        'dof: 1 for the pitch rig, dof: 2 for the pendulum rig')
    rate = ctx.number(rig, 'sample_rate_hz',
                      _Num('Hz', lambda v: 0.0 < v <= 100000.0, 'a rate in (0, 1e5] [Hz]'), 'rig')

    def sub(key: str, what: str) -> Mapping[str, Any]:
        if key not in rig:
            raise ctx.error(f'rig.{key}', 'missing', what, f'add a {key}: section')
        return ctx.mapping(rig[key], f'rig.{key}', what)

    site = SiteConfig()
    if rig.get('site') is not None:
        site = SiteConfig(**ctx.section(ctx.mapping(rig['site'], 'rig.site', 'gravity'), _SITE,
                                        'rig.site'))
    air = AirConfig(**ctx.section(sub('air', 'density and speed'), _AIR, 'rig.air'))
    model = ModelConfig(**ctx.section(sub('model', 'mass, inertia, area, chord'), _MODEL,
                                      'rig.model'))

    strut: StrutConfig | None = None
    counterbalance: CounterbalanceConfig | None = None
    if dof == 2:
        s = sub('strut', 'the pendulum strut of a 2-DOF rig')
        nums = ctx.section(s, _STRUT, 'rig.strut', extra=('lift_poly', 'drag_poly'))
        strut = StrutConfig(**nums, lift_poly=ctx.poly(s, 'lift_poly', 'rig.strut'),
                            drag_poly=ctx.poly(s, 'drag_poly', 'rig.strut'))
        c = sub('counterbalance', 'the counterbalance of a 2-DOF rig (mass: 0 if none)')
        counterbalance = _counterbalance(ctx, c, site.gravity)
    else:
        for key in ('strut', 'counterbalance'):
            if key in rig:
                raise ctx.error(f'rig.{key}', 'given for a 1-DOF rig', 'only with dof: 2',
                                f'remove {key}: or set dof: 2')

    aero = AeroConfig(**ctx.section(sub('aero', 'the aerodynamic derivatives'), _AERO,
                                    'rig.aero'))

    servo = ServoConfig(**ctx.section(sub('servo', 'delay, rate_limit, min, max'), _SERVO,
                                      'rig.servo'))
    if servo.min >= servo.max:
        raise ctx.error('rig.servo.min', f'min {servo.min} >= max {servo.max}',
                        'min < max [rad]', 'swap or correct the deflection limits')
    if not servo.min <= servo.safe <= servo.max:
        raise ctx.error('rig.servo.safe', f'{servo.safe} lies outside [min, max]',
                        f'an angle in [{servo.min}, {servo.max}] [rad]',
                        'choose a safe deflection the servo can reach')

    sens = ctx.section(sub('sensors', 'noise levels and ADC bits'), _SENSORS, 'rig.sensors')
    sens['adc_bits'] = int(sens['adc_bits'])
    sensors = SensorConfig(**sens)  # type: ignore[arg-type]  # adc_bits made an int above

    limits = LimitsConfig(**ctx.section(sub('limits', 'gimbal stops theta, gamma'), _LIMITS,
                                        'rig.limits'))
    if dof == 2 and limits.gamma <= 0.0:
        raise ctx.error('rig.limits.gamma', 'is 0 for a 2-DOF rig', 'a stop angle > 0 [rad]',
                        'give the heave gimbal stop, e.g. 0.785 (45 deg)')

    turbulence: TurbulenceConfig | None = None
    if rig.get('turbulence') is not None:
        t = ctx.mapping(rig['turbulence'], 'rig.turbulence', 'intensity and bandwidth')
        turbulence = TurbulenceConfig(**ctx.section(t, _TURBULENCE, 'rig.turbulence'))

    plant: Mapping[str, Any] | None = None
    if rig.get('plant_1dof') is not None:
        if dof != 1:
            raise ctx.error('rig.plant_1dof', 'given for a 2-DOF rig', 'only with dof: 1',
                            'remove plant_1dof:')
        plant = freeze(ctx.mapping(rig['plant_1dof'], 'rig.plant_1dof',
                                   'the 1-DOF plant parameters'))

    dwells: DampingDwellsConfig | None = None
    if rig.get('damping_dwells') is not None:
        dwells = _damping_dwells(ctx, ctx.mapping(rig['damping_dwells'], 'rig.damping_dwells',
                                                  'the doublets of damping-dwell plans'),
                                 servo, aero, limits, rate)

    cbc: CbcConfig | None = None
    if rig.get('cbc') is not None:
        cbc = _cbc(ctx, ctx.mapping(rig['cbc'], 'rig.cbc', 'the control-based continuation '
                                    'design'), servo)

    return RigConfig(name=name, dof=int(dof), sample_rate_hz=rate, air=air, model=model,
                     strut=strut, counterbalance=counterbalance, aero=aero, servo=servo,
                     sensors=sensors, limits=limits, turbulence=turbulence, source=src,
                     plant=plant, site=site, damping_dwells=dwells, cbc=cbc)


def _cbc(ctx: _Ctx, data: Mapping[str, Any], servo: ServoConfig) -> CbcConfig:
    """The CBC design targets, in SI, checked against the servo travel."""
    path = 'rig.cbc'
    v = ctx.section(data, _CBC, path)
    max_control = math.radians(v['max_control_deg'])
    travel = servo.max - servo.min
    if max_control >= travel:
        raise ctx.error(f'{path}.max_control_deg', f'{v["max_control_deg"]!r} deg exceeds the '
                        'servo travel', f'below max - min = {math.degrees(travel):.1f} [deg]',
                        'abort well before the feedback uses the whole travel')
    return CbcConfig(design_damping=v['design_damping'], added_damping=v['added_damping'],
                     added_stiffness=v['added_stiffness'],
                     effectiveness_min=v['effectiveness_min'],
                     effectiveness_max=v['effectiveness_max'],
                     phase_margin=math.radians(v['phase_margin_deg']),
                     gain_margin=10.0 ** (v['gain_margin_db'] / 20.0),
                     max_control=max_control,
                     max_tracking_error=math.radians(v['max_tracking_error_deg']))


def _counterbalance(ctx: _Ctx, data: Mapping[str, Any], gravity: float) -> CounterbalanceConfig:
    """The counterbalance from exactly one of its mass (kg) and its weight (N)."""
    path = 'rig.counterbalance'
    place = ctx.section(data, _COUNTERBALANCE, path, extra=tuple(_COUNTERBALANCE_LOAD))
    given = [key for key in _COUNTERBALANCE_LOAD if data.get(key) is not None]
    if len(given) != 1:
        problem = 'gives both mass and weight' if given else 'gives neither mass nor weight'
        raise ctx.error(f'{path}.{"weight" if given else "mass"}', problem,
                        'exactly one of mass [kg] or weight [N]',
                        'keep one; the other follows from rig.site.gravity')
    key = given[0]
    load = ctx.number(data, key, _COUNTERBALANCE_LOAD[key], path)
    mass = load if key == 'mass' else load / gravity
    return CounterbalanceConfig(mass=mass, x=place['x'], z=place['z'], weight=mass * gravity)


def _damping_dwells(ctx: _Ctx, data: Mapping[str, Any], servo: ServoConfig, aero: AeroConfig,
                    limits: LimitsConfig, rate: float) -> DampingDwellsConfig:
    """The doublets, checked against the servo envelope and the gimbal stops."""
    path = 'rig.damping_dwells'
    v = ctx.section(data, _DWELLS, path)
    amplitude = math.radians(v['amplitude_deg'])
    half = v['half_period']
    travel = servo.max - servo.min
    if 2.0 * amplitude >= travel:
        raise ctx.error(f'{path}.amplitude_deg', f'{v["amplitude_deg"]!r} deg spans the whole '
                        'servo travel', f'2 amplitude below max - min = '
                        f'{math.degrees(travel):.1f} [deg]', 'use a small perturbation')
    # The guard rate-limits every command: the servo must slew each edge (the middle one is
    # 2 amplitude) and settle well inside an excursion, or the doublet is the servo's shape.
    slew = 2.0 * amplitude / servo.rate_limit + 3.0 * servo.time_constant
    if slew > 0.25 * half:
        raise ctx.error(f'{path}.half_period', f'{half!r} s is too short for the servo',
                        f'>= 4 x (2 amplitude / rate_limit + 3 time_constant) = '
                        f'{4.0 * slew:.3f} [s]', 'lengthen it or reduce amplitude_deg')
    if half < 5.0 / rate:
        raise ctx.error(f'{path}.half_period', f'{half!r} s is under 5 sample periods',
                        f'>= {5.0 / rate:g} [s]', 'lengthen it')
    if v['spacing'] < 8.0 * half:
        raise ctx.error(f'{path}.spacing', f'{v["spacing"]!r} s is not long against the doublet',
                        f'>= 4 doublet lengths = {8.0 * half:g} [s]',
                        'give the free response time to decay to the turbulence level')
    # Linear bound on the pitch excursion: the three steps of a doublet (a, -2a, a) each move
    # the trim by |Cme/Cma| times the step, and an undamped oscillator's step response peaks at
    # twice the step, so |Δθ| <= 8 |Cme/Cma| a. It must stay well inside the gimbal stops.
    if aero.Cma < 0.0:
        bound = 8.0 * abs(aero.Cme / aero.Cma) * amplitude
        if bound > 0.5 * limits.theta:
            raise ctx.error(f'{path}.amplitude_deg', f'{v["amplitude_deg"]!r} deg could drive '
                            f'the model {math.degrees(bound):.1f} deg in pitch',
                            f'8 |Cme/Cma| amplitude below half the gimbal stop '
                            f'({math.degrees(0.5 * limits.theta):.1f} deg)',
                            'reduce amplitude_deg')
    return DampingDwellsConfig(amplitude=amplitude, half_period=half, spacing=v['spacing'],
                               doublets_per_dwell=int(v['doublets_per_dwell']))


def load_rig_config(path: Path | str) -> RigConfig:
    """Read and validate a rig YAML file.

    Args:
        path: The YAML file.

    Returns:
        The validated configuration, with ``source`` set to ``path``.

    Raises:
        RigConfigError: If the file is missing, is not YAML, or fails validation.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding='utf-8')
    except OSError as exc:
        raise RigConfigError('rig', f'cannot read the file ({exc.strerror})', source=p,
                             expected='a readable YAML file',
                             fix='check the path, e.g. config/rigs/hawk_1dof.yaml') from exc
    try:
        data = load_yaml(text)
    except yaml.YAMLError as exc:
        raise RigConfigError('rig', f'not valid YAML ({exc})', source=p,
                             expected='a YAML mapping', fix='correct the syntax') from exc
    if data is None:
        raise RigConfigError('rig', 'the file is empty', source=p,
                             expected='a top-level key rig:', fix='add the rig sections')
    return rig_config_from_dict(data, source=p)
