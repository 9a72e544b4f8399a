"""Benchmark: one 20 s, 1 kHz 2-DOF rig simulation, fixed-step RK4 vs scipy solve_ivp.

Not a test. Simulates the paper's excitation (a +10 deg, 0.2 s tailplane impulse from trim)
with ``Psr2DofModel.simulate`` at stride 1 (RK4 at the sample period) and stride 5 (RK4 at
5 ms, Hermite-filled samples, the setting meant for identification), and the same problem the
straightforward way: ``scipy.integrate.solve_ivp`` (RK45) on ``Psr2DofModel.derivatives`` with
the delayed tailplane interpolated inside the right-hand side, both with ``max_step`` = one
sample (so it sees the 1 kHz input) and unconstrained. Accuracy is the largest θ difference
from a 4-substep RK4 reference. All in this process, on one core; results are ratios.

Run: ``.venv/bin/python bench/bench_psr2dof.py [--repeat 5]``.
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from scipy.integrate import solve_ivp

from psr_ros.core.derivatives.psr2dof import Psr2DofConstants, Psr2DofModel

CONFIG = Path(__file__).resolve().parents[1] / 'config' / 'rigs' / 'm2370_2dof.yaml'
DEG = math.pi / 180.0

# Used only when the shipped configuration is not available (same rig numbers).
FALLBACK_CONSTANTS = Psr2DofConstants(
    r=1.26, r_st=0.31, r_cp=0.63, mass_model=10.0, mass_strut=5.18, mass_cb=40.0 / 9.80665,
    cb_x=0.525, cb_z=0.10, pitch_inertia=1.653, wing_area=0.30, chord=0.40,
    strut_area=0.0381 * 1.26, lift_poly=(0.844, 0.001, -0.927, -0.018),
    drag_poly=(-0.845, 0.017, 0.791), density=1.225, speed=26.0, delay=0.05)
FALLBACK_AERO = {
    'CL0': -0.087, 'CLV': 0.0, 'CLa': 3.1, 'CLq': 5.0, 'CLe': 0.5,
    'Cm0': 0.0, 'CmV': 0.0, 'Cma': -1.5, 'Cmq': -10.0, 'Cme': -0.8,
    'CD0': 0.075, 'k': 0.236, 'alpha_ref': -1.6 * DEG, 'delta_e_ref': -1.6 * DEG,
}


def load_model() -> tuple[Psr2DofModel, str]:
    """The shipped M2370 model, or the fallback numbers if the file is not there."""
    if CONFIG.is_file():
        from psr_ros.core.rig.config import load_rig_config

        return Psr2DofModel.from_config(load_rig_config(CONFIG)), CONFIG.name
    return Psr2DofModel(FALLBACK_CONSTANTS, FALLBACK_AERO), 'built-in M2370 numbers'


def best_of(repeat: int, fn: Callable[[], Any]) -> tuple[float, Any]:
    """Smallest wall time of ``repeat`` calls (s) and the last result."""
    best, out = math.inf, None
    for _ in range(repeat):
        start = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - start)
    return best, out


def main() -> None:
    """Run the benchmark and print times, ratios and accuracies."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--repeat', type=int, default=5, help='timed repetitions (best kept)')
    args = parser.parse_args()

    model, source = load_model()
    trim = model.trim(model.aero['delta_e_ref'])
    t = np.arange(20001) * 1e-3
    de = np.where((t >= 1.0) & (t < 1.2), trim.delta_e + 10 * DEG, trim.delta_e)
    delay = model.constants.delay
    x0 = trim.state

    ref = model.simulate(t, de, x0=x0, delay=delay, substeps=4)
    t_rk1, rk1 = best_of(args.repeat, lambda: model.simulate(t, de, x0=x0, delay=delay))
    t_rk5, rk5 = best_of(args.repeat,
                         lambda: model.simulate(t, de, x0=x0, delay=delay, stride=5))

    def fun(time_s: float, x: np.ndarray) -> np.ndarray:
        return model.derivatives(x, float(np.interp(time_s - delay, t, de)))

    def ivp(**kw: Any) -> np.ndarray:
        sol = solve_ivp(fun, (t[0], t[-1]), x0, t_eval=t, rtol=1e-8, atol=1e-10, **kw)
        return sol.y[2]

    t_ivp, ivp_theta = best_of(1, lambda: ivp(max_step=1e-3))
    t_ivp_free, ivp_free_theta = best_of(1, lambda: ivp())
    # A measured tailplane record is not a clean pulse: potentiometer noise puts a kink in the
    # interpolated input at every sample, which an adaptive integrator has to resolve.
    clean = de.copy()
    de[:] = clean + np.random.default_rng(0).normal(scale=0.05 * DEG, size=t.size)
    t_noisy_rk5, _ = best_of(args.repeat,
                             lambda: model.simulate(t, de, x0=x0, delay=delay, stride=5))
    t_noisy_ivp, _ = best_of(1, lambda: ivp())
    de[:] = clean

    def err(theta: np.ndarray) -> float:
        return float(np.max(np.abs(theta - ref.theta)))

    print(f'2-DOF PSR, {source}: 20 s at 1 kHz, +10 deg 0.2 s impulse from trim')
    print(f'  RK4 stride 1 (1 ms)        {1e3 * t_rk1:8.1f} ms   max|dθ| {err(rk1.theta):.1e} rad')
    print(f'  RK4 stride 5 (5 ms)        {1e3 * t_rk5:8.1f} ms   max|dθ| {err(rk5.theta):.1e} rad')
    print(f'  solve_ivp RK45 max_step 1 ms {1e3 * t_ivp:6.1f} ms   max|dθ| '
          f'{err(ivp_theta):.1e} rad')
    print(f'  solve_ivp RK45 adaptive    {1e3 * t_ivp_free:8.1f} ms   max|dθ| '
          f'{err(ivp_free_theta):.1e} rad')
    print(f'  speed-up vs solve_ivp (max_step): stride 1 x{t_ivp / t_rk1:.1f}, '
          f'stride 5 x{t_ivp / t_rk5:.1f}; vs adaptive: stride 1 x{t_ivp_free / t_rk1:.1f}, '
          f'stride 5 x{t_ivp_free / t_rk5:.1f}')
    print(f'  noisy tailplane (0.05 deg): RK4 stride 5 {1e3 * t_noisy_rk5:.1f} ms, solve_ivp '
          f'adaptive {1e3 * t_noisy_ivp:.1f} ms (x{t_noisy_ivp / t_noisy_rk5:.1f})')
    t_step, _ = best_of(args.repeat * 200, lambda: model.step(x0, trim.delta_e, 1e-3))
    print(f'  RK4 single step (emulator)  {1e6 * t_step:.1f} us')


if __name__ == '__main__':
    main()
