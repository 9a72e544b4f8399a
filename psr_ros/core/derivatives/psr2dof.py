"""Two-degree-of-freedom (heave + pitch) equations of motion of the pendulum support rig.

The model follows Gatto 2009, "Application of a pendulum support test rig for aircraft
stability derivative estimation" (Sec. II, Eqs. 1-14), with the sign of the heave generalised
force corrected (the printed bracket ``[C_L sin γ - C_D cos γ]`` makes drag pull the model
upstream). One implementation serves the rig emulator (``step``, one state at a time), the
output-error identification (``simulate``, thousands of 20 s records) and the analysis tools
(``trim``, ``energy``, ``tare_moment``, ``fit_strut_tare``).

Frame and sign conventions (SI units, radians throughout):

* X points forward (upstream), Z up, origin at the roof pivot. The freestream blows in -X.
* γ is the heave (strut) angle; γ > 0 swings the model aft (downstream). The model hangs
  inverted at the end of the strut, a distance r below the pivot:
  ``X_mod = -r sin γ``, ``Z_mod = -r cos γ``; the strut c.g. likewise at r_st.
* The counterbalance sits above the pivot at (-x, z) when γ = 0, i.e. aft of the strut axis:
  ``r_cb = sqrt(x² + z²)``, ``φ = atan2(x, z)``, ``X_cb = -r_cb sin(φ - γ)``,
  ``Z_cb = r_cb cos(φ - γ)``.
* θ is the inertial pitch angle of the inverted model, positive nose-up in the model's own
  sense (nose towards the tunnel floor). Positive θ and positive γ are both rotations about
  +Y (port), so the model gimbal reads ``ε = θ - γ`` (see ``gimbal_angle``).
* C_L is positive along the inverted model's lift direction (towards the floor), C_m positive
  nose-up in the model's sense, C_D positive downstream along the relative wind.

Derivation (Lagrange, generalised coordinates γ and θ). With the model c.g. and a.c. at the
model gimbal (the paper's assumption) and point masses as in the paper,

* ``T = ½ I_γ γ̇² + ½ I_yy θ̇²`` with ``I_γ = M_mod r² + M_cb r_cb² + M_st r_st²``;
* ``U = g (M_mod Z_mod + M_cb Z_cb + M_st Z_st)
  = -(M_mod r + M_st r_st) g cos γ + M_cb g r_cb cos(φ - γ)``;
* ``dU/dγ = (M_mod r + M_st r_st) g sin γ + M_cb g r_cb sin(φ - γ)``, hence
  ``I_γ γ̈ + (M_mod r + M_st r_st) g sin γ + M_cb g r_cb sin(φ - γ) = Q_γ`` and
  ``I_yy θ̈ = Q_θ = q̄ S c̄ C_m``. The kinetic energy has no γ-θ cross term because the pivot
  is at the model c.g.: the gimbal carries the model's weight and inertial force but no
  moment, so pitch is not coupled to the pendulum except through the aerodynamics.

The counterbalance term is ``M_cb g x`` at γ = 0: it rotates the strut bottom forward
(γ̈ < 0) and so opposes the drag, which is how the rig sets its static heave angle.

Generalised force. The model moves relative to the air with velocity
``(u, w) = (V_o - r γ̇ cos γ, r γ̇ sin γ)`` (X, Z components), ``V = |(u, w)|``, flight-path
angle ``γ_fp = atan2(w, u)``; the inverted model's angle of attack is ``α = θ + γ_fp``. Drag
acts along ``-(cos γ_fp, sin γ_fp)``, the inverted lift along ``(sin γ_fp, -cos γ_fp)``, and
``∂(X_mod, Z_mod)/∂γ = (-r cos γ, r sin γ)``, so the virtual work gives
``Q_mod = r q̄ S [C_D cos(γ + γ_fp) - C_L sin(γ + γ_fp)]`` with the local ``q̄ = ½ ρ V²``.
The strut tare acts at the strut centre of pressure with the dynamic pressure of the model's
own airspeed, as the paper writes it (Eqs. 8 and 12 use the same V as the model's loads):
``Q_st = r_cp q̄ S_st [C_D,st(γ) cos γ - C_L,st(γ) sin γ]`` with ``q̄ = ½ ρ V²``. Because V
falls as the model swings aft (ΔV ≈ -r γ̇), this load damps the heave mode
(``∂Q_st/∂γ̇ ≈ -2 r Q_st / V_o`` at rest), about half of the mode's damping on the M2370 rig.
Two departures from the paper are available as explicitly named options (``tare_speed``):
``'freestream'`` evaluates the tare with ½ρV_o² (the static condition it was measured in,
which drops that damping) and ``'strut_cp'`` with the strut c.p.'s own airspeed
(``(V_o - r_cp γ̇ cos γ, r_cp γ̇ sin γ)``, a quasi-steady strut that moves slower than the
model). Drag therefore swings the model aft (γ > 0), as observed
(γ ≈ +0.5 deg at trim).

Aerodynamics (paper Eq. 14, with ΔV normalised by V_o, not by V as printed, so that C_LV and
C_mV are derivatives about the reference condition):
``C_L = CL0 + CLV ΔV/V_o + CLa Δα + CLq (q + α̇) c̄/(2V) + CLe Δη``, C_m alike with the Cm*
coefficients, ``C_D = CD0 + k C_L²``, ``Δα = α - alpha_ref``, ``Δη = η(t - τ) - delta_e_ref``
with the transport delay τ applied to the measured tailplane angle. Between samples the
measured tailplane angle is held (zero-order hold), as the rig's DAC and servo input hold the
command: a sampled pulse acts from its first high sample to the sample after its last one,
where linear interpolation would move each edge half a sample earlier (and so bias an
identified delay by half a sample).

Algebraic loop. α̇ = q + γ̇_fp and ``γ̇_fp = r [V_o sin γ · γ̈ + γ̇² (V_o cos γ - r γ̇)] / V²``
is affine in γ̈, so C_L is affine in γ̈ and C_D quadratic. The heave equation is therefore a
quadratic in γ̈ whose leading coefficient is tiny (``O(k (CLq c̄ r sin γ / V²)²)``); it is solved
exactly with the cancellation-free root formula, taking the root that continues to
``-c/b`` as the loop gain goes to zero. θ̈ does not enter C_L, so C_m follows directly. No
fixed-point passes are needed and the result is exact to rounding.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal, NamedTuple, overload

import numpy as np

from psr_ros.core.rig.config import STANDARD_GRAVITY
from psr_ros.errors import InputError

if TYPE_CHECKING:
    from numpy.typing import ArrayLike, NDArray

    from psr_ros.core.rig.config import AeroConfig, RigConfig

TARE_SPEEDS = ('model', 'freestream', 'strut_cp')
"""Dynamic pressures of the strut tare: ``'model'`` (the paper's Eqs. 8 and 12: the model's
own airspeed V, the default), and two departures from the paper, ``'freestream'`` (½ρV_o²)
and ``'strut_cp'`` (the airspeed of the strut's centre of pressure)."""

AERO_KEYS = (
    'CL0', 'CLV', 'CLa', 'CLq', 'CLe',
    'Cm0', 'CmV', 'Cma', 'Cmq', 'Cme',
    'CD0', 'k', 'alpha_ref', 'delta_e_ref',
)
"""Names of the aerodynamic model parameters (paper Eq. 14), as in ``AeroConfig``."""

_TINY = 1e-300
"""Added to V² so that a wind-off, motionless state does not divide by zero. It is below the
resolution of any V² the rig can produce, so it never changes a wind-on result."""



def _atan2_complex_step(y: Any, x: Any) -> Any:
    """atan2 carried through a complex step: the real angle plus its first-order change.

    numpy's arctan2 takes no complex arguments. With perturbations of order 1e-30 the
    imaginary parts only ever carry first derivatives, so the linearisation
    ``d atan2 = (x dy - y dx) / (x² + y²)`` is exact there.
    """
    yr, yi = np.real(y), np.imag(y)
    xr, xi = np.real(x), np.imag(x)
    return np.arctan2(yr, xr) + 1j * (xr * yi - yr * xi) / (xr * xr + yr * yr)


# One set of elementary functions per evaluation mode: Python floats (fast for the per-step
# loop, where numpy scalars cost ~10x more per operation), numpy arrays (whole records) and
# complex numpy arrays (exact first derivatives by the complex step, see ``sensitivities``).
_MATH_LIB = (math.sin, math.cos, math.sqrt, math.atan2)
_NUMPY_LIB = (np.sin, np.cos, np.sqrt, np.arctan2)
_COMPLEX_LIB = (np.sin, np.cos, np.sqrt, _atan2_complex_step)

_COMPLEX_STEP = 1e-30
"""Imaginary step of the complex-step derivatives: small enough that second-order terms
vanish below rounding, and there is no subtraction to lose digits in."""


class Psr2DofError(InputError):
    """A configuration or input cannot be used by the 2-DOF model."""


# --------------------------------------------------------------------------------------------
# Constants and results
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Psr2DofConstants:
    """Mechanical and flow constants of a 2-DOF rig, reduced to what the equations need.

    Attributes:
        r: Roof pivot to model gimbal distance, m.
        r_st: Roof pivot to strut c.g., m.
        r_cp: Roof pivot to strut centre of pressure, m.
        mass_model: Model mass, kg.
        mass_strut: Strut mass, kg.
        mass_cb: Counterbalance mass, kg.
        cb_x: Counterbalance distance aft of the strut axis at γ = 0, m.
        cb_z: Counterbalance height above the pivot at γ = 0, m.
        pitch_inertia: Model pitch inertia about the gimbal, kg m².
        wing_area: Model reference area S, m².
        chord: Model mean aerodynamic chord c̄, m.
        strut_area: Strut frontal (tare reference) area S_st, m².
        lift_poly: Strut tare C_L,st(γ) coefficients (a3, a2, a1, a0), γ in rad.
        drag_poly: Strut tare C_D,st(γ) coefficients (b2, b1, b0), γ in rad.
        density: Air density ρ, kg/m³.
        speed: Freestream speed V_o, m/s.
        delay: Default transport delay from measured tailplane angle to aerodynamics, s.
        gravity: Gravitational acceleration g of the site, m/s²; every weight is a mass
            times this one value.
    """

    r: float
    r_st: float
    r_cp: float
    mass_model: float
    mass_strut: float
    mass_cb: float
    cb_x: float
    cb_z: float
    pitch_inertia: float
    wing_area: float
    chord: float
    strut_area: float
    lift_poly: tuple[float, float, float, float]
    drag_poly: tuple[float, float, float]
    density: float
    speed: float
    delay: float = 0.0
    gravity: float = STANDARD_GRAVITY

    @classmethod
    def from_config(cls, cfg: RigConfig) -> Psr2DofConstants:
        """Extract the constants from a rig configuration.

        Args:
            cfg: Rig configuration (``psr_ros.core.rig.config.RigConfig``). It must have a
                strut; the counterbalance is optional, and so is the ``site`` (standard gravity
            without it).

        Returns:
            The constants.

        Raises:
            Psr2DofError: If the configuration has no strut (not a pendulum rig).
        """
        strut = cfg.strut
        if strut is None:
            raise Psr2DofError(f'rig {cfg.name!r} has no strut: the 2-DOF model needs one')
        cb = cfg.counterbalance
        servo = getattr(cfg, 'servo', None)
        site = getattr(cfg, 'site', None)
        return cls(
            r=float(strut.pivot_to_model),
            r_st=float(strut.cg_from_pivot),
            r_cp=float(strut.cp_from_pivot),
            mass_model=float(cfg.model.mass),
            mass_strut=float(strut.mass),
            mass_cb=0.0 if cb is None else float(cb.mass),
            cb_x=0.0 if cb is None else float(cb.x),
            cb_z=0.0 if cb is None else float(cb.z),
            pitch_inertia=float(cfg.model.pitch_inertia),
            wing_area=float(cfg.model.wing_area),
            chord=float(cfg.model.chord),
            strut_area=float(strut.frontal_area),
            lift_poly=_poly(strut.lift_poly, 4, 'lift_poly'),
            drag_poly=_poly(strut.drag_poly, 3, 'drag_poly'),
            density=float(cfg.air.density),
            speed=float(cfg.air.speed),
            delay=0.0 if servo is None else float(servo.delay),
            gravity=STANDARD_GRAVITY if site is None else float(site.gravity),
        )

    @property
    def r_cb(self) -> float:
        """Counterbalance radius from the pivot, m."""
        return math.hypot(self.cb_x, self.cb_z)

    @property
    def phi(self) -> float:
        """Fixed counterbalance angle φ = atan2(x, z), rad."""
        return math.atan2(self.cb_x, self.cb_z)

    @property
    def heave_inertia(self) -> float:
        """I_γ = M_mod r² + M_cb r_cb² + M_st r_st², kg m² (point masses, as in the paper)."""
        return (self.mass_model * self.r**2 + self.mass_cb * self.r_cb**2
                + self.mass_strut * self.r_st**2)

    @property
    def pendulum_moment(self) -> float:
        """A = (M_mod r + M_st r_st) g, the hanging masses' gravity moment amplitude, N m."""
        return (self.mass_model * self.r + self.mass_strut * self.r_st) * self.gravity

    @property
    def counterbalance_moment(self) -> float:
        """B = M_cb g r_cb, the counterbalance's gravity moment amplitude, N m."""
        return self.mass_cb * self.gravity * self.r_cb


@dataclass(frozen=True)
class TrimResult:
    """Static equilibrium (γ̇ = θ̇ = 0) of the rig at a fixed tailplane angle.

    Attributes:
        gamma: Static heave angle, rad.
        theta: Pitch angle, rad (equals alpha, since γ_fp = 0 at rest).
        alpha: Angle of attack, rad.
        cl: Lift coefficient at trim.
        cd: Drag coefficient at trim.
        cm: Pitching-moment coefficient at trim (0 when trimmed).
        delta_e: Tailplane angle the trim is for, rad.
        residual_gamma_ddot: γ̈ evaluated at the trim state, rad/s² (should be ~0).
        residual_q_dot: θ̈ evaluated at the trim state, rad/s² (should be ~0).
        heave_stiffness: -d(Q_γ - gravity moment)/dγ at trim, N m/rad (> 0: stable heave).
        success: Whether a statically stable equilibrium was found.
        message: Why not, or a short description.
    """

    gamma: float
    theta: float
    alpha: float
    cl: float
    cd: float
    cm: float
    delta_e: float
    residual_gamma_ddot: float
    residual_q_dot: float
    heave_stiffness: float
    success: bool
    message: str

    @property
    def state(self) -> NDArray[np.float64]:
        """Trim state [γ, γ̇, θ, θ̇] (rad, rad/s)."""
        return np.array([self.gamma, 0.0, self.theta, 0.0])


@dataclass(frozen=True)
class Psr2DofOutputs:
    """Accelerations and aerodynamic quantities at one or more states.

    All attributes are floats or arrays shaped like the input states.

    Attributes:
        gamma_ddot: Heave acceleration γ̈, rad/s².
        q_dot: Pitch acceleration θ̈, rad/s².
        alpha: Angle of attack α = θ + γ_fp, rad.
        V: Local airspeed of the model, m/s.
        cl: Lift coefficient.
        cd: Drag coefficient.
        cm: Pitching-moment coefficient.
        q_gamma_model: Model aerodynamic heave generalised force Q_mod, N m.
        q_gamma_strut: Strut tare heave generalised force Q_st, N m.
        alpha_dot: Rate of change of angle of attack, rad/s.
    """

    gamma_ddot: Any
    q_dot: Any
    alpha: Any
    V: Any
    cl: Any
    cd: Any
    cm: Any
    q_gamma_model: Any
    q_gamma_strut: Any
    alpha_dot: Any


@dataclass(frozen=True)
class Psr2DofSensitivities:
    """First derivatives of the state derivative f = [γ̇, γ̈, θ̇, θ̈] at one or more states.

    The trailing axis (absent for a single state) runs over the states.

    Attributes:
        f: The state derivative, shape (4, ...).
        a: ∂f/∂x, x = [γ, γ̇, θ, θ̇], shape (4, 4, ...).
        b_delta_e: ∂f/∂η for the acting tailplane angle, per rad, shape (4, ...).
        b_aero: ∂f/∂p for the parameters ``names``, shape (4, len(names), ...).
        names: The parameters of ``b_aero``, in order.
    """

    f: NDArray[np.float64]
    a: NDArray[np.float64]
    b_delta_e: NDArray[np.float64]
    b_aero: NDArray[np.float64]
    names: tuple[str, ...]


@dataclass(frozen=True)
class SimResult:
    """Simulated record on the samples' time grid.

    Attributes:
        t: Sample times, s.
        delta_e: Tailplane angle acting on the aerodynamics, η(t - delay) held, rad.
        gamma: Heave angle γ, rad.
        gamma_dot: Heave rate γ̇, rad/s.
        theta: Pitch angle θ, rad.
        q: Pitch rate θ̇, rad/s.
        gamma_ddot: Heave acceleration, rad/s².
        q_dot: Pitch acceleration, rad/s².
        alpha: Angle of attack, rad.
        V: Local airspeed, m/s.
        cl: Lift coefficient.
        cd: Drag coefficient.
        cm: Pitching-moment coefficient.
        q_gamma: Total aerodynamic heave generalised force Q_mod + Q_st, N m.
        q_gamma_strut: Strut tare part Q_st, N m.
        r_gamma: Tangential strut force from the model, R_γ = Q_mod / r, N (paper Fig. 10).
        delay: Transport delay used, s.
        step: Integration step used, s.
        success: False if the integration diverged (the arrays then hold NaN from there on).
        message: Description of the outcome.
    """

    t: NDArray[np.float64]
    delta_e: NDArray[np.float64]
    gamma: NDArray[np.float64]
    gamma_dot: NDArray[np.float64]
    theta: NDArray[np.float64]
    q: NDArray[np.float64]
    gamma_ddot: NDArray[np.float64]
    q_dot: NDArray[np.float64]
    alpha: NDArray[np.float64]
    V: NDArray[np.float64]
    cl: NDArray[np.float64]
    cd: NDArray[np.float64]
    cm: NDArray[np.float64]
    q_gamma: NDArray[np.float64]
    q_gamma_strut: NDArray[np.float64]
    r_gamma: NDArray[np.float64]
    delay: float
    step: float
    success: bool
    message: str

    @property
    def state(self) -> NDArray[np.float64]:
        """States [γ, γ̇, θ, θ̇] as a (4, N) array."""
        return np.vstack([self.gamma, self.gamma_dot, self.theta, self.q])


@dataclass(frozen=True)
class TareFit:
    """Least-squares strut tare polynomials.

    Attributes:
        lift_poly: C_L,st(γ) = a3 γ³ + a2 γ² + a1 γ + a0 as (a3, a2, a1, a0), γ in rad.
        drag_poly: C_D,st(γ) = b2 γ² + b1 γ + b0 as (b2, b1, b0), γ in rad.
        lift_residual_ss: Sum of squared C_L,st residuals.
        drag_residual_ss: Sum of squared C_D,st residuals.
        lift_rms: RMS C_L,st residual.
        drag_rms: RMS C_D,st residual.
        n_points: Number of points fitted.
    """

    lift_poly: tuple[float, float, float, float]
    drag_poly: tuple[float, float, float]
    lift_residual_ss: float
    drag_residual_ss: float
    lift_rms: float
    drag_rms: float
    n_points: int

    def to_config_dict(self) -> dict[str, list[float]]:
        """Return the polynomials keyed as in the rig configuration's ``strut`` section."""
        return {'lift_poly': list(self.lift_poly), 'drag_poly': list(self.drag_poly)}


# --------------------------------------------------------------------------------------------
# The right-hand side: one source, evaluated on Python floats or numpy arrays
# --------------------------------------------------------------------------------------------

_Rhs = Callable[[Any, Any, Any, Any, Any], tuple[Any, ...]]


def _make_rhs(c: Psr2DofConstants, aero: Mapping[str, Any], aero_off: bool, tare_speed: str,
              lib: tuple[Any, ...], full: bool) -> _Rhs:
    """Build f(γ, γ̇, θ, θ̇, η_delayed) -> (γ̈, θ̈[, outputs...]) with constants in closure cells.

    Closure cells are read faster than attributes or tuple unpacking, which matters in the
    per-step loop (80 000 evaluations per 20 s record at 1 kHz). The same source serves floats
    (``lib`` = math) and arrays (``lib`` = numpy), so the emulator, the integrator and the
    output reconstruction cannot drift apart. The aerodynamic parameters may be complex
    arrays (the complex-step sensitivities), so they are used as given, not cast to float.
    """
    sin, cos, sqrt, atan2 = lib
    r = c.r
    vo = c.speed
    inv_vo = 1.0 / vo if vo > 0.0 else 0.0
    r_vo = r * vo
    half_c = 0.5 * c.chord
    inertia = c.heave_inertia
    a_grav = c.pendulum_moment
    b_cb = c.counterbalance_moment
    # sin(φ - γ) = sin φ cos γ - cos φ sin γ: expanding it saves a trig call per evaluation.
    a_net = a_grav - b_cb * math.cos(c.phi)
    b_sphi = b_cb * math.sin(c.phi)
    # A zero freestream would make the rate terms c̄/(2V) singular; the paper's model has no
    # meaning wind-off, so wind-off means no aerodynamic loads.
    aero_on = not aero_off and vo > 0.0
    half_rho = 0.5 * c.density
    k_heave = r * half_rho * c.wing_area if aero_on else 0.0
    k_pitch = half_rho * c.wing_area * c.chord / c.pitch_inertia if aero_on else 0.0
    k_tare = c.r_cp * half_rho * c.strut_area if aero_on else 0.0
    k_tare_o = k_tare * vo * vo
    tare_model = tare_speed == 'model'
    tare_cp = tare_speed == 'strut_cp'
    r_cp = c.r_cp
    l3, l2, l1, l0 = c.lift_poly
    d2, d1, d0 = c.drag_poly
    cl_0, cl_v, cl_a, cl_q, cl_e = (aero[n] for n in ('CL0', 'CLV', 'CLa', 'CLq', 'CLe'))
    cm_0, cm_v, cm_a, cm_q, cm_e = (aero[n] for n in ('Cm0', 'CmV', 'Cma', 'Cmq', 'Cme'))
    cd_0 = aero['CD0']
    k_ind = aero['k']
    alpha_ref = aero['alpha_ref']
    de_ref = aero['delta_e_ref']
    # Fold the reference offsets into constants, C = c_c + c_vv V + c_a α + c_e η + rate terms
    # with ΔV/V_o = V/V_o - 1: this evaluation runs 80 000 times per record, every operation
    # saved shows. (Wind-off there is no ΔV/V_o term; the loads are zero anyway.)
    v_ref = 1.0 if vo > 0.0 else 0.0
    cl_c = cl_0 - cl_v * v_ref - cl_a * alpha_ref - cl_e * de_ref
    cm_c = cm_0 - cm_v * v_ref - cm_a * alpha_ref - cm_e * de_ref
    cl_vv = cl_v * inv_vo
    cm_vv = cm_v * inv_vo
    cl_qc = cl_q * half_c
    cm_qc = cm_q * half_c

    def rhs(g: Any, gd: Any, th: Any, q: Any, eta: Any) -> tuple[Any, ...]:
        sg = sin(g)
        cg = cos(g)
        rgd = r * gd
        u = vo - rgd * cg
        w = rgd * sg
        v2 = u * u + w * w + _TINY
        v = sqrt(v2)
        inv_v = 1.0 / v
        inv_v2 = inv_v * inv_v
        cfp = u * inv_v
        sfp = w * inv_v
        alpha = th + atan2(w, u)
        # γ̇_fp = p0 + p1 γ̈ (exact, see module docstring); the rate argument is
        # q + α̇ = 2q + γ̇_fp = s0 + p1 γ̈.
        p0 = rgd * gd * (vo * cg - rgd) * inv_v2
        p1 = r_vo * sg * inv_v2
        s0 = 2.0 * q + p0
        lq = cl_qc * inv_v
        cl0 = cl_c + cl_vv * v + cl_a * alpha + cl_e * eta + lq * s0
        cl1 = lq * p1
        # cos and sin of γ + γ_fp by angle addition, again to avoid trig calls.
        cb = cg * cfp - sg * sfp
        sb = sg * cfp + cg * sfp
        kq = k_heave * v2
        if tare_model:
            # The paper's Eqs. 8 and 12: the strut tare at the model's own dynamic pressure.
            k_st = k_tare * v2
        elif tare_cp:
            # Departure: a quasi-steady strut load at the c.p.'s own airspeed.
            rcp_gd = r_cp * gd
            u_cp = vo - rcp_gd * cg
            w_cp = rcp_gd * sg
            k_st = k_tare * (u_cp * u_cp + w_cp * w_cp)
        else:
            # Departure: the tare as measured, static in the freestream.
            k_st = k_tare_o
        q_st = k_st * (((d2 * g + d1) * g + d0) * cg - (((l3 * g + l2) * g + l1) * g + l0) * sg)
        grav = a_net * sg + b_sphi * cg
        # I γ̈ + grav = Q_mod(γ̈) + Q_st  ->  qa γ̈² + qb γ̈ + qc = 0.
        kk = kq * k_ind * cb
        qa = -kk * cl1 * cl1
        qb = inertia - cl1 * (2.0 * kk * cl0 - kq * sb)
        qc = grav - q_st - kq * ((cd_0 + k_ind * cl0 * cl0) * cb - cl0 * sb)
        gdd = -2.0 * qc / (qb + sqrt(qb * qb - 4.0 * qa * qc))
        cm = (cm_c + cm_vv * v + cm_a * alpha + cm_e * eta
              + cm_qc * inv_v * (s0 + p1 * gdd))
        qd = k_pitch * v2 * cm
        if not full:
            return gdd, qd
        cl = cl0 + cl1 * gdd
        cd = cd_0 + k_ind * cl * cl
        q_mod = kq * (cd * cb - cl * sb)
        return gdd, qd, alpha, v, cl, cd, cm, q_mod, q_st, q + p0 + p1 * gdd

    return rhs


def _integrate(rhs: _Rhs, x0: Sequence[float] | NDArray[np.float64], eta_start: list[float],
               eta_mid: list[float], eta_end: list[float], h: float,
               n_steps: int) -> tuple[list[float], list[float], list[float], list[float], int]:
    """Fixed-step RK4 on Python floats.

    Args:
        rhs: Fast right-hand side returning (γ̈, θ̈).
        x0: Initial state [γ, γ̇, θ, θ̇].
        eta_start: Delayed tailplane angle of each step's first stage (length n_steps).
        eta_mid: Of its two midpoint stages.
        eta_end: Of its last stage. Start and end values belong to one step each: a held
            input may jump at a node, and each step sees its own side of the jump.
        h: Step, s.
        n_steps: Number of steps.

    Returns:
        Node values of γ, γ̇, θ, θ̇ (length n_steps + 1) and the number of steps completed
        (less than n_steps if the state overflowed; later nodes are NaN).
    """
    g, gd, th, q = (float(v) for v in x0)
    # Python floats only: one numpy scalar here would make every operation below ~3x slower.
    h = float(h)
    h2 = 0.5 * h
    h6 = h / 6.0
    nan = math.nan
    out_g = [nan] * (n_steps + 1)
    out_gd = [nan] * (n_steps + 1)
    out_th = [nan] * (n_steps + 1)
    out_q = [nan] * (n_steps + 1)
    out_g[0], out_gd[0], out_th[0], out_q[0] = g, gd, th, q
    i = 0
    try:
        for i in range(n_steps):
            e_mid = eta_mid[i]
            a1, c1 = rhs(g, gd, th, q, eta_start[i])
            gd2 = gd + h2 * a1
            q2 = q + h2 * c1
            a2, c2 = rhs(g + h2 * gd, gd2, th + h2 * q, q2, e_mid)
            gd3 = gd + h2 * a2
            q3 = q + h2 * c2
            a3, c3 = rhs(g + h2 * gd2, gd3, th + h2 * q2, q3, e_mid)
            gd4 = gd + h * a3
            q4 = q + h * c3
            a4, c4 = rhs(g + h * gd3, gd4, th + h * q3, q4, eta_end[i])
            g += h6 * (gd + 2.0 * (gd2 + gd3) + gd4)
            th += h6 * (q + 2.0 * (q2 + q3) + q4)
            gd += h6 * (a1 + 2.0 * (a2 + a3) + a4)
            q += h6 * (c1 + 2.0 * (c2 + c3) + c4)
            out_g[i + 1] = g
            out_gd[i + 1] = gd
            out_th[i + 1] = th
            out_q[i + 1] = q
        i = n_steps
    except (ValueError, OverflowError, ZeroDivisionError):
        # A diverging parameter set (common inside an optimiser) ends in inf, which math.sin
        # rejects; report it through the result instead of raising.
        pass
    return out_g, out_gd, out_th, out_q, i


# --------------------------------------------------------------------------------------------
# The model
# --------------------------------------------------------------------------------------------


class Psr2DofModel:
    """Heave-pitch dynamics of the pendulum support rig with a linear aerodynamic model.

    State vector: ``[γ, γ̇, θ, θ̇]`` in rad and rad/s. The tailplane input to ``derivatives``
    and ``step`` is already delayed (η(t - τ)); ``simulate`` applies the delay itself.

    Args:
        constants: Rig constants.
        aero: Aerodynamic parameters, keyed by ``AERO_KEYS``.
        aero_off: If True, no aerodynamic loads act (the pendulum and a free pitch inertia).
        tare_speed: Dynamic pressure of the strut tare (``TARE_SPEEDS``): ``'model'`` (the
            default and the paper's Eqs. 8 and 12: ½ρV² at the model's own airspeed V, which
            damps the heave mode), or, as departures from the paper, ``'freestream'``
            (½ρV_o², the static condition the tare was measured in) or ``'strut_cp'`` (½ρ
            times the squared airspeed of the strut c.p., ``(V_o - r_cp γ̇ cos γ,
            r_cp γ̇ sin γ)``). The tare coefficients stay functions of γ in all three.
    """

    def __init__(self, constants: Psr2DofConstants, aero: Mapping[str, float],
                 aero_off: bool = False, tare_speed: str = 'model') -> None:
        """Build the right-hand sides; see the class docstring for the arguments."""
        if tare_speed not in TARE_SPEEDS:
            raise Psr2DofError(f'tare_speed must be one of {", ".join(map(repr, TARE_SPEEDS))}, '
                               f'not {tare_speed!r}')
        self.constants = constants
        self.aero = _aero_dict(aero)
        self.aero_off = bool(aero_off)
        self.tare_speed = tare_speed
        self._fast = _make_rhs(constants, self.aero, self.aero_off, tare_speed, _MATH_LIB, False)
        self._full_vec = _make_rhs(constants, self.aero, self.aero_off, tare_speed, _NUMPY_LIB,
                                   True)

    @classmethod
    def from_config(cls, cfg: RigConfig, aero: AeroConfig | Mapping[str, float] | None = None,
                    aero_off: bool = False, tare_speed: str = 'model') -> Psr2DofModel:
        """Build the model of a configured rig.

        Args:
            cfg: Rig configuration.
            aero: Replacement aerodynamic parameters (an ``AeroConfig``) or overrides of some of
                them (a mapping), e.g. the current estimate inside an identification.
            aero_off: If True, no aerodynamic loads act.
            tare_speed: One of ``TARE_SPEEDS``, see the class.

        Returns:
            The model.
        """
        return cls(Psr2DofConstants.from_config(cfg), _merge_aero(cfg.aero, aero), aero_off,
                   tare_speed)

    def with_aero(self, aero: AeroConfig | Mapping[str, float]) -> Psr2DofModel:
        """Return a copy with some or all aerodynamic parameters replaced."""
        return Psr2DofModel(self.constants, _merge_aero(self.aero, aero), self.aero_off,
                            self.tare_speed)

    # ---- single states (emulator) and arrays of states --------------------------------------

    def derivatives(self, state: ArrayLike, delta_e_delayed: ArrayLike) -> NDArray[np.float64]:
        """State derivative [γ̇, γ̈, θ̇, θ̈].

        Args:
            state: [γ, γ̇, θ, θ̇] (rad, rad/s), shape (4,) or (4, ...) for many states.
            delta_e_delayed: Tailplane angle acting now, η(t - τ), rad (broadcast to the
                states).

        Returns:
            Derivative with the shape of ``state``.
        """
        x = np.asarray(state, dtype=float)
        if x.shape == (4,) and np.ndim(delta_e_delayed) == 0:
            g, gd, th, q = x.tolist()
            gdd, qd = self._fast(g, gd, th, q, float(np.asarray(delta_e_delayed)))
            return np.array([gd, gdd, q, qd])
        out = self._full_vec(x[0], x[1], x[2], x[3], np.asarray(delta_e_delayed, dtype=float))
        return np.stack(np.broadcast_arrays(x[1], out[0], x[3], out[1]))

    def evaluate(self, state: ArrayLike, delta_e_delayed: ArrayLike) -> Psr2DofOutputs:
        """Accelerations, airspeed, α and aerodynamic coefficients and loads at state(s).

        Args:
            state: [γ, γ̇, θ, θ̇] (rad, rad/s), shape (4,) or (4, ...).
            delta_e_delayed: Tailplane angle acting now, rad.

        Returns:
            The outputs, shaped like the states.
        """
        x = np.asarray(state, dtype=float)
        out = self._full_vec(x[0], x[1], x[2], x[3], np.asarray(delta_e_delayed, dtype=float))
        return Psr2DofOutputs(*out)

    def sensitivities(self, state: ArrayLike, delta_e_delayed: ArrayLike,
                      parameters: Sequence[str] = ()) -> Psr2DofSensitivities:
        """Exact first derivatives of the state derivative, by the complex step.

        Every input (the four states, the tailplane angle, each named parameter) gets its own
        imaginary perturbation along a leading axis, and one vectorised evaluation of the same
        right-hand side returns all the derivatives, exact to rounding (no differencing), so
        the identification's forward sensitivities and a symbolic check of the equations see
        precisely the equations of motion that are integrated.

        Args:
            state: [γ, γ̇, θ, θ̇] (rad, rad/s), shape (4,) or (4, m).
            delta_e_delayed: Tailplane angle acting now, rad (broadcast to the states).
            parameters: Names from ``AERO_KEYS`` to differentiate with respect to.

        Returns:
            The sensitivities, shaped like the states along their last axis.

        Raises:
            Psr2DofError: For an unknown parameter name.
        """
        unknown = sorted(set(parameters) - set(AERO_KEYS))
        if unknown:
            raise Psr2DofError(f'unknown aerodynamic parameters: {", ".join(unknown)}')
        x = np.asarray(state, dtype=float)
        single = x.ndim == 1
        x = x.reshape(4, -1)
        eta = np.broadcast_to(np.asarray(delta_e_delayed, dtype=float), x.shape[1:])
        names = tuple(parameters)
        n_dir = 5 + len(names)
        seed = _COMPLEX_STEP * np.eye(n_dir)
        # Row i of every argument carries the imaginary step of input i only.
        g, gd, th, q = (x[i][None, :] + 1j * seed[:, i:i + 1] for i in range(4))
        e = eta[None, :] + 1j * seed[:, 4:5]
        aero: dict[str, Any] = dict(self.aero)
        for j, name in enumerate(names):
            aero[name] = self.aero[name] + 1j * seed[:, 5 + j:6 + j]
        rhs = _make_rhs(self.constants, aero, self.aero_off, self.tare_speed, _COMPLEX_LIB,
                        False)
        gdd, qd = rhs(g, gd, th, q, e)
        gdd = np.broadcast_to(gdd, (n_dir, x.shape[1]))
        qd = np.broadcast_to(qd, (n_dir, x.shape[1]))
        d_gdd = np.imag(gdd) / _COMPLEX_STEP
        d_qd = np.imag(qd) / _COMPLEX_STEP
        m = x.shape[1]
        f = np.stack([x[1], np.real(gdd[0]), x[3], np.real(qd[0])])
        # Rows of ∂f/∂(inputs): the kinematic rows are unit vectors, the dynamic ones computed.
        full = np.zeros((4, n_dir, m))
        full[0, 1] = 1.0
        full[2, 3] = 1.0
        full[1] = d_gdd
        full[3] = d_qd
        out = Psr2DofSensitivities(f=f, a=full[:, :4], b_delta_e=full[:, 4],
                                   b_aero=full[:, 5:], names=names)
        if single:
            return Psr2DofSensitivities(f=out.f[:, 0], a=out.a[..., 0],
                                        b_delta_e=out.b_delta_e[:, 0],
                                        b_aero=out.b_aero[..., 0], names=names)
        return out

    def jacobian(self, state: ArrayLike,
                 delta_e_delayed: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Linearisation ẋ ≈ A δx + B δη about a state, exact (see ``sensitivities``).

        The eigenvalues of A at a trim give the rig's modes (short period, heave).

        Args:
            state: [γ, γ̇, θ, θ̇] (rad, rad/s).
            delta_e_delayed: Tailplane angle, rad.

        Returns:
            A (4 x 4, 1/s or 1/s²) and B (4, per rad).
        """
        sens = self.sensitivities(np.asarray(state, dtype=float).reshape(4),
                                  float(delta_e_delayed))
        return sens.a, sens.b_delta_e

    def step(self, state: Sequence[float] | NDArray[np.float64], delta_e_delayed: float,
             dt: float,
             substeps: int = 1) -> NDArray[np.float64]:
        """Advance one state by dt with RK4, the tailplane angle held over the step.

        Cheap enough for a 1 kHz emulator loop (a few microseconds).

        Args:
            state: [γ, γ̇, θ, θ̇] (rad, rad/s).
            delta_e_delayed: Tailplane angle acting over the step (already delayed), rad.
            dt: Step, s.
            substeps: RK4 steps to split dt into.

        Returns:
            The state at t + dt.
        """
        n = max(int(substeps), 1)
        eta = [float(delta_e_delayed)] * n
        g, gd, th, q, done = _integrate(self._fast, state, eta, eta, eta, float(dt) / n, n)
        if done < n:
            return np.full(4, np.nan)
        return np.array([g[n], gd[n], th[n], q[n]])

    # ---- energy and loads ---------------------------------------------------------------------

    def energy(self, state: ArrayLike) -> Any:
        """Mechanical energy, kinetic plus gravitational potential (the aero-off invariant).

        The potential is zero with every mass at pivot height, as in the paper's Eq. 5.

        Args:
            state: [γ, γ̇, θ, θ̇] (rad, rad/s), shape (4,) or (4, ...).

        Returns:
            Energy, J (float or array).
        """
        c = self.constants
        g, gd, _, q = np.asarray(state, dtype=float)
        kinetic = 0.5 * c.heave_inertia * gd**2 + 0.5 * c.pitch_inertia * q**2
        potential = -c.pendulum_moment * np.cos(g) + c.counterbalance_moment * np.cos(c.phi - g)
        return kinetic + potential

    def tare_moment(self, gamma: ArrayLike, gamma_dot: ArrayLike = 0.0) -> Any:
        """Strut tare heave moment Q_st = r_cp ½ρV² S_st [C_D,st cos γ - C_L,st sin γ].

        V is the airspeed the model's ``tare_speed`` names: the model's own (the paper's
        form), the freestream, or the strut c.p.'s; at rest all three are V_o.

        Args:
            gamma: Heave angle(s), rad.
            gamma_dot: Heave rate(s), rad/s.

        Returns:
            Q_st, N m (positive swings the model aft).
        """
        c = self.constants
        g = np.asarray(gamma, dtype=float)
        gd = np.asarray(gamma_dot, dtype=float)
        if self.tare_speed == 'freestream':
            v2 = np.full_like(g + gd, c.speed**2)
        else:
            radius = c.r if self.tare_speed == 'model' else c.r_cp
            u = c.speed - radius * gd * np.cos(g)
            w = radius * gd * np.sin(g)
            v2 = u * u + w * w
        qbar = 0.5 * c.density * v2
        cl_st = np.polyval(c.lift_poly, g)
        cd_st = np.polyval(c.drag_poly, g)
        return c.r_cp * qbar * c.strut_area * (cd_st * np.cos(g) - cl_st * np.sin(g))

    # ---- trim -------------------------------------------------------------------------------

    def trim(self, delta_e: float, gamma_bounds: tuple[float, float] = (-1.5, 1.5)) -> TrimResult:
        """Static equilibrium at a fixed tailplane angle (no transport delay matters at rest).

        At rest γ_fp = 0, V = V_o and the rate terms vanish, so C_m = 0 fixes α = θ in closed
        form and the heave balance ``Q_mod(γ) + Q_st(γ) = (gravity moment)(γ)`` is a scalar
        root-find. Of the roots in ``gamma_bounds``, the statically stable one (restoring
        stiffness > 0) nearest γ = 0 is returned.

        Args:
            delta_e: Tailplane angle, rad.
            gamma_bounds: Heave-angle search interval, rad.

        Returns:
            The trim; ``success`` is False if pitch cannot trim or no stable heave root exists.
        """
        from scipy.optimize import brentq

        c = self.constants
        a = self.aero
        nan = math.nan
        de = float(delta_e) - a['delta_e_ref']
        if self.aero_off or c.speed <= 0.0:
            # Pitch is neutral without aerodynamics; report the wind-off heave equilibrium.
            g0 = wind_off_heave_angle(c)
            return self._trim_result(g0, 0.0, delta_e, True,
                                     'aerodynamics off: wind-off heave equilibrium, theta 0')
        if a['Cma'] == 0.0:
            return TrimResult(nan, nan, nan, nan, nan, nan, float(delta_e), nan, nan, nan, False,
                              'Cma = 0: pitch has no static stiffness, cannot trim')
        alpha = a['alpha_ref'] - (a['Cm0'] + a['Cme'] * de) / a['Cma']
        cl = a['CL0'] + a['CLa'] * (alpha - a['alpha_ref']) + a['CLe'] * de
        cd = a['CD0'] + a['k'] * cl * cl
        k_mod = c.r * 0.5 * c.density * c.speed**2 * c.wing_area
        a_net = c.pendulum_moment - c.counterbalance_moment * math.cos(c.phi)
        b_sphi = c.counterbalance_moment * math.sin(c.phi)

        def balance(g: Any) -> Any:
            q_mod = k_mod * (cd * np.cos(g) - cl * np.sin(g))
            return q_mod + self.tare_moment(g) - (a_net * np.sin(g) + b_sphi * np.cos(g))

        grid = np.linspace(gamma_bounds[0], gamma_bounds[1], 601)
        f = balance(grid)
        roots = []
        for i in np.flatnonzero(np.sign(f[:-1]) * np.sign(f[1:]) <= 0.0):
            lo, hi = grid[i], grid[i + 1]
            root = lo if f[i] == 0.0 else (hi if f[i + 1] == 0.0 else
                                           brentq(balance, lo, hi, xtol=1e-14, rtol=1e-14))
            # A stable equilibrium has the net moment decreasing through zero.
            if f[i] > f[i + 1] or (f[i] == f[i + 1] == 0.0):
                roots.append(float(root))
        if not roots:
            return TrimResult(nan, alpha, alpha, cl, cd, 0.0, float(delta_e), nan, nan, nan,
                              False, 'no statically stable heave equilibrium in gamma_bounds')
        g_trim = min(roots, key=abs)
        return self._trim_result(g_trim, alpha, delta_e, True, 'trimmed')

    def _trim_result(self, gamma: float, theta: float, delta_e: float, success: bool,
                     message: str) -> TrimResult:
        state = np.array([gamma, 0.0, theta, 0.0])
        out = self.evaluate(state, delta_e)
        eps = 1e-6
        # Stiffness from the exact accelerations, so it includes every term of the model.
        gdd_p = self._fast(gamma + eps, 0.0, theta, 0.0, delta_e)[0]
        gdd_m = self._fast(gamma - eps, 0.0, theta, 0.0, delta_e)[0]
        stiffness = -(gdd_p - gdd_m) / (2 * eps) * self.constants.heave_inertia
        return TrimResult(
            gamma=float(gamma), theta=float(theta), alpha=float(out.alpha), cl=float(out.cl),
            cd=float(out.cd), cm=float(out.cm), delta_e=float(delta_e),
            residual_gamma_ddot=float(out.gamma_ddot), residual_q_dot=float(out.q_dot),
            heave_stiffness=float(stiffness), success=success and stiffness > 0.0,
            message=message if stiffness > 0.0 else f'{message}; heave statically unstable')

    # ---- simulation -------------------------------------------------------------------------

    def simulate(self, t: ArrayLike, delta_e_measured: ArrayLike,
                 x0: ArrayLike | None = None, delay: float | None = None,
                 aero: AeroConfig | Mapping[str, float] | None = None, *,
                 substeps: int = 1, stride: int = 1) -> SimResult:
        """Simulate a record driven by a measured tailplane history.

        The tailplane angle acting on the aerodynamics is η(t - delay), each measured sample
        held until the next (zero-order hold, as the rig's DAC and servo input hold the
        command) and the first (last) one before (after) the record. RK4 runs with the fixed
        step ``h = dt * stride / substeps`` where dt is the sample period; every step sees the
        exact mean of the held tailplane angle over it (see ``_stage_inputs``), which keeps
        the result smooth in the delay even when the delayed edges fall between RK4 nodes.
        With ``stride`` > 1 the samples between RK4 nodes are filled by cubic Hermite
        interpolation from the node states and derivatives (error of the same order as
        RK4's), which cuts the cost by ``stride``: the dynamics here are below 5 Hz, so
        ``stride=5`` at 1 kHz changes the result by far less than sensor noise (see the
        tests) and is the recommended setting inside an identification loop.

        Args:
            t: Sample times, uniformly spaced, s.
            delta_e_measured: Measured tailplane angle at ``t``, rad.
            x0: Initial state [γ, γ̇, θ, θ̇]; the trim at the first tailplane value if None.
            delay: Transport delay, s; the configured servo delay if None.
            aero: Aerodynamic parameters or overrides for this run only.
            substeps: RK4 steps per sample period (>= 1).
            stride: Sample periods per RK4 step (>= 1).

        Returns:
            The simulated record. A diverging run returns ``success=False`` and NaN from the
            divergence on instead of raising.

        Raises:
            Psr2DofError: If the time grid or the input is unusable.
        """
        model = self if aero is None else self.with_aero(aero)
        tt = np.asarray(t, dtype=float)
        de_meas = np.asarray(delta_e_measured, dtype=float)
        n = tt.size
        if tt.ndim != 1 or n < 2:
            raise Psr2DofError('t must be a 1-D array of at least two sample times')
        if de_meas.shape != tt.shape:
            raise Psr2DofError(f'delta_e_measured has shape {de_meas.shape}, t has {tt.shape}')
        if not (np.all(np.isfinite(tt)) and np.all(np.isfinite(de_meas))):
            raise Psr2DofError('t and delta_e_measured must be finite')
        dt = float(tt[-1] - tt[0]) / (n - 1)
        if dt <= 0.0 or np.max(np.abs(np.diff(tt) - dt)) > 0.01 * dt:
            raise Psr2DofError('t must be increasing and uniformly spaced (within 1 %)')
        substeps = int(substeps)
        stride = int(stride)
        if substeps < 1 or stride < 1:
            raise Psr2DofError('substeps and stride must be >= 1')
        tau = model.constants.delay if delay is None else float(delay)
        if not (math.isfinite(tau) and tau >= 0.0):
            raise Psr2DofError(f'delay must be finite and >= 0 s, not {tau}')
        note = ''
        if x0 is None:
            trim = model.trim(float(de_meas[0]))
            x_init = trim.state if trim.success else np.zeros(4)
            note = '' if trim.success else f' (no trim to start from: {trim.message}; x0 = 0)'
        else:
            x_init = np.asarray(x0, dtype=float).reshape(4)

        # RK4 nodes: enough steps to cover the record (the last may run past its end).
        n_steps = -(-(n - 1) * substeps // stride)
        h = dt * stride / substeps
        stages = _stage_inputs(tt, de_meas, tau, h, n_steps)
        g, gd, th, q, done = _integrate(model._fast, x_init, stages.start.tolist(),
                                        stages.mid.tolist(), stages.end.tolist(), h, n_steps)
        nodes = np.array([g, gd, th, q])

        # A diverged run carries inf/NaN into the reconstruction; it is reported, not warned.
        with np.errstate(invalid='ignore', over='ignore', divide='ignore'):
            # Samples from nodes: sample k sits at node position k * substeps / stride.
            num = np.arange(n) * substeps
            j = num // stride
            if stride == 1:
                states = nodes[:, j]
            else:
                # Each step's ends see the input on their own side of an edge at the node.
                left = model._full_vec(nodes[0, :-1], nodes[1, :-1], nodes[2, :-1],
                                       nodes[3, :-1], stages.held_start)
                right = model._full_vec(nodes[0, 1:], nodes[1, 1:], nodes[2, 1:], nodes[3, 1:],
                                        stages.held_end)
                d_left = np.array([nodes[1, :-1], left[0], nodes[3, :-1], left[1]])
                d_right = np.array([nodes[1, 1:], right[0], nodes[3, 1:], right[1]])
                j = np.minimum(j, n_steps - 1)
                s = (num - j * stride) / stride
                states = _hermite(nodes[:, j], nodes[:, j + 1], d_left[:, j], d_right[:, j],
                                  s, h)
            eta_samples = held_input(tt, de_meas, tt - tau)
            out = model._full_vec(states[0], states[1], states[2], states[3], eta_samples)
            gdd, qd, alpha, v, cl, cd, cm, q_mod, q_st, _ = out
            q_total = q_mod + q_st
            r_gamma = q_mod / model.constants.r
        finite = bool(np.all(np.isfinite(states)))
        success = done == n_steps and finite
        if success:
            message = 'ok' + note
        else:
            bad = np.flatnonzero(~np.all(np.isfinite(states), axis=0))
            t_bad = tt[bad[0]] if bad.size else tt[0] + done * h
            message = f'diverged near t = {t_bad:.3f} s' + note
        return SimResult(
            t=tt, delta_e=eta_samples, gamma=states[0], gamma_dot=states[1], theta=states[2],
            q=states[3], gamma_ddot=gdd, q_dot=qd, alpha=alpha, V=v, cl=cl, cd=cd, cm=cm,
            q_gamma=q_total, q_gamma_strut=q_st, r_gamma=r_gamma,
            delay=tau, step=h, success=success, message=message)


# --------------------------------------------------------------------------------------------
# Module-level helpers
# --------------------------------------------------------------------------------------------


def gimbal_angle(theta: ArrayLike, gamma: ArrayLike) -> Any:
    """Model-gimbal reading ε = θ - γ for inertial pitch θ and heave γ, rad."""
    return np.asarray(theta) - np.asarray(gamma)


def wind_off_heave_angle(cfg: RigConfig | Psr2DofConstants) -> float:
    """Wind-off static heave angle γ_e, rad.

    The potential ``-A cos γ + B cos(φ - γ)`` equals ``-R cos(γ - γ_e)`` with
    ``R cos γ_e = A - B cos φ`` and ``R sin γ_e = -B sin φ``, so the counterbalance only tilts
    and rescales an exact pendulum.

    Args:
        cfg: Rig configuration or constants.

    Returns:
        γ_e, rad (negative: an aft counterbalance swings the model forward wind-off).
    """
    c = cfg if isinstance(cfg, Psr2DofConstants) else Psr2DofConstants.from_config(cfg)
    a, b = c.pendulum_moment, c.counterbalance_moment
    return math.atan2(-b * math.sin(c.phi), a - b * math.cos(c.phi))


def heave_frequency_small(cfg: RigConfig | Psr2DofConstants) -> float:
    """Analytic small-oscillation heave frequency with aerodynamics off, rad/s.

    From the potential in ``wind_off_heave_angle``: ``ω² = R / I_γ`` with
    ``R = sqrt((A - B cos φ)² + (B sin φ)²)``, about the wind-off equilibrium γ_e. The pitch
    degree of freedom is decoupled and does not change it.

    Args:
        cfg: Rig configuration or constants.

    Returns:
        ω, rad/s (divide by 2π for Hz).

    Raises:
        Psr2DofError: If the rig has no gravity stiffness (perfectly balanced) or no inertia.
    """
    c = cfg if isinstance(cfg, Psr2DofConstants) else Psr2DofConstants.from_config(cfg)
    a, b = c.pendulum_moment, c.counterbalance_moment
    stiffness = math.hypot(a - b * math.cos(c.phi), b * math.sin(c.phi))
    if stiffness <= 0.0 or c.heave_inertia <= 0.0:
        raise Psr2DofError('the pendulum has no gravity stiffness or no inertia')
    return math.sqrt(stiffness / c.heave_inertia)


def fit_strut_tare(gamma: ArrayLike, lift: ArrayLike, drag: ArrayLike,
                   dynamic_pressure: ArrayLike, area: float) -> TareFit:
    """Fit the strut tare polynomials C_L,st(γ) (cubic) and C_D,st(γ) (quadratic).

    Linear least squares on the coefficients ``C = F / (q̄ S_st)``, as in the paper's tare
    evaluation (static strut at heave angles from -40 to 40 deg).

    Args:
        gamma: Strut heave angles, rad.
        lift: Strut lift, N, positive towards the tunnel floor in the rig frame (the inverted
            model's lift direction); a balance mounted under the floor measures the mirror
            image, so flip its sign before calling.
        drag: Strut drag, N, positive downstream.
        dynamic_pressure: Freestream dynamic pressure, Pa (scalar or one per point).
        area: Strut reference (frontal) area, m².

    Returns:
        The fit.

    Raises:
        Psr2DofError: If the inputs are inconsistent or too few (at least 4 distinct angles).
    """
    g = np.asarray(gamma, dtype=float).ravel()
    lift_n = np.asarray(lift, dtype=float).ravel()
    drag_n = np.asarray(drag, dtype=float).ravel()
    if not (g.size == lift_n.size == drag_n.size):
        raise Psr2DofError('gamma, lift and drag must have the same length')
    qbar = np.broadcast_to(np.asarray(dynamic_pressure, dtype=float), g.shape)
    if np.unique(g).size < 4:
        raise Psr2DofError('need at least 4 distinct heave angles for a cubic lift fit')
    if area <= 0.0 or np.any(qbar <= 0.0):
        raise Psr2DofError('area and dynamic pressure must be positive')
    if not all(np.all(np.isfinite(v)) for v in (g, lift_n, drag_n, qbar)):
        raise Psr2DofError('tare data must be finite')
    cl = lift_n / (qbar * area)
    cd = drag_n / (qbar * area)
    lift_poly, lift_ss = _lstsq_poly(g, cl, 3)
    drag_poly, drag_ss = _lstsq_poly(g, cd, 2)
    return TareFit(
        lift_poly=(lift_poly[0], lift_poly[1], lift_poly[2], lift_poly[3]),
        drag_poly=(drag_poly[0], drag_poly[1], drag_poly[2]),
        lift_residual_ss=lift_ss, drag_residual_ss=drag_ss,
        lift_rms=math.sqrt(lift_ss / g.size), drag_rms=math.sqrt(drag_ss / g.size),
        n_points=int(g.size))


def _lstsq_poly(x: NDArray[np.float64], y: NDArray[np.float64],
                degree: int) -> tuple[list[float], float]:
    """Least-squares polynomial, highest power first, and its residual sum of squares."""
    vander = np.vander(x, degree + 1)
    coef, *_ = np.linalg.lstsq(vander, y, rcond=None)
    resid = y - vander @ coef
    return [float(v) for v in coef], float(resid @ resid)


class _StageInputs(NamedTuple):
    """Per-step RK4 stage values of a held, delayed input (each of length n_steps).

    ``start``, ``mid`` and ``end`` feed RK4's first, two middle and last stages;
    ``held_start`` and ``held_end`` are the inputs actually in force just after each step's
    start and just before its end, for the Hermite fill between nodes.
    """

    start: NDArray[np.float64]
    mid: NDArray[np.float64]
    end: NDArray[np.float64]
    held_start: NDArray[np.float64]
    held_end: NDArray[np.float64]


def held_input(t: NDArray[np.float64], u: NDArray[np.float64], x: ArrayLike,
               side: str = 'right') -> NDArray[np.float64]:
    """Zero-order hold of samples u(t) at times x: each sample holds until the next.

    Before the first sample the first value holds, after the last the last. Times within
    1e-9 sample periods of a sample count as on it, so that a delay of a whole number of
    periods (``t - tau``, with its rounding) lands on the samples.

    Args:
        t: Sample times, increasing, s.
        u: Sample values.
        x: Times to evaluate at, s.
        side: ``'right'``: the value from x on (a sample at x is in force); ``'left'``: the
            value just before x.

    Returns:
        The held values.
    """
    xx = np.asarray(x, dtype=float)
    tol = 1e-9 * (float(t[-1] - t[0]) / max(t.size - 1, 1))
    if side == 'right':
        k = np.searchsorted(t, xx + tol, side='right') - 1
    else:
        k = np.searchsorted(t, xx - tol, side='left') - 1
    return u[np.clip(k, 0, t.size - 1)]


def _stage_inputs(t: NDArray[np.float64], u: NDArray[np.float64], tau: float, h: float,
                  n_steps: int) -> _StageInputs:
    """RK4 stage values of the delayed input u(t - tau), held between samples.

    Every stage of a step sees the step's exact mean of the held input. A step with a
    constant input (stride 1 at a delay of whole sample periods: the rig's own timing) is then
    integrated exactly as the rig holds it; a step that an edge of the input crosses (a stride
    > 1, or a delay between sample periods) keeps its input impulse exactly and spreads it
    over the step, which moves the response by at most ~h²/8 times the edge's effect on the
    acceleration and varies continuously as the edge moves through the step, so results are
    smooth in the delay, as a delay search needs. The stage values never leave the range of
    the input (an excursion would be seen through the aerodynamics' nonlinearity in η, e.g.
    k C_L², and bias the derivatives). The mean is summed piece by piece, never as a
    difference of running integrals, so a constant input comes back to rounding.
    """
    t_nodes = t[0] + h * np.arange(n_steps + 1) - tau
    a, b = t_nodes[:-1], t_nodes[1:]
    inside = t[(t > t_nodes[0]) & (t < t_nodes[-1])]
    cuts = np.sort(np.concatenate([t_nodes, inside]))
    s0, s1 = cuts[:-1], cuts[1:]
    centre = 0.5 * (s0 + s1)
    step = np.clip(np.searchsorted(t_nodes, centre, side='right') - 1, 0, n_steps - 1)
    mean = np.bincount(step, held_input(t, u, centre) * (s1 - s0), n_steps) / h
    end = held_input(t, u, b, side='left')
    start = held_input(t, u, a)
    # Where the input is constant over the step, the mean is that value exactly.
    mean = np.where(start == end, np.where(_constant_over(t, a, b), start, mean), mean)
    return _StageInputs(start=mean, mid=mean, end=mean, held_start=start, held_end=end)


def _constant_over(t: NDArray[np.float64], a: NDArray[np.float64],
                   b: NDArray[np.float64]) -> NDArray[np.bool_]:
    """Whether no sample instant lies strictly inside each interval (a, b)."""
    tol = 1e-9 * (float(t[-1] - t[0]) / max(t.size - 1, 1))
    empty: NDArray[np.bool_] = (np.searchsorted(t, b - tol, side='left')
                                == np.searchsorted(t, a + tol, side='right'))
    return empty


def _hermite(y0: NDArray[np.float64], y1: NDArray[np.float64], d0: NDArray[np.float64],
             d1: NDArray[np.float64], s: NDArray[np.float64], h: float) -> NDArray[np.float64]:
    """Cubic Hermite interpolation at fractions s of steps of length h."""
    s2 = s * s
    s3 = s2 * s
    return ((2 * s3 - 3 * s2 + 1) * y0 + (s3 - 2 * s2 + s) * h * d0
            + (-2 * s3 + 3 * s2) * y1 + (s3 - s2) * h * d1)


@overload
def _poly(values: Sequence[float], size: Literal[3], name: str) -> tuple[float, float, float]: ...


@overload
def _poly(values: Sequence[float], size: Literal[4],
          name: str) -> tuple[float, float, float, float]: ...


def _poly(values: Sequence[float], size: int, name: str) -> tuple[float, ...]:
    """Validate a polynomial coefficient tuple from the configuration."""
    out = tuple(float(v) for v in values)
    if len(out) != size:
        raise Psr2DofError(f'strut {name} needs {size} coefficients, got {len(out)}')
    return out


def _aero_dict(aero: Any) -> dict[str, float]:
    """Aerodynamic parameters as a complete dict, from an AeroConfig-like object or mapping."""
    if isinstance(aero, Mapping):
        values = dict(aero)
    elif hasattr(aero, 'as_dict'):
        values = dict(aero.as_dict())
    else:
        values = {n: getattr(aero, n) for n in AERO_KEYS if hasattr(aero, n)}
    missing = [n for n in AERO_KEYS if n not in values]
    if missing:
        raise Psr2DofError(f'aerodynamic parameters missing: {", ".join(missing)}')
    return {n: float(values[n]) for n in AERO_KEYS}


def _merge_aero(base: Any, override: Any) -> dict[str, float]:
    """Base parameters with an override applied (a full AeroConfig, or a partial mapping)."""
    merged = _aero_dict(base)
    if override is None:
        return merged
    if isinstance(override, Mapping):
        unknown = sorted(set(override) - set(AERO_KEYS))
        if unknown:
            raise Psr2DofError(f'unknown aerodynamic parameters: {", ".join(unknown)}')
        merged.update({n: float(v) for n, v in override.items()})
        return merged
    return _aero_dict(override)


__all__ = [
    'AERO_KEYS', 'TARE_SPEEDS', 'Psr2DofError', 'Psr2DofModel', 'Psr2DofOutputs',
    'Psr2DofSensitivities', 'Psr2DofConstants', 'SimResult', 'TareFit', 'TrimResult',
    'fit_strut_tare', 'gimbal_angle', 'heave_frequency_small', 'held_input',
    'wind_off_heave_angle',
]
