"""The Zenoh wire between ductbot's controller and a robot: key expressions, ROS 2 messages, link
fields. Every key is built here, in one place.

Profiles (README "The Zenoh wire"):
- "ductbot" (the default): the wire between a console (or `headless --robot zenoh`) and
  ductbot's robot side — the agent (`ductbot robot --hardware ros2`) or the simulated robot
  (`ductbot robot --sim`). The same messages under keys of ductbot's own, `<ns>/ductbot/…`:
  `joint_states`, `odom`, `torque` (the command, with its link fields), `control` (e-stop, stop,
  re-arm as JSON: `encode_control`), `link` (the robot side's figures), `alive/<role>`. No ROS
  topic is among them, so a console can never publish on a robot's effort controller.
- "ros2dds": a stock ROS 2 robot's topics, as the agent's hardware side (or the simulated stock
  robot, `ductbot robot --sim --stock`) reaches them: keys as zenoh-bridge-ros2dds exposes ROS 2
  topics — the topic name without its leading "/" under an optional namespace:
  `<ns>/joint_states`, `<ns>/odom`, `<ns>/effort_controller/commands`; payload the CDR bytes with
  their 4-byte encapsulation header; no attachment.
- "rmw_zenoh": the same messages under rmw_zenoh's keys (Jazzy):
  `<domain>/<topic>/<type with ::msg::dds_:: and a trailing _>/RIHS01_<sha256>`, with the 33-byte
  attachment every rmw_zenoh subscriber requires (int64 sequence number, int64 source timestamp
  [ns], LEB128 length 16 and a 16-byte GID).

Messages (CDR by `rosbags`, never by hand): `sensor_msgs/msg/JointState` (names from the URDF, in
q1 order; header.stamp = the robot's monotonic clock at sampling), `nav_msgs/msg/Odometry` (the
platform pose and twist), `std_msgs/msg/Float64MultiArray` (the five torques, q1 order, N·m, as
ros2_control's effort controllers take them).

Link fields. A Float64MultiArray has no header, so a command carries its link fields in
`layout.dim[0].label` — in the message, so they survive any bridge into ROS 2 (an effort
controller ignores the layout): `ductbot/1 seq=<n> state_stamp_ns=<t> valid_ns=<v>`. `seq`
increases by one per command; `state_stamp_ns` echoes the stamp of the joint state the command
answers; the command is valid until that stamp + `valid_ns` on the robot's own clock, so no clock
synchronisation is needed and the robot measures the round trip as now − state_stamp_ns.
"""

from __future__ import annotations

import json
import math
import re
import struct
from dataclasses import dataclass

import numpy as np

PROFILES = ("ductbot", "ros2dds", "rmw_zenoh")
ROS_PROFILES = ("ros2dds", "rmw_zenoh")  # a ROS 2 robot's own topics
CONTROL_OPS = ("estop", "stop", "rearm", "reset_estop", "park")
JOINT_STATE = "sensor_msgs/msg/JointState"
ODOMETRY = "nav_msgs/msg/Odometry"
FLOAT64_MULTI_ARRAY = "std_msgs/msg/Float64MultiArray"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
LINK_LABEL = re.compile(r"^ductbot/1 seq=(\d+) state_stamp_ns=(\d+) valid_ns=(\d+)$")
MAX_PAYLOAD_BYTES = 4096
MAX_IMAGE_BYTES = 8 * 1024 * 1024  # a camera frame


class WireError(ValueError):
    """A payload that is not what the wire carries (the message says what was wrong)."""


_typestore = None


def typestore():
    """rosbags' ROS 2 Jazzy type store (created once; the first serialisation is slow)."""
    global _typestore
    if _typestore is None:
        from rosbags.typesys import Stores, get_typestore  # inside: loaded at the first use (slow)

        _typestore = get_typestore(Stores.ROS2_JAZZY)
    return _typestore


@dataclass(frozen=True)
class Wire:
    """The keys of one robot on one profile."""

    profile: str = "ductbot"
    namespace: str = ""  # e.g. "ductbot1": keys under it
    domain_id: int = 0  # rmw_zenoh only

    def __post_init__(self):
        if self.profile not in PROFILES:
            raise WireError(f"profile must be one of {list(PROFILES)}, got {self.profile!r}")
        if not re.fullmatch(r"([A-Za-z0-9_]+(/[A-Za-z0-9_]+)*)?", self.namespace):
            raise WireError(
                f"namespace must be ROS name parts separated by '/', got {self.namespace!r}"
            )
        if not (isinstance(self.domain_id, int) and 0 <= self.domain_id <= 232):
            raise WireError(f"domain_id must be an integer in [0, 232], got {self.domain_id!r}")

    def topic(self, name: str) -> str:
        """The ROS topic name (without the leading '/')."""
        return f"{self.namespace}/{name}" if self.namespace else name

    def key(self, name: str, msgtype: str, *, subscribe: bool = False) -> str:
        if self.profile == "ductbot":
            return self.topic(f"ductbot/{'torque' if name.endswith('commands') else name}")
        topic = self.topic(name)
        if self.profile == "ros2dds":
            return topic
        package, _, message = msgtype.split("/")
        dds_type = f"{package}::msg::dds_::{message}_"
        if subscribe:  # accept any type hash
            return f"{self.domain_id}/{topic}/{dds_type}/**"
        return f"{self.domain_id}/{topic}/{dds_type}/{typestore().hash_rihs01(msgtype)}"

    def joint_states(self, **kw) -> str:
        return self.key("joint_states", JOINT_STATE, **kw)

    def odom(self, **kw) -> str:
        return self.key("odom", ODOMETRY, **kw)

    def commands(self, **kw) -> str:
        return self.key("effort_controller/commands", FLOAT64_MULTI_ARRAY, **kw)

    def camera(self, name: str, **kw) -> str:
        """A camera's JPEG frames, `<ns>/camera/<name>/image_raw/compressed` — a ROS topic on
        every profile (ductbot's own: the ros2dds key), so a robot's camera bridged to Zenoh
        reaches a console as it is. name "*" (subscribe=True): every camera."""
        if not (re.fullmatch(r"[A-Za-z0-9_]+", name) or (name == "*" and kw.get("subscribe"))):
            raise WireError(f"camera name must be letters, digits or _, got {name!r}")
        topic = f"camera/{name}/image_raw/compressed"
        if self.profile == "ductbot":
            return self.topic(topic)
        return self.key(topic, COMPRESSED_IMAGE, **kw)

    @staticmethod
    def camera_name(key: str) -> str | None:
        """The camera's name in a key of `camera(…)` on any profile, or None."""
        found = re.search(r"(?:^|/)camera/([A-Za-z0-9_]+)/image_raw/compressed(?:/|$)", str(key))
        return found.group(1) if found else None

    def liveliness(self, role: str) -> str:
        """Liveliness token of a participant: robot, controller or console."""
        return f"{self.topic('ductbot/alive')}/{role}"

    def telemetry(self) -> str:
        """The robot node's link figures (JSON) at 10 Hz."""
        return self.topic("ductbot/link")

    def control(self) -> str:
        """The operator's e-stop, stop and re-arm (JSON, `encode_control`)."""
        return self.topic("ductbot/control")


# ------------------------------------------------------------------ rmw_zenoh attachment
def rmw_attachment(sequence: int, source_timestamp_ns: int, gid: bytes) -> bytes:
    """rmw_zenoh's attachment: zenoh-ext serialisation of (int64, int64, 16 bytes)."""
    if len(gid) != 16:
        raise WireError(f"gid must be 16 bytes, got {len(gid)}")
    return struct.pack("<qq", sequence, source_timestamp_ns) + bytes([16]) + gid


def parse_rmw_attachment(data: bytes) -> tuple[int, int, bytes]:
    if len(data) != 33 or data[16] != 16:
        raise WireError(f"rmw_zenoh attachment must be 33 bytes (8 + 8 + 1 + 16), got {len(data)}")
    sequence, stamp = struct.unpack_from("<qq", data)
    return sequence, stamp, bytes(data[17:])


# ------------------------------------------------------------------------ messages
def _time(stamp_ns: int):
    Time = typestore().types["builtin_interfaces/msg/Time"]
    return Time(sec=int(stamp_ns // 1_000_000_000), nanosec=int(stamp_ns % 1_000_000_000))


def _header(stamp_ns: int, frame_id: str):
    Header = typestore().types["std_msgs/msg/Header"]
    return Header(stamp=_time(stamp_ns), frame_id=frame_id)


def encode_joint_state(stamp_ns: int, names, position, velocity, effort) -> bytes:
    JointState = typestore().types[JOINT_STATE]
    msg = JointState(
        header=_header(stamp_ns, ""),
        name=list(names),
        position=np.asarray(position, dtype=np.float64),
        velocity=np.asarray(velocity, dtype=np.float64),
        effort=np.asarray(effort, dtype=np.float64),
    )
    return bytes(typestore().serialize_cdr(msg, JOINT_STATE))


def encode_odometry(stamp_ns: int, pose_xytheta, twist_v_omega) -> bytes:
    """Odometry of the platform in frame "odom", child "base_footprint": pose (x, y, θ), twist
    (v forward [m/s], ω [rad/s]) in the child frame."""
    types = typestore().types
    x, y, theta = (float(v) for v in pose_xytheta)
    v, omega = (float(a) for a in twist_v_omega)
    Point, Quaternion = types["geometry_msgs/msg/Point"], types["geometry_msgs/msg/Quaternion"]
    Pose, PoseCov = types["geometry_msgs/msg/Pose"], types["geometry_msgs/msg/PoseWithCovariance"]
    Vector3, Twist = types["geometry_msgs/msg/Vector3"], types["geometry_msgs/msg/Twist"]
    TwistCov = types["geometry_msgs/msg/TwistWithCovariance"]
    msg = types[ODOMETRY](
        header=_header(stamp_ns, "odom"),
        child_frame_id="base_footprint",
        pose=PoseCov(
            pose=Pose(
                position=Point(x=x, y=y, z=0.0),
                orientation=Quaternion(x=0.0, y=0.0, z=math.sin(theta / 2), w=math.cos(theta / 2)),
            ),
            covariance=np.zeros(36),
        ),
        twist=TwistCov(
            twist=Twist(linear=Vector3(x=v, y=0.0, z=0.0), angular=Vector3(x=0.0, y=0.0, z=omega)),
            covariance=np.zeros(36),
        ),
    )
    return bytes(typestore().serialize_cdr(msg, ODOMETRY))


def encode_command(tau_Nm, seq: int, state_stamp_ns: int, valid_ns: int) -> bytes:
    types = typestore().types
    Dim, Layout = types["std_msgs/msg/MultiArrayDimension"], types["std_msgs/msg/MultiArrayLayout"]
    label = (
        f"ductbot/1 seq={int(seq)} state_stamp_ns={int(state_stamp_ns)} valid_ns={int(valid_ns)}"
    )
    msg = types[FLOAT64_MULTI_ARRAY](
        layout=Layout(dim=[Dim(label=label, size=5, stride=5)], data_offset=0),
        data=np.asarray(tau_Nm, dtype=np.float64),
    )
    return bytes(typestore().serialize_cdr(msg, FLOAT64_MULTI_ARRAY))


def _deserialize(data, msgtype: str, max_bytes: int = MAX_PAYLOAD_BYTES):
    """The message of CDR bytes `data` (with their encapsulation header), or WireError.

    Bytes after the message are ignored, as ROS 2's own readers (Fast CDR) ignore them:
    `rclpy.serialization.serialize_message` sizes its buffer by Fast CDR's estimate, which
    aligns empty float64 sequences too — a JointState with an empty `velocity` comes out 8 bytes
    longer than on the DDS wire (`tests/test_ros2_bytes.py`), and rosbags' own
    `deserialize_cdr` refuses more than 3 trailing bytes. Everything else is rosbags' reading."""
    raw = bytes(data)
    if not 4 <= len(raw) <= max_bytes:
        raise WireError(f"{msgtype}: payload of {len(raw)} bytes (4..{max_bytes})")
    if raw[:2] not in (b"\x00\x00", b"\x00\x01"):
        raise WireError(f"{msgtype}: not CDR (encapsulation {raw[:2].hex()}, wants 0000 or 0001)")
    store = typestore()
    msgdef = store.get_msgdef(msgtype)
    read = msgdef.deserialize_cdr_le if raw[1] else msgdef.deserialize_cdr_be
    try:
        message, _end = read(memoryview(raw)[4:], 0, msgdef.cls, store)
    except Exception as error:  # rosbags raises several types on garbage
        raise WireError(f"{msgtype}: not valid CDR ({type(error).__name__}: {error})") from None
    return message


@dataclass(frozen=True)
class JointStateSample:
    stamp_ns: int
    position: np.ndarray  # (5,) q1 order
    velocity: np.ndarray  # (5,)
    effort: np.ndarray  # (5,) the torque applied [N·m]; zeros if the robot reports none
    effort_reported: bool = True  # False: the message had no effort (many robots export none)


def encode_compressed_image(stamp_ns: int, frame_id: str, jpeg: bytes) -> bytes:
    """A `sensor_msgs/msg/CompressedImage` (format "jpeg") of JPEG bytes."""
    msg = typestore().types[COMPRESSED_IMAGE](
        header=_header(stamp_ns, frame_id),
        format="jpeg",
        data=np.frombuffer(jpeg, dtype=np.uint8),
    )
    return bytes(typestore().serialize_cdr(msg, COMPRESSED_IMAGE))


@dataclass(frozen=True)
class ImageSample:
    stamp_ns: int
    frame_id: str
    format: str
    data: bytes


def decode_compressed_image(data) -> ImageSample:
    """A CompressedImage's stamp, frame, format and bytes; WireError if it is not one, or its
    format is not JPEG or PNG."""
    msg = _deserialize(data, COMPRESSED_IMAGE, MAX_IMAGE_BYTES)
    fmt = str(msg.format).lower()
    if not any(kind in fmt for kind in ("jpeg", "jpg", "png")):
        raise WireError(f"{COMPRESSED_IMAGE}: format must be jpeg or png, got {msg.format!r}")
    stamp = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
    return ImageSample(stamp, str(msg.header.frame_id), fmt, bytes(np.asarray(msg.data)))


def decode_joint_state(data, names) -> JointStateSample:
    """A JointState, mapped to q1 order by joint name; every joint present, finite."""
    msg = _deserialize(data, JOINT_STATE)
    index = {name: i for i, name in enumerate(msg.name)}
    missing = [n for n in names if n not in index]
    if missing:
        raise WireError(f"{JOINT_STATE}: missing joints {missing} (has {list(msg.name)})")
    out, effort_reported = [], True
    for field in ("position", "velocity", "effort"):
        values = np.asarray(getattr(msg, field), dtype=float)
        if len(values) != len(msg.name):
            if field == "effort" and len(values) == 0:
                out.append(np.zeros(len(names)))
                effort_reported = False
                continue
            raise WireError(
                f"{JOINT_STATE}: {field} has {len(values)} values for {len(msg.name)} names"
            )
        picked = np.array([values[index[n]] for n in names])
        if not np.all(np.isfinite(picked)):
            raise WireError(f"{JOINT_STATE}: {field} is not finite: {picked.tolist()}")
        out.append(picked)
    stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
    return JointStateSample(int(stamp), *out, effort_reported=effort_reported)


@dataclass(frozen=True)
class OdometrySample:
    stamp_ns: int
    pose: np.ndarray  # (3,) x, y, θ
    twist: np.ndarray  # (2,) v, ω


def decode_odometry(data) -> OdometrySample:
    msg = _deserialize(data, ODOMETRY)
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    theta = 2.0 * math.atan2(q.z, q.w)
    values = np.array([p.x, p.y, theta, msg.twist.twist.linear.x, msg.twist.twist.angular.z])
    if not np.all(np.isfinite(values)):
        raise WireError(f"{ODOMETRY}: not finite: {values.tolist()}")
    stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
    return OdometrySample(int(stamp), values[:3], values[3:])


@dataclass(frozen=True)
class CommandSample:
    tau_Nm: np.ndarray  # (5,)
    seq: int
    state_stamp_ns: int
    valid_ns: int


def decode_command(data, limits_Nm) -> CommandSample:
    """A torque command: five finite values within ±limits_Nm (5,), and its link fields."""
    msg = _deserialize(data, FLOAT64_MULTI_ARRAY)
    tau = np.asarray(msg.data, dtype=float)
    if tau.shape != (5,):
        raise WireError(f"{FLOAT64_MULTI_ARRAY}: data must be 5 torques, got {len(tau)}")
    if not np.all(np.isfinite(tau)):
        raise WireError(f"{FLOAT64_MULTI_ARRAY}: data must be finite, got {tau.tolist()}")
    over = np.abs(tau) > np.asarray(limits_Nm)
    if np.any(over):
        j = int(np.argmax(over))
        raise WireError(
            f"{FLOAT64_MULTI_ARRAY}: data[{j}] = {tau[j]:.3g} N·m beyond ±{limits_Nm[j]:g}"
        )
    if not msg.layout.dim:
        raise WireError(f"{FLOAT64_MULTI_ARRAY}: no link fields in layout.dim[0].label")
    match = LINK_LABEL.match(msg.layout.dim[0].label)
    if match is None:
        raise WireError(
            f"{FLOAT64_MULTI_ARRAY}: layout.dim[0].label must be 'ductbot/1 seq=… "
            f"state_stamp_ns=… valid_ns=…', got {msg.layout.dim[0].label[:80]!r}"
        )
    if any(len(g) > 19 for g in match.groups()):
        raise WireError(f"{FLOAT64_MULTI_ARRAY}: a link field beyond 2^63: {match.group(0)[:80]!r}")
    seq, stamp, valid = (int(g) for g in match.groups())
    if max(seq, stamp, valid) >= 2**63:
        raise WireError(f"{FLOAT64_MULTI_ARRAY}: a link field beyond 2^63: {match.group(0)[:80]!r}")
    return CommandSample(tau, seq, stamp, valid)


# ------------------------------------------------------------------------ control
MAX_CONTROL_BYTES = 256


@dataclass(frozen=True)
class ControlSample:
    op: str  # one of CONTROL_OPS
    seq: int  # increases by one per control message of a sender
    state_stamp_ns: int  # the newest joint state the sender had seen (0: none)
    sender: str = ""  # who sent it (its own sequence space); "" for a sender that names none


SENDER = re.compile(r"[A-Za-z0-9_-]{0,64}")


def encode_control(op: str, seq: int, state_stamp_ns: int, sender: str = "") -> bytes:
    """`{"op": …, "seq": …, "state_stamp_ns": …, "sender": …}` as UTF-8 JSON (`sender`
    omitted when empty: the format before senders had their own sequence space)."""
    if op not in CONTROL_OPS:
        raise WireError(f"op must be one of {list(CONTROL_OPS)}, got {op!r}")
    if not SENDER.fullmatch(sender):
        raise WireError(f"sender must be 0–64 letters, digits, _ or -, got {sender!r}")
    message = {"op": op, "seq": int(seq), "state_stamp_ns": int(state_stamp_ns)}
    if sender:
        message["sender"] = sender
    return json.dumps(message).encode()


def decode_control(data) -> ControlSample:
    """A control message; anything else is a WireError naming what is wrong."""
    raw = bytes(data)
    if not 2 <= len(raw) <= MAX_CONTROL_BYTES:
        raise WireError(f"control: payload of {len(raw)} bytes (2..{MAX_CONTROL_BYTES})")
    try:
        message = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as error:
        raise WireError(f"control: not JSON ({error})") from None
    keys = {"op", "seq", "state_stamp_ns"}
    if not isinstance(message, dict) or not keys <= set(message) <= keys | {"sender"}:
        raise WireError("control: must be an object with keys op, seq, state_stamp_ns[, sender]")
    op, seq, stamp = message["op"], message["seq"], message["state_stamp_ns"]
    sender = message.get("sender", "")
    if op not in CONTROL_OPS:
        raise WireError(f"control.op: must be one of {list(CONTROL_OPS)}, got {op!r}")
    for name, value in (("seq", seq), ("state_stamp_ns", stamp)):
        if type(value) is not int or not 0 <= value < 2**63:
            raise WireError(f"control.{name}: must be an integer in [0, 2^63), got {value!r}")
    if not (isinstance(sender, str) and SENDER.fullmatch(sender)):
        raise WireError(f"control.sender: must be 0–64 letters, digits, _ or -, got {sender!r}")
    return ControlSample(op, seq, stamp, sender)


def decode_effort(data) -> np.ndarray:
    """A stock effort controller's reading of a command: the five values of `data`, whatever
    the layout says (ros2_control's JointGroupEffortController reads no link fields)."""
    msg = _deserialize(data, FLOAT64_MULTI_ARRAY)
    tau = np.asarray(msg.data, dtype=float)
    if tau.shape != (5,) or not np.all(np.isfinite(tau)):
        raise WireError(f"{FLOAT64_MULTI_ARRAY}: data must be 5 finite values, got {tau.tolist()}")
    return tau
