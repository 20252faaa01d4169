"""`ductbot headless`: the control loop with no browser — metrics, figures and a log out.

The same `ControlLoop`, controller, plant and reference code as the console, stepped as fast as
the machine allows at a fixed control period (sim time, not wall time).
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from app.loop import ControlLoop, advance_desired_pose, tick_signals
from app.scenario import Scenario
from bridge.interface import LinkLostError, PlantDivergedError, RobotState
from bridge.sim_plant import SimulatedPlant
from controller.gains import Gains
from controller.law import STEP_GAIN_LIMIT, AdaptiveRobustController
from controller.planning import ArmGeometry
from controller.rbf import PaperSigmoidNetwork, RBFNetwork
from controller.reference import ReferenceSample
from controller.stability import StabilityReport, check_gains, require_stable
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


def build_controller(
    scenario: Scenario, nominal: DuctRobot, *, engine: str = "compiled"
) -> AdaptiveRobustController:
    """The scenario's controller. engine "compiled" (its law in compiled code where it has a
    compiled form) or "python" (`controller.law` itself)."""
    arc = scenario.controller == "arc"
    net_cfg = scenario.network
    network = None
    if arc:
        if net_cfg.inputs == "paper-sigmoid":
            network = PaperSigmoidNetwork(n_hidden=net_cfg.n_hidden)
        else:
            span = scenario.reference_period_s or scenario.duration_s
            network = RBFNetwork.along_reference(
                scenario.reference,
                span,
                n_hidden=net_cfg.n_hidden,
                inputs=net_cfg.inputs,
                width_factor=net_cfg.width_factor,
                wheel_radius_m=nominal.wheel_radius_m,
                wheel_separation_m=nominal.wheel_separation_m,
            )
    return AdaptiveRobustController(
        network,
        nominal,
        rate_hz=scenario.rate_hz,
        use_network=arc,
        use_robust=arc,
        discretisation=scenario.discretisation,
        engine=engine,
    )


def max_feature_energy(controller: AdaptiveRobustController, scenario: Scenario) -> float:
    """max ‖σ‖² along the reference (the network's largest learning gain per unit K1)."""
    network = controller.network
    if network is None:
        return 0.0
    span = scenario.reference_period_s or scenario.duration_s
    best = 0.0
    for t in np.linspace(0.0, span, 400, endpoint=False):
        s = scenario.reference.sample(float(t))
        u = (
            np.concatenate([s.q1d, s.dq1d])
            if network.inputs == "reference"
            else np.concatenate([np.zeros(3), s.q1d[2:], np.zeros(3), s.dq1d[2:], s.q1d, s.dq1d])
        )
        best = max(best, float(np.sum(network.features(u) ** 2)))
    return best


class GainsChecker:
    """The sampled-data stability check of a scenario's loop, for any gains and controller.

    The network's largest learning gain per unit K1 (max ‖σ‖²) is computed once, from
    `arc_controller`'s network if given, else from one built for the scenario.
    """

    def __init__(
        self,
        scenario: Scenario,
        *,
        nominal: DuctRobot | None = None,
        arc_controller: AdaptiveRobustController | None = None,
    ):
        self.scenario = scenario
        self._nominal = nominal if nominal is not None else DuctRobot.load()
        self._arc_controller = arc_controller
        self._feature_energy: float | None = None

    def _learning_gain_per_K1(self) -> float:
        if self._feature_energy is None:
            arc = self._arc_controller or build_controller(
                self.scenario.with_overrides(controller="arc"), self._nominal
            )
            self._feature_energy = max_feature_energy(arc, self.scenario)
        return self._feature_energy

    def check(self, gains: Gains, controller: str) -> StabilityReport:
        s = self.scenario
        arc = controller == "arc"
        return check_gains(
            gains,
            s.rate_hz,
            self._nominal,
            s.reference,
            s.reference_period_s or s.duration_s,
            robust=arc,
            learning_gain=gains.K1 * self._learning_gain_per_K1() if arc else 0.0,
            discretisation=s.discretisation,
            step_gain_limit=STEP_GAIN_LIMIT,
        )


def stability_of(
    scenario: Scenario, controller: AdaptiveRobustController, nominal: DuctRobot
) -> StabilityReport:
    """The check for the scenario's own gains and controller (built as `controller`)."""
    arc = controller if scenario.controller == "arc" else None
    checker = GainsChecker(scenario, nominal=nominal, arc_controller=arc)
    return checker.check(scenario.gains, scenario.controller)


def initial_state(scenario: Scenario) -> RobotState:
    """The scenario's initial state; by default at rest at q1 = q1d(0), platform at the origin."""
    q1d0 = scenario.reference.sample(0.0).q1d
    base = scenario.initial_base_pose if scenario.initial_base_pose is not None else np.zeros(3)
    q1 = scenario.initial_q1 if scenario.initial_q1 is not None else q1d0
    dq1 = scenario.initial_dq1 if scenario.initial_dq1 is not None else np.zeros(5)
    return RobotState(0.0, base, q1, dq1)


def build_plant(
    scenario: Scenario,
    *,
    payload_kg: float | None = None,
    disturbance=None,
    engine: str = "compiled",
):
    """The scenario's simulated plant — its friction, disturbance (or `disturbance`), payload
    (or `payload_kg`), mass scale, sub-steps, noise and initial state. Headless runs, the
    console's loop and `ductbot robot --sim` all build it here. engine: "compiled" or
    "pinocchio" (`SimulatedPlant`'s)."""
    robot = DuctRobot.load(
        payload_kg=scenario.payload_kg if payload_kg is None else payload_kg,
        mass_scale=scenario.mass_scale,
    )
    return SimulatedPlant(
        robot,
        friction=scenario.friction_model(robot),
        disturbance=scenario.disturbance if disturbance is None else disturbance,
        substeps=scenario.plant_substeps,
        measurement_noise=scenario.noise,
        seed=scenario.seed,
        initial_state=initial_state(scenario),
        engine=engine,
    )


def warm_up_compiled(scenario: Scenario) -> float:
    """Compile — or load from Numba's disk cache — the compiled control law and plant period
    that the scenario's period-by-period loop calls, so that a real-time loop (the console's,
    `ductbot robot --sim`, a controller on the wire) does not stall on its first period; then
    mark them cached (`app.compiled_code`). Both controllers (arc, baseline) and the plant run
    a few periods, so every argument type the loop meets is compiled. Returns the seconds it
    took (≈ 80 s the first time on a machine, 0.1–0.5 s from the disk cache).
    """
    from app.compiled_code import LOOP, mark_cached

    started = time.perf_counter()
    nominal = DuctRobot.load()
    plant = build_plant(scenario)
    for name in ("arc", "baseline"):
        controller = build_controller(scenario.with_overrides(controller=name), nominal)
        state = controller.initial_state()
        for k in range(2):
            state, _ = controller.step(
                state, scenario.gains, plant.read_state(), scenario.reference.sample(k * 1e-3)
            )
    plant.send_torque(np.zeros(5))
    plant.step(1.0 / scenario.rate_hz)
    mark_cached(LOOP)
    return time.perf_counter() - started


def compile_ahead(scenario: Scenario, who: str, *, batch: bool = False, hint: str = "") -> float:
    """`warm_up_compiled` (and with batch=True the headless loop's kernel too), telling the
    user on stderr when it is the first compile on this machine (≈ 1–2 min, once: Numba caches
    it on disk), with the seconds elapsed on a terminal; `hint` is added to that line. Returns
    the seconds it took."""
    from app.compiled_code import BATCH, LOOP, is_cached, mark_cached

    cold = not is_cached(LOOP) or (batch and not is_cached(BATCH))
    started = time.perf_counter()
    with _compile_notice(who, enabled=cold, hint=hint):
        warm_up_compiled(scenario)
        if batch:
            import dataclasses

            simulate(dataclasses.replace(scenario, duration_s=2.0 / scenario.rate_hz))
            mark_cached(BATCH)
    return time.perf_counter() - started


class _compile_notice:
    """While a first compile runs: a line on stderr after 2 s, then (on a terminal) the seconds
    elapsed, every second."""

    def __init__(self, who: str, *, enabled: bool, hint: str = ""):
        import threading

        self.who, self.enabled, self.hint = who, enabled, hint
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._show, daemon=True)

    def __enter__(self):
        if self.enabled:
            self._thread.start()
        return self

    def __exit__(self, *exc):
        self._done.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        return False

    def _show(self) -> None:
        if self._done.wait(2.0):
            return
        started = time.monotonic() - 2.0
        message = (
            f"{self.who}: compiling the dynamics, plant and control law (first run on this "
            f"machine, ≈ 1–2 min; cached afterwards{self.hint})…"
        )
        tty = sys.stderr.isatty()
        print(message, end="" if tty else "\n", file=sys.stderr, flush=True)
        while tty and not self._done.wait(1.0):
            print(f"\r{message} {time.monotonic() - started:.0f} s", end="", file=sys.stderr,
                  flush=True)  # fmt: skip
        if tty:
            print(f"\r{message} done in {time.monotonic() - started:.0f} s", file=sys.stderr)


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
    engine "compiled" (default) runs the whole in-process loop in compiled code (`app.batch`)
    when the controller and plant have compiled forms; "python" runs `ControlLoop.tick` with
    `controller.law` and `SimulatedPlant.step` with Pinocchio, period by period: the reference
    implementation, all Python. (The console's loop and a run against a remote robot go period
    by period with the compiled law and plant.)"""
    if engine not in ("compiled", "python"):
        raise ValueError(f"engine must be 'compiled' or 'python', got {engine!r}")
    nominal = DuctRobot.load()
    controller = build_controller(scenario, nominal, engine=engine)
    stability = stability_of(scenario, controller, nominal)
    if enforce_stability:
        require_stable(stability)

    plant = build_plant(scenario, engine="compiled" if engine == "compiled" else "pinocchio")
    if engine == "compiled" and remote is None:
        run = _simulate_compiled(scenario, nominal, controller, plant, stability, progress)
        if run is not None:
            return run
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
    run.extra["engine"] = (
        "python" if engine == "python" else "period by period (compiled law and plant)"
    )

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
        keep = slice(0, k + 1 if np.isfinite(sig["e"][k, 0]) else k)  # rows the loop filled
        run.t, run.q, run.dq = t[keep], q[keep], dq[keep]
        run.signals = {name: value[keep] for name, value in sig.items()}
        run.weight_norm, run.saturated = weight_norm[keep], saturated[keep]
    finally:
        run.wall_s = time.perf_counter() - started
        if bar is not None:
            bar.close()
    run.brush_desired, run.brush_actual = brush_positions(run, nominal, scenario)
    return run


def _simulate_compiled(scenario, nominal, controller, plant, stability, progress) -> Run | None:
    """`simulate` by `app.batch.run_periods`, or None if the controller or the plant has no
    compiled form (then the Python loop runs)."""
    from app.batch import STATUS_BOUND, STATUS_SINGULAR, run_periods
    from controller.law_compiled import pack_gains
    from controller.reference import sample_many

    law = controller._compiled
    if law is None or plant._compiled_model() is None:
        return None
    dt = 1.0 / scenario.rate_hz
    n = round(scenario.duration_s * scenario.rate_hz)
    started = time.perf_counter()
    t = np.arange(n) * dt
    q1d, dq1d, ddq1d = (np.ascontiguousarray(a) for a in sample_many(scenario.reference, t))
    sigma_q, sigma_dq = plant.measurement_noise
    noise_q, noise_dq = np.zeros((n, 5)), np.zeros((n, 5))
    # The plant's generator, drawn in its order: the Python loop reads the state twice a period
    # (the tick's read, then the one `step` returns, unused), q's noise before q̇'s each time.
    rng = np.random.default_rng(scenario.seed)
    if sigma_q > 0 and sigma_dq > 0:
        z = rng.standard_normal((n, 2, 2, 5))
        noise_q, noise_dq = sigma_q * z[:, 0, 0], sigma_dq * z[:, 0, 1]
    elif sigma_q > 0:
        noise_q = sigma_q * rng.standard_normal((n, 2, 5))[:, 0]
    elif sigma_dq > 0:
        noise_dq = sigma_dq * rng.standard_normal((n, 2, 5))[:, 0]
    noise_q, noise_dq = np.ascontiguousarray(noise_q), np.ascontiguousarray(noise_dq)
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
    try:
        while k < n:
            while changes and changes[0].time_s <= t[k]:
                change = changes.pop(0)
                robot.set_inertial_uncertainty(
                    payload_kg=change.payload_kg, mass_scale=change.mass_scale
                )
            stop = next(s for s in stops if s > k)
            k_before = k
            k, status, joint, x, W_hat, integral = run_periods(
                law, gains, plant._compiled_model(), kind, params, sines, step_times,
                step_values, robot._half_r, robot._r_over_R, plant.substeps, dt, t, q1d, dq1d,
                ddq1d, noise_q, noise_dq, x, W_hat, integral, k, stop,
                scenario.divergence_bound_rad, q, dq, signals, weight_norm, saturated,
            )  # fmt: skip
            if bar is not None:
                bar.update(k - k_before)
            if status != 0:
                break
    finally:
        if bar is not None:
            bar.close()
    run = Run(
        scenario, t, q, dq, dict(zip(SIGNALS5, signals, strict=True)), weight_norm, saturated,
        stability,
    )  # fmt: skip
    if status != 0:
        run.diverged = True
        if status == STATUS_BOUND:
            e = signals[SIGNALS5.index("e"), k, joint]
            run.divergence_reason = (
                f"tracking error of {Q1_JOINT_NAMES[joint]} reached {e:.3g} rad at "
                f"t = {t[k]:.3f} s (bound ±{scenario.divergence_bound_rad:g} rad)"
            )
        elif status == STATUS_SINGULAR:
            run.divergence_reason = f"singular mass matrix at t = {t[k]:.6f} s"
        else:
            run.divergence_reason = (
                f"state became non-finite between t = {t[k]:.6f} s and {t[k] + dt:.6f} s; "
                "kept the last finite state"
            )
        keep = slice(0, k + 1)  # the period that stopped the run was recorded
        run.t, run.q, run.dq = t[keep], q[keep], dq[keep]
        run.signals = {name: value[keep] for name, value in run.signals.items()}
        run.weight_norm, run.saturated = weight_norm[keep], saturated[keep]
    run.wall_s = time.perf_counter() - started
    run.extra["engine"] = "compiled"
    run.brush_desired, run.brush_actual = brush_positions(run, nominal, scenario)
    return run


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
    from tqdm import tqdm

    return tqdm(
        total=total,
        desc=f"{name} {controller}",
        unit="tick",
        unit_scale=True,
        file=sys.stderr,
        leave=False,
        mininterval=0.5,
    )


def _rms(x: np.ndarray) -> list[float]:
    return np.sqrt(np.mean(x**2, axis=0)).tolist() if len(x) else [float("nan")] * x.shape[1]


def metrics(run: Run) -> dict:
    """metrics.json for one run (errors in rad, per joint in q1 order)."""
    s = run.scenario
    e = run.signals["e"]
    after = e[run.t >= s.transient_s]
    duration = float(run.t[-1] + 1.0 / s.rate_hz) if len(run.t) else 0.0
    return {
        "controller": s.controller,
        "scenario": s.name,
        "disturbance": s.disturbance_kind,
        "friction": s.friction_kind,
        "rate_hz": s.rate_hz,
        "plant_substeps": s.plant_substeps,
        "duration_s": duration,
        "transient_s": s.transient_s,
        "joints": list(Q1_JOINT_NAMES),
        "rms_error": _rms(e),
        "max_error": np.max(np.abs(e), axis=0).tolist(),
        "rms_error_after_transient": _rms(after),
        "max_error_after_transient": (
            np.max(np.abs(after), axis=0).tolist() if len(after) else [float("nan")] * 5
        ),
        "max_abs_torque": np.max(np.abs(run.signals["tau"]), axis=0).tolist(),
        **_brush_metrics(run),
        "saturated_fraction": float(np.mean(np.any(run.saturated, axis=1))),
        "weight_norm_final": float(run.weight_norm[-1]),
        "weight_norm_max": float(np.max(run.weight_norm)),
        "diverged": run.diverged,
        "divergence_reason": run.divergence_reason,
        "stability_spectral_radius": run.stability.spectral_radius,
        "gains": s.gains.to_dict(),
        "discretisation": s.discretisation,
        "wall_s": run.wall_s,
        "real_time_factor": duration / run.wall_s if run.wall_s > 0 else float("nan"),
        "engine": run.extra.get("engine", ""),
        **({"link": run.extra["link"]} if "link" in run.extra else {}),
    }


def _brush_metrics(run: Run) -> dict:
    """Brush-tip Cartesian error ‖p_desired − p_actual‖ [m] after the transient."""
    if run.brush_desired is None or not len(run.t):
        return {"brush_rms_error_m": float("nan"), "brush_max_error_m": float("nan")}
    error = np.linalg.norm(run.brush_desired - run.brush_actual, axis=1)
    after = error[run.t >= run.scenario.transient_s]
    if not len(after):
        return {"brush_rms_error_m": float("nan"), "brush_max_error_m": float("nan")}
    return {
        "brush_rms_error_m": float(np.sqrt(np.mean(after**2))),
        "brush_max_error_m": float(np.max(after)),
    }


def write_log(run: Run, path: Path) -> int:
    from app.recording import McapRecorder

    with McapRecorder(
        path,
        metadata={
            "scenario": run.scenario.name,
            "controller": run.scenario.controller,
            "disturbance": run.scenario.disturbance_kind,
        },
    ) as rec:
        for k in range(len(run.t)):
            record = {"t": float(run.t[k]), "q": run.q[k], "dq": run.dq[k]}
            for name in SIGNALS5:
                record[name] = run.signals[name][k]
            record["weight_norm"] = float(run.weight_norm[k])
            record["saturated"] = run.saturated[k].tolist()
            rec.write(record)
        return rec.count


def write_outputs(run: Run, out_dir: Path, *, companion: Run | None = None) -> dict:
    """metrics.json, log.mcap and the figures; returns the metrics."""
    from app.figures import write_figures

    out_dir.mkdir(parents=True, exist_ok=True)
    result = metrics(run)
    if companion is not None:
        result["companion"] = {
            k: metrics(companion)[k]
            for k in (
                "disturbance",
                "rms_error_after_transient",
                "max_error_after_transient",
                "diverged",
            )
        }
    write_log(run, out_dir / "log.mcap")
    result["figures"] = write_figures(run, out_dir, companion=companion)
    (out_dir / "metrics.json").write_text(json.dumps(result, indent=2) + "\n")
    return result


# ----------------------------------------------------------------------------- command line
def preflight(scenario: Scenario) -> StabilityReport:
    """The stability check alone: raises UnstableGains if the run would be refused."""
    nominal = DuctRobot.load()
    return require_stable(stability_of(scenario, build_controller(scenario, nominal), nominal))


def _variant(scenario: Scenario, controller: str, disturbance: str) -> Scenario:
    return scenario.with_overrides(controller=controller, disturbance=disturbance)


def _toggled(scenario: Scenario) -> Scenario:
    return scenario.with_overrides(
        disturbance="on" if scenario.disturbance_kind == "none" else "off"
    )


def compare_table(results: dict[str, dict]) -> str:
    """ARC vs baseline, with and without d(t): RMS after the transient, per joint [rad]."""
    rows = [
        (
            "joint",
            "baseline d on",
            "ARC d on",
            "ARC/base",
            "baseline d off",
            "ARC d off",
            "ARC on/off",
        )
    ]
    rms = {k: v["rms_error_after_transient"] for k, v in results.items()}
    for j, name in enumerate(Q1_JOINT_NAMES):
        b_on, a_on = rms["baseline-on"][j], rms["arc-on"][j]
        b_off, a_off = rms["baseline-off"][j], rms["arc-off"][j]
        rows.append(
            (
                name,
                f"{b_on:.3e}",
                f"{a_on:.3e}",
                f"{a_on / b_on:.3f}",
                f"{b_off:.3e}",
                f"{a_off:.3e}",
                f"{a_on / a_off:.2f}",
            )
        )
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)) for r in rows]
    extra = [
        f"{k}: max |τ| {np.round(v['max_abs_torque'], 1).tolist()} N·m, saturated "
        f"{100 * v['saturated_fraction']:.1f} %, ‖Ŵ‖ final {v['weight_norm_final']:.1f}, "
        f"diverged {v['diverged']}, real time ×{v['real_time_factor']:.1f}"
        for k, v in results.items()
    ]
    return "\n".join(lines + [""] + extra)


def main(args) -> int:
    """Entry point of `ductbot headless` (args from app.cli)."""
    from app.paths import PathFileError
    from app.scenario import ScenarioError, load_scenario
    from controller.exceptions import ControllerError

    try:
        scenario = load_scenario(args.scenario)
        if getattr(args, "path", None):
            scenario = scenario.with_path(plan_path_file(args.path, getattr(args, "layout", None)))
        scenario = scenario.with_overrides(
            controller=args.controller,
            disturbance=args.disturbance,
            rate_hz=args.rate,
            plant_substeps=args.substeps,
        )
        if args.compare:
            variants = {
                f"{c}-{d}": _variant(scenario, c, d)
                for c in ("arc", "baseline")
                for d in ("on", "off")
            }
        else:
            variants = {"run": scenario}
        for variant in variants.values():
            preflight(variant)
    except (ScenarioError, ControllerError, PathFileError) as error:
        print(f"ductbot headless: {error}", file=sys.stderr)
        return 2

    out = Path(args.out) if args.out else Path("runs") / scenario.name
    progress = not args.quiet
    remote = getattr(args, "robot", "sim") == "zenoh"
    engine = getattr(args, "engine", "compiled")
    if engine == "compiled" and not remote:  # a first compile is waited for, and says so
        compile_ahead(
            scenario, "ductbot headless", batch=True, hint="; --engine python runs without it"
        )
    if args.compare:
        return _compare(scenario, variants, out)

    if remote:
        return _run_remote(scenario, args, out, progress)
    run = simulate(scenario, progress=progress, engine=engine)
    companion = (
        None if args.no_overlay else simulate(_toggled(scenario), progress=progress, engine=engine)
    )
    result = write_outputs(run, out, companion=companion)
    rms = np.array(result["rms_error_after_transient"])
    print(
        f"{scenario.name}: {scenario.controller}, d(t) {scenario.disturbance_kind}, "
        f"{scenario.rate_hz:g} Hz, {result['duration_s']:g} s in {result['wall_s']:.1f} s "
        f"(×{result['real_time_factor']:.1f} real time, {run.extra['engine']} loop)"
    )
    print(
        f"RMS error after {scenario.transient_s:g} s [rad]: "
        + ", ".join(f"{n} {v:.2e}" for n, v in zip(Q1_JOINT_NAMES, rms, strict=True))
    )
    print(
        f"brush tip error after {scenario.transient_s:g} s: RMS "
        f"{1e3 * result['brush_rms_error_m']:.2f} mm, "
        f"max {1e3 * result['brush_max_error_m']:.2f} mm"
    )
    if run.diverged:
        print(f"DIVERGED: {run.divergence_reason}")
    print(f"wrote {out}/metrics.json, log.mcap and {len(result['figures'])} figures")
    return 1 if run.diverged else 0


def _run_remote(scenario: Scenario, args, out: Path, progress: bool) -> int:
    """`--robot zenoh`: the scenario's loop against a robot serving the wire."""
    compile_ahead(scenario, "ductbot headless")  # before the link: no stall in the first period
    from bridge.wire import WireError
    from bridge.zenoh_client import LinkSpec, ms_text
    from bridge.zenoh_session import ZenohConfigError

    spec = LinkSpec.from_args(args)
    try:
        session, robot = spec.open(DuctRobot.load(), timeout_s=10.0)
    except (WireError, ZenohConfigError, LinkLostError) as error:
        print(f"ductbot headless: {error}", file=sys.stderr)
        return 2
    with session:
        run = simulate(scenario, progress=progress, remote=robot)
        figures = robot.link_figures()
        run.extra["link"] = {"robot": figures.pop("robot"), "controller": figures}
        robot.close()
    result = write_outputs(run, out)
    link = result.get("link", {}).get("robot", {})
    print(
        f"{scenario.name} over Zenoh ({spec.profile}): {result['duration_s']:g} s; RMS error after "
        f"{scenario.transient_s:g} s [rad]: "
        + ", ".join(f"{v:.2e}" for v in result["rms_error_after_transient"])
        + f"; round trip p50 {ms_text(link.get('rtt_ms_p50'))} ms, "
        f"p99 {ms_text(link.get('rtt_ms_p99'))} ms"
    )
    if run.diverged:
        print(f"STOPPED: {run.divergence_reason}")
    return 1 if run.diverged else 0


def plan_path_file(path_file: str, layout_file: str | None = None):
    """Load a path file and plan it against the packaged robot and the duct layout (default
    layout unless given). Raises PathFileError naming the file and the field."""
    from app.paths import PathFileError, load_path_file
    from controller.planning import PlanningError, plan_path
    from robot_description.duct import DuctLayoutError, DuctScene, default_layout, load_layout

    sketch = load_path_file(path_file)
    try:
        layout = load_layout(layout_file) if layout_file else default_layout()
    except (DuctLayoutError, OSError) as error:
        raise PathFileError(f"layout {layout_file}: {error}") from None
    try:
        return plan_path(sketch, DuctRobot.load(), DuctScene.build(layout))
    except PlanningError as error:
        raise PathFileError(f"path file {path_file}: {error}") from None


ROBUSTNESS_RATES_HZ = (250.0, 500.0, 2000.0)


def _simulate_quietly(scenario: Scenario) -> Run:
    return simulate(scenario, progress=False)


def simulate_many(scenarios: dict[str, Scenario]) -> dict[str, Run]:
    """Run several scenarios on all cores (one process each); results by key."""
    import os
    from concurrent.futures import ProcessPoolExecutor

    workers = max(1, min(len(scenarios), os.cpu_count() or 1))
    if workers == 1:
        return {key: _simulate_quietly(s) for key, s in scenarios.items()}
    with ProcessPoolExecutor(max_workers=workers) as pool:
        futures = {key: pool.submit(_simulate_quietly, s) for key, s in scenarios.items()}
        runs = {}
        for key, future in futures.items():
            runs[key] = future.result()
            print(f"  {key}: done in {runs[key].wall_s:.1f} s", file=sys.stderr, flush=True)
        return runs


def robustness(scenario: Scenario) -> tuple[dict[str, Scenario], dict[str, str]]:
    """ARC with d(t) at other rates and with 4 plant sub-steps; rates whose stability check
    refuses the gains are reported, not run."""
    from controller.exceptions import UnstableGains

    arc = _variant(scenario, "arc", "on")
    runs, refused = {}, {}
    for rate in ROBUSTNESS_RATES_HZ:
        variant = arc.with_overrides(rate_hz=rate)
        try:
            preflight(variant)
            runs[f"arc-on-{rate:g}Hz"] = variant
        except UnstableGains as error:
            refused[f"arc-on-{rate:g}Hz"] = str(error)
    runs[f"arc-on-{arc.plant_substeps * 2}substeps"] = arc.with_overrides(
        plant_substeps=arc.plant_substeps * 2
    )
    return runs, refused


def robustness_table(base: dict, results: dict[str, dict], refused: dict[str, str]) -> str:
    lines = [
        "robustness (ARC with d(t)): RMS after the transient [rad], ratio to the "
        f"{base['rate_hz']:g} Hz / {base['plant_substeps']}-sub-step run"
    ]
    reference = np.array(base["rms_error_after_transient"])
    for key, result in results.items():
        rms = np.array(result["rms_error_after_transient"])
        lines.append(
            f"  {key:18s} "
            + " ".join(f"{v:.3e}" for v in rms)
            + "   ratio "
            + " ".join(f"{v:.2f}" for v in rms / reference)
            + f"   diverged {result['diverged']}, saturated "
            f"{100 * result['saturated_fraction']:.1f} %"
        )
    for key, reason in refused.items():
        lines.append(f"  {key:18s} refused by the stability check: {reason}")
    return "\n".join(lines)


def _compare(scenario: Scenario, variants: dict[str, Scenario], out: Path) -> int:
    extra, refused = robustness(scenario)
    print(f"running {len(variants) + len(extra)} simulations...", file=sys.stderr, flush=True)
    runs = simulate_many({**variants, **extra})
    results = {}
    for key in variants:
        controller, disturbance = key.split("-")
        other = runs[f"{controller}-{'off' if disturbance == 'on' else 'on'}"]
        results[key] = write_outputs(runs[key], out / key, companion=other)
    extra_results = {key: metrics(runs[key]) for key in extra}
    table = (
        compare_table(results)
        + "\n\n"
        + robustness_table(results["arc-on"], extra_results, refused)
    )
    print(table)
    report = {**results, "robustness": extra_results, "refused": refused}
    (out / "compare.json").write_text(json.dumps(report, indent=2) + "\n")
    (out / "compare.txt").write_text(table + "\n")
    print(f"\nwrote {out}/<controller>-<on|off>/, {out}/compare.json and compare.txt")
    return 1 if any(r["diverged"] for r in [*results.values(), *extra_results.values()]) else 0
