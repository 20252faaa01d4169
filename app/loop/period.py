"""The control loop's one period, shared by `ductbot headless` and the console.

    measured = robot.read_state()
    ref      = reference.sample(t)
    state, output = controller.step(state, gains, measured, ref)
    robot.send_torque(output.tau_cmd_Nm)

The loop owns the controller state and the current gains; `set_gains` swaps in a new, already
validated `Gains` object, which the next tick picks up (a single reference assignment, atomic in
CPython, so a GUI thread may call it while the loop runs).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from bridge.interface import RobotInterface, RobotState
from controller.gains import Gains
from controller.law import AdaptiveRobustController, ControllerState, ControlOutput
from controller.reference import Reference, ReferenceSample, hold_before_limits


def advance_desired_pose(
    q_desired: np.ndarray, ref: ReferenceSample, dt_s: float, r: float, R: float
) -> None:
    """Where the reference wants the robot: q_desired (6,) = (x, y, θ, θ1, θ2, θ3), advanced in
    place by one period of the reference's wheel rates through the differential drive (eq. 4;
    heading first, then position — the same order as the console shows it)."""
    x, y, theta = q_desired[0], q_desired[1], q_desired[2]
    rate_left, rate_right = float(ref.dq1d[0]), float(ref.dq1d[1])
    theta += dt_s * r / R * (rate_right - rate_left)
    forward = r / 2 * (rate_left + rate_right)
    q_desired[0] = x + dt_s * forward * math.cos(theta)
    q_desired[1] = y + dt_s * forward * math.sin(theta)
    q_desired[2] = theta
    q_desired[3:] = ref.q1d[2:]


@dataclass(frozen=True)
class Tick:
    """What one period measured, wanted and commanded."""

    t_s: float
    measured: RobotState
    ref: ReferenceSample
    output: ControlOutput


def tick_signals(tick: Tick, nominal) -> dict:
    """Every signal of one tick by its log name (`app.loop.recording.FIELDS`): what headless stores
    and what the MCAP log carries. `nominal` (a DuctRobot) gives the platform's rates (eq. 4)."""
    m, r, o = tick.measured, tick.ref, tick.output
    return {
        "t": tick.t_s,
        "q": m.q,
        "dq": np.concatenate([nominal.base_velocity(m.base_pose[2], m.dq1), m.dq1[2:]]),
        "q1": m.q1,
        "dq1": m.dq1,
        "q1d": r.q1d,
        "dq1d": r.dq1d,
        "ddq1d": r.ddq1d,
        "e": o.e,
        "x2": o.x2,
        "tau": o.tau_cmd_Nm,
        "f_hat": o.f_hat_Nm,
        "d_hat": o.d_hat_Nm,
        "weight_norm": o.weight_norm,
        "saturated": o.saturated,
    }


class ControlLoop:
    def __init__(
        self,
        robot: RobotInterface,
        controller: AdaptiveRobustController,
        gains: Gains,
        reference: Reference,
    ):
        self.robot = robot
        self.controller = controller
        self.reference = reference
        self._gains = gains
        self.state: ControllerState = controller.initial_state()
        limits = controller.nominal.limits
        self._lower_rad, self._upper_rad = limits.lower_rad, limits.upper_rad
        self.reference_held_periods = 0  # periods the reference was held back before a limit
        self.reference_held = np.zeros(5, dtype=bool)  # the joints held back, last time

    @property
    def gains(self) -> Gains:
        return self._gains

    def set_gains(self, gains: Gains) -> None:
        if not isinstance(gains, Gains):
            raise TypeError(f"gains must be a Gains, got {type(gains).__name__}")
        self._gains = gains

    def reset_weights(self) -> None:
        """Ŵ = 0 and ∫x2 = 0: the network starts learning afresh."""
        self.state = self.controller.initial_state()

    def _sample(self, t_s: float, count: bool = True) -> ReferenceSample:
        """The reference at t_s, held back before the joints' limits (counted if `count`)."""
        ref = self.reference.sample(t_s)
        q1d, dq1d, ddq1d, held = hold_before_limits(
            ref.q1d, ref.dq1d, ref.ddq1d, self._lower_rad, self._upper_rad
        )
        if held.any():
            ref = ReferenceSample(q1d, dq1d, ddq1d)
        if held.any() and count:
            self.reference_held_periods += 1
            self.reference_held = held
        return ref

    def tick(self, t_s: float | None) -> Tick:
        """One period at time t_s — or, with t_s None, at the measured state's own time (a
        remote robot, whose clock paces the loop).

        A robot whose torques act k periods late (`robot.ahead`, e.g. `bridge.delay_prediction`
        in-process, `app.robot.onboard.OnboardPlant` behind the agent) gives the state predicted
        for when the torque acts, at t_s + k·dt (`controller.prediction`): the law runs on it
        and on the reference there; the tick keeps the measured state, the reference now and
        the error e = q1d − q1 measured now — what was tracked, not what was predicted (x2 and
        the rest are the law's)."""
        measured = self.robot.read_state()
        if t_s is None:
            t_s = measured.t_s
        ahead = getattr(self.robot, "ahead", None)
        predicted = ahead(measured) if ahead is not None else None
        if predicted is None:
            ref = self._sample(t_s)
            self.state, output = self.controller.step(self.state, self._gains, measured, ref)
            self.robot.send_torque(output.tau_cmd_Nm)
            return Tick(t_s, measured, ref, output)
        law_ref = self._sample(t_s + (predicted.t_s - measured.t_s))
        self.state, output = self.controller.step(self.state, self._gains, predicted, law_ref)
        self.robot.send_torque(output.tau_cmd_Nm)
        ref = self._sample(t_s, count=False)
        output = dataclasses.replace(output, e=ref.q1d - measured.q1)
        return Tick(t_s, measured, ref, output)
