"""`RemoteRobot`: the controller's side of a link to a robot in another process — a
`RobotInterface` whatever carries the messages (Zenoh: `bridge.zenoh_client.ZenohRobot`; ROS 2
over DDS: `bridge.dds_link.DdsRobot`).

`read_state()` waits for the next joint state (the robot's publishing paces the loop) and
returns it with the platform pose from the robot's odometry — or, if the robot serves none,
from wheel odometry integrated here (eq. 4). `send_torque()` publishes a command that echoes the
state it answers, with a sequence number and a validity.

Link safety on this side: no new state within `state_timeout_s` (100 ms), or the robot gone
(its liveliness token, or its DDS publisher) → `LinkLostError`: the loop stops commanding, and
the controller state (weights, integral) is not stepped, so adaptation and integral action are
frozen. When states come back the link stays *disarmed* — `read_state` keeps raising until
`rearm()` (the operator's decision). Malformed states are dropped and counted. Measured in
`tests/test_zenoh.py` (two processes on loopback): `kill -9` of the robot detected in 13 ms,
SIGSTOP in 101 ms.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from bridge.client_link import WheelOdometry
from bridge.interface import LinkLostError, RobotState, TorqueCommandError
from bridge.zenoh_session import reduce_timer_slack

STATE_TIMEOUT_S = 0.1
# While read_state waits for the next state: at most this long in the link's wait between
# looks at the liveliness, the deadline and `on_wait` (the agent's control key: an E-STOP read
# while a paced robot's states are late). Over DDS the wait ends when a state arrives (rclpy's
# wait set) — where polling every 20 µs cost the agent ~10⁴ wake-ups a second at real-time
# priority on the same two cores as the console; over Zenoh it is one poll (`POLL_S`).
WAIT_SLICE_S = 0.5e-3
COMMAND_VALID_NS = 50_000_000


@dataclass
class LinkParts:
    """What carries a `RemoteRobot`'s messages, a job each (`bridge.client_link` has the Zenoh
    ones; `bridge.dds_link` the DDS ones):

    intake: what arrives (`poll`, `joint`, `joint_arrived`, `fresh_odometry`, `newest_stamp_ns`,
        `robot_link`, `states`, `malformed`, `close`) — `bridge.client_link.StateIntake`;
    liveliness: whether the robot is there (`alive`, `robot_gone`, `forget_gone`, `close`);
    commands: torques and the operator's controls out (`torque`, `control`, `seq`);
    where: the robot's joint states, as a refusal names them ("<key> on Zenoh");
    closers: what else to close with the link (a liveliness token, a DDS participant).
    """

    intake: object
    liveliness: object
    commands: object
    where: str
    closers: list = field(default_factory=list)


class RemoteRobot:
    """A robot at the other end of `parts` (`LinkParts`). `model` a DuctRobot (names, r, R,
    limits). The link state, the arming and the clock are kept here; what carries the messages
    is in the parts.
    """

    def __init__(
        self,
        parts: LinkParts,
        model,
        *,
        state_timeout_s: float = STATE_TIMEOUT_S,
        valid_ns: int = COMMAND_VALID_NS,
        auto_rearm: bool = False,
    ):
        self.model = model
        self.names = tuple(model.limits.names)
        self.state_timeout_s = float(state_timeout_s)
        self.valid_ns = int(valid_ns)
        self._returned_stamp = 0
        self._t0_stamp = None
        self._wheels = WheelOdometry(model)  # the pose, if the robot serves no odometry
        # the longest time from a joint state's arrival here to the command answering it going
        # out (this side's share of a late answer: polling, decoding, the control law, encoding)
        self.slowest_answer_ms = 0.0
        self.armed = True
        # the agent's hardware side: states back after a gap re-arm this link by themselves —
        # the node in front (`bridge.zenoh_robot.RobotNode`) holds the robot with the
        # controlled stop from the state read then, and its own re-arm is the operator's
        self.auto_rearm = bool(auto_rearm)
        self.on_wait = None  # called while read_state waits (the node reads its control key)
        self.link_state = "waiting"  # waiting | up | lost | disarmed
        self.lost_reason = ""
        self.lost_at = math.nan
        self.applied_torque_Nm = np.zeros(5)
        self.reported_effort_Nm: np.ndarray | None = None
        self._last_state: RobotState | None = None
        self._parts = parts
        self._commands = parts.commands
        self._intake = parts.intake
        self._liveliness = parts.liveliness
        reduce_timer_slack()  # the thread that builds the link is the loop that polls it

    # ------------------------------------------------- the parts' figures (tests reach these)
    @property
    def _joint(self):
        return self._intake.joint

    @property
    def robot_link(self) -> dict:
        return self._intake.robot_link

    @property
    def robot_alive(self) -> bool:
        return self._liveliness.alive

    @property
    def _seq(self) -> int:
        return self._commands.seq

    @_seq.setter
    def _seq(self, seq: int) -> None:
        self._commands.seq = seq

    @property
    def _control(self):
        return self._commands.controls

    def _lose(self, reason: str) -> None:
        if self.link_state in ("up", "waiting"):
            self.link_state, self.lost_reason = "lost", reason
            self.lost_at = time.monotonic()
            self.armed = False

    # ------------------------------------------------------------------------ interface
    def wait_for_robot(self, timeout_s: float = 10.0) -> None:
        """Block until the first state arrives; LinkLostError if none within timeout_s."""
        deadline = time.monotonic() + timeout_s
        intake = self._intake
        while intake.joint is None:
            intake.poll()
            if time.monotonic() > deadline:
                raise LinkLostError(f"no joint state on {self._parts.where} within {timeout_s:g} s")
            time.sleep(0.001)
        self.link_state = "up"

    def read_state(self) -> RobotState:
        """The next state (newer than the last one returned); LinkLostError if none arrives
        within the state timeout, or while the link is disarmed."""
        deadline = time.monotonic() + self.state_timeout_s
        intake = self._intake
        while True:
            intake.poll()
            if self._liveliness.robot_gone(intake.joint_arrived):
                self._liveliness.forget_gone()
                self._lose(f"{self._liveliness.gone_words} (no state since)")
                raise LinkLostError(self.lost_reason)
            if intake.joint is not None and intake.joint.stamp_ns != self._returned_stamp:
                break
            if time.monotonic() > deadline:
                self._lose(f"no joint state for {self.state_timeout_s * 1e3:.0f} ms")
                raise LinkLostError(self.lost_reason)
            if self.on_wait is not None:
                self.on_wait()
            intake.wait(min(WAIT_SLICE_S, max(0.0, deadline - time.monotonic())))
        joint = intake.joint
        self._returned_stamp = joint.stamp_ns
        # what the drives applied at this sample (None: the robot reports no effort)
        self.reported_effort_Nm = joint.effort if joint.effort_reported else None
        if not self.armed and self.auto_rearm:
            self.armed = True
        if not self.armed:
            self.link_state = "disarmed"
            raise LinkLostError(f"states are back after: {self.lost_reason}; re-arm to command")
        odom = intake.fresh_odometry()
        self.link_state = "up"
        if self._t0_stamp is None:
            self._t0_stamp = joint.stamp_ns
        t_s = (joint.stamp_ns - self._t0_stamp) * 1e-9
        if odom is not None:
            pose = odom.pose
        else:
            pose = self._wheels.advance(joint)
        self._last_state = RobotState(t_s, pose, joint.position, joint.velocity)
        return self._last_state

    def restart_clock(self) -> None:
        """The next state's t_s is 0 (a Reset of the loop; the robot itself runs on)."""
        self._t0_stamp = None

    def true_state(self) -> RobotState:
        """The newest state received, as the robot reported it: what the console shows and
        where a Reset blends from — also while the loop is paused or the link disarmed, when
        `read_state` is not taking states. (After a robot came back, the last state *read* was
        the old robot's, and a Reset blended the reference from there: the re-arm test saw
        arm_joint3 0.054 rad off half a second later in 1 of 4 runs; 6 of 6 passed after.)
        Does not consume the state for `read_state`."""
        joint, last = self._intake.joint, self._last_state
        if joint is None:
            return RobotState(0.0, np.zeros(3), np.zeros(5), np.zeros(5))
        if last is not None and joint.stamp_ns == self._returned_stamp:
            return last
        odom = self._intake.fresh_odometry()
        if odom is not None:
            pose = odom.pose
        else:  # wheel odometry is integrated by read_state only
            pose = last.base_pose if last is not None else np.zeros(3)
        t_s = 0.0 if self._t0_stamp is None else (joint.stamp_ns - self._t0_stamp) * 1e-9
        return RobotState(t_s, pose, joint.position, joint.velocity)

    def step(self, dt_s: float) -> None:
        """Nothing to do: a remote robot runs by itself (the loop is paced by its states)."""

    def idle(self) -> None:
        """While the loop is not running: keep draining the channels (so the figures say
        whether states arrive), without changing the link state."""
        self._intake.poll()

    def link_figures(self) -> dict:
        """The link as the console's status and metrics.json show it (ms figures: `ms_text`)."""
        intake = self._intake
        age = time.monotonic() - intake.joint_arrived if intake.joint is not None else math.inf
        return {
            "link_state": self.link_state,
            "last_state_age_s": age,
            "lost_reason": self.lost_reason,
            "states_received": intake.states,
            "malformed_states": intake.malformed,
            "slowest_answer_ms": self.slowest_answer_ms,
            "robot_alive": self.robot_alive,
            "robot": dict(intake.robot_link),
        }

    def send_torque(self, tau_cmd_Nm) -> None:
        tau = np.asarray(tau_cmd_Nm, dtype=float)
        limits = self.model.limits.effort_Nm
        if tau.shape != (5,) or not np.all(np.isfinite(tau)) or np.any(np.abs(tau) > limits):
            raise TorqueCommandError(f"torque must be 5 finite values within ±{limits.tolist()}")
        if self.link_state != "up":
            return  # never command over a lost or disarmed link
        self._commands.torque(tau, self._returned_stamp, self.valid_ns)
        self.applied_torque_Nm = tau
        answer_ms = (time.monotonic() - self._intake.joint_arrived) * 1e3
        self.slowest_answer_ms = max(self.slowest_answer_ms, answer_ms)

    def send_zero(self) -> None:
        """Zero effort, whatever the link's state: it needs no fresh state (an E-STOP, the
        way out's last step). Answers the newest state received (0: none)."""
        self._commands.torque(np.zeros(5), self._intake.newest_stamp_ns(), self.valid_ns)
        self.applied_torque_Nm = np.zeros(5)

    def send_control(self, op: str) -> None:
        """The operator's "estop", "stop", "rearm", "reset_estop" or "park" to the robot side
        (`bridge.link_guard`); sent whatever the link's state (an e-stop most of all)."""
        self._commands.control(op, self._intake.newest_stamp_ns())

    def reset_estop(self) -> None:
        """The operator's Reset of an E-STOP (the robot side's latch; a re-arm leaves it)."""
        self.armed = True
        if self.link_state in ("disarmed", "lost"):
            self.link_state = "waiting"
        self.send_control("reset_estop")

    def rearm(self) -> None:
        """The operator's go-ahead after a lost link or a stop: the robot side re-arms, and
        this side commands again from the next state."""
        self.armed = True
        if self.link_state in ("disarmed", "lost"):
            self.link_state = "waiting"
        self.send_control("rearm")

    def close(self) -> None:
        self._intake.close()
        self._liveliness.close()
        for closer in self._parts.closers:
            closer()
