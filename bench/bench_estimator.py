"""Benchmark: vectorised tanh-envelope estimator vs. a per-state numpy.roots baseline.

Not a test. Measures one-step-ahead predictions (estimate + exact frozen-parameter step) for a
batch of states on the Hawk table, and the same work done state by state the straightforward
way: solve the quartic Psi^2 G(Psi) = 0 with ``numpy.roots`` and pick the admissible root.
Both run in this process, on one core; the result is a rate ratio.

Run: ``.venv/bin/python bench/bench_estimator.py [--states 10000] [--steps 20]``.
"""

from __future__ import annotations

import os

# Pin BLAS/LAPACK (used by numpy.roots) to one thread so both sides run on one core.
for _var in ('OMP_NUM_THREADS', 'OPENBLAS_NUM_THREADS', 'MKL_NUM_THREADS'):
    os.environ.setdefault(_var, '1')

import argparse  # noqa: E402
import math  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from psr_ros.core.limit_cycle.model import predict_next  # noqa: E402
from psr_ros.core.limit_cycle.table import LimitCycleTable, load_table  # noqa: E402

TABLE = Path(__file__).resolve().parents[1] / 'config' / 'models' / 'hawk_table1.yaml'


def naive_predict(theta: float, theta_dot: float, delta_e: float, dt: float,
                  table: LimitCycleTable) -> tuple[float, float, float]:
    """Baseline: one state, quartic solved with numpy.roots (the paper's Eq. 22 route).

    Args:
        theta: Absolute pitch angle (rad).
        theta_dot: Pitch rate (rad/s).
        delta_e: Tailplane angle (rad).
        dt: Step (s).
        table: The model table.

    Returns:
        (theta_next (rad), theta_dot_next (rad/s), theta_ddot (rad/s^2)).
    """
    p = table.parameters_at(delta_e)
    trim, om, k = float(p.theta_trim[0]), float(p.omega[0]), float(p.k[0])
    n = int(p.sets.count[0])
    amps = [float(x) for x in p.sets.amplitudes[0, :n]]
    th = theta - trim
    r = math.hypot(th, theta_dot / om)
    j = max(i for i, x in enumerate(amps) if x <= r)
    if j >= n - 1:
        return math.nan, math.nan, math.nan
    lower, upper = amps[j], amps[j + 1]
    a, a_u = (lower, upper) if (n - 1 - j) % 2 == 1 else (upper, lower)
    delta = 0.5 * (a_u - a)
    kd = k / delta
    s, pp = a + a_u, a * a_u
    # Psi^2 G(Psi) = om^2 Psi^2 (Psi^2 - th^2) - (theta_dot Psi - th kd (Psi^2 - s Psi + p))^2
    q = np.array([-th * kd, theta_dot + th * kd * s, -th * kd * pp])
    quartic = np.array([om * om, 0.0, -om * om * th * th, 0.0, 0.0]) - np.polymul(q, q)
    roots = np.roots(quartic)
    lo, hi = min(a, a_u), max(a, a_u)
    real = [z.real for z in roots if abs(z.imag) <= 1e-9 * hi and lo <= z.real <= hi]
    psi = min(real, key=lambda x: abs(x - r)) if real else r
    lam = kd * (psi - s + pp / psi) if psi > 0.0 else kd * (psi - s)
    mu = kd * (2.0 * psi - s) * lam
    acc = -om * om * th + 2.0 * lam * theta_dot + (mu - 2.0 * lam * lam) * th
    chi = math.atan2(th, (theta_dot - lam * th) / om)
    t_env = min(max((a_u - psi) / delta - 1.0, -1.0), 1.0)
    h = math.tanh(k * dt)
    t_env = (t_env + h) / (1.0 + t_env * h)
    psi = a_u - delta * (1.0 + t_env)
    chi += om * dt
    th1 = psi * math.sin(chi)
    lam1 = kd * (psi - s + pp / psi) if psi > 0.0 else kd * (psi - s)
    return trim + th1, psi * om * math.cos(chi) + lam1 * th1, acc


def _states(n: int, rng: np.random.Generator, spread_delta_e: bool) -> tuple[np.ndarray, ...]:
    de = rng.uniform(math.radians(-25.0), 0.0, n) if spread_delta_e \
        else np.full(n, math.radians(-20.0))
    trim = np.interp(de, np.radians([-25, -20, -15, -10, -5, 0]),
                     np.radians([25.6, 22.8, 20.9, 18.5, 12.5, 5.3]))
    theta = trim + rng.uniform(math.radians(-12.0), math.radians(12.0), n)
    theta_dot = rng.uniform(-1.5, 1.5, n)
    return theta, theta_dot, de


def main() -> None:
    """Print the benchmark table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--states', type=int, default=10_000)
    ap.add_argument('--steps', type=int, default=20)
    ap.add_argument('--naive-states', type=int, default=1000)
    args = ap.parse_args()
    table = load_table(TABLE)
    rng = np.random.default_rng(0)
    dt = 0.001
    rows = []
    for spread in (False, True):
        theta, theta_dot, de = _states(args.states, rng, spread)
        de_arg = de if spread else de[0]
        predict_next(theta, theta_dot, de_arg, dt, table)  # warm-up
        t0 = time.perf_counter()
        for _ in range(args.steps):
            out = predict_next(theta, theta_dot, de_arg, dt, table)
        vec_rate = args.states * args.steps / (time.perf_counter() - t0)
        m = min(args.naive_states, args.states)
        t0 = time.perf_counter()
        naive = [naive_predict(float(theta[i]), float(theta_dot[i]), float(de[i]), dt, table)
                 for i in range(m)]
        naive_rate = m / (time.perf_counter() - t0)
        acc = np.array([x[2] for x in naive])
        err = float(np.nanmax(np.abs(acc - out.estimate.theta_ddot[:m])))
        label = 'per-state delta_e' if spread else 'common delta_e'
        rows.append((label, vec_rate, naive_rate, err))
    t0 = time.perf_counter()
    n1 = 2000
    for i in range(n1):
        predict_next(float(theta[i % 100]), float(theta_dot[i % 100]), float(de[i % 100]), dt,
                     table)
    single_us = (time.perf_counter() - t0) / n1 * 1e6

    print(f'tanh-envelope one-step prediction, Hawk table, batch of {args.states} states')
    print(f'{"case":<20} {"vectorised /s":>15} {"numpy.roots /s":>15} {"ratio":>8} '
          f'{"max |d theta_ddot|":>19}')
    for label, vec_rate, naive_rate, err in rows:
        print(f'{label:<20} {vec_rate:>15.3e} {naive_rate:>15.3e} {vec_rate / naive_rate:>8.0f} '
              f'{err:>19.1e}')
    print(f'single state (N=1): {single_us:.1f} us per predict_next call')
    print('goal: >= 1e6 state-steps/s vectorised: '
          + ('met' if min(r[1] for r in rows) >= 1e6 else 'NOT met'))


if __name__ == '__main__':
    main()
