"""Time the sweep analysis of one-hour sweep bags (100 Hz and 1 kHz).

Emulates a one-hour round-trip sweep (0 -> -25 -> 0 deg) of the Hawk rig at each rate, writes
it as an MCAP bag, then times ``read_columns`` + ``analyze_sweep`` against the same analysis
fed by rosbags' AnyReader (deserialising every message), in the same run. Goals: < 5 s at
100 Hz, < 20 s at 1 kHz. Run: python bench/bench_sweep_analysis.py [--rates 100 1000]
[--dir DIR] [--skip-anyreader].
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from anyreader_baseline import read_with_anyreader  # noqa: E402

from psr_ros.core.bag.columns import read_columns  # noqa: E402
from psr_ros.core.emulation.sweep_simulation import SweepProfile, simulate_record, write_bag  # noqa: E402
from psr_ros.core.sweep.analysis import analyze_sweep  # noqa: E402

DEG = math.pi / 180.0
FIELDS = ('theta', 'q', 'delta_e', 'delta_e_cmd', 'status')


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; return the exit code (1 if a goal is missed)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--rates', type=float, nargs='+', default=[100.0, 1000.0])
    ap.add_argument('--hours', type=float, default=1.0)
    ap.add_argument('--dir', type=Path, default=None)
    ap.add_argument('--skip-anyreader', action='store_true')
    args = ap.parse_args(argv)
    goals = {100.0: 5.0, 1000.0: 20.0}
    ok = True
    with tempfile.TemporaryDirectory(dir=args.dir) as tmp:
        for rate in args.rates:
            leg = 0.5 * args.hours * 3600.0
            profile = SweepProfile.round_trip(0.0, -25.0 * DEG, 25.0 * DEG / leg, settle=0.0,
                                              turn_dwell=0.0, final_dwell=0.0)
            t0 = time.perf_counter()
            rec = simulate_record(profile, seed=1, sample_rate=rate)
            t_sim = time.perf_counter() - t0
            t0 = time.perf_counter()
            bag = write_bag(rec, Path(tmp) / f'sweep_{int(rate)}hz')
            t_write = time.perf_counter() - t0
            t0 = time.perf_counter()
            cols = read_columns(bag)
            t_read = time.perf_counter() - t0
            res = analyze_sweep(cols)
            t_fast = time.perf_counter() - t0
            line = (f'{rate:6.0f} Hz {len(rec):8d} samples  simulate {t_sim:6.1f} s  write '
                    f'{t_write:6.1f} s | read_columns + analysis {t_fast:6.2f} s (read '
                    f'{t_read:5.2f} s)')
            if not args.skip_anyreader:
                t0 = time.perf_counter()
                ref_cols = SimpleNamespace(**read_with_anyreader(bag, FIELDS))
                t_ar_read = time.perf_counter() - t0
                ref = analyze_sweep(ref_cols)  # type: ignore[arg-type]
                t_ar = time.perf_counter() - t0
                same = ref.to_dict()['bifurcations'] == res.to_dict()['bifurcations']
                line += (f' | AnyReader + analysis {t_ar:6.1f} s (read {t_ar_read:5.1f} s) '
                         f'{t_ar / t_fast:5.1f}x {"same" if same else "DIFFERENT"}')
                ok &= same
            goal = goals.get(rate)
            if goal is not None:
                line += f' | goal < {goal:g} s: {"met" if t_fast < goal else "MISSED"}'
                ok &= t_fast < goal
            print(line, flush=True)
            for e in res.bifurcations:
                print(f'         {e.type:<19} {e.direction:+d} {math.degrees(e.delta_e):7.2f} deg')
    return 0 if ok else 1


if __name__ == '__main__':
    sys.exit(main())
