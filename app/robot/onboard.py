"""The loop on the robot (control placement "onboard"): the console's `LoopCore` runs inside the
robot side — the agent (`ductbot robot --hardware ros2`) or `ductbot robot --sim` — at the control
rate against the local robot, and the console sends only what an operator changes.

Robot side: `OnboardLoop`, polled by `bridge.zenoh_robot.RobotNode` every period. Its LoopCore
drives an `OnboardPlant`: the state the node read this period in, a torque out that still goes
through the node's guard (`bridge.link_guard`), so sequence numbers, the controlled stop and the
e-stop hold in both placements. Console side: `app.loop.onboard_runner.OnboardRunner`, the runner
API of `app.loop.runner` over the wire, so the console is the same in every placement. What goes
over the wire, who drives, and the refusals: `app.loop.onboard_protocol`.

The console is lost when no command (a heartbeat every 20 ms) has come for 250 ms, or its
liveliness token went away. The margin is twelve heartbeats — MoveIt Servo stops after 0.1 s of
commands at ≥ 100 Hz (ten), Franka after 20 missed 1 ms packets — because a loaded console
machine or a jittery link delays a heartbeat by tens of ms (a 100 ms rule with 50 ms heartbeats
declared live consoles lost on this 2-core machine), while 250 ms is still within the 200–300 ms
an operator notices. Nothing moves meanwhile that the operator asked for: the loop runs on the
robot. Lost: the loop stops at once and hands the robot to the guard's controlled stop
(`bridge.link_guard`: a PD hold with the nominal gravity, stable with the torque five periods
late — the law itself, near its sampled-data stability edge behind the agent, was not: its
own stop let the brush move 494 mm after a console was killed; tried again on 2026-12-21 with
the guard watching it — saturation or a 0.05 rad stray handing over to the PD hold — the law's
stop moved the brush 94–101 mm against the PD hold's 35–45 mm in the same row: its reference
decelerates to rest q̇1d·STOP_BLEND_S/2 further on, and the agent's softer gains sway as much),
refuses the console's commands until the operator re-arms (then Start resumes, blended in from
where the robot is). Of the brush's motion after a console's `kill -9` (`ductbot bench`'s
faults), most comes before the loss is known: the console's liveliness token is seen gone
80–170 ms after the kill, and meanwhile the loop drives on along the path (the brush at up to
0.4 m/s); the rest is the paper's d(t) (4 sin 4t N·m on arm_joint3) swaying the held arm
±0.045 rad.
"""

from __future__ import annotations

import collections
import dataclasses

import numpy as np

from app.formats.scenario import NetworkConfig, Scenario
from app.loop.assembly import GainsChecker
from app.loop.compiled_code import LOOP, is_cached
from app.loop.core import LoopCore
from app.loop.onboard_protocol import (
    ALWAYS,
    COMMAND_RING,
    MAX_COMMAND_BYTES,
    NO_ARGS,
    RECORD_OPS,
    SENDERS_KEPT,
    CommandError,
    decode_command,
    loop_keys,
)
from app.robot.console_driver import DrivingConsole
from app.robot.onboard_status import OnboardStatus
from app.robot.span_recordings import SpanRecordings
from bridge.inbound import Inbound, SequenceSpaces
from bridge.interface import RobotState
from bridge.robot_recording import Recordings
from controller.exceptions import ControllerError
from controller.gains import Gains
from controller.rbf import RBFNetwork
from controller.reference import InvalidReference, SampledReference
from controller.stability import UnstableGains, require_stable
from robot_description import DuctRobot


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
        """How many periods later than in-process the loop's torque takes effect. Paced, the
        answer is pipelined (`bridge.zenoh_robot`: the torque computed from state n goes out
        when state n + 1 arrives), so one more than the node measures — which counts in
        torques *sent* (`bridge.delay_estimate.DelayEstimate.measured`: a torque sent when
        state n arrives acts from cycle n + k) — and 2 until measured (one hop, one pipelined
        period). Not paced (`ductbot robot --sim`): the measured delay, 0 for a robot that
        reports no effort."""
        measured = self._node.delay.measured
        if not self._node.paced:
            return measured or 0
        return 2 if measured is None else measured + 1

    def delay_counts(self) -> dict[int, int]:
        """How many of the last answers acted k periods later than in-process, by k (the
        node's counts, shifted by the pipelined period when paced)."""
        shift = 1 if self._node.paced else 0
        return {k + shift: n for k, n in self._node.delay.counts().items()}

    def _relative(self, state: RobotState) -> RobotState:
        return dataclasses.replace(state, t_s=state.t_s - self._t0_s)

    def read_state(self) -> RobotState:
        """The state the node read this period, on the loop's clock."""
        return self._relative(self.state)

    def ahead(self, state: RobotState) -> RobotState | None:
        """The state the torque computed from `state` will meet: carried forward over the
        measured delay (`DelayEstimate.predicted`, `controller.prediction`), at its time; None
        without a delay (`app.loop.period.ControlLoop.tick`)."""
        return self._node.delay.ahead(state, self.delay_periods)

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
    """The robot side of onboard control (module docstring), polled by a `RobotNode`: the
    console's commands taken from the wire (`poll`), checked and applied to its `LoopCore`; who
    drives is `driver`'s (`app.robot.console_driver`), the status back `status`'s
    (`app.robot.onboard_status`)."""

    def __init__(self, scenario: Scenario, node, session, wire, *, engine: str = "auto"):
        self.scenario, self.node = scenario, node
        self.plant = OnboardPlant(node)
        self.core: LoopCore | None = None
        self._engine = engine
        self.checker = GainsChecker(scenario)
        command_key, status_key = loop_keys(wire)
        self.inbound = Inbound(session, command_key, capacity=COMMAND_RING,
                               max_bytes=MAX_COMMAND_BYTES, expected_per_s=200.0)  # fmt: skip
        self.status = OnboardStatus(session, status_key)
        self.status.recording = getattr(node.robot, "recording", None)
        # the console's Record: a span's rosbag2 here, fetched by the console when it ends
        self.spans = None
        if isinstance(self.status.recording, Recordings):
            self.spans = SpanRecordings(self.status.recording, session, wire)
        self.counters = collections.Counter()
        self.last_refused = ""
        self.refused_sender = ""
        self._seqs = SequenceSpaces(SENDERS_KEPT)  # each sender's own
        self.driver = DrivingConsole()
        self._spare: LoopCore | None = None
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
        self.status.check_fresh(command)
        self._flag_a_silent_driver()
        if sender != self.driver.sender:
            self.driver.take_over(command, self.node.journal)
            if sender != self.driver.sender:
                return  # a waiting console's heartbeat: heard, not driving
        self.driver.heard()
        self.counters["commands"] += 1
        if self.driver.lost and op not in ("rearm", "heartbeat"):
            raise CommandError(f"{op}: the console was lost — re-arm first")
        args = command["args"]
        if op == "release":
            self._release()
            return
        if self.core is None:
            self.core = self._take_spare()
        if op == "heartbeat":
            return
        if op in RECORD_OPS:
            if self.spans is None:
                raise CommandError(f"{op}: this robot side keeps no recordings")
            if op == "record_start":
                self.spans.start()
            else:
                self.spans.stop()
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
            self.core.command("gains", _checked_gains(args, self.checker, self.core.controller))
        elif op == "jog":
            self.core.command("jog", args[0], args[1], np.array(args[2:]))
        elif op == "path":
            path, network = _path_and_network(args, self.scenario.network, self.node.nominal)
            self.core.command("path", path, network)

    def _flag_a_silent_driver(self) -> None:
        """The driver's silence is flagged before anything else happens (the loop stopped)."""
        why = self.driver.silent()
        if not why:
            return
        if self.core is not None:
            self._lose(why, self.node.now_s())
        else:
            self.driver.sender = None

    def _rearm(self, sender: str) -> None:
        self.driver.lost = ""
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
        if core is not None and core.running and core.loop_stop.at_s is None:
            raise CommandError("release: the robot moves — Stop or Pause first")
        if self.core is not None:
            self._spare, self.core = self.core, None  # kept: the next console's starts at once
        self.driver.release()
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
        self.status.time_period(core.dt_s)
        core.tick()
        self.status.period_done(core, self._figures)
        if not core.running and not self.node.exiting:
            guard.loop_idle()  # a Reset's idle loop is no lost link (`LinkGuard.loop_idle`)
        return self.plant.torque_Nm

    def _lose(self, why: str, now_s: float) -> None:
        """The console is gone: the loop stops the robot where it is and holds it (its own
        controlled stop, `app.loop.loop_stop.LoopStop.stop`); after the guard's hold
        time-out the guard takes over (its hold, then zero torque once at rest:
        `bridge.link_guard`)."""
        self.driver.lost, self.driver.lost_at_s = why, now_s
        self.counters["console_lost"] += 1
        self.node.guard.lose(f"console lost: {why}", now_s)
        self.halt(f"console lost: {why}")
        self.core.error = f"console lost: {why} — the robot holds where it stopped; Re-arm"
        self.node.journal.write("console_lost", sender=self.driver.sender, why=why)

    def console_gone(self, why: str, token: str) -> None:
        """A liveliness token went away (`RobotNode`): the driving console's
        ("controller-<sender>") is lost; an earlier console's, or a console page's, is not."""
        if self.driver.token_gone(token):
            self._flag_a_silent_driver()

    def _figures(self) -> dict:
        """The robot side's own figures for the status: commands taken, refused (the last
        refusal and whose), consoles lost, the measured delay, who drives."""
        return {
            **self.counters,
            "delay_periods": self.plant.delay_periods,
            "delays_last_200": {str(k): n for k, n in self.plant.delay_counts().items()},
            "last_refused": self.last_refused,
            "refused_sender": self.refused_sender,
            "console_lost": self.driver.lost,
            "driver": self.driver.sender,
            "recording": self.spans.status() if self.spans is not None else {},
        }

    def close(self) -> None:
        for core in (self.core, self._spare):
            if core is not None:
                core.close()
        if self.spans is not None:
            self.spans.close()
        self.inbound.undeclare()


def _checked_gains(args: dict, checker: GainsChecker, controller: str) -> Gains:
    """The `gains` op's set, validated and checked for stability at the loop's rate."""
    try:
        gains = Gains(**args)
        require_stable(checker.check(gains, controller))
    except (ControllerError, UnstableGains, TypeError) as error:
        raise CommandError(f"gains refused: {error}") from None
    return gains


def _path_and_network(args: dict, settings: NetworkConfig, nominal: DuctRobot):
    """The `path` op's path (`SampledReference`) and the RBF network placed along it from the
    scenario's network settings (None: the paper's sigmoid network, as it is)."""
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
    network = None
    if settings.inputs != "paper-sigmoid":
        network = RBFNetwork.along_reference(
            path,
            path.duration_s,
            n_hidden=settings.n_hidden,
            inputs=settings.inputs,
            width_factor=settings.width_factor,
            wheel_radius_m=nominal.wheel_radius_m,
            wheel_separation_m=nominal.wheel_separation_m,
        )
    return path, network
