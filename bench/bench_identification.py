"""Benchmark: one full two-tier identification of a 20 s, 1 kHz record vs a naive baseline.

Not a test. The record is the paper's excitation (+10 deg x 0.2 s tailplane impulse from trim,
0.05 deg white noise on θ and γ, 50 ms delay) simulated with the shipped M2370 rig.

* fast: ``psr_ros.core.derivatives.delay_search.identify`` with its defaults (delay grid 0.01-0.4
s every 20 ms with coarse fits, bounded-Brent refinement, curvature points, error bars),
  started from derivatives 20 % off the truth.
* naive: the straightforward implementation: every residual evaluation integrates the model
  with ``scipy.integrate.solve_ivp`` (RK45, rtol 1e-6, max_step 5 ms so the 0.2 s impulse
  is resolved, the delayed tailplane angle interpolated inside the right-hand side), the
  Jacobian by 2-point finite differences, one full fit per delay on a 10 ms grid over
  0.01-0.4 s (40 delays). Running that takes far too long, so only ``--naive-delays`` fits
  (default 1, at the true delay, from the same start) are timed and the total is
  extrapolated as (mean time per fit) x 40. The extrapolation is stated in the output.

Both run in this process, one after the other, so they share the machine's load.
Run: ``.venv/bin/python bench/bench_identification.py [--naive-delays 1] [--naive-max-nfev 400]``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import least_squares

from psr_ros.core.derivatives.delay_search import identify, model_from_config
from psr_ros.core.derivatives.results import PARAMETER_NAMES, IdentificationOptions
from psr_ros.core.emulation.excitation import impulse_record
from psr_ros.core.rig.config import load_rig_config

CONFIG = Path(__file__).resolve().parents[1] / 'config' / 'rigs' / 'm2370_2dof.yaml'
DELAY = 0.05
NAIVE_GRID = 40


def naive_fit(model: object, record: object, delay: float, x0: np.ndarray,
              max_nfev: int) -> tuple[float, object, int]:
    """One naive inner fit; returns (wall time, result, residual evaluations)."""
    t, de = record.t, record.delta_e
    calls = [0]

    def residuals(x: np.ndarray) -> np.ndarray:
        calls[0] += 1
        m = model.with_aero(dict(zip(PARAMETER_NAMES, x)))
        trim = m.trim(float(de[0]))

        def rhs(tt: float, y: np.ndarray) -> np.ndarray:
            return m.derivatives(y, float(np.interp(tt - delay, t, de)))

        sol = solve_ivp(rhs, (t[0], t[-1]), trim.state, t_eval=t, rtol=1e-6, atol=1e-9,
                        max_step=5e-3)
        if not sol.success or sol.y.shape[1] != t.size:
            return np.full(2 * t.size, 1e3)
        return np.concatenate([(sol.y[2] - record.theta) / 1e-3,
                               (sol.y[0] - record.gamma) / 1e-3])

    start = time.perf_counter()
    res = least_squares(residuals, x0, jac='2-point', method='trf', ftol=1e-6,
                        max_nfev=max_nfev, x_scale='jac')
    return time.perf_counter() - start, res, calls[0]


def main() -> None:
    """Run both and print times, the speed-up and the accuracy of the fast result."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--naive-delays', type=int, default=1,
                        help='naive fits actually run (then extrapolated to 40 delays)')
    parser.add_argument('--naive-max-nfev', type=int, default=400,
                        help='cap on residual evaluations of each naive fit')
    args = parser.parse_args()

    model = model_from_config(load_rig_config(CONFIG))
    truth = {n: model.aero[n] for n in PARAMETER_NAMES}
    record = impulse_record(model, delay=DELAY, noise_deg=0.05, seed=1)
    start_model = model.with_aero({n: 1.2 * v for n, v in truth.items()})

    t0 = time.perf_counter()
    fast = identify(record, start_model, IdentificationOptions())
    t_fast = time.perf_counter() - t0
    n_fev = sum(f.nfev for f in fast.fits)
    n_jev = sum(f.njev for f in fast.fits)
    print(f'record: {record.n} samples ({record.t[-1]:.0f} s at 1 kHz), truth delay '
          f'{DELAY * 1e3:.0f} ms')
    print(f'fast two-tier identification: {t_fast:.1f} s wall ({len(fast.fits)} inner fits, '
          f'{n_fev} residual and {n_jev} sensitivity-Jacobian evaluations)')
    print(f'  delay {fast.delay * 1e3:.3f} ± {fast.delay_std_error * 1e3:.3f} ms')
    worst = max(abs(fast.parameter(n).value / truth[n] - 1)
                for n in ('Cma', 'Cmq', 'Cme', 'CLa', 'CD0', 'k'))
    print(f'  worst relative error of Cma, Cmq, Cme, CLa, CD0, k: {worst:.2e}')

    x0 = np.array([1.2 * truth[n] for n in PARAMETER_NAMES])
    delays = np.linspace(DELAY, 0.4, max(args.naive_delays, 1))
    times = []
    for d in delays:
        elapsed, res, calls = naive_fit(model, record, float(d), x0, args.naive_max_nfev)
        times.append(elapsed)
        capped = ' (hit the nfev cap)' if res.status == 0 else ''
        print(f'naive fit at delay {d * 1e3:.0f} ms: {elapsed:.1f} s, {calls} solve_ivp '
              f'runs{capped}, Cma {res.x[PARAMETER_NAMES.index("Cma")]:.5g}')
    per_fit = float(np.mean(times))
    total = per_fit * NAIVE_GRID
    print(f'naive two-tier, EXTRAPOLATED: {per_fit:.1f} s per fit x {NAIVE_GRID} delays '
          f'= {total:.0f} s ({total / 60:.1f} min; no refinement or error bars counted)')
    print(f'speed-up: {total / t_fast:.0f}x')


if __name__ == '__main__':
    main()
