"""The parts of the console side of the Zenoh link (`bridge.zenoh_client.ZenohRobot`), a job each.

`StateIntake`: what the robot publishes, drained as it arrives. `WheelOdometry`: the platform
pose from the wheel rates, for a robot that serves no odometry (eq. 4). `RobotPresence`: the
robot there, or gone since when; `RobotLiveliness`: that by its liveliness token.
`CommandSender`: torques and the operator's controls out to the robot.
"""

from __future__ import annotations

import json
import math
import os
import time

import numpy as np

from bridge.wire import (
    Wire,
    WireError,
    decode_joint_state,
    decode_odometry,
    encode_command,
    encode_control,
    rmw_attachment,
)
from bridge.zenoh_session import POLL_S, TOKEN_GRACE_S

# zenoh is imported inside the constructors and callbacks: `bridge.zenoh_client.LinkSpec` (and so
# this module) is imported by commands that never open a link.


class StateIntake:
    """The robot's joint states, odometry and link figures as they arrive.

    `take_joint()` / `take_odom()` give the next message's CDR bytes or None (non-blocking:
    whatever carries them queues them, newest last); `wait_joint(timeout_s)`, where the link
    has one, blocks until a joint state is there to take (`wait`); `closers` what to close with
    the intake.
    `joint` the newest JointStateSample (None: none yet) and `joint_arrived` when it came
    (monotonic s); `odom`, `odom_arrived` the same for odometry; `robot_link` the robot side's
    figures (its telemetry JSON, `on_link`); `states` joint states taken, `malformed` messages
    dropped.
    """

    def __init__(self, names: tuple[str, ...], take_joint, take_odom, closers=(), wait_joint=None):
        self.names = names
        self.joint = None  # latest JointStateSample
        self.joint_arrived = 0.0
        self.odom = None
        self.odom_arrived = 0.0
        self.malformed = 0
        self.states = 0
        self.robot_link: dict = {}
        self._take_joint, self._take_odom = take_joint, take_odom
        self._wait_joint = wait_joint
        self._closers = list(closers)

    @classmethod
    def over_zenoh(cls, session, wire: Wire, names: tuple[str, ...]) -> StateIntake:
        """The intake of `wire`'s joint states, odometry and telemetry through `session`."""
        import zenoh

        # the newest states win: a ring keeps the newest 64 (a flood replaces, never queues)
        joint = session.declare_subscriber(
            wire.joint_states(subscribe=True), zenoh.handlers.RingChannel(64)
        )
        odom = session.declare_subscriber(wire.odom(subscribe=True), zenoh.handlers.RingChannel(64))

        def take(subscriber):
            def take_bytes():
                sample = subscriber.try_recv()
                return None if sample is None else sample.payload.to_bytes()

            return take_bytes

        intake = cls(names, take(joint), take(odom))
        link = session.declare_subscriber(wire.telemetry(), intake.on_link)
        intake._closers = [joint.undeclare, odom.undeclare, link.undeclare]
        return intake

    def poll(self) -> None:
        """Take what has arrived (Zenoh and DDS queue it without the GIL; no callback thread on
        the way in): the newest joint state and odometry win."""
        while (data := self._take_joint()) is not None:
            try:
                joint = decode_joint_state(data, self.names)
            except WireError:
                self.malformed += 1
                continue
            self.joint, self.joint_arrived = joint, time.monotonic()
            self.states += 1
        while (data := self._take_odom()) is not None:
            try:
                self.odom = decode_odometry(data)
                self.odom_arrived = time.monotonic()
            except WireError:
                self.malformed += 1

    def wait(self, timeout_s: float) -> None:
        """Until a joint state may be there to take, at most `timeout_s`: the link's own wait
        where it has one (DDS: rclpy's wait set, the GIL released), else one poll interval
        (Zenoh's ring has no wait with a time-out: `POLL_S`)."""
        if self._wait_joint is not None:
            self._wait_joint(timeout_s)
        else:
            time.sleep(POLL_S)

    def on_link(self, sample) -> None:
        """The robot side's telemetry JSON (a Zenoh sample)."""
        try:
            self.robot_link = json.loads(sample.payload.to_string())
        except (ValueError, UnicodeDecodeError):
            self.malformed += 1

    def fresh_odometry(self):
        """The latest odometry if it arrived within 0.1 s, else None (the robot publishes it
        just before the joint state of the same stamp; without it, wheel odometry)."""
        if self.odom is not None and time.monotonic() - self.odom_arrived < 0.1:
            return self.odom
        return None

    def newest_stamp_ns(self) -> int:
        """The newest joint state's stamp [ns], 0 if none arrived yet."""
        return self.joint.stamp_ns if self.joint is not None else 0

    def close(self) -> None:
        for close in self._closers:
            close()


class WheelOdometry:
    """The platform pose (x, y, θ) [m, m, rad] integrated from the wheel rates between two
    states (eq. 4), heading first; starts at zero with the first state. `model` a DuctRobot."""

    def __init__(self, model):
        self.model = model
        self._pose = None
        self._last_stamp_used = None

    def advance(self, joint) -> np.ndarray:
        """The pose at `joint`'s stamp (a copy)."""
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


class RobotPresence:
    """Whether the robot is there, as its link tells it (`mark`: present or not): `alive`, and
    when it went (monotonic s) since — the rule `robot_gone` applies is the same whatever says
    so (a Zenoh liveliness token: `RobotLiveliness`; a DDS publisher: `bridge.dds_link`)."""

    # what went away, in the lost link's words
    gone_words = "the robot's presence went away"

    def __init__(self):
        self.alive = False
        self._gone_s: float | None = None  # when the robot went (monotonic)

    def mark(self, alive: bool) -> None:
        self.alive = alive
        if alive:
            self._gone_s = None
        elif self._gone_s is None:
            self._gone_s = time.monotonic()

    def robot_gone(self, joint_arrived: float) -> bool:
        """The robot gone for TOKEN_GRACE_S with no state since (the last arrived at
        `joint_arrived`, monotonic s): the robot died (a `kill -9` is known by its Zenoh token in
        ≈ 13 ms + the grace, before the state timeout). A robot that goes and comes back within
        the grace while states flow — seen once in the fault bench as a run began: "robot link
        back after 4 ms" ended the run — is not a lost robot."""
        gone = self._gone_s
        if gone is None or time.monotonic() - gone < TOKEN_GRACE_S:
            return False
        return joint_arrived <= gone

    def forget_gone(self) -> None:
        """The loss is reported: a later one is timed afresh."""
        self._gone_s = None


class RobotLiveliness(RobotPresence):
    """The robot's liveliness token on `wire`: present while it is there."""

    gone_words = "the robot's liveliness token went away"

    def __init__(self, session, wire: Wire):
        super().__init__()
        self.subscriber = session.liveliness().declare_subscriber(
            wire.liveliness("robot"), self._on_alive, history=True
        )

    def _on_alive(self, sample) -> None:
        import zenoh

        self.mark(sample.kind == zenoh.SampleKind.PUT)

    def close(self) -> None:
        self.subscriber.undeclare()


class CommandSender:
    """Torque commands (`encode_command`: the state they answer, a sequence number and a
    validity; dropped under congestion, the next period's replaces them) and the operator's
    controls (e-stop, stop, re-arm: never dropped, in a sequence space of this side's own)."""

    def __init__(self, session, wire: Wire):
        import zenoh

        self.wire = wire
        self.seq = 0
        self._gid = bytes(16)
        self.commands = session.declare_publisher(
            wire.commands(), congestion_control=zenoh.CongestionControl.DROP, express=True
        )
        # e-stop, stop, re-arm: never dropped under congestion
        self.controls = session.declare_publisher(
            wire.control(), congestion_control=zenoh.CongestionControl.BLOCK, express=True
        )
        self.control_seq = 0
        self.sender = os.urandom(8).hex()  # this side's sequence space for control messages

    def torque(self, tau: np.ndarray, answers_stamp_ns: int, valid_ns: int) -> None:
        """Publish τ (5,) [N·m] answering the state of `answers_stamp_ns`, valid for valid_ns."""
        self.seq += 1
        attachment = None
        if self.wire.profile == "rmw_zenoh":
            attachment = rmw_attachment(self.seq, time.time_ns(), self._gid)
        self.commands.put(
            encode_command(tau, self.seq, answers_stamp_ns, valid_ns), attachment=attachment
        )

    def control(self, op: str, stamp_ns: int) -> None:
        """Publish the operator's `op` with the newest state's stamp (0: none)."""
        self.control_seq += 1
        self.controls.put(encode_control(op, self.control_seq, stamp_ns, self.sender))
