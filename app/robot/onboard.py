"""The loop on the robot (control placement "onboard"): the console's `LoopCore` runs inside the
robot side — the agent (`ductbot robot --hardware ros2`) or `ductbot robot --sim` — at the control
rate against the local robot, and the console sends only what an operator changes.

Robot side: `OnboardLoop`, polled by `bridge.zenoh_robot.RobotNode` every period. Its LoopCore
drives an `OnboardPlant`: the state the node read this period in, a torque out that still goes
through the node's guard (`bridge.link_guard`), so sequence numbers, the controlled stop and the
e-stop hold in both placements. Console side: `OnboardRunner`, the runner API of `app.loop.runner`
over the wire, so the console is the same in every placement.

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
controlled stop (`LoopCore._stop`: the law decelerates the reference to rest and holds it).

The console is lost when no command (a heartbeat every 20 ms) has come for 250 ms, or its
liveliness token went away. The margin is twelve heartbeats — MoveIt Servo stops after 0.1 s of
commands at ≥ 100 Hz (ten), Franka after 20 missed 1 ms packets — because a loaded console
machine or a jittery link delays a heartbeat by tens of ms (a 100 ms rule with 50 ms heartbeats
declared live consoles lost on this 2-core machine), while 250 ms is still within the 200–300 ms
an operator notices. Nothing moves meanwhile that the operator asked for: the loop runs on the
robot. Lost: the loop stops at once and hands the robot to the guard's controlled stop
(`bridge.link_guard`: a PD hold with the nominal gravity, stable with the torque five periods
late — the law itself, near its sampled-data stability edge behind the agent, was not: its
own stop let the brush move 494 mm after a console was killed), refuses the console's
commands until the operator re-arms (then Start resumes, blended in from where the robot is).

Departure from the issue's wording: a path goes over in one message (≈ 40 bytes per sample: a
60 s path is ≈ 1.5 MB of JSON, well inside Zenoh's fragmentation), not as streamed segments: the
robot side then holds the whole path, so an outage never starves the reference — and the rule
above stops the robot anyway.
"""

from __future__ import annotations

import collections
import dataclasses
import json
import math
import os
import re
import threading
import time

import numpy as np

from app.formats.scenario import Scenario
from app.loop.core import CONTROLLERS, LoopCore, Snapshot
from app.loop.history import HISTORY_RATE_HZ
from app.loop.runner_api import ReceivedStatus, RunnerApi
from bridge.clock import Timing
from bridge.interface import RobotState
from controller.exceptions import ControllerError
from controller.gains import Gains
from controller.reference import SampledReference

STATUS_PERIOD_S = 0.02  # status at 50 Hz
HEARTBEAT_S = 0.02  # the console's heartbeat (50 Hz)
CONSOLE_TIMEOUT_S = 0.25  # no command for this long: the console is lost (12 heartbeats)
STALE_STATUS_S = 1.0  # a command answering an older status is stale
STATUS_TIMEOUT_S = 0.3  # the console: no status for this long, the robot side is lost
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
OPS = (*NO_ARGS, "jog_stop", "controller", "gains", "jog", "path", "release")
GAIN_FIELDS = ("alpha", "Lambda", "P", "K_d", "delta", "mu", "K1")


class CommandError(ValueError):
    """A loop command that is not what the wire carries (the message says what)."""


def loop_keys(wire) -> tuple[str, str]:
    """(command key, status key) of a robot's `bridge.wire.Wire`."""
    return wire.topic("ductbot/loop/command"), wire.topic("ductbot/loop/status")


# ----------------------------------------------------------------------------- robot side
class OnboardPlant:
    """What the onboard LoopCore drives: the node's state for this period and the guard. No
    link of its own: `read_state` never waits, `send_torque` only records the torque for the
    node to put through the guard."""

    def __init__(self, node):
        self._node = node
        self.robot = node.nominal
        self.state: RobotState | None = None
        self.torque_Nm: np.ndarray | None = None
        self._t0_s = 0.0
        self.applied_torque_Nm = np.zeros(5)

    @property
    def delay_periods(self) -> int:
        """How many periods later than in-process a torque takes effect: the node's measured
        delay (`RobotNode.measured_delay`; 0 until measured, and for a robot that reports no
        effort)."""
        return self._node.measured_delay or 0

    def delay_counts(self) -> dict[int, int]:
        return self._node.delay_counts()

    def _relative(self, state: RobotState) -> RobotState:
        return dataclasses.replace(state, t_s=state.t_s - self._t0_s)

    def read_state(self) -> RobotState:
        """The state the torque computed from it will meet: the measured one carried forward
        over the measured delay (`RobotNode.predicted`, `controller.prediction`), at its
        time."""
        state = self._relative(self.state)
        k = self.delay_periods
        predicted = self._node.predicted(state, k)
        if predicted is None:
            return state
        return RobotState(state.t_s + k * self._node.dt_s, *predicted)

    def true_state(self) -> RobotState:
        return self._relative(self.state)

    def send_torque(self, tau_Nm) -> None:
        self.torque_Nm = np.asarray(tau_Nm, dtype=float).copy()

    def step(self, dt_s: float) -> None:
        """Nothing: the robot runs by itself."""

    def restart_clock(self) -> None:
        self._t0_s = self.state.t_s

    def idle(self) -> None:
        """Nothing to drain: the node reads the robot."""

    def link_figures(self) -> dict:
        return self._node.link_figures()

    def send_control(self, op: str) -> None:
        if op == "estop":
            self._node.estop("E-STOP from the loop")
        elif op == "stop":
            self._node.guard.operator_stop(self._node.now_s())

    def rearm(self) -> None:
        self._node.guard.rearm(self._node.now_s())

    def reset_estop(self) -> None:
        self._node.reset_estop("Reset by the console in control")


class OnboardLoop:
    """The robot side of onboard control (module docstring), polled by a `RobotNode`."""

    def __init__(self, scenario: Scenario, node, session, wire, *, engine: str = "auto"):
        from app.loop.assembly import GainsChecker

        self.scenario, self.node = scenario, node
        self.plant = OnboardPlant(node)
        self.core: LoopCore | None = None
        self._engine = engine
        self.checker = GainsChecker(scenario)
        from bridge.zenoh_robot import Inbound, SequenceSpaces

        command_key, status_key = loop_keys(wire)
        self.inbound = Inbound(session, command_key, capacity=COMMAND_RING,
                               max_bytes=MAX_COMMAND_BYTES, expected_per_s=200.0)  # fmt: skip
        self._pub = session.declare_publisher(status_key)
        self.counters = collections.Counter()
        self.last_refused = ""
        self.refused_sender = ""
        self._seqs = SequenceSpaces(SENDERS_KEPT)  # each sender's own
        self._sender = None  # the console that drives
        self._sender_gone = False  # its liveliness token went away: another may take over
        self._last_command_s = 0.0
        self._status_seq = 0
        self._status_times = collections.OrderedDict()  # status_seq → monotonic s
        self._next_status_s = 0.0
        self._rows_sent = 0
        self._ticks = 0
        self._period_errors = collections.deque(maxlen=2000)
        self._last_period_s = None
        self._started_s = time.monotonic()
        self.console_lost = ""
        self._lost_at_s = 0.0
        self._spare: LoopCore | None = None
        from app.loop.compiled_code import LOOP, is_cached

        if engine != "auto" or is_cached(LOOP):  # (a first run on a machine compiles once, in
            # the robot side's own background compile: this loop is built at the first command)
            self.plant.state = node.robot.true_state()  # the robot as it stands, to build from
            self._spare = LoopCore(scenario, robot=self.plant, engine=engine)
            self._spare.running = True  # one period now (its torque goes nowhere): the law's
            self._spare.tick()  # first call costs ≈ 0.1 s, which taking control never waits
            self._spare.running = False

    @property
    def active(self) -> bool:
        """A console has taken onboard control (its first command created the loop)."""
        return self.core is not None

    # ------------------------------------------------------------------ commands
    def poll(self, state: RobotState) -> None:
        """Take every loop command that has arrived (a first one creates the loop)."""
        for raw in self.inbound.take():
            self.plant.state = state
            command = None
            try:
                command = decode_command(raw)
                self.inbound.count_sender(command["sender"])
                self._apply(command)
            except CommandError as error:
                self._refused(str(error), command)
            except Exception as error:  # a bug here must never stop the robot side
                self._refused(f"{type(error).__name__}: {error}", command)

    def _refused(self, why: str, command: dict | None) -> None:
        self.counters["refused"] += 1
        self.last_refused = why[:300]
        self.refused_sender = command["sender"] if command else ""
        self.node.journal.write("refused", key="loop_command", why=why[:200],
                                sender=self.refused_sender or "?")  # fmt: skip

    def _apply(self, command: dict) -> None:
        sender, seq, op = command["sender"], command["seq"], command["op"]
        refusal = self._seqs.refusal(sender, seq)
        if refusal:
            raise CommandError(f"{op}: {refusal}: refused")
        self._seqs.take(sender, seq)
        if op in ALWAYS:  # from any console, whatever it answers
            self.counters["commands"] += 1
            if self.core is not None:
                self.core.command(op)
            elif op == "estop":
                self.node.estop(f"E-STOP from {sender}")
            return
        self._check_fresh(command)
        self._flag_a_silent_driver()
        if sender != self._sender:
            self._take_over(command)
            if sender != self._sender:
                return  # a waiting console's heartbeat: heard, not driving
        self._last_command_s = time.monotonic()
        self.counters["commands"] += 1
        if self.console_lost and op not in ("rearm", "heartbeat"):
            raise CommandError(f"{op}: the console was lost — re-arm first")
        args = command["args"]
        if op == "release":
            self._release()
            return
        if self.core is None:
            self.core = self._take_spare()
        if op == "heartbeat":
            return
        if op == "rearm":
            self._rearm(sender)
            return
        if op == "reset" and self.node.guard.mode == "estopped":
            self.node.reset_estop(f"Reset by the console in control ({sender})")
            self.core.estopped = False
        if op in NO_ARGS or op == "jog_stop":
            self.core.command(op)
        elif op == "controller":
            self.core.command("controller", args)
        elif op == "gains":
            self._gains(args)
        elif op == "jog":
            self.core.command("jog", args[0], args[1], np.array(args[2:]))
        elif op == "path":
            self._path(args)

    def _check_fresh(self, command: dict) -> None:
        """Every command but a heartbeat answers a status < 1 s old (a new console's heartbeats
        come before it has one); once a status was sent, status_seq 0 is no exemption."""
        op, status_seq = command["op"], command["status_seq"]
        if op == "heartbeat" or (status_seq == 0 and self._status_seq == 0 and op != "rearm"):
            return
        sent_at = self._status_times.get(status_seq)
        if sent_at is None or time.monotonic() - sent_at > STALE_STATUS_S:
            raise CommandError(
                f"{op}: answers status {status_seq}, not one of the last {STALE_STATUS_S:g} s: "
                "stale, dropped"
            )

    def _flag_a_silent_driver(self) -> None:
        """The driver's silence is flagged before anything else happens (the loop stopped)."""
        quiet_s = time.monotonic() - self._last_command_s
        if self._sender is None or self.console_lost:
            return
        if self._sender_gone or quiet_s > CONSOLE_TIMEOUT_S:
            why = ("its liveliness token went away" if self._sender_gone
                   else f"no command from the console for {quiet_s * 1e3:.0f} ms")  # fmt: skip
            if self.core is not None:
                self._lose(why, self.node.now_s())
            else:
                self._sender = None

    def _take_over(self, command: dict) -> None:
        """A command from a console that does not drive: it drives if nobody does; after a
        driver was lost, only by its own re-arm; refused while the driver is heard from."""
        sender, op = command["sender"], command["op"]
        if self._sender is None:
            self._sender, self._sender_gone = sender, False
            self.node.journal.write("driver", sender=sender, why="nobody drove")
        elif self.console_lost and op == "rearm":
            old, self._sender, self._sender_gone = self._sender, sender, False
            self.node.journal.write("driver", sender=sender, why=f"re-armed after {old} was lost")
        elif self.console_lost and op == "heartbeat":
            return
        elif self.console_lost:
            raise CommandError(
                f"sender {sender!r}: {op} refused — the console that drove ({self._sender}) "
                "was lost; Re-arm to drive"
            )
        else:
            raise CommandError(f"sender {sender!r}: another console drives ({self._sender!r})")

    def _rearm(self, sender: str) -> None:
        self.console_lost = ""
        if self.node.guard.mode == "estopped":
            raise CommandError("rearm: the robot is e-stopped — Reset clears an E-STOP")
        self.core.command("rearm")
        self.node.journal.write("rearm", sender=sender, via="loop command")

    def halt(self, why: str) -> None:
        """The robot side takes the robot from the loop (an E-STOP, a gap in the robot's
        states, saturation, the way out): the loop stops where it is (Start resumes, blended
        in from where the robot is, after a re-arm); the guard holds or zeroes."""
        core = self.core
        if core is None:
            return
        if core.running and not core.estopped:
            core.command("stop")
            core.command("halt")
            core.error = f"{why} — Re-arm, then Start"

    def _release(self) -> None:
        """The console hands the robot back (the console's Link switch to console placement):
        the loop here ends, and the node answers torque commands again — behind its guard,
        which holds the robot until they come and wants a re-arm. Refused while it runs."""
        core = self.core
        if core is not None and core.running and core.stopped_at_s is None:
            raise CommandError("release: the robot moves — Stop or Pause first")
        if self.core is not None:
            self._spare, self.core = self.core, None  # kept: the next console's starts at once
        self._sender, self._sender_gone = None, False
        self.counters["released"] += 1

    def _take_spare(self) -> LoopCore:
        """The loop for a console that takes onboard control: built when the robot side
        started (`__init__`), so that taking control costs no period — building one takes
        0.7–1.8 s here, during which the robot side sent nothing and a stock robot kept its
        last effort — and put back to the scenario's controller and gains, reset to where the
        robot is."""
        core, self._spare = self._spare, None
        if core is None:  # a first run on this machine (`__init__`); a released loop is kept
            core = LoopCore(self.scenario, robot=self.plant, engine=self._engine)
        else:
            core.command("controller", self.scenario.controller)
            core.command("gains", self.scenario.gains)
            core.command("reset")
        return core

    def _gains(self, args: dict) -> None:
        from controller.stability import UnstableGains, require_stable

        try:
            gains = Gains(**args)
            require_stable(self.checker.check(gains, self.core.controller))
        except (ControllerError, UnstableGains, TypeError) as error:
            raise CommandError(f"gains refused: {error}") from None
        self.core.command("gains", gains)

    def _path(self, args: dict) -> None:
        from controller.rbf import RBFNetwork
        from controller.reference import InvalidReference

        try:
            path = SampledReference(
                np.asarray(args["t_s"], dtype=float),
                np.asarray(args["q1d"], dtype=float),
                np.asarray(args["dq1d"], dtype=float),
                np.asarray(args["ddq1d"], dtype=float),
                np.asarray(args["start_pose"], dtype=float),
            )
        except (InvalidReference, ValueError, TypeError) as error:
            raise CommandError(f"path refused: {error}") from None
        network, settings = None, self.scenario.network
        if settings.inputs != "paper-sigmoid":
            nominal = self.node.nominal
            network = RBFNetwork.along_reference(
                path,
                path.duration_s,
                n_hidden=settings.n_hidden,
                inputs=settings.inputs,
                width_factor=settings.width_factor,
                wheel_radius_m=nominal.wheel_radius_m,
                wheel_separation_m=nominal.wheel_separation_m,
            )
        self.core.command("path", path, network)

    # ------------------------------------------------------------------ period
    def period(self, state: RobotState, now_s: float) -> np.ndarray | None:
        """This period's torque from the onboard loop (None: it is not running)."""
        self.plant.state, self.plant.torque_Nm = state, None
        core = self.core
        if core is None:
            return None
        guard = self.node.guard
        self._flag_a_silent_driver()
        if core.running and guard.mode in ("estopped", "released", "lost", "parking", "stopped"):
            self.halt(guard.reason)
        self._time_period()
        core.tick()
        if core.running:
            self._ticks += 1
        now = time.monotonic()
        if now >= self._next_status_s:
            self._publish_status()
            self._next_status_s = now + STATUS_PERIOD_S
        return self.plant.torque_Nm

    def _lose(self, why: str, now_s: float) -> None:
        """The console is gone: the loop stops the robot where it is and holds it (its own
        controlled stop, `LoopCore._stop`); after the guard's hold time-out the guard takes
        over (its hold, then zero torque once at rest: `bridge.link_guard`)."""
        self.console_lost, self._lost_at_s = why, now_s
        self.counters["console_lost"] += 1
        self.node.guard.lose(f"console lost: {why}", now_s)
        self.halt(f"console lost: {why}")
        self.core.error = f"console lost: {why} — the robot holds where it stopped; Re-arm"
        self.node.journal.write("console_lost", sender=self._sender, why=why)

    def console_gone(self, why: str, token: str) -> None:
        """A liveliness token went away (`RobotNode`): the driving console's
        ("controller-<sender>") is lost; an earlier console's, or a console page's, is not."""
        if token != f"controller-{self._sender}":
            return
        self._sender_gone = True
        self._flag_a_silent_driver()

    def _time_period(self) -> None:
        now = time.monotonic()
        if self._last_period_s is not None:
            self._period_errors.append(now - self._last_period_s - self.core.dt_s)
        self._last_period_s = now

    def _publish_status(self) -> None:
        core = self.core
        self._status_seq += 1
        self._status_times[self._status_seq] = time.monotonic()
        while len(self._status_times) > 2 * STALE_STATUS_S / STATUS_PERIOD_S:
            self._status_times.popitem(last=False)
        rows = core.history.rows_after(self._rows_sent)
        self._rows_sent = core.history.count
        errors = np.abs(np.array(self._period_errors)) * 1e3 if self._period_errors else [0.0]
        wall = time.monotonic() - self._started_s
        status = {
            "status_seq": self._status_seq,
            "snapshot": snapshot_to_dict(core.snapshot()),
            "rows": [
                [float(r[0]), *(np.asarray(v).tolist() for v in r[1:5]), *r[5:]] for r in rows
            ],
            "timing": {
                "mean_rate_hz": self._ticks / wall if wall > 0 else 0.0,
                "p50_period_error_ms": float(np.percentile(errors, 50)),
                "p99_period_error_ms": float(np.percentile(errors, 99)),
                "missed_periods": 0,
                "periods": len(self._period_errors),
                "ticks": self._ticks,
                "sim_t_s": core.sim_t_s,
                "wall_t_s": wall,
            },
            "onboard": {
                **self.counters,
                "delay_periods": self.plant.delay_periods,
                "delays_last_200": {str(k): n for k, n in self.plant.delay_counts().items()},
                "last_refused": self.last_refused,
                "refused_sender": self.refused_sender,
                "console_lost": self.console_lost,
                "driver": self._sender,
            },
        }
        self._pub.put(json.dumps(status))

    def close(self) -> None:
        for core in (self.core, self._spare):
            if core is not None:
                core.close()
        self.inbound.undeclare()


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
    if op in NO_ARGS or op in ("jog_stop", "release"):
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
    from controller.reference import sample_many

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
class OnboardRunner(ReceivedStatus, RunnerApi):
    """The runner API (`app.loop.runner`) for a loop that runs on the robot side: commands go over
    the wire, snapshots, history and timing come back in the status."""

    def __init__(self, scenario: Scenario, link, *, history_s: float = 10.0, wait: bool = True):
        import zenoh

        super().__init__(scenario)
        self.link = link
        self.wire = link.wire()
        self.session = link.session()
        command_key, status_key = loop_keys(self.wire)
        self._pub = self.session.declare_publisher(
            command_key, congestion_control=zenoh.CongestionControl.BLOCK, express=True
        )
        self._control = self.session.declare_publisher(
            self.wire.control(), congestion_control=zenoh.CongestionControl.BLOCK, express=True
        )
        self._lock = threading.Lock()
        self._send_lock = threading.Lock()
        self._updated = threading.Condition(self._lock)
        self._snapshot: Snapshot | None = None
        self._timing: dict | None = None
        self.onboard: dict = {}
        self._history = collections.deque(maxlen=int(history_s * HISTORY_RATE_HZ))
        self._status_seq = 0
        self._seq = 0
        self._sender = os.urandom(8).hex()
        self._control_seq = 0
        self._closed = threading.Event()
        self._status_at, self._lost = time.monotonic(), False
        self._refused, self._refused_shown_at = 0, -1e9  # this console's refusals, shown 3 s
        self._sub = self.session.declare_subscriber(status_key, self._on_status)
        self._token = self.session.liveliness().declare_token(
            self.wire.liveliness(f"controller-{self._sender}")
        )
        self._heartbeat = threading.Thread(target=self._beat, name="ductbot-heartbeat", daemon=True)
        self._send("heartbeat")  # takes onboard control: the loop is created on the robot side
        self._heartbeat.start()
        if wait:
            self.wait_started()

    def _beat(self) -> None:
        while not self._closed.wait(HEARTBEAT_S):
            self._send("heartbeat")
            with self._updated:
                quiet_s = time.monotonic() - self._status_at
                snapshot = self._snapshot
                if snapshot is not None and quiet_s > STATUS_TIMEOUT_S and not self._lost:
                    self._lost = True
                    link = dict(snapshot.link or {}, link_state="lost")
                    self._snapshot = dataclasses.replace(
                        snapshot,
                        running=False,
                        link=link,
                        error=f"link lost: no status from the robot side for "
                        f"{quiet_s * 1e3:.0f} ms — the robot side holds the robot; Re-arm "
                        "when it is back",
                    )
                    self._updated.notify_all()

    def _on_status(self, sample) -> None:
        try:
            status = json.loads(sample.payload.to_string())
            snapshot = snapshot_from_dict(status["snapshot"])
        except (ValueError, KeyError, TypeError, ControllerError):
            return
        with self._updated:
            self._status_at, self._lost = time.monotonic(), False
            if self._snapshot is not None and snapshot.sim_t_s < self._snapshot.sim_t_s - 0.5:
                self._history.clear()  # a reset
            self._snapshot, self._timing = snapshot, status["timing"]
            self._status_seq, self.onboard = status["status_seq"], status.get("onboard", {})
            driver = self.onboard.get("driver")
            refused = self.onboard.get("refused", 0)
            if self.onboard.get("refused_sender") == self._sender and refused > self._refused:
                self._refused, self._refused_shown_at = refused, time.monotonic()
            if time.monotonic() - self._refused_shown_at < REFUSAL_SHOWN_S:  # on its page too
                self._snapshot = dataclasses.replace(
                    snapshot, error=f"{REFUSED} {self.onboard['last_refused']}"
                )
            elif driver and driver != self._sender:  # say so: this console's commands are refused
                self._snapshot = dataclasses.replace(
                    snapshot, error=f"another console drives the robot ({driver}): this one's "
                    "commands are refused until it leaves"
                )  # fmt: skip
            for row in status["rows"]:
                t, e, tau, xy, xyd, wn, brush = row
                self._history.append(
                    (t, np.array(e), np.array(tau), np.array(xy), np.array(xyd), wn, brush)
                )
            self._updated.notify_all()

    def _send(self, name: str, *args) -> None:
        from bridge.wire import encode_control

        if name == "estop":  # also to the guard: zero torque the moment it is read
            self._control_seq += 1
            self._control.put(encode_control(name, self._control_seq, 0, self._sender))
        if name in ("record_image", "record_event"):  # no recording with the loop on the robot
            return
        if name == "path":
            args = (path_to_dict(args[0]),)
        elif name == "gains":
            args = (gains_to_dict(args[0]),)
        elif name == "jog":
            args = ([args[0], args[1], *np.asarray(args[2]).tolist()],)
        elif name in ("disturbance", "payload", "record"):
            with self._lock:
                if self._snapshot is not None:
                    self._snapshot = dataclasses.replace(
                        self._snapshot, error=f"{name}: not with the loop on the robot"
                    )
            return
        payload = {"op": name, "args": args[0] if args else None}
        with self._send_lock:  # numbered and put in one step: the heartbeat thread sends too
            self._seq += 1
            message = {"sender": self._sender, "seq": self._seq, "status_seq": self._status_seq}
            self._pub.put(json.dumps({**message, **payload}))

    def release(self) -> None:
        """Hand the robot back to the node (`OnboardLoop._release`): the loop there ends."""
        self._send("release")

    def wait_started(self, timeout_s: float = 300.0, progress=None) -> None:
        started = time.monotonic()
        with self._updated:
            while self._snapshot is None:
                if progress is not None:
                    progress(time.monotonic() - started)
                if time.monotonic() - started > timeout_s:
                    raise RuntimeError(f"no status from the robot side within {timeout_s:g} s")
                self._updated.wait(timeout=0.2)

    def timing(self) -> Timing:
        with self._lock:
            return Timing(**self._timing)

    def close(self) -> None:
        self._closed.set()
        self._heartbeat.join(timeout=1.0)
        try:
            self._sub.undeclare()
            self._token.undeclare()
        finally:
            self.session.close()
