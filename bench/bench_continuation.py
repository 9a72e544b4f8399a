"""Benchmark: full bifurcation diagram of the tanh-envelope model and the 1-DOF plant.

Not a test. Times ``bifurcation_diagram`` (equilibria, every Hopf point's cycle branch, all
special points) over delta_e in [-25, 0] deg on one core; the goal for the estimator model is
under 10 s. Prints the time, the right-hand-side calls (each with a whole orbit of states),
the points per branch and the located special points.

Run: ``.venv/bin/python bench/bench_continuation.py [--repeat 3]``.
"""

from __future__ import annotations

import os

# One BLAS thread: the dense collocation solves are small and the machine is shared.
for _var in ('OMP_NUM_THREADS', 'OPENBLAS_NUM_THREADS', 'MKL_NUM_THREADS'):
    os.environ.setdefault(_var, '1')

import argparse  # noqa: E402
import math  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

from psr_ros.core.continuation.diagram import bifurcation_diagram  # noqa: E402
from psr_ros.core.continuation.problems import (  # noqa: E402
    ModelSetup,
    emulator_problem,
    estimator_problem,
)
from psr_ros.core.continuation.types import ContinuationResult  # noqa: E402

CONFIG = Path(__file__).resolve().parents[1] / 'config'


def run(setup: ModelSetup, repeat: int) -> tuple[float, ContinuationResult]:
    """Best wall time of ``repeat`` full diagrams over [-25, 0] deg."""
    lo, hi = math.radians(-25.0), 0.0
    best, res = math.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        res = bifurcation_diagram(setup.problem, setup.equilibrium_guess(lo), lo, (lo, hi))
        best = min(best, time.perf_counter() - t0)
    assert res is not None
    return best, res


def report(name: str, seconds: float, res: ContinuationResult) -> None:
    """Print one model's numbers."""
    pts = ', '.join(f'{b.kind} {b.parameter.size}' for b in res.branches)
    print(f'{name}: {seconds:.2f} s, success={res.success}, rhs calls {res.nfev}, points: {pts}')
    for s in res.special_points:
        print(f'    {s.type:20s} delta_e {math.degrees(s.parameter):9.4f} deg  '
              f'amplitude {math.degrees(s.amplitude):6.3f} deg')


def main() -> None:
    """Run the benchmark."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--repeat', type=int, default=3)
    args = parser.parse_args()
    from psr_ros.core.emulation.plant_energy_radius import Plant1Dof
    from psr_ros.core.limit_cycle.table import load_table
    from psr_ros.core.rig.config import load_rig_config

    table = load_table(CONFIG / 'models' / 'hawk_table1.yaml')
    report('estimator (tanh-envelope, hawk_table1)', *run(estimator_problem(table), args.repeat))
    plant = Plant1Dof.from_config(load_rig_config(CONFIG / 'rigs' / 'hawk_1dof.yaml'))
    report('emulator (Plant1Dof, hawk_1dof)', *run(emulator_problem(plant), args.repeat))


if __name__ == '__main__':
    main()
