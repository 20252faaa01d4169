"""Running a scenario's closed loop without a browser: `simulate` (the whole loop compiled, or
period by period on the Python engine, or against a robot over the wire) and what a run holds.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from dataclasses import dataclass, field

import numpy as np
from tqdm import tqdm

from app.formats.scenario import Scenario
from app.headless.batch import STATUS_BOUND, STATUS_SINGULAR, run_periods
from app.headless.run_inputs import measurement_noise, sampled_reference
from app.loop.assembly import (
    build_controller,
    build_plant,
    initial_state,
    stability_of,
    warm_up_compiled,
)
from app.loop.compiled_code import BATCH, LOOP, compile_notice, is_cached, mark_cached
from app.loop.period import ControlLoop, advance_desired_pose, tick_signals
from bridge.delay_prediction import PredictedPlant, predicting
from bridge.interface import LinkLostError, PlantDivergedError
from controller.law_compiled import pack_gains
from controller.planning import ArmGeometry
from controller.reference import ReferenceSample
from controller.stability import StabilityReport, require_stable
from robot_description import Q1_JOINT_NAMES, DuctRobot

SIGNALS5 = ("q1", "dq1", "q1d", "dq1d", "ddq1d", "e", "x2", "tau", "f_hat", "d_hat")


@dataclass
class Run:
    """Everything one run recorded, one row per control period."""

    scenario: Scenario
    t: np.ndarray
    q: np.ndarray  # (n, 6)
    dq: np.ndarray  # (n, 6)
    signals: dict[str, np.ndarray]  # SIGNALS5 → (n, 5)
    weight_norm: np.ndarray
    saturated: np.ndarray  # (n, 5) bool
    stability: StabilityReport
    diverged: bool = False
    divergence_reason: str = ""
    wall_s: float = 0.0
    extra: dict = field(default_factory=dict)
    brush_desired: np.ndarray | None = None  # (n, 3) [m]: FK of the desired pose and arm
    brush_actual: np.ndarray | None = None  # (n, 3) [m]

    def keep_rows(self, keep: slice) -> None:
        """Keep only the rows `keep` of every per-period array (a run stopped early: the
        rows its loop filled)."""
        self.t, self.q, self.dq = self.t[keep], self.q[keep], self.dq[keep]
        self.signals = {name: value[keep] for name, value in self.signals.items()}
        self.weight_norm, self.saturated = self.weight_norm[keep], self.saturated[keep]


def simulate(
    scenario: Scenario,
    *,
    progress: bool = False,
    enforce_stability: bool = True,
    remote=None,
    engine: str = "compiled",
) -> Run:
    """Run the scenario's closed loop. Raises UnstableGains before running if the stability
    check refuses the gains at the scenario's rate (enforce_stability=False runs anyway, to
    study what the check prevents). `remote`: a robot over the wire (`ZenohRobot`) instead of
    the in-process plant — it runs in real time and paces the loop; a lost link ends the run.
    engine "compiled" (default) runs the whole in-process loop in compiled code
    (`app.headless.batch`) when the controller and plant have compiled forms; "python" runs
    `ControlLoop.tick` with `controller.law` and `SimulatedPlant.step` with Pinocchio, period by
    period: the reference implementation, all Python. (A run against a remote robot goes period by
    period with the
    compiled law; the console's loop does too, on Python until a first compile is ready:
    `app.loop.core`.)"""
    if engine not in ("compiled", "python"):
        raise ValueError(f"engine must be 'compiled' or 'python', got {engine!r}")
    nominal = DuctRobot.load()
    controller = build_controller(scenario, nominal, engine=engine)
    stability = stability_of(scenario, controller, nominal)
    if enforce_stability:
        require_stable(stability)

    plant = build_plant(scenario, engine="compiled" if engine == "compiled" else "pinocchio")
    plant = predicting(plant, scenario, nominal)  # a delay predicted: period by period
    if engine == "compiled" and remote is None and not isinstance(plant, PredictedPlant):
        run = _simulate_compiled(scenario, nominal, controller, plant, stability, progress)
        if run is not None:
            return run
    run = _simulate_periods(scenario, nominal, controller, plant, stability, progress, remote)
    run.extra["engine"] = (
        "python" if engine == "python" else "period by period (compiled law and plant)"
    )
    run.brush_desired, run.brush_actual = brush_positions(run, nominal, scenario)
    return run


def _simulate_periods(scenario, nominal, controller, plant, stability, progress, remote) -> Run:
    """`simulate` period by period: `ControlLoop.tick` on the plant (stepped here, payload
    changes applied before the period at their time) or on the remote robot (it paces the loop
    on its own clock; a lost link ends the run). A divergence or a lost link keeps the rows the
    loop filled."""
    loop = ControlLoop(remote or plant, controller, scenario.gains, scenario.reference)
    dt = 1.0 / scenario.rate_hz
    n = round(scenario.duration_s * scenario.rate_hz)
    t = np.arange(n) * dt
    q = np.full((n, 6), np.nan)
    dq = np.full((n, 6), np.nan)
    sig = {name: np.full((n, 5), np.nan) for name in SIGNALS5}
    weight_norm = np.full(n, np.nan)
    saturated = np.zeros((n, 5), dtype=bool)
    changes = list(scenario.changes)
    run = Run(scenario, t, q, dq, sig, weight_norm, saturated, stability)

    bar = _progress(n, scenario.name, scenario.controller) if progress else None
    started = time.perf_counter()
    k = 0
    try:
        for k in range(n):
            while changes and changes[0].time_s <= t[k] and remote is None:
                change = changes.pop(0)
                plant.robot.set_inertial_uncertainty(
                    payload_kg=change.payload_kg, mass_scale=change.mass_scale
                )
            tick = loop.tick(t[k] if remote is None else None)
            t[k] = tick.t_s
            signals = tick_signals(tick, nominal)
            q[k], dq[k] = signals["q"], signals["dq"]
            for name in SIGNALS5:
                sig[name][k] = signals[name]
            weight_norm[k] = signals["weight_norm"]
            saturated[k] = signals["saturated"]
            o = tick.output
            if not np.all(np.abs(o.e) <= scenario.divergence_bound_rad):
                joint = int(np.argmax(np.abs(o.e)))
                raise PlantDivergedError(
                    f"tracking error of {Q1_JOINT_NAMES[joint]} reached {o.e[joint]:.3g} rad at "
                    f"t = {t[k]:.3f} s (bound ±{scenario.divergence_bound_rad:g} rad)"
                )
            if remote is None:
                plant.step(dt)
            if bar is not None and k % 500 == 499:
                bar.update(500)
    except (PlantDivergedError, LinkLostError) as error:
        kind = "link lost: " if isinstance(error, LinkLostError) else ""
        run.diverged, run.divergence_reason = True, kind + str(error)
        filled = k + 1 if np.isfinite(sig["e"][k, 0]) else k  # rows the loop filled
        run.keep_rows(slice(0, filled))
    finally:
        run.wall_s = time.perf_counter() - started
        if bar is not None:
            bar.close()
    return run


def _simulate_compiled(scenario, nominal, controller, plant, stability, progress) -> Run | None:
    """`simulate` by `app.headless.batch.run_periods`, or None if the controller or the plant has no
    compiled form (then the Python loop runs)."""
    law = controller._compiled
    if law is None or plant._compiled_model() is None:
        return None
    dt = 1.0 / scenario.rate_hz
    n = round(scenario.duration_s * scenario.rate_hz)
    started = time.perf_counter()
    t = np.arange(n) * dt
    q1d, dq1d, ddq1d = sampled_reference(scenario, nominal, t)
    noise_q, noise_dq = measurement_noise(plant.measurement_noise, scenario.seed, n)
    q, dq = np.full((n, 6), np.nan), np.full((n, 6), np.nan)
    signals = np.full((len(SIGNALS5), n, 5), np.nan)
    weight_norm = np.full(n, np.nan)
    saturated = np.zeros((n, 5), dtype=bool)
    x = plant._x.copy()
    state = controller.initial_state()
    W_hat, integral = np.ascontiguousarray(state.W_hat), state.integral_x2.copy()
    gains = pack_gains(scenario.gains)
    kind, params = plant._friction_compiled
    sines, step_times, step_values = plant._disturbance_compiled
    robot = plant.robot
    # segments: payload changes apply before the period at their time; the bar advances by 500
    stops = sorted(
        {n}
        | {min(n, int(np.searchsorted(t, c.time_s))) for c in scenario.changes}
        | (set(range(500, n, 500)) if progress else set())
    )
    changes = list(scenario.changes)
    bar = _progress(n, scenario.name, scenario.controller) if progress else None
    k, status, joint = 0, 0, 0
    delay = plant._delay  # its ring goes on in place: period k's slot (k + offset) mod K
    delay_offset = delay.slot
    try:
        while k < n:
            while changes and changes[0].time_s <= t[k]:
                change = changes.pop(0)
                robot.set_inertial_uncertainty(
                    payload_kg=change.payload_kg, mass_scale=change.mass_scale
                )
            stop = next(s for s in stops if s > k)
            k_before = k
            plant._use_stops(dt / plant.substeps)  # for the inertias now
            k, status, joint, x, W_hat, integral = run_periods(
                law, gains, plant._compiled_model(), kind, params, plant._stops, sines, step_times,
                step_values, robot._half_r, robot._r_over_R, plant.substeps, dt, t, q1d, dq1d,
                ddq1d, noise_q, noise_dq, x, W_hat, integral, k, stop,
                scenario.divergence_bound_rad, q, dq, signals, weight_norm, saturated,
                delay.ring, delay_offset,
            )  # fmt: skip
            if bar is not None:
                bar.update(k - k_before)
            if status != 0:
                break
    finally:
        if bar is not None:
            bar.close()
        delay.advance_to(delay_offset + k)
    run = Run(
        scenario, t, q, dq, dict(zip(SIGNALS5, signals, strict=True)), weight_norm, saturated,
        stability,
    )  # fmt: skip
    if status != 0:
        run.diverged = True
        run.divergence_reason = _stop_reason(status, signals, k, joint, t, dt, scenario)
        run.keep_rows(slice(0, k + 1))  # the period that stopped the run was recorded
    run.wall_s = time.perf_counter() - started
    run.extra["engine"] = "compiled"
    run.brush_desired, run.brush_actual = brush_positions(run, nominal, scenario)
    return run


def _stop_reason(status: int, signals, k: int, joint: int, t, dt: float, scenario) -> str:
    """Why `run_periods` stopped at period k (its status, STATUS_*), in the Python loop's
    words: the divergence bound (of `joint`), a singular mass matrix, or a non-finite state."""
    if status == STATUS_BOUND:
        e = signals[SIGNALS5.index("e"), k, joint]
        return (
            f"tracking error of {Q1_JOINT_NAMES[joint]} reached {e:.3g} rad at "
            f"t = {t[k]:.3f} s (bound ±{scenario.divergence_bound_rad:g} rad)"
        )
    if status == STATUS_SINGULAR:
        return f"singular mass matrix at t = {t[k]:.6f} s"
    return (
        f"state became non-finite between t = {t[k]:.6f} s and {t[k] + dt:.6f} s; "
        "kept the last finite state"
    )


def brush_positions(run: Run, nominal: DuctRobot, scenario: Scenario):
    """(desired, actual) brush positions (n, 3) [m] in the world. Desired: the arm's reference
    on the platform pose the reference's wheel rates integrate to (as the console computes it);
    actual: the measured configuration. Kinematics from the URDF (`ArmGeometry`)."""
    arm = ArmGeometry.from_robot(nominal)
    n = len(run.t)
    q_desired = initial_state(scenario).q.copy()
    desired_pose = np.empty((n, 3))
    dt = 1.0 / scenario.rate_hz
    r, R = nominal.wheel_radius_m, nominal.wheel_separation_m
    dq1d, q1d = run.signals["dq1d"], run.signals["q1d"]
    for k in range(n):
        desired_pose[k] = q_desired[:3]
        advance_desired_pose(q_desired, ReferenceSample(q1d[k], dq1d[k], dq1d[k]), dt, r, R)
    return (
        arm.world_positions(desired_pose, q1d[:, 2:]),
        arm.world_positions(run.q[:, :3], run.q[:, 3:]),
    )


def _progress(total: int, name: str, controller: str):
    return tqdm(
        total=total,
        desc=f"{name} {controller}",
        unit="tick",
        unit_scale=True,
        file=sys.stderr,
        leave=False,
        mininterval=0.5,
    )


def preflight(scenario: Scenario) -> StabilityReport:
    """The stability check alone: raises UnstableGains if the run would be refused."""
    nominal = DuctRobot.load()
    return require_stable(stability_of(scenario, build_controller(scenario, nominal), nominal))


def compile_headless_ahead(scenario: Scenario, who: str, *, hint: str = "") -> float:
    """The loop code (`warm_up_compiled`) and the headless kernel (`app.headless.batch`) compiled or
    loaded, saying so on a first compile (`compile_notice`). Returns the seconds it took."""
    started = time.perf_counter()
    with compile_notice(who, enabled=not (is_cached(LOOP) and is_cached(BATCH)), hint=hint):
        warm_up_compiled(scenario)
        simulate(dataclasses.replace(scenario, duration_s=2.0 / scenario.rate_hz))
        mark_cached(BATCH)
    return time.perf_counter() - started
