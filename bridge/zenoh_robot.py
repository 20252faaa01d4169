"""`ductbot robot`: the robot side of the Zenoh wire (`bridge.wire`), serving a `RobotInterface`.

Each period (fixed rate, default 1 kHz; or paced by a robot whose `read_state` waits for its
next state — the agent's hardware side):
    read the control key (every period, whatever else happens: a gap, a disarmed link, a loss)
    state = robot.read_state()                 → publish JointState (+ Odometry)
    wait up to `answer_wait` of the period for the command answering this state
    apply what the guard (`bridge.link_guard.LinkGuard`) says: the newest valid command, or the
    controlled stop, or zero torque (e-stop)
    robot.step(dt)                              (the simulated plant; a real robot runs itself)

Safety at the boundary:
- a command is valid only if its sequence number is newer than the last one applied (never an
  out-of-order or repeated command; one more than 2^20 ahead is refused and counted, not adopted)
  and it answers a state published at most `valid_ns` and at most `command_timeout_s` (50 ms)
  ago on this node's clock — so a stale command is never applied;
- no valid command → the controlled stop (wheels brake, the arm holds against gravity); none for
  `link_timeout_s` (100 ms), or the controller's liveliness token gone → the link is lost: the
  stop goes on, commands are refused until a re-arm (`LinkGuard`);
- the operator's E-STOP (`<ns>/ductbot/control`, `bridge.wire.encode_control`) applies zero
  torque the moment it is read — also while the robot's states have paused or the link to it is
  down (zero effort needs no fresh state) — and sends it again every period until the robot's
  states report zero effort (at most `ESTOP_REPEAT_S`); latched until a deliberate reset;
  Stop (category 2) the controlled stop; each control message is numbered per sender;
- the robot's own states pausing (paced: a stalled controller manager, a bridge hiccup) is a
  gap: the guard goes to lost, and when states resume the stop starts from the state read then
  (never a frozen last torque); the consoles read "robot link back after N ms"; a re-arm drives;
- bounded work per period: every key is read through a ring channel that keeps the newest
  messages (a flood replaces, never queues), each payload's size is checked before it is
  decoded, and traffic is counted per key and per sender (`inbound` in the figures);
- the law's torque at an effort limit for 50 ms, or at one in most of the last 200 periods
  (`bridge.saturation`), hands the robot to the controlled stop (a loop that cannot hold its
  rate or its delay destabilises into the limits first); overruns — states later than 1.5
  periods — are counted and journalled;
- one way out (`shutdown`): SIGINT, SIGTERM, `--duration` or an exception → the controlled stop,
  parking, zero torque, then exit, within `WAY_OUT_S`, each step journalled and printed;
- malformed payloads (wrong size, wrong type, NaN, beyond the effort limits, garbage) are
  dropped and counted, never raised;
- a liveliness token `<ns>/ductbot/alive/robot`; the link's figures are published as JSON on
  `<ns>/ductbot/link` at 10 Hz; what happened goes to the journal (`bridge.robot_journal`).

Which side was late: the link figures carry `worst_command_age_ms`, the oldest answer that arrived
(stale ones included), and `last_stale`, when the last stale command came and how late; the
controller's side (`bridge.zenoh_client`) reports `slowest_answer_ms`, the longest time from a
state's arrival to the command answering it going out. The difference is the transport's and this
node's share. (A lockstep paper run, 2-core VM: worst age 15.6 ms, slowest answer 7.3 ms; about a
third of full test-suite runs there saw one answer in ≈ 20 000 more than 50 ms late — a process
held by the machine — which this node refused, applying zero torque for that period.)

The answer wait (`answer_wait`, `--answer-wait`, default 0.6 of a period). In real time the link's
delay is in the loop: an answer that misses the wait is applied from the next period, so that
period runs with one period of delay. With the round trip at 0.55–0.8 ms median on that VM many
answers miss a 0.6 ms wait: the paper scenario's worst joint's RMS error is 2.3× the in-process
one at 1 kHz (4–42× when a period's work cost several times more; 1430× once). Waiting 0.9 of a
period helps (1.39×) but leaves 0.1 ms for publishing and the plant step, so the default stays
0.6. The paper's gains close the loop near the sampled-data stability edge
(`controller.stability`), where a period of delay and the round trip's tail matter: ≤ 1.2× in
real time at 1 kHz needs a round trip well inside the period — a faster link than two Python
processes on two cores, or a lower rate. `--lockstep` (one period per answered state) removes
the delay.
"""

from __future__ import annotations

import collections
import json
import os
import sys
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from bridge.clock import FixedRateClock
from bridge.delay_estimate import DelayEstimate
from bridge.inbound import SEQ_AHEAD_MAX, Inbound, SequenceSpaces
from bridge.interface import LinkLostError, TorqueCommandError
from bridge.link_guard import HOLD_TIMEOUT_S, LINK_TIMEOUT_S, LinkGuard
from bridge.robot_journal import RobotJournal
from bridge.saturation import SaturationWatch
from bridge.wire import (
    MAX_CONTROL_BYTES,
    MAX_PAYLOAD_BYTES,
    Wire,
    WireError,
    decode_command,
    decode_control,
    encode_joint_state,
    encode_odometry,
    rmw_attachment,
)
from bridge.zenoh_session import POLL_S, TOKEN_GRACE_S, reduce_timer_slack
from controller.safe_stop import PARK_POSE_RAD, ControlledStop

COMMAND_TIMEOUT_S = 0.05
ESTOP_REPEAT_S = 1.0  # E-STOP's zero is sent every period until the states report it, or this
WAY_OUT_S = 30.0  # the way out's whole bound: the stop, parking (≈ 10 s), zero torque
WAY_OUT_STOP_S = 1.5  # of which the controlled stop at most (it ends once the arm is at rest)
RING_TORQUE, RING_CONTROL = 8, 64  # ring capacities [messages]: per period, at most these
OVERRUN_PERIODS = 1.5  # a state later than this many periods after the last is an overrun


@dataclass
class LinkCounters:
    """What the robot node has seen of the controller's commands."""

    states_published: int = 0
    commands_received: int = 0
    commands_applied: int = 0
    stale: int = 0
    out_of_order: int = 0
    seq_far_ahead: int = 0  # a sequence number more than SEQ_AHEAD_MAX ahead: refused
    malformed: int = 0
    oversized: int = 0  # a payload over its key's limit, refused before decoding
    refused: int = 0  # well-formed but the plant refused it (e.g. a limit)
    refused_stopped: int = 0  # valid, but the guard was stopped, lost or e-stopped
    zero_torque_periods: int = 0
    hold_periods: int = 0  # the controlled stop applied
    controls_received: int = 0
    controls_malformed: int = 0
    controls_refused: int = 0  # out of order, far ahead, or a re-arm for an old state
    estops: int = 0
    robot_states_lost: int = 0  # a paced robot's read_state found no state (its own link)
    robot_gaps: int = 0  # the robot's states paused (paced), and came back
    last_gap_ms: float = 0.0
    overruns: int = 0  # a state more than 1.5 periods after the last (paced) / missed periods
    worst_period_ms: float = 0.0
    saturation_stops: int = 0  # the law saturated for 50 ms: handed to the controlled stop
    clock_backwards: int = 0  # the robot's stamps went back
    clock_jumps: int = 0  # the robot's stamps ran ahead of this node's clock
    worst_command_age_ms: float = 0.0  # the oldest answer that arrived (stale ones included)
    last_stale: str = ""  # when the last stale command came, and how late
    last_error: str = ""
    rtt_s: collections.deque = field(default_factory=lambda: collections.deque(maxlen=2000))

    def to_dict(self) -> dict:
        rtt = np.array(self.rtt_s) * 1e3
        out = {k: v for k, v in self.__dict__.items() if k != "rtt_s"}
        out["rtt_ms_p50"] = float(np.percentile(rtt, 50)) if len(rtt) else None
        out["rtt_ms_p99"] = float(np.percentile(rtt, 99)) if len(rtt) else None
        return out


class RobotNode:
    """Serve `robot` (with `read_state`, `send_torque`, `step`, `applied_torque_Nm`) on `wire`.
    `nominal`: the model the controlled stop holds with and whose effort limits commands are
    checked against (a DuctRobot of the URDF, not the plant's: it knows no payload). `paced`:
    the robot's `read_state` waits for its next state (a robot reached over its own link), so
    the node keeps no clock of its own. `on_release`, `park_pose_rad`, `inside`: the guard's
    (`bridge.link_guard`); `journal`: a `RobotJournal` (None: in memory only).

    Paced, with the loop here (the agent, onboard), the answer is **pipelined**: when state n
    arrives, the torque the loop computed from state n − 1 goes out first (through the guard,
    which checks it against state n: an e-stop or a stop read meanwhile wins), then the loop
    computes from state n, predicting two periods ahead (`app.robot.onboard.OnboardPlant`). A stock
    effort controller applies the newest effort at the start of its cycle, right after it
    publishes the state; answering state n at once left ≈ 0.1 ms for the round trip and the
    law (1 kHz, this 2-core VM: 23 % of answers missed their cycle and then acted a period
    late — a delay the predictor cannot know in advance), while sending the previous answer at
    once leaves most of a period for one one-way hop, so every torque acts two periods after
    the state it answers (the delay measured from the reported effort), as the prediction
    assumes.

    The onboard loop's time (paced) is this node's monotonic clock disciplined by the robot's
    stamps: it advances by the stamps' step while that step is positive and no longer than the
    node's own clock's step + 50 ms, else by the node's own step (the stamp counted as gone
    backwards or jumped) — so a wall-clock step on the robot never jumps the reference, while
    the stamps' precision is kept (arrival jitter would otherwise enter the reference)."""

    def __init__(
        self,
        robot,
        session,
        wire: Wire,
        *,
        nominal,
        joint_names,
        rate_hz: float = 1000.0,
        command_timeout_s: float = COMMAND_TIMEOUT_S,
        link_timeout_s: float = LINK_TIMEOUT_S,
        hold_timeout_s: float = HOLD_TIMEOUT_S,
        answer_wait: float = 0.6,
        publish_odometry: bool = True,
        hold_until_commanded: bool = True,
        lockstep: bool = False,
        paced: bool = False,
        on_release: str = "hold",
        park_pose_rad=PARK_POSE_RAD,
        inside=None,
        journal: RobotJournal | None = None,
    ):
        import zenoh

        self.robot, self.session, self.wire = robot, session, wire
        self.nominal = nominal
        self.paced = paced
        self.guard = LinkGuard(
            ControlledStop(nominal), link_timeout_s=link_timeout_s,
            hold_timeout_s=hold_timeout_s, on_release=on_release, park_pose_rad=park_pose_rad,
            inside=inside,
        )  # fmt: skip
        self.journal = journal if journal is not None else RobotJournal(None)
        self.names = tuple(joint_names)
        self.dt_s = 1.0 / rate_hz
        self.command_timeout_ns = int(command_timeout_s * 1e9)
        self.answer_wait_s = answer_wait * self.dt_s
        self.publish_odometry = publish_odometry
        # A simulated robot stands still (brakes on) until its first valid command, so a
        # controller that connects later starts from the scenario's initial state.
        self.engaged = not hold_until_commanded
        # Lockstep (a simulated robot only): wait for the answer to each state — up to the
        # command time-out, then zero torque as always — before stepping one period. The loop
        # then sees no transport delay, as in-process; the sim runs at the controller's pace.
        self.lockstep = lockstep
        self.limits_Nm = np.asarray(nominal.limits.effort_Nm, dtype=float)
        self.saturation = SaturationWatch(self.limits_Nm, self.dt_s, self.names)
        self.counters = LinkCounters()
        self._lock = threading.Lock()
        self._command = None  # (tau, received_ns, state_stamp_ns, valid_until_ns)
        self._last_seq: int | None = 0  # None after a re-arm: the next valid command sets it
        self._last_stamp_ns = 0
        # JointState stamps are the robot's own time of the state (a simulated robot: its sim
        # time, from the node's start); commands are judged by when that state was published.
        self._epoch_ns = time.monotonic_ns()
        self._published: collections.OrderedDict[int, int] = collections.OrderedDict()
        self._gid = os.urandom(16)
        reliable = dict(congestion_control=zenoh.CongestionControl.DROP, express=True)
        self._pub_state = session.declare_publisher(wire.joint_states(), **reliable)
        self._pub_odom = session.declare_publisher(wire.odom(), **reliable)
        self._pub_link = session.declare_publisher(wire.telemetry())
        # Every key through a ring channel (Zenoh fills it without Python's GIL; the loop polls
        # it): a period's work is bounded whatever the traffic.
        rate = 1.0 / self.dt_s
        self.inbound = {
            "torque": Inbound(session, wire.commands(subscribe=True), capacity=RING_TORQUE,
                              max_bytes=MAX_PAYLOAD_BYTES, expected_per_s=2.5 * rate),
            "control": Inbound(session, wire.control(), capacity=RING_CONTROL,
                               max_bytes=MAX_CONTROL_BYTES, expected_per_s=100.0),
        }  # fmt: skip
        # The loop on the robot (`app.robot.onboard.OnboardLoop`, set by the caller): polled every
        # period; while a console drives it, its torque is this node's command.
        self.onboard = None
        self._control_seqs = SequenceSpaces()
        self._gone: dict[str, float] = {}  # token → when it went away (the callback's news)
        self._started_ns = time.monotonic_ns()
        self._token = session.liveliness().declare_token(wire.liveliness("robot"))
        self.peers_alive: set[str] = set()  # controller, console: their liveliness tokens
        self._peers = session.liveliness().declare_subscriber(
            wire.liveliness("*"), self._on_peer, history=True
        )
        self._seq = 0
        self._estop_until_s = -1.0  # E-STOP's zero is repeated until then, or until it shows
        self._last_zero_s = -1.0
        self._gap_since_s: float | None = None  # the robot's states paused (paced)
        self._last_state_mono: float | None = None
        self._loop_t_s = 0.0  # the onboard loop's time (paced: disciplined, class docstring)
        self._last_robot_t_s: float | None = None
        self._next_link_s = 0.0
        self._pipelined = None
        self.exiting = ""  # the way out's reason, once it began
        # the delay (paced) measured from the reported effort and the last velocity residual:
        # the hold's prediction and the onboard loop's (`app.robot.onboard.OnboardPlant`)
        self.delay = DelayEstimate(nominal, self.dt_s, paced=paced)
        if paced and hasattr(robot, "on_wait"):  # waiting for a state: the control key still
            robot.on_wait = self._while_waiting
        self.journal.write("start", paced=paced, rate_hz=rate, on_release=on_release,
                           hold_timeout_s=hold_timeout_s)  # fmt: skip

    # ------------------------------------------------------------------------ commands
    def _idle(self, timeout_s: float) -> None:
        """Until the next deadline: take commands as they arrive (a late answer is applied
        next period if still valid; its round trip is timed when it arrives, not then)."""
        end = time.perf_counter() + timeout_s
        while True:
            self._poll_commands()
            remaining = end - time.perf_counter()
            if remaining <= 0:
                return
            time.sleep(min(POLL_S, remaining))

    def _on_peer(self, sample) -> None:
        import zenoh

        role = str(sample.key_expr).rsplit("/", 1)[-1]
        if role == "robot":
            return
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self.peers_alive.add(role)
                self._gone.pop(role, None)  # back within the grace: it never went
            else:
                self.peers_alive.discard(role)
                self._gone.setdefault(role, time.monotonic())

    def now_s(self) -> float:
        """This node's clock [s since it started] (the guard's)."""
        return (time.monotonic_ns() - self._started_ns) * 1e-9

    def figures(self) -> dict:
        """What `<ns>/ductbot/link` carries: the counters, the peers heard, the guard's mode,
        the traffic per key, the journal's path."""
        with self._lock:
            figures = self.counters.to_dict()
            figures["peers_alive"] = sorted(self.peers_alive)
        figures["mode"], figures["mode_reason"] = self.guard.mode, self.guard.reason
        figures["on_release"] = self.guard.on_release
        figures["inbound"] = {name: key.figures() for name, key in self.inbound.items()}
        if self.onboard is not None:
            figures["inbound"]["loop_command"] = self.onboard.inbound.figures()
        figures["journal"] = str(self.journal.path) if self.journal.path else ""
        figures["robot_gap"] = self._gap_since_s is not None
        figures["exiting"] = self.exiting
        figures["delay_periods"] = self.delay.periods
        return figures

    def link_figures(self) -> dict:
        """The node's figures in the shape a console's `ZenohRobot.link_figures` has (for the
        onboard loop's snapshot)."""
        figures = self.figures()
        return {
            "link_state": "onboard",
            "last_state_age_s": 0.0,
            "lost_reason": self.guard.reason if self.guard.mode == "lost" else "",
            "states_received": figures["states_published"],
            "malformed_states": 0,
            "slowest_answer_ms": None,
            "robot_alive": True,
            "robot": figures,
        }

    def _poll_controls(self) -> None:
        """The control key: read every period, whatever the state of the robot's link."""
        for raw in self.inbound["control"].take():
            self._on_control(raw)

    def _poll_commands(self) -> None:
        """Take every control message and command that has arrived (control first: an e-stop
        is applied here, the moment it is read)."""
        self._poll_controls()
        for raw in self.inbound["torque"].take():
            self._on_command(raw)

    def _refuse_control(self, why: str, sender: str) -> None:
        self.counters.controls_refused += 1
        self.journal.write("refused", key="control", sender=sender, why=why)

    def _on_control(self, raw: bytes) -> None:
        c = self.counters
        try:
            control = decode_control(raw)
        except WireError as error:
            c.controls_malformed += 1
            c.last_error = str(error)[:200]
            self.inbound["control"].count_sender("?malformed")
            return
        c.controls_received += 1
        sender = control.sender
        self.inbound["control"].count_sender(sender)
        now_s = self.now_s()
        if control.op == "estop":  # never refused: an e-stop late is still an e-stop
            self.estop(f"E-STOP from {sender or 'a console'}")
            self._control_seqs.take(sender, control.seq)
            return
        if control.op == "stop":  # never refused either (category 2)
            self.guard.operator_stop(now_s)
            self._control_seqs.take(sender, control.seq)
            return
        refusal = self._control_seqs.refusal(sender, control.seq)
        if refusal:
            return self._refuse_control(f"{control.op} {refusal}", sender)
        self._control_seqs.take(sender, control.seq)
        published_ns = self._published.get(control.state_stamp_ns)
        if published_ns is None or time.monotonic_ns() - published_ns >= 1e9:
            c.stale += 1
            return self._refuse_control(f"{control.op} answers no state < 1 s old", sender)
        if control.op == "rearm":
            if self.guard.rearm(now_s):
                self._last_seq = None  # the re-armed controller may start its sequence anew
                self.journal.write("rearm", sender=sender, via="control")
            else:
                self._refuse_control("rearm: e-stopped — Reset clears an E-STOP", sender)
        elif control.op == "reset_estop":
            self.reset_estop(f"control key, sender {sender or '?'}")
        elif control.op == "park":
            self.guard.park(f"an operator's release ({sender or '?'}): parking", now_s)

    def estop(self, why: str) -> None:
        """Category 0: zero torque now, whatever the link's state, repeated each period until
        the robot's states report zero effort (or ESTOP_REPEAT_S); latched in the guard."""
        self.counters.estops += 1
        self.guard.estop(self.now_s())
        self._estop_until_s = self.now_s() + ESTOP_REPEAT_S
        self._send_zero()
        if self.onboard is not None and self.onboard.active:
            self.onboard.halt(why)
        self.journal.write("estop", why=why)

    def reset_estop(self, who: str) -> bool:
        """The deliberate reset (a console in control pressing Reset, `--reset-estop`)."""
        if self.guard.reset_estop(self.now_s()):
            self._last_seq = None
            self.journal.write("estop_reset", by=who)
            return True
        return False

    def fresh_stamp(self, stamp_ns: int) -> bool:
        """Whether `stamp_ns` is a state this node published less than a second ago (what every
        re-arm route must answer)."""
        published_ns = self._published.get(stamp_ns)
        return published_ns is not None and time.monotonic_ns() - published_ns < 1e9

    def _send_zero(self) -> None:
        """Zero effort to the robot even when its link is not up (`send_zero`, the agent's
        hardware side); a robot without it (the simulated plant) takes it as a torque."""
        send_zero = getattr(self.robot, "send_zero", None)
        try:
            if send_zero is not None:
                send_zero()
            else:
                self.robot.send_torque(np.zeros(5))
        except Exception as error:
            self.counters.last_error = f"zero effort: {error}"[:200]

    def _on_command(self, raw: bytes) -> None:
        now = time.monotonic_ns()
        try:
            command = decode_command(raw, self.limits_Nm)
        except WireError as error:
            with self._lock:
                self.counters.malformed += 1
                self.counters.last_error = str(error)[:200]
            return
        with self._lock:
            c = self.counters
            c.commands_received += 1
            last = self._last_seq
            if last is not None and command.seq <= last:
                c.out_of_order += 1
                return
            if last is not None and command.seq > last + SEQ_AHEAD_MAX:
                c.seq_far_ahead += 1
                return
            published_ns = self._published.get(command.state_stamp_ns)
            if published_ns is None:
                c.stale += 1  # answers a state this node never published, or long ago
                return
            age_ns = now - published_ns
            c.worst_command_age_ms = max(c.worst_command_age_ms, age_ns * 1e-6)
            valid_until = published_ns + min(command.valid_ns, self.command_timeout_ns)
            if now > valid_until:
                c.stale += 1
                c.last_stale = (
                    f"seq {command.seq} answered a state published {age_ns * 1e-6:.1f} ms before "
                    f"it arrived, {(now - self._epoch_ns) * 1e-9:.3f} s after this node started"
                )
                return
            self._last_seq = command.seq
            self._command = (command.tau_Nm, now, command.state_stamp_ns, valid_until)
            c.rtt_s.append(age_ns * 1e-9)

    def _torque_now(self, now_ns: int) -> np.ndarray | None:
        command = self._command
        if command is None:
            return None
        tau, received_ns, _, valid_until = command
        if now_ns > valid_until or now_ns - received_ns > self.command_timeout_ns:
            return None
        return tau

    # ---------------------------------------------------------------------------- loop
    def _publish_state(self):
        """Read the robot's state and publish it: (stamp, state). While the loop runs here
        (onboard) the consoles read its status instead: the state goes out at 50 Hz only (its
        stamp is recorded every period, for the control messages' freshness)."""
        state = self.robot.read_state()
        stamp = self._epoch_ns + round(state.t_s * 1e9)
        if stamp <= self._last_stamp_ns:  # a robot standing still (brakes): time goes on
            stamp = self._last_stamp_ns + 1
        with self._lock:
            self._last_stamp_ns = stamp
            while len(self._published) > 200:
                self._published.popitem(last=False)
        onboard = self.onboard is not None and self.onboard.active
        if not (onboard and self.counters.states_published % 20):
            self._put_state(stamp, state)
        with self._lock:  # the round trip starts when the state has gone out
            self._published[stamp] = time.monotonic_ns()
        self.counters.states_published += 1
        return stamp, state

    def _put_state(self, stamp: int, state) -> None:
        self._seq += 1
        attachment = None
        if self.wire.profile == "rmw_zenoh":
            attachment = rmw_attachment(self._seq, time.time_ns(), self._gid)
        applied = self.robot.applied_torque_Nm
        payload = encode_joint_state(stamp, self.names, state.q1, state.dq1, applied)
        if self.publish_odometry:  # first, so a controller has it with the joint state
            r, R = self.nominal.wheel_radius_m, self.nominal.wheel_separation_m
            v = r / 2 * (state.dq1[0] + state.dq1[1])
            omega = r / R * (state.dq1[1] - state.dq1[0])
            self._pub_odom.put(
                encode_odometry(stamp, state.base_pose, (v, omega)), attachment=attachment
            )
        self._pub_state.put(payload, attachment=attachment)

    def _loop_state(self, state):
        """The state with the onboard loop's time (paced: the disciplined clock of the class
        docstring; a simulated robot in this process: its own time)."""
        import dataclasses

        if not self.paced:
            return state
        mono = time.monotonic()
        if self._last_robot_t_s is None:
            step = 0.0
        else:
            d_stamp = state.t_s - self._last_robot_t_s
            d_mono = mono - self._last_state_mono
            step = d_stamp
            if d_stamp < 0.0:
                self.counters.clock_backwards += 1
                self.journal.write("clock", what="backwards", by_s=round(d_stamp, 6))
                step = min(d_mono, self.dt_s)
            elif d_stamp > d_mono + 0.05:
                self.counters.clock_jumps += 1
                self.journal.write("clock", what="jumped ahead", by_s=round(d_stamp - d_mono, 6))
                step = min(d_mono, self.dt_s)
        self._loop_t_s += step
        self._last_robot_t_s = state.t_s
        return dataclasses.replace(state, t_s=self._loop_t_s)

    def _timing(self) -> None:
        """Overruns (paced): a state more than 1.5 periods after the last one."""
        now = time.monotonic()
        last, self._last_state_mono = self._last_state_mono, now
        if last is None:
            return
        period_ms = (now - last) * 1e3
        c = self.counters
        c.worst_period_ms = max(c.worst_period_ms, period_ms)
        if self.paced and period_ms > OVERRUN_PERIODS * self.dt_s * 1e3:  # else: the clock's
            c.overruns += 1
            self.journal.write("overrun", period_ms=round(period_ms, 3))

    def _hold_state(self, state):
        """The state the guard's torque will meet: paced, the measured state carried over the
        measured delay under the torques still in flight (`predicted`, the onboard loop's
        Smith predictor). Without it the hold, whose gains are set for no delay, rang
        into the limits at 500 Hz with the states 2–3 periods late (29–61 mm of brush motion in
        2 s, simulated); with it the hold (ω = 40 rad/s) moves the brush 8.9 mm at 500–2000 Hz
        with 1–5 periods of delay — d(t)'s sway (paper-coulomb, the arm moving when the stop
        began; `controller.safe_stop` says why not stiffer)."""
        predicted = self.delay.predicted(state, self.delay.periods) if self.paced else None
        if predicted is None:
            return state
        from bridge.interface import RobotState

        return RobotState(state.t_s, *predicted)

    def _robot_gap(self, error: Exception) -> None:
        """A paced robot's read_state found no state: its link is down (a gap)."""
        c = self.counters
        c.robot_states_lost += 1
        c.last_error = f"robot: {error}"[:200]
        if self._gap_since_s is None:
            self._gap_since_s = self.now_s()
            why = f"robot link: {error}"
            self.guard.robot_gap(why, self._gap_since_s)
            if self.onboard is not None and self.onboard.active:
                self.onboard.halt(why)
            self._command, self._pipelined = None, None
            self.journal.write("robot_gap", why=str(error)[:200])

    def _robot_back(self) -> None:
        gap_ms = (self.now_s() - self._gap_since_s) * 1e3
        self._gap_since_s = None
        c = self.counters
        c.robot_gaps += 1
        c.last_gap_ms = gap_ms
        self._last_robot_t_s = None  # the clock's discipline starts afresh
        if self.guard.mode == "lost":
            self.guard.reason = (
                f"robot link back after {gap_ms:.0f} ms: the controlled stop holds from the "
                "state read now; Re-arm to drive"
            )
            if self.onboard is not None and self.onboard.core is not None:
                self.onboard.core.error = self.guard.reason  # what the consoles read
        self.journal.write("robot_back", gap_ms=round(gap_ms, 1), mode=self.guard.mode)

    def run(self, stop: threading.Event, duration_s: float | None = None) -> str:
        """Serve until `stop` is set or `duration_s` has passed, then the way out
        (`shutdown`); an exception takes the same way. Returns why it ended."""
        reduce_timer_slack()  # this thread polls the command channel
        self._clock = FixedRateClock(self.dt_s)
        started = time.monotonic()
        why = "stopped"
        try:
            while not stop.is_set():
                if duration_s is not None and time.monotonic() - started >= duration_s:
                    why = f"--duration {duration_s:g} s"
                    break
                self._period()
        except BaseException as error:  # KeyboardInterrupt, a bug: the same way out
            why = f"{type(error).__name__}: {error}"[:200]
            self.journal.write("error", what=why)
            print(f"ductbot robot: {why}", file=sys.stderr, flush=True)
        if stop.is_set():
            why = getattr(stop, "reason", None) or why
        self.shutdown(why)
        return why

    def _period(self) -> None:
        """One period (module docstring)."""
        self._poll_controls()  # whatever follows: an E-STOP lands this period
        self._repeat_estop()
        try:
            stamp, state = self._publish_state()
        except LinkLostError as error:  # a paced robot's own link: nothing to command with
            self._robot_gap(error)
            self._after_period()
            time.sleep(POLL_S)
            return
        if self._gap_since_s is not None:
            self._robot_back()
        self._timing()
        self.delay.measure(state, getattr(self.robot, "reported_effort_Nm", None))
        loop_state = self._loop_state(state)
        onboard = self.onboard
        if onboard is not None and not self.exiting:
            onboard.poll(loop_state)
        if onboard is not None and onboard.active and self.paced:
            self._poll_commands()  # pipelined (docstring): last period's torque goes first
            tau = self._guarded_torque(state, self._pipelined)
            self._send(tau)
            self._pipelined = onboard.period(loop_state, self.now_s())
            self._after_period()
            return
        if onboard is not None and onboard.active:  # the loop is here: no answer to wait for
            self._poll_commands()
            tau = self._guarded_torque(state, onboard.period(loop_state, self.now_s()))
        else:
            wait_s = self.command_timeout_ns * 1e-9 if self.lockstep else self.answer_wait_s
            wait_until = time.monotonic_ns() + int(wait_s * 1e9)
            while True:  # wait briefly for the command answering this state
                self._poll_commands()
                if self._command is not None and self._command[2] == stamp:
                    break
                if time.monotonic_ns() >= wait_until:
                    break
                time.sleep(POLL_S)
            tau = self._guarded_torque(state, self._torque_now(time.monotonic_ns()))
        self._send(tau)
        if self.engaged:
            self.robot.step(self.dt_s)
        self._after_period()
        if not (self.lockstep or self.paced):
            missed = self._clock.missed
            self._clock.wait(idle=self._idle)  # keep taking commands: each timed on arrival
            if self._clock.missed > missed:
                self.counters.overruns += self._clock.missed - missed
                self.journal.write("overrun", count=self._clock.missed - missed)

    def _while_waiting(self) -> None:
        """While a paced robot's read_state waits for its next state: the control key is read,
        E-STOP's zero sent (a robot frozen meanwhile reads it first when it resumes)."""
        self._poll_controls()
        self._repeat_estop()

    def _repeat_estop(self) -> None:
        """While e-stopped: zero effort again each period until the robot's states report it
        (a robot that reports no effort: for ESTOP_REPEAT_S)."""
        now_s = self.now_s()
        if self.guard.mode != "estopped" or self._estop_until_s < now_s:
            return
        if now_s - self._last_zero_s < 0.5 * self.dt_s:  # at most once a period
            return
        self._last_zero_s = now_s
        effort = getattr(self.robot, "reported_effort_Nm", None)
        if effort is not None and not np.any(effort) and self._gap_since_s is None:
            self._estop_until_s = -1.0  # it shows: done
            return
        self._send_zero()

    def shutdown(self, why: str) -> None:
        """The one way out: the controlled stop (at most WAY_OUT_STOP_S, until the arm is at
        rest), then parking (`LinkGuard.park`), then zero torque — within WAY_OUT_S in all,
        each step printed and journalled. An E-STOP meanwhile still lands (zero at once). A
        robot in this process (`robot --sim`: the plant ends with it) only says so."""
        self.exiting = why
        started = time.monotonic()
        deadline = started + WAY_OUT_S

        def say(step: str) -> None:
            print(f"ductbot robot: way out ({why}): {step}", file=sys.stderr, flush=True)
            self.journal.write("way_out", why=why, step=step,
                               after_s=round(time.monotonic() - started, 3))  # fmt: skip

        if self.onboard is not None and self.onboard.active:
            self.onboard.halt(f"the robot side is ending: {why}")
        if not self.engaged:
            say("the simulated robot never moved (brakes on since it started)")
        elif not self.paced:
            say("the simulated plant ends with this process: nothing to park")
        elif self.guard.mode not in ("estopped", "released"):
            say("1/3 the controlled stop (category 1)")
            self.guard.lose(f"way out: {why}", self.now_s())
            self._run_until(lambda s: s is not None and self.guard.stop.settled(s.dq1),
                            min(deadline, started + WAY_OUT_STOP_S))  # fmt: skip
            say("2/3 parking at ≤ 0.05 m/s brush speed")
            self.guard.park(f"way out: {why}: parking", self.now_s())
            self._run_until(lambda s: self.guard.parked, deadline)
            if not self.guard.parked:
                say(f"parking did not end within the bound ({self.guard.mode}: "
                    f"{self.guard.reason})")  # fmt: skip
        say("3/3 zero torque")
        self.guard.release(f"way out: {why}: zero torque", self.now_s())
        self._zero_until_reported(min(deadline + 1.0, time.monotonic() + 1.0))
        say(f"done in {time.monotonic() - started:.2f} s")
        self.journal.write("exit", why=why)

    def _run_until(self, done, deadline: float) -> None:
        """Periods (the same `_period`) until done(state) or the deadline."""
        while time.monotonic() < deadline:
            try:
                self._period()
            except Exception as error:
                self.counters.last_error = f"way out: {error}"[:200]
                break
            state = self._last_state()
            if done(state):
                return

    def _last_state(self):
        """The newest state the robot reported (None if none)."""
        try:
            return self.robot.true_state()
        except Exception:
            return None

    def _zero_until_reported(self, deadline: float) -> None:
        """Zero effort, repeated until the robot reports it (or the deadline)."""
        while True:
            self._send_zero()
            if self.engaged and not self.paced:
                self.robot.step(self.dt_s)
            effort = getattr(self.robot, "reported_effort_Nm", None)
            if not self.paced or time.monotonic() >= deadline:
                return
            try:
                self.robot.read_state()
            except Exception:
                time.sleep(POLL_S)
            effort = getattr(self.robot, "reported_effort_Nm", None)
            if effort is not None and not np.any(effort):
                return

    def _send(self, tau) -> None:
        self.delay.sent(tau)
        try:
            self.robot.send_torque(tau)
        except TorqueCommandError as error:  # checked already; never keep a bad one
            self.counters.refused += 1
            self.counters.last_error = str(error)[:200]
            self._send_zero()

    def _after_period(self) -> None:
        for mode, reason in self.guard.events:
            self.journal.write("mode", mode=mode, why=reason)
        self.guard.events.clear()
        for name, key in self.inbound.items():
            if key.flooded:
                self.journal.write("flood", key=name, per_s=round(key.per_s),
                                   senders=dict(key.senders.most_common(4)))  # fmt: skip
        now = time.monotonic()
        if now >= self._next_link_s:
            self._pub_link.put(json.dumps(self.figures()))
            self._next_link_s = now + 0.1

    def _guarded_torque(self, state, command) -> np.ndarray:
        """This period's torque: `command` (the newest valid one, or the onboard loop's) if the
        guard takes commands, else the controlled stop or zero (`LinkGuard`)."""
        with self._lock:  # a token gone TOKEN_GRACE_S and not back (a token that flaps
            now = time.monotonic()  # while a new peer joins comes back within a few ms)
            gone = [t for t, since in self._gone.items() if now - since >= TOKEN_GRACE_S]
            for token in gone:
                del self._gone[token]
        now_s = self.now_s()
        for token in gone:  # "controller", "console", or "controller-<sender>" (onboard)
            role = token.split("-", 1)[0]
            if role not in ("controller", "console"):
                continue
            why = f"the {role}'s liveliness token went away"
            if self.onboard is not None and self.onboard.active:
                self.onboard.console_gone(why, token)  # the loop here stops the robot itself
            else:
                self.guard.controller_gone(why, now_s)
        if command is not None and not self.guard.accepts_commands:
            self.counters.refused_stopped += 1
            self._command = None
            command = None
        if command is not None:
            self._watch_saturation(command, now_s)
            if not self.guard.accepts_commands:
                command = None
        if command is None or not self.guard.accepts_commands:
            state = self._hold_state(state)  # the hold (or parking) acts on the predicted state
        tau = self.guard.torque(now_s, state, command)
        c = self.counters
        if self.guard.mode == "commanded":
            c.commands_applied += 1
            self.engaged = True
        elif tau.any():
            c.hold_periods += 1
        else:
            c.zero_torque_periods += 1
        return tau

    def _watch_saturation(self, tau, now_s: float) -> None:
        """The commanded torque into the arm's limits (`bridge.saturation`): the controlled
        stop instead."""
        onboard = self.onboard is not None and self.onboard.active
        why = self.saturation.check(tau, chatter_stops=onboard)
        if why is None:
            return
        self.counters.saturation_stops += 1
        why = f"{why}: the controlled stop holds; Re-arm"
        self.guard.lose(why, now_s)
        if onboard:
            self.onboard.halt(why)

    def close(self) -> None:
        if self.onboard is not None:
            self.onboard.close()
        self._peers.undeclare()
        self._token.undeclare()
        for key in self.inbound.values():
            key.undeclare()
        self.journal.close()
