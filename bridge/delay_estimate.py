"""The link's delay, measured on the robot side: how many periods after it was *sent* a torque
acts, read from the effort the robot reports (`controller.prediction.delay_from_effort`; the
onboard loop's own torque is one period later still, its answer being pipelined:
`app.robot.onboard.OnboardPlant.delay_periods`),
and the last period's velocity residual — what the predictions of the guard's hold and of the
onboard loop (`app.robot.onboard.OnboardPlant`) need (`DelayEstimate.predicted`).

State only, no thread or socket: `bridge.zenoh_robot.RobotNode` feeds it each state and each
torque it sends.
"""

from __future__ import annotations

import collections

import numpy as np

from bridge.interface import RobotState
from controller.prediction import MAX_DELAY_PERIODS, Predictor, delay_from_effort

DELAY_WINDOW = 200  # measured delays kept; the delay is their mode
TORQUES_KEPT = 16  # torques sent, newest last (≥ MAX_DELAY_PERIODS: the ones in flight)


class DelayEstimate:
    """`nominal` a DuctRobot, `dt_s` the period [s], `paced` whether the robot's states pace
    the loop (then the pipelined answer's 2 periods until measured)."""

    def __init__(self, nominal, dt_s: float, *, paced: bool):
        self.nominal, self.dt_s, self.paced = nominal, dt_s, paced
        self._predictor = Predictor(nominal)  # compiled here, not in a period
        self._ring = np.zeros((TORQUES_KEPT, 5))  # the torques sent: slot count mod KEPT
        self._count = 0  # torques sent in all
        self.measured: int | None = None  # the mode of the last DELAY_WINDOW, None until then
        self.residual_dq1 = np.zeros(5)
        self._delays: collections.deque = collections.deque(maxlen=DELAY_WINDOW)
        self._counts: collections.Counter = collections.Counter()
        self._previous_state = None

    def sent(self, tau_Nm) -> None:
        """A torque (5,) [N·m] sent to the robot this period (copied into the ring)."""
        self._ring[self._count % TORQUES_KEPT] = tau_Nm
        self._count += 1

    def _last_sent(self, n: int) -> np.ndarray:
        """The last n torques sent (≤ n if fewer were, or more than the ring keeps), (m, 5),
        oldest first (one copy out of the ring, not a list of arrays stacked every period)."""
        n = min(n, self._count, TORQUES_KEPT)
        slots = np.arange(self._count - n, self._count) % TORQUES_KEPT
        return self._ring[slots]

    def measure(self, state, effort_Nm) -> None:
        """This period's state and the effort (5,) [N·m] the robot reports with it. None: the
        robot reports no effort (a joint_state_broadcaster without effort interfaces; the
        simulated plant in this process) — no delay is measured, and when paced the residual
        is taken under the torque sent the period before the last (a torque sent with state n
        acting from cycle n + 1: the least delay, `OnboardPlant.delay_periods`'s 2 for the
        loop), not under zeros (which made the residual the whole applied torque's effect,
        and the prediction count it twice)."""
        previous, self._previous_state = self._previous_state, state
        if effort_Nm is None:
            if not self.paced or self._count < 2:
                return
            effort_Nm = self._last_sent(2)[0]
        else:
            self._measure_delay(effort_Nm)
        self._residual(previous, state, effort_Nm)

    def _measure_delay(self, effort_Nm) -> None:
        k = delay_from_effort(effort_Nm, self._last_sent(MAX_DELAY_PERIODS + 1))
        if k is not None:
            if len(self._delays) == self._delays.maxlen:
                self._counts[self._delays[0]] -= 1
            self._delays.append(k)
            self._counts[k] += 1
            self.measured = max(self._counts, key=self._counts.__getitem__)

    def _residual(self, previous, state, effort_Nm) -> None:
        """The last period's velocity residual, from `previous` to `state` under `effort_Nm`."""
        if previous is None:
            return
        periods = round((state.t_s - previous.t_s) / self.dt_s)
        if not 1 <= periods <= MAX_DELAY_PERIODS:  # a gap (or a restart): start afresh
            self.residual_dq1 = np.zeros(5)
            return
        residual = self._predictor.residual(
            previous.base_pose, previous.q1, previous.dq1, state.dq1, effort_Nm, self.dt_s,
            periods,
        )  # fmt: skip
        self.residual_dq1 = residual if np.all(np.isfinite(residual)) else np.zeros(5)

    @property
    def periods(self) -> int:
        """The hold's delay: the measured one; paced until measured, 2 (the pipelined
        answer's); else 0."""
        if self.measured is not None:
            return self.measured
        return 2 if self.paced else 0

    def counts(self) -> dict[int, int]:
        """How many of the last DELAY_WINDOW measured delays were k periods, by k."""
        return {k: n for k, n in sorted(self._counts.items()) if n}

    def predicted(self, state, k: int):
        """(pose, q1, q̇1) of `state` carried k periods forward under the last k torques sent,
        with the last residual (`controller.prediction`); None if fewer were sent, or if the
        prediction is not finite."""
        in_flight = self._last_sent(k) if k > 0 else ()
        if k <= 0 or len(in_flight) < k:
            return None
        pose, q1, dq1 = self._predictor.state(
            state.base_pose, state.q1, state.dq1, in_flight, self.dt_s, self.residual_dq1
        )
        if not (np.all(np.isfinite(q1)) and np.all(np.isfinite(dq1))):
            return None
        return pose, q1, dq1

    def ahead(self, state, k: int) -> RobotState | None:
        """`predicted` as a RobotState at its time, t_s + k·dt: what the loop's law runs on
        (`app.loop.period.ControlLoop.tick` through `robot.ahead`); None as `predicted`."""
        predicted = self.predicted(state, k)
        if predicted is None:
            return None
        return RobotState(state.t_s + k * self.dt_s, *predicted)
