"""Bench: one controlled cycle point solved again and again, against the plant's exact cycle.

A CBC branch's points depend on each other through the predictor and the Jacobian it carries,
so a branch's errors mix the corrector's with the path's. This bench isolates the corrector:
on a fresh emulated rig per seed (tunnel turbulence, sensors and servo as ``simulate_cbc``), it
moves onto the equilibrium at the guess, solves one cycle point at a held amplitude with
``solve_cycle``, and compares the reported δe with the plant's true δe of a cycle of that
amplitude. Over the seeds it prints the bias, the spread and the z-scores (error over the
point's own standard error).

    PYTHONPATH=. python bench/eval_cbc_points.py --rig stuart_landau_sub --branch large_unstable
        --amplitude 1.0 --guess -12.0 [--omega 7.4] [--prior 1.0 -12.24] [--seeds 24] [--calm]
        [--measure z_converged=1 ...]

``--guess`` is the first δe₀ (deg) and ``--omega`` the first ω (rad/s; default the plant's
linear frequency there, as exact as a guess gets). ``--prior A DEG`` solves a point at
(A, DEG) first on the same rig, so that the measured point starts from the Jacobian and the
reference shape a branch would carry. ``--calm`` switches the turbulence off (sensor noise
only). ``--measure NAME=VALUE`` overrides a ``MeasurementOptions`` field (angles in deg). A
seed whose controlled run aborts (loss of lock) is counted, not scored.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
from eval_cbc import ANGLE_MEASUREMENTS, option_overrides

# The branch's own conversion of a solution, so that the bench scores what a branch reports.
from psr_ros.core.cbc.branch import _cycle_point
from psr_ros.core.cbc.controller import ControllerDesign, design_controller
from psr_ros.core.cbc.emulated_rig import SimulatedRig
from psr_ros.core.cbc.experiment import CbcAbortError, ControlledRig, Reference
from psr_ros.core.cbc.solver import CycleState, MeasurementOptions, solve_cycle
from psr_ros.core.rig.config import RigConfig, load_rig_config

DEG = math.pi / 180.0
RIGS = Path(__file__).resolve().parents[1] / 'config' / 'rigs'
BRANCHES = ('small', 'large_stable', 'large_unstable')


def solve_once(rig: RigConfig, design: ControllerDesign, branch: str, amplitude: float,
               guess: float, seed: int, *, omega: float | None = None,
               prior: tuple[float, float] | None = None, turbulence: bool = True,
               meas: MeasurementOptions | None = None) -> tuple[float, float, bool]:
    """(error of the reported δe, its standard error, converged), rad, on a rig of this seed.

    Raises:
        CbcAbortError: If the controlled run lost lock.
    """
    sim = SimulatedRig(rig, seed=seed, turbulence=turbulence)
    ctl = ControlledRig(sim, design, rig)
    ctl.engage(rig.servo.safe)
    gt = sim.plant.ground_truth()
    crossings = gt.delta_e_at_amplitude(branch, amplitude, -30.0 * DEG, 10.0 * DEG, 8001)
    if not len(crossings):
        raise SystemExit(f'--branch {branch} has no cycle of {amplitude / DEG:g} deg')
    truth = float(min(crossings, key=lambda c: abs(c - guess)))
    centre = float(gt.trim(guess))
    ctl.run(Reference.constant(centre, guess), 8.0, ramp=4.0)
    state = CycleState(centre=centre)
    meas = meas or MeasurementOptions()
    if prior is not None:
        solve_cycle(ctl, (prior[0], prior[1], float(gt.omega(prior[1]))), state, meas)
    first_omega = float(gt.omega(guess)) if omega is None else omega
    sol = solve_cycle(ctl, (amplitude, guess, first_omega), state, meas)
    point = _cycle_point(sol)
    return point.delta_e - truth, point.delta_e_stderr, sol.converged


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--rig', default='stuart_landau_sub', help='a config/rigs/ name')
    ap.add_argument('--branch', default='large_unstable', choices=BRANCHES,
                    help="the plant's cycle branch the truth is read from")
    ap.add_argument('--amplitude', type=float, default=1.0, metavar='DEG',
                    help='the held first-harmonic amplitude')
    ap.add_argument('--guess', type=float, default=-12.0, metavar='DEG', help='first δe₀')
    ap.add_argument('--omega', type=float, metavar='RAD_S',
                    help="first ω (default: the plant's linear frequency at the guess)")
    ap.add_argument('--prior', type=float, nargs=2, metavar=('A_DEG', 'DELTA_E_DEG'),
                    help='solve this point first, carrying its state as a branch does')
    ap.add_argument('--seeds', type=int, default=24, help='rigs 0 .. N-1')
    ap.add_argument('--calm', action='store_true', help='no turbulence (sensor noise only)')
    ap.add_argument('--measure', action='append', default=[], metavar='NAME=VALUE',
                    help='override a MeasurementOptions field (angles in deg); repeatable')
    args = ap.parse_args()
    prior = None if args.prior is None else (args.prior[0] * DEG, args.prior[1] * DEG)
    meas = MeasurementOptions(**option_overrides(args.measure, MeasurementOptions,  # type: ignore[arg-type]
                                                 ANGLE_MEASUREMENTS, '--measure'))
    rig = load_rig_config(RIGS / f'{args.rig}.yaml')
    design = design_controller(rig)
    errors, stderrs, converged = [], [], []
    aborted = 0
    for seed in range(args.seeds):
        try:
            e, se, ok = solve_once(rig, design, args.branch, args.amplitude * DEG,
                                   args.guess * DEG, seed, omega=args.omega, prior=prior,
                                   turbulence=not args.calm, meas=meas)
        except CbcAbortError as error:
            aborted += 1
            print(f'seed {seed:2d}: {error}')
            continue
        errors.append(e / DEG)
        stderrs.append(se / DEG)
        converged.append(ok)
        print(f'seed {seed:2d}: error {e / DEG:+.3f} deg, standard error {se / DEG:.3f}'
              f'{"" if ok else " (not converged)"}')
    if len(errors) < 2:
        raise SystemExit(f'{len(errors)} seed(s) scored ({aborted} aborted): a spread needs two')
    err, bars = np.array(errors), np.array(stderrs)
    z = err / bars
    print(f'{args.rig} {args.branch}, A = {args.amplitude:g} deg from δe₀ = {args.guess:g} deg'
          f'{" (calm)" if args.calm else ""}: bias {err.mean():+.3f} ± '
          f'{err.std(ddof=1) / math.sqrt(err.size):.3f}, spread {err.std(ddof=1):.3f}, '
          f'median standard error {np.median(bars):.3f} deg; z SD {z.std():.2f}, '
          f'|z| <= 2 for {np.mean(np.abs(z) <= 2):.0%}; converged {np.mean(converged):.0%}'
          f'{f"; {aborted} aborted" if aborted else ""}')


if __name__ == '__main__':
    main()
