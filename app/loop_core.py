"""One period of the console's control loop and its bookkeeping, with no threads (`app.runner`
drives it in a thread or a process; the robot agent will drive it on the robot).

`LoopCore`: the `ControlLoop` against the simulated plant or a robot over the wire, the commands
the console sends (start, pause, e-stop, reset, gains, controller, disturbance, payload, weights,
paths, teleop, recording), a `Snapshot` of the latest tick and a 100 Hz history for the plots;
the engine it runs on and the swap to the compiled one (`EngineSwap`); the brush tip error
since the reference changed (`BrushErrorStats`).
"""

from __future__ import annotations

import collections
import contextlib
import math
import time
from dataclasses import dataclass

import numpy as np

from app.assembly import background_compile, build_controller, build_plant, warm_up_compiled
from app.compiled_code import LOOP, BackgroundCompile, is_cached
from app.loop import ControlLoop, advance_desired_pose, tick_signals
from app.scenario import Scenario
from bridge.disturbance import NoDisturbance, PaperDisturbance
from bridge.interface import LinkLostError, PlantDivergedError, RobotState
from bridge.zenoh_client import LinkSpec
from controller.gains import Gains
from controller.law import AdaptiveRobustController, ControllerState
from controller.planning import ArmGeometry
from controller.rbf import NetworkStack, network_input
from controller.reference import BlendedReference, ReferenceSample
from controller.teleop import TeleopLimits, TeleopReference
from robot_description import DuctRobot

HISTORY_RATE_HZ = 100.0  # plot samples per second kept in the history
CONTROLLERS = ("arc", "baseline")
REMOTE_BLEND_S = 2.0  # a remote robot's Reset blends from where it is into the reference
PATH_BLEND_S = 1.0  # a new path is blended in over this time (no torque jump)
MAX_NETWORK_PARTS = 3  # networks stacked at most (old paths' centres that are still active)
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
        self.scenario = scenario
        self.link = link
        self._remote = None
        self.dt_s = 1.0 / scenario.rate_hz
        self.engines = EngineSwap(scenario, engine)  # before the first period and any link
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
        self.brush = BrushErrorStats()
        self._reset_plant()

    @property
    def engine(self) -> str:
        """ "compiled" or "python": what runs the law and the simulated plant now."""
        return self.engines.engine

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
        self.brush.reset(self._reference_t0)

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
        W = self.loop.state.W_hat if self.controller == "arc" else np.zeros((arc.n_hidden, 5))
        state = self.plant.true_state()
        stacked = stack_path_network(arc, network, W, state.q, old, engine=self.engine)
        if stacked is None:
            return
        controller, W_new = stacked
        self._controllers["arc"] = controller
        if self.controller == "arc":
            self.loop.controller = controller
            self.loop.state = ControllerState(W_new, self.loop.state.integral_x2)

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
        self.engines.swapped(self.sim_t_s, 1e3 * (time.perf_counter() - started))

    def engine_status(self) -> str:
        return self.engines.status()

    def tick(self) -> None:
        """One control period, if running. Swaps to the compiled engine first when the
        background compile has it ready."""
        if self.engines.due():
            self._swap_to_compiled()
        with self.engines.loop_busy(self.running):  # a load in the background waits meanwhile
            self._tick()

    def _tick(self) -> None:
        if not self.running:
            if self._remote is not None:
                self._remote.idle()
            return
        plant = self.plant
        remote = self._remote is not None
        try:
            check = self.engines.pending_check
            if check:
                state_before, tau_before = self.loop.state, plant.applied_torque_Nm
            tick = self.loop.tick(None if remote else self.sim_t_s)
            if check:
                self.engines.check(self.loop, state_before, tau_before, tick, self.sim_t_s)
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
        self.brush.add(self.sim_t_s, error)
        return error

    def _record(self, tick) -> None:
        record = tick_signals(tick, self._nominal)
        record["saturated"] = record["saturated"].tolist()
        self._recorder.write(record)

    def close(self) -> None:
        self.command("record", None)
        self.engines.close()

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
            brush_rms_error_m=self.brush.rms_m,
            brush_max_error_m=self.brush.max_m,
            ref_dq1d=(last.ref.dq1d.copy() if last else np.zeros(5)),
            link=self._remote.link_figures() if self._remote is not None else None,
            engine=self.engine,
            engine_status=self.engine_status(),
            engine_swap=dict(self.engines.swap) if self.engines.swap else None,
        )


class EngineSwap:
    """What runs a `LoopCore`'s law and plant — "compiled" or "python" — and the swap from the
    one to the other when a background compile has the compiled code ready (`LoopCore`'s
    docstring). `swap` records it: when (wall s since the start, sim s), the load and the swap's
    own times, and — at the first running period after it — the τ change it made."""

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


class BrushErrorStats:
    """‖p_desired − p_actual‖ of the brush tip [m]: RMS and max since the reference last
    changed, counted from its first second on (the blend into a new reference)."""

    def __init__(self):
        self.reset(0.0)

    def reset(self, t0_s: float) -> None:
        self._t0_s, self._sq_sum, self._count, self.max_m = t0_s, 0.0, 0, 0.0

    def add(self, t_s: float, error_m: float) -> None:
        if t_s - self._t0_s >= 1.0:
            self._sq_sum += error_m * error_m
            self._count += 1
            self.max_m = max(self.max_m, error_m)

    @property
    def rms_m(self) -> float:
        return math.sqrt(self._sq_sum / self._count) if self._count else 0.0


def stack_path_network(arc, network, W_hat, q, old: ReferenceSample, *, engine: str):
    """The arc controller for a new path: the new network's centres stacked after the parts of
    the old one still active at the robot's state `q` (6,) on the reference `old` (at most
    MAX_NETWORK_PARTS in all), with their weights kept and zero weights for the new centres.
    (controller, Ŵ) — or None when there is nothing to stack (no network, other inputs)."""
    if network is None or arc.network is None or network.inputs != arc.network.inputs:
        return None
    u = network_input(arc.network.inputs, q, np.zeros(6), old.q1d, old.dq1d)
    kept, rows, start = [], [], 0
    for part in NetworkStack.parts_of(arc.network):
        stop = start + part.n_hidden
        if np.max(part.features(u)) >= 1e-6:  # still active here: keep it and its weights
            kept.append(part)
            rows.append(W_hat[start:stop])
        start = stop
    kept, rows = kept[-(MAX_NETWORK_PARTS - 1) :], rows[-(MAX_NETWORK_PARTS - 1) :]
    controller = AdaptiveRobustController(
        NetworkStack((*kept, network)),
        arc.nominal,
        rate_hz=arc.rate_hz,
        use_network=True,
        use_robust=True,
        discretisation=arc.discretisation,
        engine=engine,
    )
    return controller, np.vstack([*rows, np.zeros((network.n_hidden, 5))])


def history_arrays(rows) -> dict[str, np.ndarray]:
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
