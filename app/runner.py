"""The console's control loop, run at a fixed rate in the background — in a thread or a process.

`LoopCore` is one period of work and its bookkeeping, with no threads: the `ControlLoop` against the
simulated plant, the commands the console sends (start, pause, e-stop, reset, gains, controller,
disturbance, payload, weights, recording), a snapshot of the latest tick and a 100 Hz history for
the plots. Two runners drive it with the same API:

- `ThreadRunner`: a thread in the console's process. Commands take a lock; `estop()` zeroes the
  plant's held torque at once from the caller's thread.
- `ProcessRunner`: a child process with its own interpreter (no GIL shared with the GUI and the
  websocket), at real-time priority where the OS allows it. Between periods the loop waits on the
  command pipe instead of sleeping, so a command — an e-stop — is applied as soon as it arrives,
  or right after the tick in progress: within one period. Snapshots, history and timing come
  back up another pipe at 50 Hz.

Timing: the loop sleeps until each deadline (start + k/f), records how late it woke (period
error) and how many whole periods it missed, and never catches up: after a stall it skips the
missed periods. The simulated plant is stepped one period per tick, so sim time falls behind wall
time by the missed periods; both are reported.

Gains are validated (dataclass) and checked for sampled-data stability (`GainsChecker`) in the
caller's process before they are sent: a refused set never reaches the loop.
"""

from __future__ import annotations

import collections
import math
import multiprocessing as mp
import threading
import time
from dataclasses import dataclass

import numpy as np

from app.assembly import (
    GainsChecker,
    background_compile,
    build_controller,
    build_plant,
    warm_up_compiled,
)
from app.compiled_code import LOOP, BackgroundCompile, is_cached
from app.loop import ControlLoop, advance_desired_pose, tick_signals
from app.scenario import Scenario
from bridge.clock import FixedRateClock, Timing
from bridge.disturbance import NoDisturbance, PaperDisturbance
from bridge.interface import LinkLostError, PlantDivergedError, RobotState
from bridge.zenoh_client import LinkSpec
from controller.gains import Gains
from controller.law import AdaptiveRobustController, ControllerState
from controller.planning import ArmGeometry
from controller.rbf import NetworkStack, network_input
from controller.reference import BlendedReference, ReferenceSample
from controller.stability import StabilityReport, require_stable
from controller.teleop import TeleopLimits, TeleopReference
from robot_description import DuctRobot

HISTORY_RATE_HZ = 100.0  # plot samples per second kept in the history
STATUS_PERIOD_S = 0.02  # ProcessRunner: status messages up the pipe at 50 Hz
CONTROLLERS = ("arc", "baseline")
LOOP_RT_PRIORITY = 20  # SCHED_FIFO priority of the loop process, where the OS allows it
REMOTE_BLEND_S = 2.0  # a remote robot's Reset blends from where it is into the reference
PATH_BLEND_S = 1.0  # a new path is blended in over this time (no torque jump)
MAX_NETWORK_PARTS = 3  # networks stacked at most (old paths' centres that are still active)
SPIN_S = 0.3e-3  # ProcessRunner: spin the last 0.3 ms before each deadline (its own core)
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


def teleop_limits(robot: DuctRobot) -> TeleopLimits:
    """Jog limits: half the URDF's wheel speed (0.5 m/s), 1 rad/s on the arm; 10 rad/s² and
    100 rad/s³ everywhere; the URDF's position limits."""
    return TeleopLimits(
        velocity_radps=np.minimum(robot.limits.velocity_radps * 0.5, [10, 10, 1, 1, 1]),
        accel_radps2=np.full(5, 10.0),
        jerk_radps3=np.full(5, 100.0),
        lower_rad=robot.limits.lower_rad,
        upper_rad=robot.limits.upper_rad,
    )


class LoopCore:
    """One control period at a time, and the commands between periods. Not thread-safe.

    With a `link`, the robot is remote: its states pace the loop (no fixed-rate clock here),
    Reset restarts the controller and the reference but not the robot, payload and d(t) are
    the robot's business, and a lost link stops the loop until Re-arm.

    engine: "compiled" — the compiled law and plant, loaded (or compiled) before the first
    period; "python" — `controller.law` and the Pinocchio plant throughout; "background" — start
    on Python at once while `app.compiled_code.BackgroundCompile` compiles and loads the compiled
    code, then swap at a period boundary (the start of a tick); "auto" (default) — "compiled" if
    it is in this machine's cache, else "background" (a first start does not wait ≈ 80 s).
    The swap carries the controller state (Ŵ, ∫x2) and the plant's state over; at the first
    running period after it, the Python law is evaluated beside the compiled one on the same
    measurement and reference, and `engine_swap` keeps the largest difference in τ (the step the
    swap itself puts into the torque; the two are held to 1e-10 by the tests) with the torque
    step of that period."""

    def __init__(
        self,
        scenario: Scenario,
        *,
        history_s: float = 10.0,
        link: LinkSpec | None = None,
        engine: str = "auto",
    ):
        if engine not in ENGINES:
            raise ValueError(f"engine must be one of {list(ENGINES)}, got {engine!r}")
        self.scenario = scenario
        self.link = link
        self._remote = None
        self.dt_s = 1.0 / scenario.rate_hz
        if engine == "auto":
            engine = "compiled" if is_cached(LOOP) else "background"
        self._background: BackgroundCompile | None = None
        self.engine_swap: dict | None = None
        self._swap_pending_check = False
        if engine == "compiled":
            warm_up_compiled(scenario)  # before the first period (and before a link opens)
        elif engine == "background":
            self._background = background_compile(scenario)
        self.engine = "compiled" if engine == "compiled" else "python"
        self._started_s = time.monotonic()
        self._nominal = DuctRobot.load()
        self._controllers = {
            name: build_controller(
                scenario.with_overrides(controller=name), self._nominal, engine=self.engine
            )
            for name in CONTROLLERS
        }
        self._base_controllers = dict(self._controllers)
        self._arm = ArmGeometry.from_robot(self._nominal)
        self.gains = scenario.gains
        self.controller = scenario.controller
        self.disturbance_on = scenario.disturbance_kind != "none"
        self.payload_kg = scenario.payload_kg
        self.history = collections.deque(maxlen=int(history_s * HISTORY_RATE_HZ))
        self._history_every = max(1, round(scenario.rate_hz / HISTORY_RATE_HZ))
        self._recorder = None
        self.ticks = 0
        self.history_count = 0  # rows ever appended to `history`
        self.estop_latency_s = float("nan")
        self._reset_plant()

    def _reset_plant(self) -> None:
        s = self.scenario
        if self.link is None:
            self.plant = build_plant(
                s,
                payload_kg=self.payload_kg,
                disturbance=self._disturbance_model(),
                engine="compiled" if self.engine == "compiled" else "pinocchio",
            )
        else:
            if self._remote is None:
                self._session, self._remote = self.link.open(self._nominal)
            self.plant = self._remote
        self._controllers = dict(self._base_controllers)
        reference = s.reference
        if self._remote is not None:  # the robot is where it is: blend from there, t from 0
            self._remote.restart_clock()
            state = self._remote.true_state()
            here = ReferenceSample(state.q1.copy(), np.zeros(5), np.zeros(5))
            reference = BlendedReference(s.reference, 0.0, here, blend_s=REMOTE_BLEND_S)
        self.loop = ControlLoop(
            self.plant, self._controllers[self.controller], self.gains, reference
        )
        self.running = False
        self.estopped = False
        self.error = ""
        self.sim_t_s = 0.0
        self.last = None
        self.q_desired = self.plant.true_state().q.copy()
        self.history.clear()
        self._reference_changed("paper")

    def _reference_changed(self, kind: str) -> None:
        self.reference_kind = kind
        self._reference_t0 = getattr(self, "sim_t_s", 0.0)
        self._brush_sq_sum, self._brush_count, self._brush_max = 0.0, 0, 0.0

    def _reference_now(self) -> ReferenceSample:
        """Where a new reference starts from. Running: the reference in force (q1d, q̇1d, q̈1d
        continuous, so the torque does not jump). Paused or reset: the robot's measured state
        (the plant is frozen; blending from a reference that was moving would steer the
        platform off the new path, which no later wheel-angle correction undoes)."""
        if self.running:
            return self.loop.reference.sample(self.sim_t_s)
        state = self.plant.read_state()
        return ReferenceSample(state.q1.copy(), state.dq1.copy(), np.zeros(5))

    def _switch_to_path(self, path, network) -> None:
        """Blend from the reference in force into `path` (planned from the robot's state now);
        the network's centres along the path join the old ones with zero weights."""
        now = self.sim_t_s
        old = self._reference_now()
        self._stack_network(network, old)
        self.loop.reference = BlendedReference(path, now, old, blend_s=PATH_BLEND_S)
        self.q_desired[:3] = path.sketch.start_pose
        self._path = path
        self._reference_changed("path")

    def _stack_network(self, network, old) -> None:
        arc = self._controllers["arc"]
        if network is None or arc.network is None or network.inputs != arc.network.inputs:
            return
        parts = NetworkStack.parts_of(arc.network)
        W = self.loop.state.W_hat if self.controller == "arc" else np.zeros((arc.n_hidden, 5))
        u = network_input(
            arc.network.inputs, self.plant.true_state().q, np.zeros(6), old.q1d, old.dq1d
        )
        kept, rows, start = [], [], 0
        for part in parts:
            stop = start + part.n_hidden
            if np.max(part.features(u)) >= 1e-6:  # still active here: keep it and its weights
                kept.append(part)
                rows.append(W[start:stop])
            start = stop
        kept, rows = kept[-(MAX_NETWORK_PARTS - 1) :], rows[-(MAX_NETWORK_PARTS - 1) :]
        stack = NetworkStack((*kept, network))
        controller = AdaptiveRobustController(
            stack,
            self._nominal,
            rate_hz=self.scenario.rate_hz,
            use_network=True,
            use_robust=True,
            discretisation=self.scenario.discretisation,
            engine=self.engine,
        )
        self._controllers["arc"] = controller
        if self.controller == "arc":
            W_new = np.vstack([*rows, np.zeros((network.n_hidden, 5))])
            state = self.loop.state
            self.loop.controller = controller
            self.loop.state = ControllerState(W_new, state.integral_x2)

    def _switch_to_teleop(self) -> None:
        """Teleoperation from the reference in force: same q1d, q̇1d, q̈1d now, so nothing
        jumps; at rest until a jog arrives (and again 200 ms after the last one)."""
        now = self.sim_t_s
        old = self._reference_now()
        nominal = self._nominal
        teleop = TeleopReference(
            old.q1d,
            self._arm,
            nominal.wheel_radius_m,
            nominal.wheel_separation_m,
            teleop_limits(nominal),
        )
        teleop.v, teleop.a = np.array(old.dq1d, dtype=float), np.array(old.ddq1d, dtype=float)
        teleop.sample(now)
        self.loop.reference = teleop
        self._reference_changed("teleop")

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
            self.running = not self.estopped
        elif name == "pause":
            self.running = False
            self.plant.send_torque(np.zeros(5))
        elif name == "estop":
            self.estopped, self.running = True, False
            self.plant.send_torque(np.zeros(5))
            if sent_at is not None:
                self.estop_latency_s = time.perf_counter() - sent_at
        elif name == "reset":
            self._reset_plant()
        elif name == "gains":
            self.gains = args[0]
            self.loop.set_gains(self.gains)
        elif name == "controller":
            self.controller = args[0]
            self.loop = ControlLoop(
                self.plant, self._controllers[self.controller], self.gains, self.scenario.reference
            )
        elif name in ("disturbance", "payload") and self._remote is not None:
            self.error = f"{name}: set on the robot's side (`ductbot robot --scenario …`)"
        elif name == "disturbance":
            self.disturbance_on = bool(args[0])
            self.plant.disturbance = self._disturbance_model()
        elif name == "payload":
            self.plant.set_payload(args[0])
            self.payload_kg = float(args[0])
        elif name == "rearm":
            if self._remote is not None:
                self._remote.rearm()
                self.error = ""
        elif name == "reset_weights":
            self.loop.reset_weights()
        elif name == "path":
            self._switch_to_path(*args)
        elif name == "teleop":
            self._switch_to_teleop()
        elif name == "jog":
            reference = self.loop.reference
            if isinstance(reference, TeleopReference):
                reference.command(self.sim_t_s, *args)
        elif name == "jog_stop":
            reference = self.loop.reference
            if isinstance(reference, TeleopReference):
                reference.stop()
        elif name == "record":
            from app.recording import McapRecorder

            old, self._recorder = self._recorder, (McapRecorder(args[0]) if args[0] else None)
            if old is not None:
                old.close()
        else:
            raise ValueError(f"unknown loop command {name!r}")

    # -------------------------------------------------------------------------------- tick
    def _swap_to_compiled(self) -> None:
        """Every controller (and the simulated plant) onto the compiled engine, between two
        periods; the loop's state goes on as it was."""
        started = time.perf_counter()
        swapped = {}

        def compiled(controller):
            return swapped.setdefault(id(controller), controller.with_engine("compiled"))

        self._base_controllers = {k: compiled(c) for k, c in self._base_controllers.items()}
        self._controllers = {k: compiled(c) for k, c in self._controllers.items()}
        self.loop.controller = compiled(self.loop.controller)
        if self._remote is None:
            self.plant.use_engine("compiled")
        self.engine = "compiled"
        background, self._background = self._background, None
        self.engine_swap = {
            "wall_s": time.monotonic() - self._started_s,
            "sim_t_s": self.sim_t_s,
            "load_s": background.load_s,
            "swap_ms": 1e3 * (time.perf_counter() - started),
            "tau_engine_diff_Nm": None,  # at the first running period after the swap
            "tau_step_Nm": None,
        }
        self._swap_pending_check = True

    def _check_swap(self, state_before, tau_before, tick) -> None:
        """The first running period after the swap: the Python law on the same measurement,
        reference and state, against the compiled command."""
        twin = self.loop.controller.with_engine("python")
        _, python_out = twin.step(state_before, self.loop.gains, tick.measured, tick.ref)
        tau = tick.output.tau_cmd_Nm
        self.engine_swap["tau_engine_diff_Nm"] = float(np.max(np.abs(python_out.tau_cmd_Nm - tau)))
        if self.engine_swap["sim_t_s"] == self.sim_t_s:  # swapped while running: τ's own step
            self.engine_swap["tau_step_Nm"] = float(np.max(np.abs(tau - tau_before)))
        self.engine_swap["check_sim_t_s"] = self.sim_t_s
        self._swap_pending_check = False

    def engine_status(self) -> str:
        background = self._background
        return background.status() if background is not None else ""

    def tick(self) -> None:
        """One control period, if running. Swaps to the compiled engine first when the
        background compile has it ready."""
        background = self._background
        if background is not None:
            if background.ready.is_set():
                self._swap_to_compiled()
            elif self.running:
                with background.loop_busy():  # the load in the background waits meanwhile
                    self._tick()
                return
        self._tick()

    def _tick(self) -> None:
        if not self.running:
            if self._remote is not None:
                self._remote.idle()
            return
        plant = self.plant
        remote = self._remote is not None
        try:
            check = self._swap_pending_check
            if check:
                state_before, tau_before = self.loop.state, plant.applied_torque_Nm
            tick = self.loop.tick(None if remote else self.sim_t_s)
            if check:
                self._check_swap(state_before, tau_before, tick)
            self.last = tick
            self._advance_desired_pose(tick.ref)
            if self._recorder is not None:
                self._record(tick)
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
        if self.ticks % self._history_every == 0:
            out = tick.output
            brush_error = self._brush_error()
            self.history.append(
                (
                    self.sim_t_s,
                    out.e.copy(),
                    out.tau_cmd_Nm.copy(),
                    plant.true_state().base_pose[:2].copy(),
                    self.q_desired[:2].copy(),
                    out.weight_norm,
                    brush_error,
                )
            )
            self.history_count += 1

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
        if self.sim_t_s - self._reference_t0 >= 1.0:
            self._brush_sq_sum += error * error
            self._brush_count += 1
            self._brush_max = max(self._brush_max, error)
        return error

    def _record(self, tick) -> None:
        record = tick_signals(tick, self._nominal)
        record["saturated"] = record["saturated"].tolist()
        self._recorder.write(record)

    def close(self) -> None:
        self.command("record", None)
        if self._background is not None:
            self._background.close()

    # ------------------------------------------------------------------------------- reads
    def snapshot(self) -> Snapshot:
        last = self.last
        return Snapshot(
            sim_t_s=self.sim_t_s,
            state=self.plant.true_state(),
            q_desired=self.q_desired.copy(),
            tau_cmd_Nm=self.plant.applied_torque_Nm,
            e=last.output.e if last else np.zeros(5),
            weight_norm=last.output.weight_norm if last else 0.0,
            saturated=last.output.saturated if last else np.zeros(5, bool),
            running=self.running,
            estopped=self.estopped,
            controller=self.controller,
            disturbance_on=self.disturbance_on,
            payload_kg=self.payload_kg,
            gains=self.gains,
            recording=self._recorder is not None,
            error=self.error,
            estop_latency_s=self.estop_latency_s,
            reference_kind=self.reference_kind,
            path_progress=(
                min(1.0, (self.sim_t_s - self._reference_t0) / self._path.duration_s)
                if self.reference_kind == "path"
                else 0.0
            ),
            brush_error_m=self.history[-1][6] if self.history else 0.0,
            brush_rms_error_m=(
                math.sqrt(self._brush_sq_sum / self._brush_count) if self._brush_count else 0.0
            ),
            brush_max_error_m=self._brush_max,
            ref_dq1d=(last.ref.dq1d.copy() if last else np.zeros(5)),
            link=self._remote.link_figures() if self._remote is not None else None,
            engine=self.engine,
            engine_status=self.engine_status(),
            engine_swap=dict(self.engine_swap) if self.engine_swap else None,
        )


def _history_arrays(rows) -> dict[str, np.ndarray]:
    if not rows:
        return {
            "t": np.zeros(0),
            "e": np.zeros((0, 5)),
            "tau": np.zeros((0, 5)),
            "xy": np.zeros((0, 2)),
            "xy_desired": np.zeros((0, 2)),
            "weight_norm": np.zeros(0),
            "brush_error": np.zeros(0),
        }
    t, e, tau, xy, xyd, wn, brush = zip(*rows, strict=True)
    return {
        "t": np.array(t),
        "e": np.array(e),
        "tau": np.array(tau),
        "xy": np.array(xy),
        "xy_desired": np.array(xyd),
        "weight_norm": np.array(wn),
        "brush_error": np.array(brush),
    }


class _RunnerApi:
    """The commands every runner offers; subclasses implement `_send` and the reads."""

    def __init__(self, scenario: Scenario):
        self.scenario = scenario
        self.rate_hz = scenario.rate_hz
        self.checker = GainsChecker(scenario)

    def start(self) -> None:
        self._send("start")

    def pause(self) -> None:
        self._send("pause")

    def estop(self) -> None:
        """Zero torque, latched until `reset()`."""
        self._send("estop")

    def reset(self) -> None:
        """Initial state, paused, e-stop cleared, weights zeroed."""
        self._send("reset")

    def set_gains(self, gains: Gains) -> StabilityReport:
        """Check, then swap in at the next tick; UnstableGains (old gains kept) if refused."""
        report = require_stable(self.checker.check(gains, self.snapshot().controller))
        self._send("gains", gains)
        return report

    def set_controller(self, name: str) -> None:
        if name not in CONTROLLERS:
            raise ValueError(f"controller must be one of {list(CONTROLLERS)}, got {name!r}")
        require_stable(self.checker.check(self.snapshot().gains, name))
        self._send("controller", name)

    def set_disturbance(self, on: bool) -> None:
        self._send("disturbance", bool(on))

    def set_payload(self, payload_kg: float) -> None:
        if not (np.isfinite(payload_kg) and 0.0 <= payload_kg <= 20.0):
            raise ValueError(f"payload_kg must be in [0, 20] kg, got {payload_kg}")
        self._send("payload", float(payload_kg))

    def reset_weights(self) -> None:
        self._send("reset_weights")

    def run_path(self, path, network=None) -> None:
        """Switch to a planned path (`controller.planning.PlannedPath`, planned from the robot's
        state now), blended in over PATH_BLEND_S; `network` the RBF centres along it."""
        self._send("path", path, network)

    def teleop(self) -> None:
        """Switch to teleoperation (at rest until `jog`)."""
        self._send("teleop")

    def jog(self, forward_mps: float, turn_radps: float, brush_mps) -> None:
        """The latest hold-to-move command; the loop stops 200 ms after the last one."""
        values = [float(forward_mps), float(turn_radps), *(float(b) for b in brush_mps)]
        if len(values) != 5 or not np.all(np.isfinite(values)):
            raise ValueError(f"jog must be finite (forward, turn, brush (3,)), got {values}")
        self._send("jog", values[0], values[1], np.array(values[2:]))

    def jog_stop(self) -> None:
        self._send("jog_stop")

    def rearm(self) -> None:
        """After a lost link: command the remote robot again from its next state."""
        self._send("rearm")

    def set_recording(self, path) -> None:
        """Write the headless MCAP log to `path` from now on; None stops."""
        self._send("record", str(path) if path else None)


class ThreadRunner(_RunnerApi):
    """`LoopCore` in a background thread of this process."""

    def __init__(
        self,
        scenario: Scenario,
        *,
        history_s: float = 10.0,
        link: LinkSpec | None = None,
        engine: str = "auto",
        wait: bool = True,
    ):
        super().__init__(scenario)  # wait: as ProcessRunner's; this one has started on return
        self._core = LoopCore(scenario, history_s=history_s, link=link, engine=engine)
        self._lock = threading.Lock()
        self._clock = FixedRateClock(self._core.dt_s)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="ductbot-loop", daemon=True)
        self._thread.start()

    def wait_started(self, timeout_s: float = 300.0, progress=None) -> None:
        """Started in the constructor: nothing to wait for."""

    def _send(self, name: str, *args) -> None:
        sent_at = time.perf_counter()
        with self._lock:
            self._core.command(name, *args, sent_at=sent_at)

    def _run(self) -> None:
        while not self._stop.is_set():
            with self._lock:
                self._core.tick()
            self._clock.wait()

    def snapshot(self) -> Snapshot:
        with self._lock:
            return self._core.snapshot()

    def history(self) -> dict[str, np.ndarray]:
        with self._lock:
            rows = list(self._core.history)
        return _history_arrays(rows)

    def timing(self) -> Timing:
        with self._lock:
            return self._clock.timing(self._core.ticks, self._core.sim_t_s)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._core.close()


def _raise_priority() -> str:
    """Ask the OS to run this process ahead of the GUI and the browsers: real-time FIFO
    scheduling where allowed (root, or CAP_SYS_NICE), else a lower nice value, else nothing.
    Returns what was granted. Threads started later (Zenoh's) inherit it; so would a process
    started from here, which is why the background compile drops it first thing
    (`app.compiled_code`). (SCHED_RESET_ON_FORK is no way out: Linux applies it to new threads
    too, and Zenoh's then delivered states late — round trip p99 40 ms, the loop unstable.)"""
    import os

    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(LOOP_RT_PRIORITY))
        return f"SCHED_FIFO {LOOP_RT_PRIORITY}"
    except (AttributeError, PermissionError, OSError):
        pass
    try:
        os.nice(-10)
        return "nice -10"
    except (AttributeError, PermissionError, OSError):
        return "normal"


def _process_main(
    scenario: Scenario, history_s: float, commands, status, link=None, engine="auto"
) -> None:
    """The child process: run the loop, poll commands each period, report at 50 Hz."""
    import gc
    import select

    priority = _raise_priority()
    core = LoopCore(scenario, history_s=history_s, link=link, engine=engine)
    # Real-time scheduling wakes the loop on time; without it, spin the last stretch.
    clock = FixedRateClock(core.dt_s, spin_s=0.0 if priority.startswith("SCHED_FIFO") else SPIN_S)
    gc.freeze()  # the loop's objects are long-lived; keep the collector's pauses short
    next_status = 0.0
    sent_history = 0
    closing = False

    command_fd = commands.fileno()

    def handle(timeout_s: float) -> None:
        """Apply every command that arrives within timeout_s (an e-stop lands at once).
        select() has microsecond timeouts (Connection.poll rounds up to whole milliseconds)."""
        nonlocal closing, next_status
        while not closing and select.select([command_fd], [], [], timeout_s)[0]:
            try:
                name, sent_at, *args = commands.recv()
            except (EOFError, OSError):  # the console is gone: stop, zero torque
                closing = True
                return
            if name == "close":
                closing = True
                return
            core.command(name, *args, sent_at=sent_at)
            next_status = 0.0  # report the effect of a command at once
            timeout_s = 0.0

    try:
        while not closing:
            handle(0.0)
            if closing:
                return
            core.tick()
            now = time.perf_counter()
            if now >= next_status:
                new_rows = min(core.history_count - sent_history, len(core.history))
                rows = list(core.history)[len(core.history) - new_rows :] if new_rows > 0 else []
                sent_history = core.history_count
                # raw period records: the statistics (percentiles over 20 000 periods, ≈ 1 ms
                # of work) are computed in the console's process, not in the loop's
                clock_records = (*clock.take_new(), clock.missed, clock.periods, clock.started)
                try:
                    status.send((core.snapshot(), rows, clock_records, core.ticks))
                except (BrokenPipeError, OSError):
                    return
                next_status = now + STATUS_PERIOD_S
            if core.link is None:
                clock.wait(idle=handle)
            elif not core.running:  # a remote robot's states pace the loop while it runs
                handle(0.001)
    finally:
        core.command("estop")
        core.close()


class ProcessRunner(_RunnerApi):
    """`LoopCore` in a child process; commands and status over pipes.

    wait=False returns as soon as the process is spawned (the console builds its scene and
    panels meanwhile); `wait_started` then blocks until its first snapshot. Until then
    `snapshot()` is None."""

    def __init__(
        self,
        scenario: Scenario,
        *,
        history_s: float = 10.0,
        link: LinkSpec | None = None,
        engine: str = "auto",
        wait: bool = True,
    ):
        super().__init__(scenario)
        context = mp.get_context("spawn")
        child_commands, self._commands = context.Pipe(duplex=False)  # (receive end, send end)
        self._status, child_status = context.Pipe(duplex=False)
        self._process = context.Process(
            target=_process_main,
            name="ductbot-loop",
            args=(scenario, history_s, child_commands, child_status, link, engine),
            daemon=True,
        )
        self._process.start()
        self._lock = threading.Lock()
        self._history = collections.deque(maxlen=int(history_s * HISTORY_RATE_HZ))
        self._snapshot: Snapshot | None = None
        self._clock = FixedRateClock(1.0 / scenario.rate_hz)  # the loop process's records, gathered
        self._ticks = 0
        self._updated = threading.Condition(self._lock)
        self._receiver = threading.Thread(
            target=self._receive, name="ductbot-loop-status", daemon=True
        )
        self._receiver.start()
        if wait:
            self.wait_started()

    def wait_started(self, timeout_s: float = 300.0, progress=None) -> None:
        """Block until the loop process reports its first snapshot; RuntimeError if it exits
        first or takes longer than timeout_s (the default covers a first compile with
        engine="compiled", ≈ 1–2 min). progress(elapsed_s) is called every 0.2 s meanwhile."""
        started = time.monotonic()
        deadline = started + timeout_s
        with self._updated:
            while self._snapshot is None:
                if progress is not None:
                    progress(time.monotonic() - started)
                if not self._process.is_alive():
                    raise RuntimeError(
                        f"the loop process exited with code "
                        f"{self._process.exitcode} before it started"
                    )
                if time.monotonic() > deadline:
                    raise RuntimeError(f"the loop process did not start within {timeout_s:g} s")
                self._updated.wait(timeout=0.2)

    def _send(self, name: str, *args) -> None:
        self._commands.send((name, time.perf_counter(), *args))

    def _receive(self) -> None:
        while True:
            try:
                snapshot, rows, clock_records, ticks = self._status.recv()
            except (EOFError, OSError):
                return
            errors, wakes, missed, periods, started = clock_records
            with self._updated:
                if snapshot.sim_t_s < (self._snapshot.sim_t_s if self._snapshot else 0.0):
                    self._history.clear()  # a reset
                self._snapshot, self._ticks = snapshot, ticks
                self._clock.add(errors, wakes, missed, periods)
                self._clock.started = started
                self._history.extend(rows)
                self._updated.notify_all()

    def wait_for(self, predicate, timeout: float = 5.0) -> Snapshot:
        """Block until a snapshot satisfies `predicate` (for tests and the console)."""
        with self._updated:
            if not self._updated.wait_for(lambda: predicate(self._snapshot), timeout=timeout):
                raise TimeoutError("the loop did not reach the expected state")
            return self._snapshot

    def snapshot(self) -> Snapshot:
        with self._lock:
            return self._snapshot

    def history(self) -> dict[str, np.ndarray]:
        with self._lock:
            rows = list(self._history)
        return _history_arrays(rows)

    def timing(self) -> Timing:
        with self._lock:
            return self._clock.timing(self._ticks, self._snapshot.sim_t_s)

    def close(self) -> None:
        try:
            self._send("close")
        except OSError:
            pass
        self._process.join(timeout=5.0)
        if self._process.is_alive():
            self._process.terminate()


def make_runner(scenario: Scenario, mode: str = "process", **kwargs):
    """A `ProcessRunner` ("process") or a `ThreadRunner` ("thread")."""
    if mode == "process":
        return ProcessRunner(scenario, **kwargs)
    if mode == "thread":
        return ThreadRunner(scenario, **kwargs)
    raise ValueError(f"loop mode must be 'process' or 'thread', got {mode!r}")
