"""The wire protocol of the loop on the robot (control placement "onboard"): what the console
sends the robot side's loop (`app.robot.onboard`) and what it answers (`app.loop.onboard_runner`).

Keys (ductbot's, `bridge.wire`): `<ns>/ductbot/loop/command` (console → robot side, JSON) and
`<ns>/ductbot/loop/status` (robot side → console, JSON, 50 Hz: the latest `Snapshot`, the history
rows since the last status, the loop's timing). A command is `{"sender", "seq", "status_seq",
"op", "args"}`: `seq` rises by one per command (a repeated or older one is dropped),
`status_seq` is the newest status the console had received — a command answering a status older
than 1 s is stale and dropped (nothing the operator decided on a view that old is applied) — and
`sender` names the console's session (random per runner), each with its own sequence space
(a seq more than 2^20 ahead is refused, not adopted). Who drives: the first console heard while
nobody drives; another console's commands are refused while the driver is heard from — except
**Stop and E-STOP, never refused from any console**; a driver silent for CONSOLE_TIMEOUT_S (or
whose token went away) is declared lost *before anything else is done* (the loop stops, the
guard's controlled stop holds, `console_lost` says why), and only then may another console drive,
by its own explicit re-arm (which, like every command but a heartbeat, E-STOP and Stop, must
answer a status < 1 s old: once a status was sent, `status_seq` 0 is refused). Every refusal is
counted in the status and says why (`last_refused`, `refused_sender`): that console's runner
shows it. An E-STOP is latched: a re-arm does not clear it; Reset from the console in control
does (`reset` op), or `headless --reset-estop`.
Ops: start, pause, stop, estop, reset, rearm, reset_weights, heartbeat, teleop, jog_stop, release
(no args; release ends the loop here while it is not running: the console's switch to console
placement);
controller ("arc" | "baseline"); gains (the `Gains` fields: validated and checked for stability at
the loop's rate on the robot side too); jog (5 numbers: forward m/s, turn rad/s, brush (3,) m/s);
path (a planned path sampled at 100 Hz: `t_s`, `q1d`, `dq1d`, `ddq1d`, `start_pose`, as
`controller.reference.SampledReference`; the RBF centres along it are placed on the robot side from
the scenario's network settings). E-STOP also goes on the guard's control key
(`bridge.wire.encode_control`), zero torque the moment it is read; Stop is the loop's own
controlled stop (`app.loop.loop_stop.LoopStop.stop`: the law decelerates the
reference to rest and holds it).

Departure from the issue's wording: a path goes over in one message (≈ 40 bytes per sample: a
60 s path is ≈ 1.5 MB of JSON, well inside Zenoh's fragmentation), not as streamed segments: the
robot side then holds the whole path, so an outage never starves the reference — and the rule
above stops the robot anyway.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re

import numpy as np

from app.loop.core import CONTROLLERS, Snapshot
from bridge.interface import RobotState
from controller.gains import Gains
from controller.reference import sample_many

STATUS_PERIOD_S = 0.02  # status at 50 Hz
HEARTBEAT_S = 0.02  # the console's heartbeat (50 Hz)
CONSOLE_TIMEOUT_S = 0.25  # no command for this long: the console is lost (12 heartbeats)
STALE_STATUS_S = 1.0  # a command answering an older status is stale
STATUS_TIMEOUT_S = 0.3  # the console: no status for this long, the robot side is lost
STARVED_BEAT_S = 0.1  # a heartbeat this late: the console itself was starved (not judged then)
REFUSAL_SHOWN_S = 3.0  # a console's own refused command is shown this long in its status
REFUSED = "refused by the robot side:"
PATH_SAMPLE_S = 0.01  # a path goes over sampled at 100 Hz
MAX_COMMAND_BYTES = 4_000_000
COMMAND_RING = 16  # loop commands kept waiting at most (the newest): bounded work per period
SENDERS_KEPT = 64  # senders whose sequence is remembered (the oldest forgotten)
ALWAYS = ("estop", "stop")  # never refused, from any console
NO_ARGS = (
    "start", "pause", "stop", "estop", "reset", "rearm", "reset_weights", "heartbeat", "teleop",
)  # fmt: skip
RECORD_OPS = ("record_start", "record_stop")  # a span's rosbag2 on the robot side
OPS = (*NO_ARGS, "jog_stop", "controller", "gains", "jog", "path", "release", *RECORD_OPS)
GAIN_FIELDS = ("alpha", "Lambda", "P", "K_d", "delta", "mu", "K1")


class CommandError(ValueError):
    """A loop command that is not what the wire carries (the message says what)."""


RECORDING_CHUNK_BYTES = 1 << 20  # a recording's reply (the robot side's console session: ≤ 5 MB)


def recordings_key(wire) -> str:
    """Where a robot side serves a console's span recording (`app.robot.span_recordings`):
    `<key>/<name>/<file>/<offset>` answers that file's bytes from offset."""
    return wire.topic("ductbot/recordings")


def loop_keys(wire) -> tuple[str, str]:
    """(command key, status key) of a robot's `bridge.wire.Wire`."""
    return wire.topic("ductbot/loop/command"), wire.topic("ductbot/loop/status")


# ----------------------------------------------------------------------------- robot side
def decode_command(data) -> dict:
    """A loop command as a dict with seq, status_seq, op, args; CommandError naming the field
    otherwise (module docstring)."""
    raw = bytes(data)
    if not 2 <= len(raw) <= MAX_COMMAND_BYTES:
        raise CommandError(f"loop command: payload of {len(raw)} bytes (2..{MAX_COMMAND_BYTES})")
    try:
        command = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as error:
        raise CommandError(f"loop command: not JSON ({error})") from None
    keys = {"sender", "seq", "status_seq", "op", "args"}
    if not isinstance(command, dict) or set(command) != keys:
        raise CommandError(f"loop command: must be an object with keys {sorted(keys)}")
    sender = command["sender"]
    if not (isinstance(sender, str) and re.fullmatch(r"[A-Za-z0-9_-]{1,64}", sender)):
        raise CommandError(
            f"loop command.sender: must be 1–64 letters, digits, _ or -, got {sender!r}"
        )
    for name in ("seq", "status_seq"):
        value = command[name]
        if type(value) is not int or not 0 <= value < 2**63:
            raise CommandError(
                f"loop command.{name}: must be an integer in [0, 2^63), got {value!r}"
            )
    op, args = command["op"], command["args"]
    if op not in OPS:
        raise CommandError(f"loop command.op: must be one of {list(OPS)}, got {op!r}")
    if op in NO_ARGS or op in ("jog_stop", "release", *RECORD_OPS):
        if args is not None:
            raise CommandError(f"loop command.args: {op} takes none, got {args!r}")
    elif op == "controller":
        if args not in CONTROLLERS:
            raise CommandError(
                f"loop command.args: must be one of {list(CONTROLLERS)}, got {args!r}"
            )
    elif op == "jog":
        if not (
            isinstance(args, list)
            and len(args) == 5
            and all(isinstance(v, int | float) and math.isfinite(v) for v in args)
        ):
            raise CommandError(f"loop command.args: jog must be 5 finite numbers, got {args!r}")
    elif op == "gains":
        if not isinstance(args, dict) or set(args) != set(GAIN_FIELDS):
            raise CommandError(f"loop command.args: gains must have the keys {list(GAIN_FIELDS)}")
    elif op == "path":
        keys = {"t_s", "q1d", "dq1d", "ddq1d", "start_pose"}
        if not isinstance(args, dict) or set(args) != keys:
            raise CommandError(f"loop command.args: path must have the keys {sorted(keys)}")
    return command


# ----------------------------------------------------------------------- (de)serialising
def _plain(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    return value


def gains_to_dict(gains: Gains) -> dict:
    return {name: _plain(getattr(gains, name)) for name in GAIN_FIELDS}


def snapshot_to_dict(snapshot: Snapshot) -> dict:
    out = {}
    for field in dataclasses.fields(Snapshot):
        value = getattr(snapshot, field.name)
        if field.name == "state":
            value = {
                "t_s": value.t_s,
                "base_pose": value.base_pose.tolist(),
                "q1": value.q1.tolist(),
                "dq1": value.dq1.tolist(),
            }
        elif field.name == "gains":
            value = gains_to_dict(value)
        out[field.name] = _plain(value)
    return out


def snapshot_from_dict(data: dict) -> Snapshot:
    values = dict(data)
    state = values["state"]
    values["state"] = RobotState(
        state["t_s"],
        np.array(state["base_pose"]),
        np.array(state["q1"]),
        np.array(state["dq1"]),
    )
    values["gains"] = Gains(**{k: np.asarray(v) if isinstance(v, list) else v
                               for k, v in values["gains"].items()})  # fmt: skip
    for name in ("q_desired", "tau_cmd_Nm", "e", "saturated", "ref_dq1d"):
        values[name] = np.array(values[name], dtype=bool if name == "saturated" else float)
    if values["estop_latency_s"] is None:
        values["estop_latency_s"] = math.nan
    return Snapshot(**values)


def path_to_dict(path) -> dict:
    """A planned path (a `Reference` with `duration_s` and `start_pose`) sampled every
    PATH_SAMPLE_S, for the `path` op."""
    n = max(2, math.ceil(path.duration_s / PATH_SAMPLE_S) + 1)
    t = np.linspace(0.0, path.duration_s, n)
    q1d, dq1d, ddq1d = sample_many(path, t)
    return {
        "t_s": t.tolist(),
        "q1d": q1d.tolist(),
        "dq1d": dq1d.tolist(),
        "ddq1d": ddq1d.tolist(),
        "start_pose": np.asarray(path.start_pose, dtype=float).tolist(),
    }


# ----------------------------------------------------------------------------- console side
