"""`ductbot robot`: the robot side of the Zenoh wire (`bridge.wire`), serving a `RobotInterface`.

Each period (fixed rate, default 1 kHz; or paced by a robot whose `read_state` waits for its
next state — the agent's hardware side):
    read the control key (every period, whatever else happens: a gap, a disarmed link, a loss)
    state = robot.read_state()                 → publish JointState (+ Odometry)
    wait up to `answer_wait` of the period for the command answering this state
    apply what the guard (`bridge.link_guard.LinkGuard`) says: the newest valid command, or the
    controlled stop, or zero torque (e-stop)
    robot.step(dt)                              (the simulated plant; a real robot runs itself)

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

import sys
import threading
import time

import numpy as np

from bridge.clock import FixedRateClock
from bridge.command_intake import CommandIntake
from bridge.delay_estimate import DelayEstimate
from bridge.inbound import Inbound
from bridge.interface import LinkLostError, TorqueCommandError
from bridge.link_guard import HOLD_TIMEOUT_S, LINK_TIMEOUT_S, LinkGuard
from bridge.operator_controls import OperatorControls
from bridge.peer_watch import PeerWatch
from bridge.robot_gap import RobotGap
from bridge.robot_journal import RobotJournal
from bridge.robot_telemetry import LinkCounters, RobotTelemetry
from bridge.saturation import SaturationWatch
from bridge.stamp_clock import StampClock
from bridge.state_publisher import StatePublisher
from bridge.torque_gate import TorqueGate
from bridge.way_out import way_out
from bridge.wire import MAX_CONTROL_BYTES, MAX_PAYLOAD_BYTES, Wire
from bridge.zenoh_session import POLL_S, reduce_timer_slack
from controller.safe_stop import PARK_POSE_RAD, ControlledStop

COMMAND_TIMEOUT_S = 0.05
RING_TORQUE, RING_CONTROL = 8, 64  # ring capacities [messages]: per period, at most these


class RobotNode:
    """Serve `robot` (with `read_state`, `send_torque`, `step`, `applied_torque_Nm`) on `wire`.
    `nominal`: the model the controlled stop holds with and whose effort limits commands are
    checked against (a DuctRobot of the URDF, not the plant's: it knows no payload). `paced`:
    the robot's `read_state` waits for its next state (a robot reached over its own link), so
    the node keeps no clock of its own (the loop's time: `bridge.stamp_clock`). `on_release`,
    `park_pose_rad`, `inside`: the guard's (`bridge.link_guard`); `journal`: a `RobotJournal`
    (None: in memory only). The period, pipelined when paced: the module docstring.

    Its parts, one job each: the states going out (`bridge.state_publisher`), the commands
    coming in (`bridge.command_intake`), the control key and E-STOP
    (`bridge.operator_controls`), the peers' tokens (`bridge.peer_watch`), the delay
    (`bridge.delay_estimate`), this period's torque (`bridge.torque_gate`), the robot's own
    link pausing (`bridge.robot_gap`), the figures (`bridge.robot_telemetry`), the way out
    (`bridge.way_out`); this class runs the period and holds the guard."""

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
        self.answer_wait_s = answer_wait * self.dt_s
        # A simulated robot stands still (brakes on) until its first valid command, so a
        # controller that connects later starts from the scenario's initial state.
        self.engaged = not hold_until_commanded
        # Lockstep (a simulated robot only): wait for the answer to each state — up to the
        # command time-out, then zero torque as always — before stepping one period. The loop
        # then sees no transport delay, as in-process; the sim runs at the controller's pace.
        self.lockstep = lockstep
        limits_Nm = np.asarray(nominal.limits.effort_Nm, dtype=float)
        self.saturation = SaturationWatch(limits_Nm, self.dt_s, self.names)
        self.counters = LinkCounters()
        self.lock = threading.Lock()  # the counters, for readers on other threads
        self._started_ns = time.monotonic_ns()
        self.states = StatePublisher(robot, session, wire, nominal=nominal, names=self.names,
                                     publish_odometry=publish_odometry,
                                     counters=self.counters)  # fmt: skip
        self.commands = CommandIntake(self.states, self.counters, self.lock, limits_Nm=limits_Nm,
                                      command_timeout_ns=int(command_timeout_s * 1e9))  # fmt: skip
        # Every key through a ring channel (Zenoh fills it without Python's GIL; the loop polls
        # it): a period's work is bounded whatever the traffic.
        self.inbound = {
            "torque": Inbound(session, wire.commands(subscribe=True), capacity=RING_TORQUE,
                              max_bytes=MAX_PAYLOAD_BYTES, expected_per_s=2.5 * rate_hz),
            "control": Inbound(session, wire.control(), capacity=RING_CONTROL,
                               max_bytes=MAX_CONTROL_BYTES, expected_per_s=100.0),
        }  # fmt: skip
        self.controls = OperatorControls(self, self.inbound["control"])
        # The loop on the robot (`app.robot.onboard.OnboardLoop`, set by the caller): polled every
        # period; while a console drives it, its torque is this node's command.
        self.onboard = None
        self.peers = PeerWatch(session, wire)
        self.clock = StampClock(self.dt_s, paced=paced, counters=self.counters,
                                journal=self.journal)  # fmt: skip
        # the delay (paced) measured from the reported effort and the last velocity residual:
        # the hold's prediction and the onboard loop's (`app.robot.onboard.OnboardPlant`)
        self.delay = DelayEstimate(nominal, self.dt_s, paced=paced)
        self.gate = TorqueGate(self)
        self.telemetry = RobotTelemetry(self, session, wire)
        self.gap = RobotGap(self)  # the robot's states paused (paced)
        self.pipelined_tau = None
        self.exiting = ""  # the way out's reason, once it began
        if paced and hasattr(robot, "on_wait"):  # waiting for a state: the control key still
            robot.on_wait = self._while_waiting
        self.journal.write("start", paced=paced, rate_hz=rate_hz, on_release=on_release,
                           hold_timeout_s=hold_timeout_s)  # fmt: skip

    def now_s(self) -> float:
        """This node's clock [s since it started] (the guard's)."""
        return (time.monotonic_ns() - self._started_ns) * 1e-9

    def figures(self) -> dict:
        """What `<ns>/ductbot/link` carries (`bridge.robot_telemetry`)."""
        return self.telemetry.figures()

    def link_figures(self) -> dict:
        """The figures in a console's `ZenohRobot.link_figures` shape (onboard snapshot)."""
        return self.telemetry.link_figures()

    @property
    def robot_gap(self) -> bool:
        """The robot's states have paused (paced) and not come back yet."""
        return self.gap.active

    # ------------------------------------------------------------------------ intake
    def _poll_commands(self) -> None:
        """Take every control message and command that has arrived (control first: an e-stop
        is applied here, the moment it is read)."""
        self.controls.poll()
        for raw in self.inbound["torque"].take():
            self.commands.take(raw)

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

    def estop(self, why: str) -> None:
        """Category 0 (`bridge.operator_controls`): zero torque now, latched in the guard."""
        self.controls.estop(why)

    def reset_estop(self, who: str) -> bool:
        """The deliberate reset (a console in control pressing Reset, `--reset-estop`)."""
        return self.controls.reset_estop(who)

    def fresh_stamp(self, stamp_ns: int) -> bool:
        """Whether `stamp_ns` is a state this node published less than a second ago (what every
        re-arm route must answer)."""
        return self.states.fresh(stamp_ns)

    # ---------------------------------------------------------------------------- loop
    def run(self, stop: threading.Event, duration_s: float | None = None) -> str:
        """Serve until `stop` is set or `duration_s` has passed, then the way out
        (`bridge.way_out`); an exception takes the same way. Returns why it ended."""
        reduce_timer_slack()  # this thread polls the command channel
        self._clock = FixedRateClock(self.dt_s)
        started = time.monotonic()
        why = "stopped"
        try:
            while not stop.is_set():
                if duration_s is not None and time.monotonic() - started >= duration_s:
                    why = f"--duration {duration_s:g} s"
                    break
                self.step_period()
        except BaseException as error:  # KeyboardInterrupt, a bug: the same way out
            why = f"{type(error).__name__}: {error}"[:200]
            self.journal.write("error", what=why)
            print(f"ductbot robot: {why}", file=sys.stderr, flush=True)
        if stop.is_set():
            why = getattr(stop, "reason", None) or why
        self.shutdown(why)
        return why

    def shutdown(self, why: str) -> None:
        """The one way out (`bridge.way_out`): the controlled stop, parking, zero torque."""
        way_out(self, why)

    def step_period(self) -> None:
        """One period (module docstring)."""
        self.controls.poll()  # whatever follows: an E-STOP lands this period
        self.controls.repeat_estop(robot_gap=self.robot_gap)
        try:
            stamp, state = self.states.publish(
                onboard=self.onboard is not None and self.onboard.active
            )
        except LinkLostError as error:  # a paced robot's own link: nothing to command with
            self.gap.lost(error)
            self.telemetry.after_period()
            time.sleep(POLL_S)
            return
        if self.gap.active:
            self.gap.back()
        taken = time.perf_counter()
        self.clock.tick()
        self.delay.measure(state, getattr(self.robot, "reported_effort_Nm", None))
        loop_state = self.clock.loop_state(state)
        onboard = self.onboard
        if onboard is not None and not self.exiting:
            onboard.poll(loop_state)
        if onboard is not None and onboard.active and self.paced:
            self._poll_commands()  # pipelined (docstring): last period's torque goes first
            self._send(self.gate.torque(state, self.pipelined_tau))
            self.pipelined_tau = onboard.period(loop_state, self.now_s())
            self.counters.work_s.append(time.perf_counter() - taken)
            self.telemetry.after_period()
            return
        if onboard is not None and onboard.active:  # the loop is here: no answer to wait for
            self._poll_commands()
            tau = self.gate.torque(state, onboard.period(loop_state, self.now_s()))
        else:
            self._wait_for_answer(stamp)
            tau = self.gate.torque(state, self.commands.torque_now(time.monotonic_ns()))
        self._send(tau)
        if self.engaged:
            self.robot.step(self.dt_s)
        self.counters.work_s.append(time.perf_counter() - taken)
        self.telemetry.after_period()
        if not (self.lockstep or self.paced):
            missed = self._clock.missed
            self._clock.wait(idle=self._idle)  # keep taking commands: each timed on arrival
            if self._clock.missed > missed:
                self.counters.overruns += self._clock.missed - missed
                self.journal.write("overrun", count=self._clock.missed - missed)

    def _wait_for_answer(self, stamp: int) -> None:
        """Briefly, for the command answering the state stamped `stamp`: `answer_wait` of the
        period (lockstep: up to the command time-out)."""
        commands = self.commands
        wait_ns = commands.command_timeout_ns if self.lockstep else int(self.answer_wait_s * 1e9)
        wait_until = time.monotonic_ns() + wait_ns
        while True:
            self._poll_commands()
            if commands.answers(stamp) or time.monotonic_ns() >= wait_until:
                return
            time.sleep(POLL_S)

    def _while_waiting(self) -> None:
        """While a paced robot's read_state waits for its next state: the control key is read,
        E-STOP's zero sent (a robot frozen meanwhile reads it first when it resumes)."""
        self.controls.poll()
        self.controls.repeat_estop(robot_gap=self.robot_gap)

    def _send(self, tau) -> None:
        self.delay.sent(tau)
        try:
            self.robot.send_torque(tau)
        except TorqueCommandError as error:  # checked already; never keep a bad one
            self.counters.refused += 1
            self.counters.last_error = str(error)[:200]
            self.controls.send_zero()

    def close(self) -> None:
        if self.onboard is not None:
            self.onboard.close()
        self.peers.undeclare()
        for key in self.inbound.values():
            key.undeclare()
        self.journal.close()
