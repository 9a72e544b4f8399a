"""The output-error problem at one transport delay (:class:`Problem`): the weighted residuals
of the simulated θ and γ against the record, and their forward-sensitivity Jacobian.

What makes one fit fast (one 20 s, 1 kHz record in seconds rather than minutes):

* The Jacobian is not finite-differenced through the simulation. The forward sensitivity
  equations ``Ṡ = A(t) S + B(t)`` (A = ∂f/∂x, B = ∂f/∂p along the trajectory) are linear, so
  A and B are evaluated vectorised (exactly, by the complex step of
  ``Psr2DofModel.sensitivities``) at every RK4 stage of the nominal run, each
  step's affine RK4 map ``S ← Φ S + Γ`` is formed for all steps at once, and only the
  4 x n_p recursion runs in Python. One Jacobian costs about two simulations instead of
  n_p + 1.
* The simulation runs RK4 at ``stride`` sample periods (the dynamics are below 1 Hz; the
  samples in between are Hermite-filled by ``Psr2DofModel.simulate``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from psr_ros.core.derivatives.psr2dof import (
    Psr2DofModel,
    SimResult,
)
from psr_ros.core.derivatives.psr2dof import (
    _stage_inputs as _rk4_stage_inputs,  # simulate's exact inputs
)
from psr_ros.core.derivatives.records import RigRecord
from psr_ros.core.derivatives.results import IdentificationOptions
from psr_ros.errors import AnalysisError

if TYPE_CHECKING:
    from numpy.typing import NDArray

# Parameters that move the static trim (the rate and speed terms vanish at rest).
_TRIM_PARAMETERS = frozenset({'CL0', 'CLa', 'CLe', 'Cm0', 'Cma', 'Cme', 'CD0', 'k'})


class Problem:
    """Residuals and forward-sensitivity Jacobian of the fit at one delay and resolution."""

    def __init__(self, base: Psr2DofModel, record: RigRecord, free: Sequence[str],
                 fixed: Mapping[str, float], delay: float, stride: int, decimate: int,
                 options: IdentificationOptions) -> None:
        self.base = base
        self.record = record
        self.free = tuple(free)
        self.fixed = dict(fixed)
        self.delay = float(delay)
        self.stride = int(stride)
        self.t = record.t
        self.de = record.delta_e
        n = record.n
        self.h = record.dt * self.stride
        self.n_steps = (n - 1) // self.stride
        if self.n_steps * self.stride != n - 1:
            raise AnalysisError('internal: record length is not a multiple of the stride')
        self.stages = _rk4_stage_inputs(self.t, self.de, self.delay, self.h, self.n_steps)
        self.idx = np.arange(0, n, int(decimate))
        self.weights = (1.0 / options.noise[0], 1.0 / options.noise[1])
        self.y_theta = record.theta[self.idx]
        self.y_gamma = record.gamma[self.idx]
        self.initial = options.initial
        # Where each residual sample sits between RK4 nodes (for the sensitivity Hermite fill).
        self.node = np.minimum(self.idx // self.stride, self.n_steps - 1)
        self.frac = (self.idx - self.node * self.stride) / self.stride
        self._cache_key: bytes | None = None
        self._cache: tuple[Psr2DofModel, SimResult | None, NDArray[np.float64]] | None = None
        self.nfev = 0
        self.njev = 0

    def aero(self, x: NDArray[np.float64]) -> dict[str, float]:
        values = dict(self.fixed)
        values.update({n: float(v) for n, v in zip(self.free, x)})
        return values

    def x0_state(self, model: Psr2DofModel) -> NDArray[np.float64]:
        if self.initial == 'measured':
            r = self.record
            q0 = 0.0 if r.q is None else float(r.q[0])
            gd0 = 0.0 if r.gamma_dot is None else float(r.gamma_dot[0])
            return np.array([r.gamma[0], gd0, r.theta[0], q0])
        trim = model.trim(float(self.de[0]))
        if not trim.success:
            # Outside the optimiser's good region: a NaN start makes least_squares back off.
            return np.full(4, np.nan)
        return trim.state

    def run(self, x: NDArray[np.float64]
            ) -> tuple[Psr2DofModel, SimResult | None, NDArray[np.float64]]:
        """Model, simulation (None if the start cannot trim) and start state at x (cached)."""
        key = np.asarray(x, dtype=float).tobytes()
        if key == self._cache_key and self._cache is not None:
            return self._cache
        model = self.base.with_aero(self.aero(x))
        x0 = self.x0_state(model)
        sim = None
        if np.all(np.isfinite(x0)):
            sim = model.simulate(self.t, self.de, x0=x0, delay=self.delay, stride=self.stride)
        self._cache_key, self._cache = key, (model, sim, x0)
        return model, sim, x0

    def residuals(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        self.nfev += 1
        _, sim, _ = self.run(x)
        if sim is None or not sim.success:
            return np.full(2 * self.idx.size, np.nan)
        wt, wg = self.weights
        return np.concatenate([wt * (sim.theta[self.idx] - self.y_theta),
                               wg * (sim.gamma[self.idx] - self.y_gamma)])

    def jacobian(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """Forward-sensitivity Jacobian of the residuals, (2 n_idx, n_free)."""
        self.njev += 1
        model, sim, x0 = self.run(x)
        p = len(self.free)
        if sim is None or not sim.success:
            return np.zeros((2 * self.idx.size, p))
        s = self.stride
        h = self.h
        k = self.n_steps
        nodes = np.vstack([sim.gamma[::s], sim.gamma_dot[::s], sim.theta[::s], sim.q[::s]])
        st = self.stages
        # The midpoint states by Hermite from the node derivatives, each end of a step with the
        # input on its own side of an edge at the node.
        d_left = model.derivatives(nodes[:, :-1], st.held_start)
        d_right = model.derivatives(nodes[:, 1:], st.held_end)
        mid = _hermite(nodes[:, :-1], nodes[:, 1:], d_left, d_right, 0.5, h)
        # A = ∂f/∂x and B = ∂f/∂p exactly (complex step) at every RK4 stage (each step's
        # start, midpoint and end) with the step's input, in one vectorised evaluation. A
        # step's end and the next one's start share a state but not their input where the
        # held input changes (∂f/∂CLe, for one, jumps with an edge).
        pts = np.concatenate([nodes[:, :-1], mid, nodes[:, 1:]], axis=1)
        eta_pts = np.concatenate([st.start, st.mid, st.end])
        dyn = model.sensitivities(pts, eta_pts, self.free)
        a = np.moveaxis(dyn.a, -1, 0)
        b = np.moveaxis(dyn.b_aero, -1, 0)
        values = self.aero(x)
        # Initial-state sensitivity: the start is the trim, which moves with some parameters.
        s0 = np.zeros((4, p))
        if self.initial == 'trim':
            for j, name in enumerate(self.free):
                if name not in _TRIM_PARAMETERS:
                    continue
                eps = 1e-7 * max(1.0, abs(values[name]))
                bumped_model = model.with_aero({name: values[name] + eps})
                s0[:, j] = (self.x0_state(bumped_model) - x0) / eps
        a0, am, a1 = a[:k], a[k:2 * k], a[2 * k:]
        b0, bm, b1 = b[:k], b[k:2 * k], b[2 * k:]
        phi = _rk4_affine(a0, am, a1, np.broadcast_to(np.eye(4), (k, 4, 4)), None, None, None, h)
        gam = _rk4_affine(a0, am, a1, np.zeros((k, 4, p)), b0, bm, b1, h)
        sens = np.empty((k + 1, 4, p))
        sens[0] = s0
        cur = s0
        # The only sequential part: k small (4 x 4)(4 x p) products.
        for i in range(k):
            cur = phi[i] @ cur + gam[i]
            sens[i + 1] = cur
        # Samples between nodes: Hermite with dS_γ/dt = S_γ̇ and dS_θ/dt = S_q.
        j0 = self.node
        fr = self.frac[:, None]
        s_gamma = _hermite(sens[j0, 0], sens[j0 + 1, 0], sens[j0, 1], sens[j0 + 1, 1], fr, h)
        s_theta = _hermite(sens[j0, 2], sens[j0 + 1, 2], sens[j0, 3], sens[j0 + 1, 3], fr, h)
        wt, wg = self.weights
        return np.vstack([wt * s_theta, wg * s_gamma])


def _hermite(y0: Any, y1: Any, d0: Any, d1: Any, s: Any, h: float) -> Any:
    """Cubic Hermite interpolation at fraction(s) s of a step h."""
    s2 = s * s
    s3 = s2 * s
    return ((2 * s3 - 3 * s2 + 1) * y0 + (s3 - 2 * s2 + s) * h * d0
            + (-2 * s3 + 3 * s2) * y1 + (s3 - s2) * h * d1)


def _rk4_affine(a0: NDArray[np.float64], am: NDArray[np.float64], a1: NDArray[np.float64],
                s: NDArray[np.float64], b0: NDArray[np.float64] | None,
                bm: NDArray[np.float64] | None, b1: NDArray[np.float64] | None,
                h: float) -> NDArray[np.float64]:
    """One RK4 step of Ṡ = A S + B for every step at once (stacks of matrices).

    With S = I and B = 0 this is the step's transition matrix Φ; with S = 0 it is the forced
    part Γ, so that S_{k+1} = Φ_k S_k + Γ_k.
    """
    h2 = 0.5 * h

    def plus(m: NDArray[np.float64], bb: NDArray[np.float64] | None) -> NDArray[np.float64]:
        return m if bb is None else m + bb

    k1 = plus(a0 @ s, b0)
    k2 = plus(am @ (s + h2 * k1), bm)
    k3 = plus(am @ (s + h2 * k2), bm)
    k4 = plus(a1 @ (s + h * k3), b1)
    return s + (h / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)
