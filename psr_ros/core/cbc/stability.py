"""Open-loop stability from closed-loop records, with the known controller removed.

Equilibria. Under feedback the rig is stable whatever the open loop; its open-loop dynamics
follow from the record because the deflection the flow saw is measured: a multi-step linear
regression ``x_{k+m} = Φ_m x_k + Σ_j Γ_j δe_{k+j−d} + c`` of the sampled state ``x = (θ, q)`` on
its past and on the measured deflection (delayed by the servo's transport delay d) identifies
the open-loop map; ``log eig(Φ_m) / (m Δt)`` are the open-loop eigenvalues. The feedback only
shapes the excitation (the small reference steps), it does not enter the model, so nothing of
the controller has to be subtracted. A horizon m of a fifth of the pitch period keeps the
regression's errors-in-variables bias (sensor noise on the regressors) small against the
eigenvalues' real part (Sieber & Krauskopf, "Control based bifurcation analysis for
experiments", use the same separation of controller and plant).

Cycles. By the energy balance of a pitch oscillator over one period, ``⟨D θ̇²⟩ = ⟨b δe θ̇⟩``:
the power the feedback injects, normalised by ``⟨θ̇²⟩`` and the effectiveness b, is the
plant's own amplitude damping at the cycle's amplitude. It vanishes on the open-loop cycle; a
cycle is stable iff that damping grows with the amplitude there (energy is lost above it and
gained below), which the continuation reads off its Jacobian.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from numpy.typing import NDArray

__all__ = ['OpenLoopEstimate', 'open_loop_eigenvalues', 'power_damping']


@dataclass(frozen=True)
class OpenLoopEstimate:
    """Open-loop eigenvalues of an equilibrium.

    Attributes:
        eigenvalues: The identified pair (or two reals), 1/s, sorted by real part, largest first.
        stderr_real: Standard error of the largest real part, 1/s (from the regression).
    """

    eigenvalues: tuple[complex, ...]
    stderr_real: float

    @property
    def growth(self) -> float:
        """Largest real part, 1/s (> 0: unstable)."""
        return float(self.eigenvalues[0].real)

    @property
    def frequency(self) -> float:
        """|Im| of the leading pair, rad/s (0 for real eigenvalues)."""
        return float(abs(self.eigenvalues[0].imag))


def _regress(theta: NDArray[np.float64], q: NDArray[np.float64], u: NDArray[np.float64],
             m: int) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    n = theta.size - m
    cols = [theta[:n], q[:n]] + [u[j:j + n] for j in range(m)] + [np.ones(n)]
    x = np.column_stack(cols)
    y = np.column_stack([theta[m:m + n], q[m:m + n]])
    coef = np.linalg.lstsq(x, y, rcond=None)[0].astype(np.float64, copy=False)
    resid = y - x @ coef
    return coef, resid, x


def open_loop_eigenvalues(theta: NDArray[np.float64], q: NDArray[np.float64],
                          delta_e: NDArray[np.float64], dt: float, delay: float,
                          horizon: float) -> OpenLoopEstimate:
    """Identify the open-loop eigenvalues of a record about an equilibrium.

    Args:
        theta: Measured pitch, rad.
        q: Measured pitch rate, rad/s.
        delta_e: Measured deflection, rad.
        dt: Sample period, s.
        delay: Servo transport delay, s (the flow sees the measured deflection this late).
        horizon: Regression horizon, s (about a fifth of the pitch period).

    Returns:
        The estimate (its error from the spread over horizons m/2, m, 2m).
    """
    d = max(0, round(delay / dt))
    m = max(2, round(horizon / dt))
    th = np.asarray(theta, float)[d:]
    qq = np.asarray(q, float)[d:]
    u = np.asarray(delta_e, float)[:th.size]
    th = th - th.mean()
    qq = qq - qq.mean()
    u = u - u.mean()
    eig = _eigs(th, qq, u, m, dt)
    # Scatter of the estimate over quarters of the record: its standard error.
    # Scatter over the horizon: the estimate should not depend on it; its spread is the error.
    parts = [_eigs(th, qq, u, mm, dt)[0].real for mm in (max(2, m // 2), m, 2 * m)
             if th.size > 3 * mm]
    se = float(np.std(parts, ddof=1)) if len(parts) > 1 else math.inf
    return OpenLoopEstimate(tuple(eig), se)


def _eigs(th: NDArray[np.float64], qq: NDArray[np.float64], u: NDArray[np.float64], m: int,
          dt: float) -> list[complex]:
    coef, _, _ = _regress(th, qq, u, m)
    phi = coef[:2, :].T
    mu = np.linalg.eigvals(phi).astype(complex)
    lam = [complex(np.log(z) / (m * dt)) if z != 0 else complex(-math.inf) for z in mu]
    return sorted(lam, key=lambda z: -z.real)


def power_damping(phase: NDArray[np.float64], q: NDArray[np.float64],
                  delta_e: NDArray[np.float64], effectiveness: float, delay_samples: int,
                  ) -> float:
    """The plant's amplitude damping on a controlled cycle: ``b ⟨δe θ̇⟩ / ⟨θ̇²⟩``, 1/s.

    Args:
        phase: Reference phase, rad (the average is taken over its whole periods).
        q: Measured pitch rate, rad/s.
        delta_e: Measured deflection, rad.
        effectiveness: b of the loop model, 1/s² per rad.
        delay_samples: Servo delay in samples (the flow sees δe this late).

    Returns:
        D at the controlled amplitude (0 on an open-loop cycle), 1/s.
    """
    d = delay_samples
    qq = np.asarray(q, float)[d:]
    u = np.asarray(delta_e, float)[:qq.size]
    ph = np.asarray(phase, float)[d:]
    n = int(math.floor((ph[-1] - ph[0]) / (2 * math.pi) + 1e-9))
    keep = ph < ph[0] + n * 2 * math.pi
    qq, u = qq[keep], u[keep]
    u = u - u.mean()
    return float(effectiveness * np.mean(u * qq) / np.mean(qq * qq))
