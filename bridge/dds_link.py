"""ROS 2 over DDS, natively: rclpy with Fast DDS (`pip install -e '.[ros]'`), for the agent's
hardware side (`ductbot robot --hardware ros2 --via dds`: `DdsRobot`) and the simulated stock
robot (`ductbot robot --sim --stock --via dds`: `DdsStockPort`). The consoles' side stays Zenoh.

The bytes are ductbot's own (`bridge.wire`: rosbags' CDR, the same bytes as rclpy's
`serialize_message` outside alignment padding, `tests/test_ros2_bytes.py`): subscriptions are
raw and publishers publish serialized messages, so one decoder (with its size limits and
checks) reads every robot, whichever middleware carried it.

No executor: a Python executor's `spin_once` takes ≈ 830 messages a second here (measured,
`../shared/notes/ros2-from-pip.md`), short of a 1 kHz robot. The loop takes each message itself
from the subscription's handle (`handle.take_message(type, raw=True)`, what rclpy's executor and
`wait_for_message` call): non-blocking, like a Zenoh channel's `try_recv`; DDS's own threads
receive and queue. Measured here, two processes, a 1 kHz JointState publisher: 1000 a second
taken, 0.34 ms p50 and 0.67 ms p99 from stamp to take.

QoS (`QOS`): the joint states are read **best effort, keep last 1** — a best-effort reader matches
a reliable writer (ros2_control's `joint_state_broadcaster` publishes with the system default:
reliable) and a best-effort one, and never waits for a retransmission of a stale state. The
commands go **reliable, keep last 1, volatile**: ros2_control's effort controllers
(`forward_command_controller`, the base of `JointGroupEffortController`) subscribe with the
system default, reliable — a best-effort publisher never matches them; keep last 1 overwrites an
unacknowledged command with the next instead of queueing stale ones; volatile, so a controller
that starts later is never handed an old torque. The simulated stock robot publishes and
subscribes as ros2_control does (reliable, keep last 1: Fast DDS's system default).

Topics: `/<ns>/joint_states`, `/<ns>/odom`, `/<ns>/effort_controller/commands` (the controller
named `effort_controller` in the controller manager's YAML: README "Wire your ROS 2 robot"), on
`ROS_DOMAIN_ID` = `--domain`. `ROS_AUTOMATIC_DISCOVERY_RANGE` (LOCALHOST, SUBNET) is rcl's own,
read from the environment as every ROS 2 node does.

rclpy is imported inside `load_rclpy`: the core install has no ROS 2, and without it
`--via dds` refuses in one line that says how to get it (`DdsUnavailable`).
"""

from __future__ import annotations

import json
import time

from bridge.client_link import RobotPresence, StateIntake
from bridge.remote_robot import COMMAND_VALID_NS, STATE_TIMEOUT_S, LinkParts, RemoteRobot
from bridge.wire import (
    COMPRESSED_IMAGE,
    FLOAT64_MULTI_ARRAY,
    JOINT_STATE,
    ODOMETRY,
    Wire,
    encode_command,
)
from bridge.zenoh_session import POLL_S

INSTALL_HINT = "pip install -e '.[ros]' (rclpy and Fast DDS from PyPI, no ROS sourcing)"
LIVELINESS_CHECK_S = 0.02  # how often the robot's publisher count is asked of the graph


class DdsUnavailable(RuntimeError):
    """rclpy (or a message package) is not installed: the message says how to get it."""


def load_rclpy():
    """The rclpy module, its QoS and the message classes (a namespace), or DdsUnavailable."""
    try:
        import rclpy
        from nav_msgs.msg import Odometry
        from rclpy import qos
        from rclpy.context import Context
        from rclpy.node import Node
        from sensor_msgs.msg import CompressedImage, JointState
        from std_msgs.msg import Float64MultiArray, String
    except ImportError as error:
        raise DdsUnavailable(f"--via dds needs ROS 2's rclpy ({error.name or error} is missing): "
                             f"{INSTALL_HINT}") from error  # fmt: skip
    types = {
        JOINT_STATE: JointState,
        FLOAT64_MULTI_ARRAY: Float64MultiArray,
        ODOMETRY: Odometry,
        COMPRESSED_IMAGE: CompressedImage,
        "std_msgs/msg/String": String,
    }
    return _Ros(rclpy, qos, Context, Node, types)


class _Ros:
    """rclpy, its QoS module, Context and Node, and the message classes by ROS type name."""

    def __init__(self, rclpy, qos, Context, Node, types: dict):
        self.rclpy, self.qos, self.Context, self.Node = rclpy, qos, Context, Node
        self.types = types

    def profile(self, name: str):
        """The QoS of the module docstring: "states_in", "commands_out", "states_out",
        "commands_in"."""
        q = self.qos
        reliable = name in ("commands_out", "states_out", "commands_in")
        return q.QoSProfile(
            history=q.HistoryPolicy.KEEP_LAST,
            depth=1,
            reliability=q.ReliabilityPolicy.RELIABLE
            if reliable
            else q.ReliabilityPolicy.BEST_EFFORT,
            durability=q.DurabilityPolicy.VOLATILE,
        )


QOS = {
    "states_in": "best effort, keep last 1, volatile",
    "commands_out": "reliable, keep last 1, volatile",
    "states_out": "reliable, keep last 1, volatile",
    "commands_in": "reliable, keep last 1, volatile",
}
"""The QoS of each direction, in words (the module docstring says why)."""


def topic(wire: Wire, name: str) -> str:
    """The absolute ROS topic of `name` under the wire's namespace: /<ns>/<name>."""
    return "/" + wire.topic(name)


class DdsParticipant:
    """One rclpy context and node on `domain_id`, kept apart from any other in the process (its
    own `Context`: no global `rclpy.init`). No parameter services, no rosout: the node only
    carries the robot's topics."""

    def __init__(self, domain_id: int, node_name: str):
        self.ros = load_rclpy()
        if not (isinstance(domain_id, int) and 0 <= domain_id <= 232):
            raise ValueError(f"domain_id must be an integer in [0, 232], got {domain_id!r}")
        self.domain_id = domain_id
        self.context = self.ros.Context()
        self.ros.rclpy.init(context=self.context, domain_id=domain_id)
        self.node = self.ros.Node(
            node_name,
            context=self.context,
            start_parameter_services=False,
            enable_rosout=False,
        )

    def subscription(self, msgtype: str, topic_name: str, qos: str):
        """A raw subscription (taken with `take`, never spun)."""
        return self.node.create_subscription(
            self.ros.types[msgtype], topic_name, _unused, self.ros.profile(qos), raw=True
        )

    def publisher(self, msgtype: str, topic_name: str, qos: str):
        return self.node.create_publisher(
            self.ros.types[msgtype], topic_name, self.ros.profile(qos)
        )

    def close(self) -> None:
        try:
            self.node.destroy_node()
        finally:
            self.context.try_shutdown()


def _unused(_message) -> None:
    """The callback of a subscription nobody spins (its messages are taken: `take`)."""


def arrival_wait(participant: DdsParticipant, subscription):
    """wait(timeout_s): block until `subscription` has a message to `take`, at most timeout_s —
    rclpy's wait set, as its executors wait (the GIL released meanwhile). One wait set, reused.
    A closed subscription waits one poll interval (the caller finds the link gone)."""
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

    wait_set = _rclpy.WaitSet(1, 0, 0, 0, 0, 0, participant.context.handle)

    def wait(timeout_s: float) -> None:
        try:
            with subscription.handle:
                wait_set.clear_entities()
                wait_set.add_subscription(subscription.handle)
                wait_set.wait(int(timeout_s * 1e9))
        except Exception:  # InvalidHandle, a context shut down: nothing to wait on
            time.sleep(POLL_S)

    return wait


def take(subscription) -> bytes | None:
    """The next message's CDR bytes on a raw subscription, or None (non-blocking)."""
    with subscription.handle:
        taken = subscription.handle.take_message(subscription.msg_type, True)
    return None if taken is None else taken[0]


class DdsLiveliness(RobotPresence):
    """Whether the robot is there: its joint-state publisher counted in the DDS graph (asked
    every LIVELINESS_CHECK_S). A robot that leaves cleanly is known at once; a killed one when
    DDS's lease runs out (Fast DDS: seconds) — the state timeout (100 ms) knows it first."""

    gone_words = "the robot's joint-state publisher left the DDS graph"

    def __init__(self, subscription):
        super().__init__()
        self._subscription = subscription
        self._checked_s = 0.0

    def robot_gone(self, joint_arrived: float) -> bool:
        """`RobotPresence.robot_gone`, the publisher count asked first when it is due."""
        now = time.monotonic()
        if now - self._checked_s >= LIVELINESS_CHECK_S:
            self._checked_s = now
            self.mark(self._subscription.get_publisher_count() > 0)
        return super().robot_gone(joint_arrived)

    def close(self) -> None:
        """Nothing of its own: the subscription is the intake's."""


class DdsCommands:
    """Torques out on the effort controller's topic (`encode_command`: the link fields ride in
    the layout's label, which an effort controller ignores). A stock ROS 2 robot has no control
    topic: the operator's controls (E-STOP, Stop) act in the guard in front (`RobotNode`), so
    `control` only counts them."""

    controls = None

    def __init__(self, participant: DdsParticipant, wire: Wire):
        self.seq = 0
        self.controls_not_sent = 0
        self._publisher = participant.publisher(
            FLOAT64_MULTI_ARRAY, topic(wire, "effort_controller/commands"), "commands_out"
        )

    def torque(self, tau, answers_stamp_ns: int, valid_ns: int) -> None:
        self.seq += 1
        self._publisher.publish(encode_command(tau, self.seq, answers_stamp_ns, valid_ns))

    def control(self, op: str, stamp_ns: int) -> None:
        self.controls_not_sent += 1


class DdsRobot(RemoteRobot):
    """A stock ROS 2 robot over DDS (`RemoteRobot` over this module's parts): its joint states
    and odometry read raw, its effort controller commanded. Opens its own participant on
    `domain_id` (DdsUnavailable without rclpy)."""

    def __init__(
        self,
        wire: Wire,
        model,
        *,
        domain_id: int = 0,
        state_timeout_s: float = STATE_TIMEOUT_S,
        valid_ns: int = COMMAND_VALID_NS,
        auto_rearm: bool = False,
        node_name: str = "ductbot_agent",
    ):
        self.wire = wire
        self.participant = participant = DdsParticipant(domain_id, node_name)
        joint = participant.subscription(JOINT_STATE, topic(wire, "joint_states"), "states_in")
        odom = participant.subscription(ODOMETRY, topic(wire, "odom"), "states_in")
        parts = LinkParts(
            intake=StateIntake(
                tuple(model.limits.names),
                lambda: take(joint),
                lambda: take(odom),
                wait_joint=arrival_wait(participant, joint),
            ),
            liveliness=DdsLiveliness(joint),
            commands=DdsCommands(participant, wire),
            where=f"{topic(wire, 'joint_states')} (DDS domain {domain_id})",
            closers=[participant.close],
        )
        super().__init__(
            parts, model, state_timeout_s=state_timeout_s, valid_ns=valid_ns,
            auto_rearm=auto_rearm,
        )  # fmt: skip


class DdsStockPort:
    """The simulated stock robot's side of DDS (`bridge.stock_robot.StockEffortRobot`'s port):
    `joint_states` out and `effort_controller/commands` in, as ros2_control's
    joint_state_broadcaster and JointGroupEffortController do (QoS: the module docstring), and
    its status JSON on `<ns>/stock_robot/status` (std_msgs/String, 10 Hz)."""

    def __init__(self, wire: Wire, *, domain_id: int = 0):
        self.participant = participant = DdsParticipant(domain_id, "ductbot_stock_robot")
        self.where = f"DDS domain {domain_id}"
        self.joint_states_topic = topic(wire, "joint_states")
        self.commands_topic = topic(wire, "effort_controller/commands")
        self._states = participant.publisher(JOINT_STATE, self.joint_states_topic, "states_out")
        self._commands = participant.subscription(
            FLOAT64_MULTI_ARRAY, self.commands_topic, "commands_in"
        )
        self._status = participant.publisher(
            "std_msgs/msg/String", topic(wire, "stock_robot/status"), "states_out"
        )
        self._String = participant.ros.types["std_msgs/msg/String"]

    def publish_state(self, payload: bytes, seq: int) -> None:
        self._states.publish(payload)

    def take_command(self) -> bytes | None:
        return take(self._commands)

    def publish_status(self, status: dict) -> None:
        self._status.publish(self._String(data=json.dumps(status)))

    def close(self) -> None:
        self.participant.close()
