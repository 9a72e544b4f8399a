"""The controlled rig: the feedback running against a reference, sample by sample, with aborts.

``ControlledRig`` closes the loop through a ``RigInterface``: each sample it evaluates the
reference ``θ*(φ)`` at the controller's phase φ (integrated from ω, so changing ω never jumps
the reference), commands ``δe₀ + K_p (θ* − θ) + K_d (θ̇* − θ̇)`` inside the tailplane
envelope and rate limit, and records what a measurement needs. It aborts, returning the rig to
its safe deflection, on loss of lock (|θ − θ*| beyond ``cbc.max_tracking_error``), excessive
control effort (|δe − δe₀| beyond ``cbc.max_control``), a pitch near the gimbal stop, or a
non-finite reading.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from psr_ros.core.cbc.controller import FeedbackLaw
from psr_ros.core.cbc.fourier import FourierSeries
from psr_ros.errors import AnalysisError

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from psr_ros.core.cbc.controller import ControllerDesign
    from psr_ros.core.cbc.rig_interface import RigInterface
    from psr_ros.core.rig.config import RigConfig

__all__ = ['CbcAbortError', 'CbcStoppedError', 'ControlledRig', 'Record', 'Reference']

_TWO_PI = 2.0 * math.pi
_STOP_FRACTION = 0.9  # abort before the gimbal stop: at this fraction of rig.limits.theta


class CbcAbortError(AnalysisError):
    """A controlled run diverged and was stopped; the rig was returned to its safe deflection."""


class CbcStoppedError(AnalysisError):
    """A controlled run was stopped on request (a cancel); the rig was returned to safe."""


@dataclass(frozen=True)
class Reference:
    """The reference ``θ*(φ)`` and the constant part of the control.

    Attributes:
        series: θ* as a Fourier series in the phase (rad).
        omega: dφ/dt, rad/s (0 for a constant reference).
        delta_e0: δe₀, rad.
    """

    series: FourierSeries
    omega: float
    delta_e0: float

    @classmethod
    def constant(cls, theta: float, delta_e0: float) -> Reference:
        """A constant reference (equilibria)."""
        return cls(FourierSeries(float(theta), ()), 0.0, float(delta_e0))


@dataclass(frozen=True)
class Record:
    """Samples of a controlled run.

    Attributes:
        t: Rig time, s.
        phase: Reference phase, rad (continuous across runs).
        theta: Measured pitch, rad.
        q: Measured pitch rate, rad/s.
        delta_e: Measured deflection, rad.
        command: Commanded deflection, rad.
        theta_ref: θ* at each sample, rad.
        saturated: Samples whose command was clamped by the envelope or the rate limit.
    """

    t: NDArray[np.float64]
    phase: NDArray[np.float64]
    theta: NDArray[np.float64]
    q: NDArray[np.float64]
    delta_e: NDArray[np.float64]
    command: NDArray[np.float64]
    theta_ref: NDArray[np.float64]
    saturated: int


class ControlledRig:
    """The feedback loop around a rig.

    Args:
        rig: The rig interface.
        design: The accepted controller.
        config: Rig configuration (servo envelope, gimbal stop, ``cbc`` abort limits).

    Attributes:
        should_stop: Asked before every sample; True stops the run (``CbcStoppedError``)
            with the rig made safe. None: never.
        recover_from_aborts: After an abort the continuation re-engages and goes on with the
            next stage (an emulated rig); False: an abort ends the whole run (a real rig, whose
            safe state is disarmed and never re-armed by the run).
    """

    def __init__(self, rig: RigInterface, design: ControllerDesign, config: RigConfig) -> None:
        self.rig = rig
        self.design = design
        self.config = config
        cbc = design.config
        s = config.servo
        self.law = FeedbackLaw(design.gains, s.min, s.max, s.rate_limit, config.sample_period,
                               s.safe)
        self.dt = 1.0 / rig.sample_rate
        self.max_control = cbc.max_control
        self.max_error = cbc.max_tracking_error
        self.theta_stop = _STOP_FRACTION * config.limits.theta
        self.phase = 0.0
        self.samples = 0
        self.reference: Reference | None = None
        self.should_stop: Callable[[], bool] | None = None
        self.recover_from_aborts = True

    @property
    def rig_time(self) -> float:
        """Rig time spent under control, s."""
        return self.samples * self.dt

    def engage(self, delta_e: float | None = None) -> Reference:
        """Take over the rig where it is: the reference becomes the pitch now, δe₀ the deflection.

        Args:
            delta_e: Deflection in force, rad (default: the servo's safe deflection).

        Returns:
            The reference now held (later ``run`` calls ramp from it).
        """
        start = self.config.servo.safe if delta_e is None else float(delta_e)
        self.law.last = start
        self.rig.set_command(start)
        reading = self.rig.read()
        self.samples += 1
        self.reference = Reference.constant(reading.theta, start)
        return self.reference

    def run(self, reference: Reference, duration: float, *, record: bool = False,
            offsets: NDArray[np.float64] | None = None, ramp: float = 0.0) -> Record | None:
        """Hold the loop on a reference for ``duration`` seconds.

        Args:
            reference: The reference and δe₀.
            duration: s.
            record: Return the samples.
            offsets: Extra δe₀ per sample, rad: small deflection steps that excite the loop
                independently of its state (for a stability estimate), or None.
            ramp: Blend from the previous reference to this one over this time, s (no jump).

        Returns:
            The record, or None if not recorded.

        Raises:
            CbcAbortError: On divergence; the rig has been made safe.
        """
        n = int(round(duration / self.dt))
        out = np.empty((7, n)) if record else None
        previous = self.reference or reference
        self.reference = reference
        h_new = np.asarray(reference.series.harmonics, complex)
        h_old = np.asarray(previous.series.harmonics, complex)
        order = max(h_new.size, h_old.size)
        h_new = np.pad(h_new, (0, order - h_new.size))
        h_old = np.pad(h_old, (0, order - h_old.size))
        k = np.arange(1, order + 1)
        ramp_n = max(1, int(round(ramp / self.dt))) if ramp > 0 else 0
        law = self.law
        sat0 = law.saturated
        rig = self.rig
        stop = self.should_stop
        for i in range(n):
            if stop is not None and stop():
                rig.make_safe()
                raise CbcStoppedError(f'controlled run stopped on request at rig time '
                                      f'{self.rig_time:.1f} s; the rig was returned to safe')
            w = 1.0 if i >= ramp_n else (i + 1) / ramp_n
            mean = (1 - w) * previous.series.mean + w * reference.series.mean
            d0 = (1 - w) * previous.delta_e0 + w * reference.delta_e0
            om = (1 - w) * previous.omega + w * reference.omega
            if order:
                h = (1 - w) * h_old + w * h_new if w < 1.0 else h_new
                rot = np.exp(1j * k * self.phase)
                terms = h * rot
                theta_ref = mean + float(np.real(terms.sum()))
                rate_ref = -om * float(np.imag((k * terms).sum()))
            else:
                theta_ref, rate_ref = mean, 0.0
            if offsets is not None:
                d0 += float(offsets[i])
            reading = rig.read()
            self.samples += 1
            fb = law.feedback(theta_ref, rate_ref, reading.theta, reading.q)
            self._check(reading.theta, reading.q, theta_ref, fb)
            cmd = law.command(d0, fb)
            rig.set_command(cmd)
            if out is not None:
                out[:, i] = (reading.t, self.phase, reading.theta, reading.q, reading.delta_e,
                             cmd, theta_ref)
            # The phase of the next sample; a sample's phase is that of the reference it saw.
            self.phase += om * self.dt
            if self.phase > 1e6:
                self.phase -= _TWO_PI * math.floor(self.phase / _TWO_PI)
        if out is None:
            return None
        return Record(out[0], out[1], out[2], out[3], out[4], out[5], out[6],
                      saturated=law.saturated - sat0)

    def _check(self, theta: float, q: float, theta_ref: float, feedback: float) -> None:
        problem = ''
        if not (math.isfinite(theta) and math.isfinite(q)):
            problem = f'non-finite reading θ = {theta}, q = {q}'
        elif abs(theta - theta_ref) > self.max_error:
            problem = (f'loss of lock: |θ − θ*| = {math.degrees(abs(theta - theta_ref)):.2f} deg'
                       f' > cbc.max_tracking_error_deg = {math.degrees(self.max_error):.2f}')
        elif abs(feedback) > self.max_control:
            problem = (f'control effort |δe − δe₀| = {math.degrees(abs(feedback)):.2f} deg > '
                       f'cbc.max_control_deg = {math.degrees(self.max_control):.2f}')
        elif abs(theta) > self.theta_stop:
            problem = (f'pitch {math.degrees(theta):.1f} deg within '
                       f'{100 * (1 - _STOP_FRACTION):.0f} % of the gimbal stop')
        if problem:
            self.rig.make_safe()
            raise CbcAbortError(f'controlled run aborted at rig time {self.rig_time:.1f} s: '
                                f'{problem}; the rig was returned to its safe deflection')

    def make_safe(self) -> None:
        """Return the rig to safe (end of a run)."""
        self.rig.make_safe()
