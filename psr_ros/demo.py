"""The demo: both rigs emulated, driven through the node graph, recorded and analysed.

    psr demo [--out demo_output] [--time-scale 8] [--rate-deg 0.0139]

1. Hawk 1-DOF rig (Davidson et al.): the `demo_hawk` graph — rig emulator (faster than real
   time), daq_node, sweep_node, estimator_node, recorder_node — runs a quasi-static round trip
   0 -> -25 -> 0 deg (the paper's two runs, at twice their rate); then `psr analyze sweep`,
   `psr model build`, `psr model validate` and `psr continue` run on the recording, and the
   recovered bifurcation points are compared with the emulator's documented ground truth.
   Then `psr cbc run` traces the equilibrium branch under control-based continuation across
   the supercritical Hopf point (-6.5 -> -9 deg, into the open-loop unstable trims), and its
   points are compared with the emulator's trim.
2. M2370 2-DOF rig (Gatto): the `rig_m2370` graph at 1 kHz, a +10 deg x 0.2 s tailplane
   impulse from trim (`psr rig impulse`), then `psr identify` on the recording, compared with
   the emulator's derivatives.
Everything lands in one run folder, printed at the end.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from psr_ros.core.bifurcation_kind import BifurcationKind
from psr_ros.errors import AnalysisError
from psr_ros.launcher import GraphLauncher, LaunchResult

if TYPE_CHECKING:
    from collections.abc import Callable

    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    from psr_ros.graph import GraphSpec

# The verdict: every estimate must hold the emulator's value within VERDICT_Z of its own
# standard errors. For calibrated Gaussian errors a sound analysis fails that one time in a
# thousand per estimate (99.9 %), while an analysis off by several standard errors fails.
VERDICT_Z = 3.3
MATCH_RADIUS_DEG = 3.0  # a recovered point further than this from a true one is another point
# Identification of the well-determined derivatives (Gatto; see the errata on
# identifiability) against the emulator's values.
WELL_DETERMINED = ('Cma', 'Cmq', 'Cme', 'CLa', 'CD0', 'k')
DERIVATIVE_TOLERANCE = 0.02
# The stated accuracy (2 %, 2 ms) is checked as well where the record resolves the estimate
# well inside it: its standard error at most a third of the accuracy. Elsewhere (k, and at
# times CLa, through the rig's sensor noise) the error bar alone decides.
RESOLVED_FRACTION = 1.0 / 3.0
DELAY_TOLERANCE = 0.002  # s
# The control-based continuation stage: a short equilibrium branch that crosses the Hopf point
# at -7.5 deg into the unstable trims, at a time scale the 2-core loop closes at with margin
# (at 8x a slower 2-core machine lost lock at 94 rig s; 4x costs some 20 s of wall time).
CBC_RANGE_DEG = (-6.5, -9.0)
CBC_TIME_SCALE = 4.0
CBC_SETTLE = 3.0              # rig s before each measurement
CBC_EQUILIBRIUM_RECORD = 12.0  # rig s per point
CBC_THETA_TOLERANCE_DEG = 0.1  # the equilibria's accuracy target
CBC_UNSTABLE_POINTS = 2       # at least this many points on the open-loop unstable trims
# The sweep record must hold the rig's frames. A machine too slow for the time scale loses
# them on the way to the bag (a 2-core machine 1.4 times slower than the one the time scale
# was chosen on lost 31-35 % at 12x, which left spurious and missing points in the diagram,
# while 6-17 % still gave every point). The demo follows the recorder's count of lost frames
# and, once it exceeds MAX_FRAME_LOSS over at least LOSS_JUDGED_FRAMES, restarts the sweep at
# half the time scale, down to MIN_TIME_SCALE.
MAX_FRAME_LOSS = 0.05
LOSS_JUDGED_FRAMES = 3000
MIN_TIME_SCALE = 3.0
RECORDER_STATUS = 'recorder_node: bag'


@dataclass(frozen=True)
class DemoOptions:
    """What the demo runs.

    Attributes:
        out: Folder for the run folders.
        time_scale: Rig seconds per wall second (Hawk rig).
        rate_deg: Sweep rate, deg/s of rig time.
        start_deg: Start (and end) of the round trip, deg.
        end_deg: Turning point, deg.
        settle_time: Rig seconds at the start before the ramp.
        impulse_deg: Impulse amplitude on the 2-DOF rig, deg.
        impulse_record_time: Rig seconds recorded around the impulse.
    """

    out: Path
    time_scale: float
    rate_deg: float
    start_deg: float = 0.0
    end_deg: float = -25.0
    settle_time: float = 30.0
    impulse_deg: float = 10.0
    impulse_record_time: float = 12.0


class LossyRecordError(AnalysisError):
    """The sweep record lost more rig frames than the analysis should be given."""

    def __init__(self, lost: int, frames: int, time_scale: float) -> None:
        super().__init__(f'the sweep record lost {lost} of {frames} rig frames '
                         f'({100 * lost / frames:.0f} %) at {time_scale:g}x real time')


def recorder_frame_loss(array: DiagnosticArray) -> tuple[int, int] | None:
    """(lost, frames the rig sent) from the recorder's report in a /diagnostics message."""
    for status in array.status:
        if status.name.endswith(RECORDER_STATUS):
            values = {v.key: v.value for v in status.values}
            try:
                lost = int(values['rig_frames_lost'])
                return lost, int(values['rig_frames_received']) + lost
            except (KeyError, ValueError):
                return None
    return None


def too_lossy(lost: int, frames: int) -> bool:
    """Whether a record with this loss is to be abandoned for a slower one."""
    return frames >= LOSS_JUDGED_FRAMES and lost > MAX_FRAME_LOSS * frames


def _say(text: str) -> None:
    print(f'[psr demo] {text}', flush=True)


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt(signal.Signals(signum).name)


class _BackgroundGraph:
    """A graph file run by the launcher on a thread: started on entry, stopped on exit.

    Leaving the block without an error also checks that the graph stopped cleanly. Inside the
    block SIGTERM raises KeyboardInterrupt as Ctrl-C does: the graph's nodes run in sessions
    of their own, and a terminated caller would leave them running (a continuation run
    driving the rig with nobody to cancel it).
    """

    def __init__(self, name: str, log_dir: Path, variables: dict[str, str], label: str,
                 adjust: Callable[[GraphSpec], GraphSpec] | None = None) -> None:
        from psr_ros.cli.launch import prepare_graph

        graph, self.log_dir = prepare_graph(name, log_dir, variables)
        if adjust is not None:
            graph = adjust(graph)
        self.label = label
        self._launcher = GraphLauncher(graph, self.log_dir, echo=None)
        self._result: LaunchResult | None = None
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._previous_sigterm: signal._HANDLER = None

    def _run(self) -> None:
        self._result = self._launcher.run()

    @property
    def running(self) -> bool:
        return self._thread.is_alive()

    @property
    def outcome(self) -> str:
        """The launcher's message once it has ended."""
        return self._result.message if self._result is not None else 'no result'

    def __enter__(self) -> _BackgroundGraph:
        if threading.current_thread() is threading.main_thread():
            self._previous_sigterm = signal.signal(signal.SIGTERM, _interrupt)
        self._thread.start()
        return self

    def __exit__(self, exc_type: object, *_: object) -> None:
        self._launcher.request_stop()
        self._thread.join(timeout=60)
        if self._previous_sigterm is not None:
            signal.signal(signal.SIGTERM, self._previous_sigterm)
        if exc_type is None and (self._result is None or not self._result.success):
            raise AnalysisError(f'the {self.label} did not stop cleanly: '
                                f'{self.outcome if self._result else "timeout"}')


def run_sweep_at_a_time_scale_that_holds(options: DemoOptions, run_dir: Path,
                                          run: Callable[[DemoOptions, Path], Path]) -> Path:
    """``run`` the sweep, again at half the time scale while its record loses frames."""
    time_scale = options.time_scale
    while True:
        try:
            return run(dataclasses.replace(options, time_scale=time_scale), run_dir)
        except LossyRecordError as lossy:
            slower = time_scale / 2
            if slower < MIN_TIME_SCALE:
                raise AnalysisError(f'{lossy}: this machine cannot run the graph fast enough; '
                                    f'the demo gives up below {MIN_TIME_SCALE:g}x (free some '
                                    'CPU, or see the logs of the lossy runs)') from lossy
            for name in ('sweep_bag', 'logs'):
                if (run_dir / name).exists():
                    (run_dir / name).rename(run_dir / f'{name}_lossy_{time_scale:g}x')
            _say(f'{lossy}: more than this machine can record; restarting the sweep at '
                 f'{slower:g}x')
            time_scale = slower


def _run_sweep(options: DemoOptions, run_dir: Path) -> Path:
    """Run the graph and the sweep; returns the bag path.

    Raises:
        LossyRecordError: The recorder lost too many rig frames (the sweep is stopped).
    """
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor

    bag = run_dir / 'sweep_bag'
    with _BackgroundGraph('demo_hawk', run_dir / 'logs', {
            'time_scale': f'{options.time_scale:g}', 'bag': str(bag)}, 'graph') as graph:
        context = Context()
        rclpy.init(context=context)
        node = rclpy.create_node('psr_demo', context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        try:
            _sweep(options, graph, node, executor)
        finally:
            node.destroy_node()
            executor.shutdown()
            context.try_shutdown()
    return bag


def _sweep(options: DemoOptions, graph: _BackgroundGraph, node: Node,
           executor: SingleThreadedExecutor) -> None:
    """Start the round trip on the running graph and follow it to its end."""
    from diagnostic_msgs.msg import DiagnosticArray
    from psr_interfaces.msg import SweepStatus
    from psr_interfaces.srv import StartSweep

    status: list[SweepStatus] = []
    node.create_subscription(SweepStatus, '/psr/sweep/status', status.append, 10)
    frame_loss: list[tuple[int, int]] = []

    def on_diagnostics(array: DiagnosticArray) -> None:
        loss = recorder_frame_loss(array)
        if loss is not None:
            frame_loss.append(loss)

    node.create_subscription(DiagnosticArray, '/diagnostics', on_diagnostics, 50)
    client = node.create_client(StartSweep, '/psr/sweep/start')
    deadline = time.monotonic() + 60
    while not client.service_is_ready():
        if not graph.running:
            raise AnalysisError(f'the demo graph did not come up: {graph.outcome}')
        if time.monotonic() > deadline:
            raise AnalysisError('the demo graph did not come up: no sweep service after 60 s '
                                f'(logs: {graph.log_dir})')
        executor.spin_once(timeout_sec=0.1)
    _say('graph up; starting the sweep')
    request = StartSweep.Request(
        delta_e_start=math.radians(options.start_deg),
        delta_e_end=math.radians(options.end_deg), rate=math.radians(options.rate_deg),
        settle_time=options.settle_time, round_trip=True)
    future = client.call_async(request)
    while not future.done():
        executor.spin_once(timeout_sec=0.1)
    response = future.result()
    if not response.accepted:
        raise AnalysisError(f'sweep refused: {response.message}')
    _say(response.message)
    rig_duration = 2 * abs(options.end_deg - options.start_deg) / options.rate_deg \
        + options.settle_time
    deadline = time.monotonic() + 3 * rig_duration / options.time_scale + 60
    last_report = 0.0
    while time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.2)
        if not graph.running:
            raise AnalysisError(f'the graph stopped during the sweep: {graph.outcome}')
        if frame_loss and too_lossy(*frame_loss[-1]):
            raise LossyRecordError(*frame_loss[-1], options.time_scale)
        if status and status[-1].run_id == response.run_id:
            latest = status[-1]
            if time.monotonic() - last_report > 10:
                last_report = time.monotonic()
                _say(f'{latest.state}: δe = {math.degrees(latest.delta_e):7.2f} deg, '
                     f'{100 * latest.progress:5.1f} %')
            if latest.state in ('done', 'aborted'):
                break
    else:
        raise AnalysisError('the sweep did not finish in time')
    if status[-1].state != 'done':
        raise AnalysisError(f'the sweep ended as {status[-1].state}')
    _say('sweep done; stopping the graph')


def _psr(*argv: str, allowed: tuple[int, ...] = (0,)) -> int:
    # As a user would run it: its own process, its own exit code.
    _say('psr ' + ' '.join(argv))
    sys.stdout.flush()
    code = subprocess.run([sys.executable, '-m', 'psr_ros.cli.main', *argv],
                          check=False).returncode
    if code not in allowed:
        raise AnalysisError(f'`psr {argv[0]} {argv[1]}` failed with exit code {code}')
    return code


def point_check(estimate_deg: float, standard_error_deg: float | None,
                ci95_deg: list[float] | None, truth_deg: float) -> tuple[bool, str]:
    """Whether a located point holds the truth within VERDICT_Z standard errors, and how."""
    error = estimate_deg - truth_deg
    if standard_error_deg is None or not standard_error_deg > 0.0:
        return False, f'found {estimate_deg:7.2f} deg without a standard error   OUT'
    z = error / standard_error_deg
    inside = ci95_deg is not None and ci95_deg[0] <= truth_deg <= ci95_deg[1]
    interval = (f'95 % [{ci95_deg[0]:7.2f}, {ci95_deg[1]:7.2f}] '
                f'{"holds" if inside else "misses"} it' if ci95_deg is not None else '')
    within = abs(z) <= VERDICT_Z
    return within, (f'found {estimate_deg:7.2f} ± {standard_error_deg:.2f} deg   {interval}   '
                    f'error {error:+.2f} = {z:+.1f} SE   {"ok" if within else "OUT"}')


def compare_with_ground_truth(bifurcation_json: Path) -> tuple[bool, list[str]]:
    """Match recovered bifurcation points to the emulator's; returns (all consistent, report).

    Every point of the ground truth must be found, with its type, in the sweep direction(s)
    that show it, and hold the truth within VERDICT_Z of its own standard error. The
    hysteresis band (it ends where the state jumped) must be found.
    """
    from psr_ros.core.emulation.plant_energy_radius import Plant1Dof
    from psr_ros.core.rig.config import load_rig_config
    from psr_ros.paths import config_directory

    plant = Plant1Dof.from_config(load_rig_config(config_directory() / 'rigs' /
                                                  'hawk_1dof.yaml'))
    truth = plant.ground_truth()
    analysis = json.loads(bifurcation_json.read_text())
    found = analysis['bifurcations']
    lines, ok = [], True
    for point in truth.points:
        kind = point.kind
        expected = math.degrees(point.delta_e)
        # A supercritical Hopf has no hysteresis: both sweep directions must find it. A jump
        # is seen by the direction that leaves the attractor, whichever that is.
        directions = (-1, 1) if kind == BifurcationKind.HOPF_SUPERCRITICAL else (0,)
        for direction in directions:
            candidates = [f for f in found if f['type'] == kind
                          and direction in (0, f['direction'])
                          and abs(f['delta_e_deg'] - expected) <= MATCH_RADIUS_DEG]
            label = f'{kind:<20}' + (f' {direction:+d}' if direction else '   ')
            if not candidates:
                lines.append(f'{label} truth {expected:7.2f} deg   not found   OUT')
                ok = False
                continue
            best = min(candidates, key=lambda f: abs(f['delta_e_deg'] - expected))
            within, how = point_check(best['delta_e_deg'], best.get('standard_error_deg'),
                                      best.get('ci95_deg'), expected)
            ok &= within
            lines.append(f'{label} truth {expected:7.2f} deg   {how}')
    low, high = (math.degrees(edge) for edge in truth.hysteresis)
    bands = analysis.get('hysteresis', [])
    if not bands:
        lines.append(f'{"hysteresis":<20} truth [{low:.2f}, {high:.2f}] deg   not found   OUT')
        return False, lines
    band = min(bands, key=lambda b: abs(b['delta_e_low_deg'] - low)
               + abs(b['delta_e_high_deg'] - high))
    errors = (band['delta_e_low_deg'] - low, band['delta_e_high_deg'] - high)
    lines.append(f'{"hysteresis":<20} truth [{low:.2f}, {high:.2f}] deg   found '
                 f'[{band["delta_e_low_deg"]:.2f}, {band["delta_e_high_deg"]:.2f}] deg   '
                 f'errors {errors[0]:+.2f}, {errors[1]:+.2f} (its edges are the jumps)   ok')
    return ok, lines


def compare_cbc_with_ground_truth(cbc_json: Path) -> tuple[bool, list[str]]:
    """CBC equilibria against the emulator's trim; returns (consistent, report).

    Every point must hold the true trim within CBC_THETA_TOLERANCE_DEG, the branch must span
    the range, and at least CBC_UNSTABLE_POINTS points must lie where the open-loop trim is
    unstable (the part a sweep cannot reach). The stability estimates are reported beside.
    """
    from psr_ros.core.emulation.plant_energy_radius import Plant1Dof
    from psr_ros.core.rig.config import load_rig_config
    from psr_ros.paths import config_directory

    plant = Plant1Dof.from_config(load_rig_config(config_directory() / 'rigs' /
                                                  'hawk_1dof.yaml'))
    truth = plant.ground_truth()
    report = json.loads(cbc_json.read_text())
    points = [p for b in report['branches'] if b['kind'] == 'equilibrium' for p in b['points']]
    if not points:
        return False, [f'no equilibria ({report.get("message", "")})   OUT']
    lines, ok = [], bool(report['success'])
    if not ok:
        lines.append(f'run ended early: {report["message"]}   OUT')
    errors, unstable, agree = [], 0, 0
    for p in points:
        delta_e = math.radians(p['delta_e_deg'])
        errors.append(p['theta_deg'] - math.degrees(float(truth.trim(delta_e))))
        stable = bool(truth.fixed_point_stable(delta_e))
        unstable += not stable
        agree += p['stable'] is stable
    worst = max(abs(e) for e in errors)
    within = worst <= CBC_THETA_TOLERANCE_DEG
    ok &= within
    lines.append(f'{"equilibria θ":<20} {len(points)} points, |θ − trim| max {worst:.3f} deg '
                 f'(tolerance {CBC_THETA_TOLERANCE_DEG}) {"ok" if within else "OUT"}')
    low, high = sorted(CBC_RANGE_DEG)
    spanned = [p['delta_e_deg'] for p in points]
    covers = min(spanned) <= low + 0.3 and max(spanned) >= high - 0.3
    ok &= covers
    lines.append(f'{"range":<20} [{min(spanned):.2f}, {max(spanned):.2f}] deg of '
                 f'[{low:.2f}, {high:.2f}] {"ok" if covers else "OUT"}')
    enough = unstable >= CBC_UNSTABLE_POINTS
    ok &= enough
    lines.append(f'{"unstable trims":<20} {unstable} points where the open loop is unstable '
                 f'{"ok" if enough else "OUT"}')
    lines.append(f'{"stability estimate":<20} agrees with the plant at {agree}/{len(points)} '
                 'points (not judged: see the README on its bias near Hopf points)')
    return ok, lines


def _run_cbc(run_dir: Path, analysis: Path) -> int:
    """The CBC stage: `psr cbc run` on the emulated Hawk rig; returns its exit code."""
    from psr_ros.paths import config_directory

    start, end = CBC_RANGE_DEG
    return _psr('cbc', 'run', '--emulate', str(config_directory() / 'rigs' / 'hawk_1dof.yaml'),
                '--time-scale', f'{CBC_TIME_SCALE:g}', '--branch', 'equilibria', '--from',
                f'{start:g}', '--to', f'{end:g}', '--settle', f'{CBC_SETTLE:g}',
                '--equilibrium-record', f'{CBC_EQUILIBRIUM_RECORD:g}', '--out',
                str(run_dir / 'cbc'), '--sweep', str(analysis), '--model',
                str(run_dir / 'continuation'), '--quiet', allowed=(0, 1))


def _run_impulse(options: DemoOptions, run_dir: Path) -> Path:
    """The 2-DOF part: graph up, impulse, graph down; returns the bag path."""
    from psr_ros.nodes.impulse_client import ImpulseRequest, run_impulse

    bag = run_dir / 'impulse_bag'
    with _BackgroundGraph('rig_m2370', run_dir / 'logs_m2370', {'bag': str(bag)},
                          'M2370 graph'):
        _say(f'M2370 rig graph up; +{options.impulse_deg:g} deg x 0.2 s impulse from trim')
        run_impulse(ImpulseRequest(amplitude=math.radians(options.impulse_deg), duration=0.2,
                                   record_time=options.impulse_record_time))
    return bag


def estimate_check(value: float, std_error: float, truth: float, accuracy: float,
                   ) -> tuple[bool, float]:
    """Whether an estimate holds the truth within VERDICT_Z standard errors, and within its
    stated accuracy (absolute) where its standard error resolves that; and its z-score."""
    z = abs(value - truth) / std_error if std_error > 0.0 else math.inf
    resolved = std_error <= RESOLVED_FRACTION * accuracy
    return z <= VERDICT_Z and (not resolved or abs(value - truth) <= accuracy), z


def derivative_check(value: float, std_error: float, truth: float) -> tuple[bool, str]:
    """Whether an identified derivative matches the emulator's, and the rule applied."""
    relative = abs(value - truth) / abs(truth)
    within, z = estimate_check(value, std_error, truth, DERIVATIVE_TOLERANCE * abs(truth))
    resolved = std_error <= RESOLVED_FRACTION * DERIVATIVE_TOLERANCE * abs(truth)
    rule = f'{VERDICT_Z} SE and 2 %' if resolved else f'{VERDICT_Z} SE'
    return within, f'{100 * relative:5.2f} % = {z:.1f} SE ({rule})'


def compare_derivatives(derivatives_json: Path) -> tuple[bool, list[str]]:
    """Identified derivatives against the emulator's; returns (all within, report)."""
    from psr_ros.core.rig.config import load_rig_config
    from psr_ros.paths import config_directory

    rig = load_rig_config(config_directory() / 'rigs' / 'm2370_2dof.yaml')
    truth = rig.aero.as_dict()
    result = json.loads(derivatives_json.read_text())
    lines, ok = [], True
    delay = result['delay']
    within, z = estimate_check(delay['value'], delay['std_error'], rig.servo.delay,
                               DELAY_TOLERANCE)
    ok &= within
    lines.append(f'{"delay":<6} {1e3 * delay["value"]:9.2f} ± {1e3 * delay["std_error"]:.2f} ms'
                 f'   emulator {1e3 * rig.servo.delay:.2f} ms   {z:.1f} SE '
                 f'{"ok" if within else "OUT"}')
    for name, estimate in result['parameters'].items():
        line = (f'{name:<6} {estimate["value"]:9.4f} ± {estimate["std_error"]:.4f}   '
                f'emulator {truth[name]:8.4f}')
        if name in WELL_DETERMINED:
            within, how = derivative_check(estimate['value'], estimate['std_error'],
                                           truth[name])
            ok &= within
            line += f'   {how} {"ok" if within else "OUT"}'
        lines.append(line)
    return ok, lines


def run_demo(options: DemoOptions) -> int:
    """Run the whole demo; returns the exit code."""
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('ROS_DOMAIN_ID', str(100 + os.getpid() % 100))
    from psr_ros.paths import config_directory

    run_dir = (options.out / time.strftime('run-%Y%m%d-%H%M%S')).resolve()
    run_dir.mkdir(parents=True)
    started = time.monotonic()
    _say(f'output folder: {run_dir}')
    bag = run_sweep_at_a_time_scale_that_holds(options, run_dir, _run_sweep)
    analysis, model, validation = run_dir / 'analysis', run_dir / 'model', run_dir / 'validation'
    _psr('bag', 'info', str(bag))
    _psr('analyze', 'sweep', str(bag), '--out', str(analysis))
    _psr('model', 'build', str(bag), '--out', str(model))  # table.yaml and table.png
    _psr('model', 'validate', '--table', str(model / 'table.yaml'), '--bag', str(bag), '--out',
         str(validation))
    from psr_ros.core.limit_cycle.table import load_table

    low, high = (math.degrees(x) for x in load_table(model / 'table.yaml').delta_e_range)
    # Exit 1 here means a branch could not be finished; the diagram and the reason are still
    # written, and the demo goes on to the other rig and fails at the end.
    continuation_code = _psr(
        'continue', '--model', 'estimator', '--table', str(model / 'table.yaml'), '--from',
        f'{high:.4f}', '--to', f'{low:.4f}', '--out', str(run_dir / 'continuation'),
        '--overlay', str(analysis), allowed=(0, 1))
    sweep_ok, sweep_lines = compare_with_ground_truth(analysis / 'bifurcation.json')
    _run_cbc(run_dir, analysis)
    cbc_ok, cbc_lines = compare_cbc_with_ground_truth(run_dir / 'cbc' / 'cbc.json')
    impulse_bag = _run_impulse(options, run_dir)
    _psr('identify', str(impulse_bag), '--rig',
         str(config_directory() / 'rigs' / 'm2370_2dof.yaml'), '--out',
         str(run_dir / 'identification'), '--quiet')
    derivatives_ok, derivative_lines = compare_derivatives(
        run_dir / 'identification' / 'derivatives.json')
    _say('Hawk rig: recovered bifurcation points against the emulator ground truth:')
    for line in sweep_lines:
        print('    ' + line)
    _say('Hawk rig: control-based continuation of the equilibria against the emulator trim:')
    for line in cbc_lines:
        print('    ' + line)
    if continuation_code:
        _say('continuation of the built model left a branch unfinished (see above); its '
             'diagram is in continuation/')
    _say('M2370 rig: identified derivatives (per rad) against the emulator:')
    for line in derivative_lines:
        print('    ' + line)
    _say(f'finished in {time.monotonic() - started:.0f} s; everything is in {run_dir}')
    return 0 if sweep_ok and cbc_ok and derivatives_ok and continuation_code == 0 else 1
