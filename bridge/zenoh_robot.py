"""`ductbot robot`: the robot side of the Zenoh wire (`bridge.wire`), serving a `RobotInterface`.

Each period (fixed rate, default 1 kHz; or paced by a robot whose `read_state` waits for its
next state — the agent's hardware side):
    state = robot.read_state()                 → publish JointState (+ Odometry)
    wait up to `answer_wait` of the period for the command answering this state
    apply what the guard (`bridge.link_guard.LinkGuard`) says: the newest valid command, or the
    controlled stop, or zero torque (e-stop)
    robot.step(dt)                              (the simulated plant; a real robot runs itself)

Safety at the boundary:
- a command is valid only if its sequence number is newer than the last one applied (never an
  out-of-order or repeated command) and it answers a state published at most `valid_ns` and at
  most `command_timeout_s` (50 ms) ago on this node's clock — so a stale command is never applied;
- no valid command → the controlled stop (wheels brake, the arm holds against gravity); none for
  `link_timeout_s` (100 ms), or the controller's liveliness token gone → the link is lost: the
  stop goes on, commands are refused until a re-arm, and after `hold_timeout_s` (10 s) at rest,
  zero torque (`LinkGuard`);
- the operator's E-STOP (`<ns>/ductbot/control`, `bridge.wire.encode_control`) applies zero
  torque the moment it is read, Stop the controlled stop; both hold until a re-arm;
- malformed payloads (wrong size, wrong type, NaN, beyond the effort limits, garbage) are
  dropped and counted, never raised;
- a liveliness token `<ns>/ductbot/alive/robot`; the link's figures are published as JSON on
  `<ns>/ductbot/link` at 10 Hz.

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
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from bridge.clock import FixedRateClock
from bridge.interface import LinkLostError, TorqueCommandError
from bridge.link_guard import HOLD_TIMEOUT_S, LINK_TIMEOUT_S, LinkGuard
from bridge.wire import (
    Wire,
    WireError,
    decode_command,
    decode_control,
    encode_joint_state,
    encode_odometry,
    rmw_attachment,
)
from bridge.zenoh_session import POLL_S, reduce_timer_slack
from controller.safe_stop import ControlledStop

COMMAND_TIMEOUT_S = 0.05


@dataclass
class LinkCounters:
    """What the robot node has seen of the controller's commands."""

    states_published: int = 0
    commands_received: int = 0
    commands_applied: int = 0
    stale: int = 0
    out_of_order: int = 0
    malformed: int = 0
    refused: int = 0  # well-formed but the plant refused it (e.g. a limit)
    refused_stopped: int = 0  # valid, but the guard was stopped, lost or e-stopped
    zero_torque_periods: int = 0
    hold_periods: int = 0  # the controlled stop applied
    controls_received: int = 0
    controls_malformed: int = 0
    robot_states_lost: int = 0  # a paced robot's read_state found no state (its own link)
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
    the node keeps no clock of its own.

    Paced, with the loop here (the agent, onboard), the answer is **pipelined**: when state n
    arrives, the torque the loop computed from state n − 1 goes out first (through the guard,
    which checks it against state n: an e-stop or a stop read meanwhile wins), then the loop
    computes from state n, predicting two periods ahead (`app.onboard.OnboardPlant`). A stock
    effort controller applies the newest effort at the start of its cycle, right after it
    publishes the state; answering state n at once left ≈ 0.1 ms for the round trip and the
    law (1 kHz, this 2-core VM: 23 % of answers missed their cycle and then acted a period
    late — a delay the predictor cannot know in advance), while sending the previous answer at
    once leaves most of a period for one one-way hop, so every torque acts two periods after
    the state it answers (the delay measured from the reported effort), as the prediction
    assumes."""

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
    ):
        import zenoh

        self.robot, self.session, self.wire = robot, session, wire
        self.nominal = nominal
        self.paced = paced
        self.guard = LinkGuard(
            ControlledStop(nominal), link_timeout_s=link_timeout_s, hold_timeout_s=hold_timeout_s
        )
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
        self.counters = LinkCounters()
        self._lock = threading.Lock()
        self._command = None  # (tau, received_ns, state_stamp_ns, valid_until_ns)
        self._last_seq = 0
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
        # Commands arrive in a FIFO channel that Zenoh fills without Python's GIL; the loop polls
        # it (no callback thread, no hand-over between threads on the way in).
        self._sub = session.declare_subscriber(
            wire.commands(subscribe=True), zenoh.handlers.FifoChannel(4096)
        )
        # The loop on the robot (`app.onboard.OnboardLoop`, set by the caller): polled every
        # period; while a console drives it, its torque is this node's command.
        self.onboard = None
        self.sent_torques: collections.deque = collections.deque(maxlen=16)  # newest last
        self._control_sub = session.declare_subscriber(
            wire.control(), zenoh.handlers.FifoChannel(256)
        )
        self._last_control_seq = 0
        self._gone: list[str] = []  # controllers whose token went away (the callback's news)
        self._started_ns = time.monotonic_ns()
        self._token = session.liveliness().declare_token(wire.liveliness("robot"))
        self.peers_alive: set[str] = set()  # controller, console: their liveliness tokens
        self._peers = session.liveliness().declare_subscriber(
            wire.liveliness("*"), self._on_peer, history=True
        )
        self._seq = 0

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
            else:
                self.peers_alive.discard(role)
                self._gone.append(role)

    def now_s(self) -> float:
        """This node's clock [s since it started] (the guard's)."""
        return (time.monotonic_ns() - self._started_ns) * 1e-9

    def figures(self) -> dict:
        """What `<ns>/ductbot/link` carries: the counters, the peers heard, the guard's mode."""
        with self._lock:
            figures = self.counters.to_dict()
            figures["peers_alive"] = sorted(self.peers_alive)
        figures["mode"], figures["mode_reason"] = self.guard.mode, self.guard.reason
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

    def _poll_commands(self) -> None:
        """Take every control message and command that has arrived (control first: an e-stop
        is applied here, the moment it is read)."""
        while (sample := self._control_sub.try_recv()) is not None:
            self._on_control(sample)
        while (sample := self._sub.try_recv()) is not None:
            self._on_command(sample)

    def _on_control(self, sample) -> None:
        c = self.counters
        try:
            control = decode_control(sample.payload.to_bytes())
        except WireError as error:
            c.controls_malformed += 1
            c.last_error = str(error)[:200]
            return
        c.controls_received += 1
        now_s = self.now_s()
        if control.op == "estop":  # never refused: an e-stop late is still an e-stop
            self.guard.estop(now_s)
            self.robot.send_torque(np.zeros(5))
        elif control.op == "stop":
            self.guard.operator_stop(now_s)
        elif control.seq > self._last_control_seq:  # re-arm: in order, for a recent state
            published_ns = self._published.get(control.state_stamp_ns)
            if published_ns is not None and time.monotonic_ns() - published_ns < 1e9:
                self.guard.rearm(now_s)
                self._last_seq = 0  # the re-armed controller may start its sequence anew
            else:
                c.stale += 1
        self._last_control_seq = max(self._last_control_seq, control.seq)

    def _on_command(self, sample) -> None:
        now = time.monotonic_ns()
        try:
            command = decode_command(sample.payload.to_bytes(), self.limits_Nm)
        except WireError as error:
            with self._lock:
                self.counters.malformed += 1
                self.counters.last_error = str(error)[:200]
            return
        with self._lock:
            c = self.counters
            c.commands_received += 1
            if command.seq <= self._last_seq:
                c.out_of_order += 1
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

    def run(self, stop: threading.Event, duration_s: float | None = None) -> None:
        reduce_timer_slack()  # this thread polls the command channel
        clock = FixedRateClock(self.dt_s)
        started = time.monotonic()
        self._next_link_s = 0.0
        self._pipelined = None  # paced, onboard: the torque computed last period, sent next
        while not stop.is_set():
            if duration_s is not None and time.monotonic() - started >= duration_s:
                break
            try:
                stamp, state = self._publish_state()
            except LinkLostError as error:  # a paced robot's own link: nothing to command with
                self.counters.robot_states_lost += 1
                self.counters.last_error = f"robot: {error}"[:200]
                time.sleep(0.01)
                continue
            onboard = self.onboard
            if onboard is not None:
                onboard.poll(state)
            if onboard is not None and onboard.active and self.paced:
                self._poll_commands()  # pipelined (docstring): last period's torque goes first
                tau = self._guarded_torque(state, self._pipelined)
                self._send(tau)
                self._pipelined = onboard.period(state, self.now_s())
                self._after_period()
                continue
            if onboard is not None and onboard.active:  # the loop is here: no answer to wait for
                self._poll_commands()
                tau = self._guarded_torque(state, onboard.period(state, self.now_s()))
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
                clock.wait(idle=self._idle)  # keep taking commands: each timed on arrival
        self.robot.send_torque(np.zeros(5))

    def _send(self, tau) -> None:
        self.sent_torques.append(tau)
        try:
            self.robot.send_torque(tau)
        except TorqueCommandError as error:  # checked already; never keep a bad one
            self.counters.refused += 1
            self.counters.last_error = str(error)[:200]
            self.robot.send_torque(np.zeros(5))

    def _after_period(self) -> None:
        now = time.monotonic()
        if now >= self._next_link_s:
            self._pub_link.put(json.dumps(self.figures()))
            self._next_link_s = now + 0.1

    def _guarded_torque(self, state, command) -> np.ndarray:
        """This period's torque: `command` (the newest valid one, or the onboard loop's) if the
        guard takes commands, else the controlled stop or zero (`LinkGuard`)."""
        with self._lock:
            gone, self._gone = self._gone, []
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

    def close(self) -> None:
        if self.onboard is not None:
            self.onboard.close()
        self._control_sub.undeclare()
        self._peers.undeclare()
        self._token.undeclare()
        self._sub.undeclare()
