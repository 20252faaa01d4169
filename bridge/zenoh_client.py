"""`ZenohRobot`: the controller's side of the Zenoh wire, a `RobotInterface` over `bridge.wire`.

`read_state()` waits for the next joint state (the robot's publishing paces the loop) and
returns it with the platform pose from the robot's odometry — or, if the robot serves none,
from wheel odometry integrated here (eq. 4). `send_torque()` publishes a command that echoes the
state it answers, with a sequence number and a validity.

Link safety on this side: no new state within `state_timeout_s` (100 ms), or the robot's
liveliness token gone → `LinkLostError`: the loop stops commanding, and the controller state
(weights, integral) is not stepped, so adaptation and integral action are frozen. When states
come back the link stays *disarmed* — `read_state` keeps raising until `rearm()` (the
operator's decision). Malformed states are dropped and counted. Measured in
`tests/test_zenoh.py` (two processes on loopback): `kill -9` of the robot detected in 13 ms,
SIGSTOP in 101 ms.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass

import numpy as np

from bridge.interface import LinkLostError, RobotState, TorqueCommandError
from bridge.wire import (
    Wire,
    WireError,
    decode_joint_state,
    decode_odometry,
    encode_command,
    encode_control,
    rmw_attachment,
)
from bridge.zenoh_session import (
    DEFAULT_ENDPOINT,
    POLL_S,
    TOKEN_GRACE_S,
    make_config,
    open_session,
    reduce_timer_slack,
)

STATE_TIMEOUT_S = 0.1
COMMAND_VALID_NS = 50_000_000


def ms_text(value) -> str:
    """A link figure in ms to two decimals, or "–" where it was not reported."""
    return f"{value:.2f}" if isinstance(value, int | float) else "–"


class ZenohRobot:
    """A robot served on `wire` through `session`. `model` a DuctRobot (names, r, R, limits)."""

    def __init__(
        self,
        session,
        wire: Wire,
        model,
        *,
        state_timeout_s: float = STATE_TIMEOUT_S,
        valid_ns: int = COMMAND_VALID_NS,
        role: str = "controller",
        auto_rearm: bool = False,
    ):
        import os

        import zenoh

        self.session, self.wire, self.model = session, wire, model
        self.names = tuple(model.limits.names)
        self.state_timeout_s = float(state_timeout_s)
        self.valid_ns = int(valid_ns)
        self._joint = None  # latest JointStateSample
        self._joint_arrived = 0.0
        self._odom = None
        self._odom_arrived = 0.0
        self._returned_stamp = 0
        self._t0_stamp = None
        self._pose = None  # wheel odometry, if the robot serves none
        self._last_stamp_used = None
        self.malformed = 0
        self.states = 0
        # the longest time from a joint state's arrival here to the command answering it going
        # out (this side's share of a late answer: polling, decoding, the control law, encoding)
        self.slowest_answer_ms = 0.0
        self.armed = True
        # the agent's hardware side: states back after a gap re-arm this link by themselves —
        # the node in front (`bridge.zenoh_robot.RobotNode`) holds the robot with the
        # controlled stop from the state read then, and its own re-arm is the operator's
        self.auto_rearm = bool(auto_rearm)
        self.on_wait = None  # called while read_state waits (the node reads its control key)
        self._sender = os.urandom(8).hex()  # this side's sequence space for control messages
        self.link_state = "waiting"  # waiting | up | lost | disarmed
        self.lost_reason = ""
        self.lost_at = math.nan
        self.robot_alive = False
        self._token_gone_s: float | None = None  # when the robot's token went (monotonic)
        self.robot_link: dict = {}
        self._seq = 0
        self._gid = bytes(16)
        self.applied_torque_Nm = np.zeros(5)
        self.reported_effort_Nm: np.ndarray | None = None
        self._last_state: RobotState | None = None
        self._pub = session.declare_publisher(
            wire.commands(), congestion_control=zenoh.CongestionControl.DROP, express=True
        )
        # e-stop, stop, re-arm: never dropped under congestion
        self._control = session.declare_publisher(
            wire.control(), congestion_control=zenoh.CongestionControl.BLOCK, express=True
        )
        self._control_seq = 0
        self._subs = [
            # the newest states win: a ring keeps the newest 64 (a flood replaces, never queues)
            session.declare_subscriber(
                wire.joint_states(subscribe=True), zenoh.handlers.RingChannel(64)
            ),
            session.declare_subscriber(wire.odom(subscribe=True), zenoh.handlers.RingChannel(64)),
            session.declare_subscriber(wire.telemetry(), self._on_link),
            session.liveliness().declare_subscriber(
                wire.liveliness("robot"), self._on_alive, history=True
            ),
        ]
        self._joint_sub, self._odom_sub = self._subs[0], self._subs[1]
        self._token = session.liveliness().declare_token(wire.liveliness(role))
        reduce_timer_slack()  # the thread that builds the link is the loop that polls it

    # ------------------------------------------------------------------------ callbacks
    def _poll(self) -> None:
        """Take what has arrived (Zenoh fills the channels without the GIL; no callback
        thread on the way in): the newest joint state and odometry win."""
        while (sample := self._joint_sub.try_recv()) is not None:
            try:
                joint = decode_joint_state(sample.payload.to_bytes(), self.names)
            except WireError:
                self.malformed += 1
                continue
            self._joint, self._joint_arrived = joint, time.monotonic()
            self.states += 1
        while (sample := self._odom_sub.try_recv()) is not None:
            try:
                self._odom = decode_odometry(sample.payload.to_bytes())
                self._odom_arrived = time.monotonic()
            except WireError:
                self.malformed += 1

    def _on_link(self, sample) -> None:
        try:
            self.robot_link = json.loads(sample.payload.to_string())
        except (ValueError, UnicodeDecodeError):
            self.malformed += 1

    def _on_alive(self, sample) -> None:
        import zenoh

        self.robot_alive = sample.kind == zenoh.SampleKind.PUT
        if self.robot_alive:
            self._token_gone_s = None
        elif self._token_gone_s is None:
            self._token_gone_s = time.monotonic()

    def _robot_gone(self) -> bool:
        """The robot's liveliness token gone for TOKEN_GRACE_S with no state since: the robot
        died (a `kill -9` is known here in ≈ 13 ms + the grace, before the state timeout). A
        token that goes and comes back within the grace while states flow — seen once in the
        fault bench as a run began: "robot link back after 4 ms" ended the run — is not a
        lost robot."""
        gone = self._token_gone_s
        if gone is None or time.monotonic() - gone < TOKEN_GRACE_S:
            return False
        return self._joint_arrived <= gone

    def _lose(self, reason: str) -> None:
        if self.link_state in ("up", "waiting"):
            self.link_state, self.lost_reason = "lost", reason
            self.lost_at = time.monotonic()
            self.armed = False

    # ------------------------------------------------------------------------ interface
    def wait_for_robot(self, timeout_s: float = 10.0) -> None:
        """Block until the first state arrives; LinkLostError if none within timeout_s."""
        deadline = time.monotonic() + timeout_s
        while self._joint is None:
            self._poll()
            if time.monotonic() > deadline:
                raise LinkLostError(
                    f"no joint state on {self.wire.joint_states()} within {timeout_s:g} s"
                )
            time.sleep(0.001)
        self.link_state = "up"

    def read_state(self) -> RobotState:
        """The next state (newer than the last one returned); LinkLostError if none arrives
        within the state timeout, or while the link is disarmed."""
        deadline = time.monotonic() + self.state_timeout_s
        while True:
            self._poll()
            if self._robot_gone():
                self._token_gone_s = None
                self._lose("the robot's liveliness token went away (no state since)")
                raise LinkLostError(self.lost_reason)
            if self._joint is not None and self._joint.stamp_ns != self._returned_stamp:
                break
            if time.monotonic() > deadline:
                self._lose(f"no joint state for {self.state_timeout_s * 1e3:.0f} ms")
                raise LinkLostError(self.lost_reason)
            if self.on_wait is not None:
                self.on_wait()
            time.sleep(POLL_S)
        joint = self._joint
        self._returned_stamp = joint.stamp_ns
        self.reported_effort_Nm = joint.effort  # what the drives applied at this sample
        if not self.armed and self.auto_rearm:
            self.armed = True
        if not self.armed:
            self.link_state = "disarmed"
            raise LinkLostError(f"states are back after: {self.lost_reason}; re-arm to command")
        odom = self._fresh_odometry()
        self.link_state = "up"
        if self._t0_stamp is None:
            self._t0_stamp = joint.stamp_ns
        t_s = (joint.stamp_ns - self._t0_stamp) * 1e-9
        if odom is not None:
            pose = odom.pose
        else:
            pose = self._integrate_wheels(joint)
        self._last_state = RobotState(t_s, pose, joint.position, joint.velocity)
        return self._last_state

    def _fresh_odometry(self):
        """The latest odometry if it arrived within 0.1 s, else None (the robot publishes it
        just before the joint state of the same stamp; without it, wheel odometry)."""
        if self._odom is not None and time.monotonic() - self._odom_arrived < 0.1:
            return self._odom
        return None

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
        joint, last = self._joint, self._last_state
        if joint is None:
            return RobotState(0.0, np.zeros(3), np.zeros(5), np.zeros(5))
        if last is not None and joint.stamp_ns == self._returned_stamp:
            return last
        odom = self._fresh_odometry()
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
        self._poll()

    def link_figures(self) -> dict:
        """The link as the console's status and metrics.json show it (ms figures: `ms_text`)."""
        age = time.monotonic() - self._joint_arrived if self._joint is not None else math.inf
        return {
            "link_state": self.link_state,
            "last_state_age_s": age,
            "lost_reason": self.lost_reason,
            "states_received": self.states,
            "malformed_states": self.malformed,
            "slowest_answer_ms": self.slowest_answer_ms,
            "robot_alive": self.robot_alive,
            "robot": dict(self.robot_link),
        }

    def _integrate_wheels(self, joint) -> np.ndarray:
        """Wheel odometry (eq. 4), heading first, from the wheel rates between two states."""
        if self._pose is None:
            self._pose = np.zeros(3)
            self._last_stamp_used = joint.stamp_ns
        dt = (joint.stamp_ns - self._last_stamp_used) * 1e-9
        self._last_stamp_used = joint.stamp_ns
        r, R = self.model.wheel_radius_m, self.model.wheel_separation_m
        left, right = joint.velocity[0], joint.velocity[1]
        self._pose[2] += dt * r / R * (right - left)
        forward = r / 2 * (left + right)
        self._pose[0] += dt * forward * math.cos(self._pose[2])
        self._pose[1] += dt * forward * math.sin(self._pose[2])
        return self._pose.copy()

    def send_torque(self, tau_cmd_Nm) -> None:
        tau = np.asarray(tau_cmd_Nm, dtype=float)
        limits = self.model.limits.effort_Nm
        if tau.shape != (5,) or not np.all(np.isfinite(tau)) or np.any(np.abs(tau) > limits):
            raise TorqueCommandError(f"torque must be 5 finite values within ±{limits.tolist()}")
        if self.link_state != "up":
            return  # never command over a lost or disarmed link
        self._seq += 1
        attachment = None
        if self.wire.profile == "rmw_zenoh":
            attachment = rmw_attachment(self._seq, time.time_ns(), self._gid)
        self._pub.put(
            encode_command(tau, self._seq, self._returned_stamp, self.valid_ns),
            attachment=attachment,
        )
        self.applied_torque_Nm = tau
        answer_ms = (time.monotonic() - self._joint_arrived) * 1e3
        self.slowest_answer_ms = max(self.slowest_answer_ms, answer_ms)

    def send_zero(self) -> None:
        """Zero effort, whatever the link's state: it needs no fresh state (an E-STOP, the
        way out's last step). Answers the newest state received (0: none)."""
        self._seq += 1
        attachment = None
        if self.wire.profile == "rmw_zenoh":
            attachment = rmw_attachment(self._seq, time.time_ns(), self._gid)
        stamp = self._joint.stamp_ns if self._joint is not None else 0
        self._pub.put(encode_command(np.zeros(5), self._seq, stamp, self.valid_ns),
                      attachment=attachment)  # fmt: skip
        self.applied_torque_Nm = np.zeros(5)

    def send_control(self, op: str) -> None:
        """The operator's "estop", "stop", "rearm", "reset_estop" or "park" to the robot side
        (`bridge.link_guard`); sent whatever the link's state (an e-stop most of all)."""
        self._control_seq += 1
        stamp = self._joint.stamp_ns if self._joint is not None else 0
        self._control.put(encode_control(op, self._control_seq, stamp, self._sender))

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
        for sub in self._subs:
            sub.undeclare()
        self._token.undeclare()


@dataclass(frozen=True)
class LinkSpec:
    """Where a controller finds a robot over Zenoh (`serve`/`headless --robot zenoh`);
    picklable, so the console's loop process opens its own session."""

    profile: str = "ductbot"
    namespace: str = ""
    domain: int = 0
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    config_file: str | None = None
    control: str = "onboard"  # where the loop runs: on the robot side, or in the console
    secure_dir: str | None = None  # --secure: mutual TLS and access control (bridge.security)

    def __post_init__(self):
        if self.control not in ("onboard", "console"):
            raise WireError(f"control must be 'onboard' or 'console', got {self.control!r}")

    def wire(self) -> Wire:
        return Wire(self.profile, self.namespace, self.domain)

    def session(self, *, listen: bool = True):
        """A Zenoh session to the robot (listen=False: connect only, for a second session)."""
        from bridge.security import SecureSpec
        from bridge.zenoh_session import DEFAULT_SECURE_ENDPOINT

        default = DEFAULT_SECURE_ENDPOINT if self.secure_dir else DEFAULT_ENDPOINT
        connect = list(self.connect) or ([] if self.listen else [default])
        secure = SecureSpec(self.secure_dir, "console", "console") if self.secure_dir else None
        config = make_config(
            listen=list(self.listen) if listen else [],
            connect=connect or [e for e in self.listen],
            config_file=self.config_file,
            secure=secure,
        )
        return open_session(config)

    def open(self, nominal, *, timeout_s: float = 30.0):
        """(session, ZenohRobot) once the robot's first state has arrived; LinkLostError if
        none within timeout_s (the session is closed then)."""
        session = self.session()
        try:
            robot = ZenohRobot(session, self.wire(), nominal)
            robot.wait_for_robot(timeout_s=timeout_s)
        except Exception:
            session.close()
            raise
        return session, robot
