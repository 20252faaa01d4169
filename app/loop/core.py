"""One period of the console's control loop and its bookkeeping, with no threads (`app.loop.runner`
drives it in a thread or a process; the robot agent will drive it on the robot).

`LoopCore`: the `ControlLoop` against the simulated plant or a robot over the wire, the commands
the console sends (start, pause, e-stop, reset, gains, controller, disturbance, payload, weights,
paths, teleop, recording) and a `Snapshot` of the latest tick; the engine it runs on and the
swap to the compiled one (`EngineSwap`); its MCAP recording (`LoopRecording`). The reference it
follows and the switches between them are `app.loop.reference`'s; Stop and the Start after it
`app.loop.loop_stop`'s; the history for the plots and the brush error `app.loop.history`'s.
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass

import numpy as np

from app.formats.scenario import Scenario
from app.loop.assembly import (
    background_compile,
    build_controller,
    build_plant,
    warm_up_compiled,
)
from app.loop.compiled_code import LOOP, BackgroundCompile, is_cached
from app.loop.history import BrushErrorStats, LoopHistory
from app.loop.loop_stop import LoopStop
from app.loop.period import ControlLoop, advance_desired_pose, tick_signals
from app.loop.recording import McapRecorder
from app.loop.reference import ReferenceSwitch
from bridge.delay_prediction import predicting
from bridge.disturbance import NoDisturbance, PaperDisturbance
from bridge.interface import LinkLostError, PlantDivergedError, RobotState
from bridge.zenoh_client import LinkSpec
from controller.gains import Gains
from controller.planning import ArmGeometry
from controller.reference import (
    BlendedReference,
    OffsetReference,
    Reference,
    ReferenceSample,
    wheel_turns_offset,
)
from robot_description import Q1_JOINT_NAMES, DuctRobot

CONTROLLERS = ("arc", "baseline")
REMOTE_BLEND_S = 2.0  # a remote robot's Reset blends from where it is into the reference
ENGINES = ("auto", "compiled", "python", "background")


@dataclass(frozen=True)
class Snapshot:
    """The latest tick, for the scene and the status panel."""

    sim_t_s: float
    state: RobotState
    q_desired: np.ndarray  # (6,) the pose the reference drives to
    tau_cmd_Nm: np.ndarray  # the torque the plant holds now
    e: np.ndarray
    weight_norm: float
    saturated: np.ndarray
    running: bool
    estopped: bool
    stopped: bool  # a controlled stop holds the robot (Stop; a remote robot's Pause)
    controller: str
    disturbance_on: bool
    payload_kg: float
    gains: Gains
    recording: bool
    error: str
    estop_latency_s: float  # last e-stop: from the command being sent to zero torque held
    reference_kind: str = "paper"  # paper | path | teleop
    path_progress: float = 0.0  # path: share of its duration done, [0, 1]
    brush_error_m: float = 0.0  # ‖p_desired − p_actual‖ of the brush tip now
    brush_rms_error_m: float = 0.0  # since the reference last changed (after its first second)
    brush_max_error_m: float = 0.0
    ref_dq1d: np.ndarray = None  # (5,) the reference's rates now (teleop: zero = stopped)
    link: dict | None = None  # remote robot: link state, round trip, drops (None in-process)
    engine: str = "compiled"  # what runs the law (and the simulated plant): compiled | python
    engine_status: str = ""  # the background compile, while it runs (or why it failed)
    engine_swap: dict | None = None  # the swap to the compiled engine (`LoopCore` docstring)
    reference_held: str = ""  # joints whose reference was held back before a limit, and since

    @classmethod
    def of(cls, core: LoopCore) -> Snapshot:
        last = core.last
        return cls(
            sim_t_s=core.sim_t_s,
            state=core.plant.true_state(),
            q_desired=core.q_desired.copy(),
            tau_cmd_Nm=core.plant.applied_torque_Nm,
            e=last.output.e if last else np.zeros(5),
            weight_norm=last.output.weight_norm if last else 0.0,
            saturated=last.output.saturated if last else np.zeros(5, bool),
            running=core.running,
            estopped=core.estopped,
            stopped=core.loop_stop.at_s is not None,
            controller=core.controller,
            disturbance_on=core.disturbance_on,
            payload_kg=core.payload_kg,
            gains=core.gains,
            recording=core.recording.recorder is not None,
            error=core.error,
            estop_latency_s=core.estop_latency_s,
            reference_kind=core.reference.kind,
            path_progress=core.reference.progress(core.sim_t_s),
            brush_error_m=core.history.latest_brush_error_m(),
            brush_rms_error_m=core.brush.rms_m,
            brush_max_error_m=core.brush.max_m,
            ref_dq1d=(last.ref.dq1d.copy() if last else np.zeros(5)),
            link=core.remote.link_figures() if core.remote is not None else None,
            engine=core.engine,
            engine_status=core.engine_status(),
            engine_swap=dict(core.engines.swap) if core.engines.swap else None,
            reference_held=core.reference_held_text(),
        )


class LoopCore:
    """One control period at a time, and the commands between periods. Not thread-safe.

    With a `link` (or a `robot` the caller drives: the onboard loop, `app.robot.onboard`), the
    robot is remote: its states pace the loop (no fixed-rate clock here),
    Reset restarts the controller and the reference but not the robot, payload and d(t) are
    the robot's business, and a lost link stops the loop until Re-arm.

    engine: "auto" (default), "compiled", "python" or "background" (`EngineSwap`)."""

    def __init__(
        self,
        scenario: Scenario,
        *,
        history_s: float = 10.0,
        link: LinkSpec | None = None,
        robot=None,
        engine: str = "auto",
    ):
        self.scenario = scenario
        self.link = link
        # a robot of the caller's (`app.robot.onboard.OnboardPlant`), or the link's
        self.remote = robot
        self.dt_s = 1.0 / scenario.rate_hz
        self.engines = EngineSwap(scenario, engine)  # before the first period and any link
        self._nominal = DuctRobot.load()
        self.controllers = {
            name: build_controller(
                scenario.with_overrides(controller=name), self._nominal, engine=self.engine
            )
            for name in CONTROLLERS
        }
        self.base_controllers = dict(self.controllers)
        self._arm = ArmGeometry.from_robot(self._nominal)
        self.gains = scenario.gains
        self.controller = scenario.controller
        self.disturbance_on = scenario.disturbance_kind != "none"
        self.payload_kg = scenario.payload_kg
        self.history = LoopHistory(scenario.rate_hz, history_s)
        self.reference = ReferenceSwitch(self._nominal, self._arm)
        self.recording = LoopRecording(self._nominal)
        self.ticks = 0
        self.estop_latency_s = float("nan")
        self.brush = BrushErrorStats()
        self._reset_plant()

    @property
    def engine(self) -> str:
        """ "compiled" or "python": what runs the law and the simulated plant now."""
        return self.engines.engine

    def _reset_plant(self) -> None:
        s = self.scenario
        if self.remote is not None and self.link is None:  # the caller's robot
            self.plant = self.remote
        elif self.link is None:
            plant = build_plant(
                s,
                payload_kg=self.payload_kg,
                disturbance=self._disturbance_model(),
                engine="compiled" if self.engine == "compiled" else "pinocchio",
            )
            self.plant = predicting(plant, s, self._nominal)  # with a delay, as the agent
        else:
            if self.remote is None:
                self._session, self.remote = self.link.open(self._nominal)
            self.plant = self.remote
        self.controllers = dict(self.base_controllers)
        reference = s.reference
        if self.remote is not None:  # the robot is where it is: blend from there, t from 0
            self.remote.restart_clock()
            reference = _from_where_it_stands(reference, self.remote.true_state())
        self.loop = ControlLoop(
            self.plant, self.controllers[self.controller], self.gains, reference
        )
        self.running = False
        self.estopped = False
        self.loop_stop = LoopStop()  # Stop, and the Start after it
        self.error = ""
        self.sim_t_s = 0.0
        self.last = None
        self.q_desired = self.plant.true_state().q.copy()
        self.history.clear()
        self.reference_changed("paper")

    def reference_changed(self, kind: str) -> None:
        self.loop_stop.reference_changed(self)
        self.reference.changed(kind, self.sim_t_s)
        self.brush.reset(self.sim_t_s)

    def _disturbance_model(self):
        if not self.disturbance_on:
            return NoDisturbance()
        s = self.scenario
        return s.disturbance if s.disturbance_kind != "none" else PaperDisturbance()

    # ---------------------------------------------------------------------------- commands
    def command(self, name: str, *args, sent_at: float | None = None) -> None:
        """Apply one command (the console's buttons and sliders). Gains arrive checked.

        sent_at: time.perf_counter() when the command was sent (same clock across processes on
        Linux), to measure the e-stop's latency.
        """
        if name == "start":
            if not self.estopped:
                if self.loop_stop.at_s is not None:
                    self.loop_stop.resume(self)
                self.running = True
        elif name == "pause":
            if self.remote is not None:  # the robot runs on: a controlled stop
                self.loop_stop.stop(self)
            else:  # the simulation is frozen
                self.running = False
                self.plant.send_torque(np.zeros(5))
        elif name == "stop":
            if not self.estopped:
                self.loop_stop.stop(self)
        elif name == "halt":  # the loop on the robot hands the robot to its guard
            self.running = False
        elif name == "estop":
            if self.remote is not None:
                self.remote.send_control("estop")
            self.estopped, self.running = True, False
            self.loop_stop.clear()
            self.plant.send_torque(np.zeros(5))
            if sent_at is not None:
                self.estop_latency_s = time.perf_counter() - sent_at
        elif name == "reset":
            if self.estopped and self.remote is not None:  # Reset clears the robot side's too
                getattr(self.remote, "reset_estop", self.remote.rearm)()
            self._reset_plant()
        elif name == "gains":
            self.gains = args[0]
            self.loop.set_gains(self.gains)
        elif name == "controller":  # the reference in force goes on (after a remote Reset:
            # blended in from where the robot stood — the scenario's own, from its start, asked
            # a robot that stood elsewhere for its torque limits at once)
            self.controller = args[0]
            self.loop = ControlLoop(
                self.plant, self.controllers[self.controller], self.gains, self.loop.reference
            )
        elif name in ("disturbance", "payload") and self.remote is not None:
            self.error = f"{name}: set on the robot's side (`ductbot robot --scenario …`)"
        elif name == "disturbance":
            self.disturbance_on = bool(args[0])
            self.plant.disturbance = self._disturbance_model()
        elif name == "payload":
            self.plant.set_payload(args[0])
            self.payload_kg = float(args[0])
        elif name == "rearm":
            if self.remote is not None:
                self.remote.rearm()
                self.error = ""
        elif name == "reset_weights":
            self.loop.reset_weights()
        elif name == "path":
            self.reference.to_path(self, *args)
        elif name == "teleop":
            self.reference.to_teleop(self)
        elif name == "jog":
            self.reference.jog(self, *args)
        elif name == "jog_stop":
            self.reference.jog_stop(self)
        elif name in LoopRecording.COMMANDS:
            self.recording.command(name, args, self.sim_t_s)
        else:
            raise ValueError(f"unknown loop command {name!r}")

    # -------------------------------------------------------------------------------- tick
    def engine_status(self) -> str:
        return self.engines.status()

    def reference_held_text(self) -> str:
        """'' or which joints' reference was last held back before a limit, and for how many
        periods in all (`controller.reference.hold_before_limits`)."""
        periods = self.loop.reference_held_periods
        if not periods:
            return ""
        names = [
            n for n, held in zip(Q1_JOINT_NAMES, self.loop.reference_held, strict=True) if held
        ]
        return f"{', '.join(names)} ({periods} periods)"

    def tick(self) -> None:
        """One control period, if running. Swaps to the compiled engine first when the
        background compile has it ready."""
        if self.engines.due():
            self.engines.swap_to_compiled(self)
        with self.engines.loop_busy(self.running):  # a load in the background waits meanwhile
            self._tick()

    def _tick(self) -> None:
        if not self.running:
            if self.remote is not None:
                self.remote.idle()
            return
        plant = self.plant
        remote = self.remote is not None
        try:
            check = self.engines.pending_check
            if check:
                state_before, tau_before = self.loop.state, plant.applied_torque_Nm
            tick = self.loop.tick(None if remote else self.sim_t_s)
            if check:
                self.engines.check(self.loop, state_before, tau_before, tick, self.sim_t_s)
            self.last = tick
            self._advance_desired_pose(tick.ref)
            self.recording.write(tick)
            plant.step(self.dt_s)
        except LinkLostError as error:  # commanding has stopped; the robot zeroes its torque
            self.running = False
            self.error = f"link lost: {error} — press Re-arm when the robot is back"
            return
        except Exception as error:  # diverged plant or a bug: never leave torque applied
            kind = "diverged" if isinstance(error, PlantDivergedError) else "loop stopped"
            self.error = f"{kind}: {type(error).__name__}: {error}"
            self.command("estop")
            return
        self.sim_t_s = tick.t_s + self.dt_s if remote else self.sim_t_s + self.dt_s
        self.ticks += 1
        if self.history.due(self.ticks):
            xy = plant.true_state().base_pose[:2]
            brush_error_m = self._brush_error()
            self.history.append(self.sim_t_s, tick.output, xy, self.q_desired[:2], brush_error_m)

    def _advance_desired_pose(self, ref) -> None:
        nominal = self._nominal
        advance_desired_pose(
            self.q_desired, ref, self.dt_s, nominal.wheel_radius_m, nominal.wheel_separation_m
        )

    def _brush_error(self) -> float:
        arm = self._arm
        actual = arm.world_positions(self.plant.true_state().q[:3], self.plant.true_state().q[3:])
        desired = arm.world_positions(self.q_desired[:3], self.q_desired[3:])
        error = float(np.linalg.norm(actual - desired))
        self.brush.add(self.sim_t_s, error)
        return error

    def close(self) -> None:
        self.command("record", None)
        self.engines.close()

    # ------------------------------------------------------------------------------- reads
    def snapshot(self) -> Snapshot:
        return Snapshot.of(self)


def _from_where_it_stands(reference: Reference, state: RobotState) -> Reference:
    """A remote robot's reference after a Reset: from where the robot stands, blended into
    `reference` over REMOTE_BLEND_S (t from 0 on its restarted clock); the wheels start it from
    their own angles."""
    here = ReferenceSample(state.q1.copy(), np.zeros(5), np.zeros(5))
    offset = wheel_turns_offset(state.q1, reference.sample(0.0).q1d)
    if np.any(offset):
        reference = OffsetReference(reference, offset)
    return BlendedReference(reference, 0.0, here, blend_s=REMOTE_BLEND_S)


class LoopRecording:
    """The loop's MCAP log while the console records (`app.loop.recording.McapRecorder`, None
    meanwhile): every running period's signals (`tick_signals`), the audit lines and the camera
    frames, at the loop's time."""

    COMMANDS = ("record", "record_event", "record_image")

    def __init__(self, nominal: DuctRobot):
        self._nominal = nominal
        self.recorder: McapRecorder | None = None

    def command(self, name: str, args: tuple, sim_t_s: float) -> None:
        """record (a path, or None: stop), record_event (an audit line, JSON text, for the log),
        record_image ((camera, frame_id, format, bytes): a frame for the log)."""
        if name == "record":
            old, self.recorder = self.recorder, (McapRecorder(args[0]) if args[0] else None)
            if old is not None:
                old.close()
        elif self.recorder is None:
            return
        elif name == "record_event":
            self.recorder.write_event(sim_t_s, args[0])
        elif name == "record_image":
            camera, frame_id, image_format, data = args
            self.recorder.write_image(camera, sim_t_s, data, frame_id, image_format)

    def write(self, tick) -> None:
        """One period's signals, while recording."""
        if self.recorder is None:
            return
        record = tick_signals(tick, self._nominal)
        record["saturated"] = record["saturated"].tolist()
        self.recorder.write(record)


class EngineSwap:
    """What runs a `LoopCore`'s law and plant — "compiled" or "python" — and the swap from the
    one to the other when a background compile has the compiled code ready. `swap` records it:
    when (wall s since the start, sim s), the load and the swap's own times, and — at the first
    running period after it — the τ change it made.

    engine: "compiled" — the compiled law and plant, loaded (or compiled) before the first
    period; "python" — `controller.law` and the Pinocchio plant throughout; "background" — start
    on Python at once while `app.loop.compiled_code.BackgroundCompile` compiles and loads the
    compiled code, then swap at a period boundary (the start of a tick); "auto" (default) —
    "compiled" if it is in this machine's cache, else "background" (a first start does not wait ≈
    80 s). The swap carries the controller state (Ŵ, ∫x2) and the plant's state over; at the first
    running period after it, the Python law is evaluated beside the compiled one on the same
    measurement and reference, and `engine_swap` keeps the largest difference in τ (the step the
    swap itself puts into the torque; the two are held to 1e-10 by the tests) with the torque
    step of that period."""

    def __init__(self, scenario: Scenario, engine: str):
        if engine not in ENGINES:
            raise ValueError(f"engine must be one of {list(ENGINES)}, got {engine!r}")
        if engine == "auto":
            engine = "compiled" if is_cached(LOOP) else "background"
        self.background: BackgroundCompile | None = None
        if engine == "compiled":
            warm_up_compiled(scenario)
        elif engine == "background":
            self.background = background_compile(scenario)
        self.engine = "compiled" if engine == "compiled" else "python"
        self.swap: dict | None = None
        self.pending_check = False
        self._started_s = time.monotonic()

    def due(self) -> bool:
        """The compiled code is loaded in this process and the loop still runs on Python."""
        return self.background is not None and self.background.ready.is_set()

    def loop_busy(self, running: bool):
        """Around a running period while the background load goes on: it waits meanwhile."""
        if self.background is None or not running:
            return contextlib.nullcontext()
        return self.background.loop_busy()

    def swap_to_compiled(self, core: LoopCore) -> None:
        """Every controller of `core` (and its simulated plant) onto the compiled engine,
        between two periods; the loop's state goes on as it was."""
        started = time.perf_counter()
        swapped = {}

        def compiled(controller):
            return swapped.setdefault(id(controller), controller.with_engine("compiled"))

        core.base_controllers = {k: compiled(c) for k, c in core.base_controllers.items()}
        core.controllers = {k: compiled(c) for k, c in core.controllers.items()}
        core.loop.controller = compiled(core.loop.controller)
        if core.remote is None:
            core.plant.use_engine("compiled")
        self.swapped(core.sim_t_s, 1e3 * (time.perf_counter() - started))

    def swapped(self, sim_t_s: float, swap_ms: float) -> None:
        background, self.background = self.background, None
        self.engine = "compiled"
        self.swap = {
            "wall_s": time.monotonic() - self._started_s,
            "sim_t_s": sim_t_s,
            "load_s": background.load_s,
            "swap_ms": swap_ms,
            "tau_engine_diff_Nm": None,  # at the first running period after the swap
            "tau_step_Nm": None,
        }
        self.pending_check = True

    def check(self, loop, state_before, tau_before, tick, sim_t_s: float) -> None:
        """The first running period after the swap: the Python law on the same measurement,
        reference and state, against the compiled command."""
        twin = loop.controller.with_engine("python")
        _, python_out = twin.step(state_before, loop.gains, tick.measured, tick.ref)
        tau = tick.output.tau_cmd_Nm
        self.swap["tau_engine_diff_Nm"] = float(np.max(np.abs(python_out.tau_cmd_Nm - tau)))
        if self.swap["sim_t_s"] == sim_t_s:  # swapped while running: τ's own step
            self.swap["tau_step_Nm"] = float(np.max(np.abs(tau - tau_before)))
        self.swap["check_sim_t_s"] = sim_t_s
        self.pending_check = False

    def status(self) -> str:
        """The background compile's state while it runs (or why it failed), else ""."""
        return self.background.status() if self.background is not None else ""

    def close(self) -> None:
        if self.background is not None:
            self.background.close()
