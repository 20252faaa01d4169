"""Assembly: everything a run needs, built from a `Scenario` — the nominal robot's controller,
the simulated plant, the stability checker, the initial state — and the compiled code warmed
up for it. `ductbot headless`, the console's loop, the robot node and the bench build here.
"""

from __future__ import annotations

import time

import numpy as np

from app.formats.scenario import Scenario
from app.loop.compiled_code import LOOP, BackgroundCompile, compile_notice, is_cached, mark_cached
from bridge.interface import PlantDivergedError, RobotState
from bridge.sim_plant import SimulatedPlant
from controller.gains import Gains
from controller.law import STEP_GAIN_LIMIT, AdaptiveRobustController
from controller.prediction import Predictor
from controller.rbf import PaperSigmoidNetwork, RBFNetwork
from controller.stability import StabilityReport, check_gains
from robot_description import DuctRobot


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
        command_delay_periods=scenario.command_delay_periods,
    )


def warm_up_compiled(scenario: Scenario) -> float:
    """Compile — or load from Numba's disk cache — the compiled control law and plant period
    that the scenario's period-by-period loop calls, so that a real-time loop (the console's,
    `ductbot robot --sim`, a controller on the wire) does not stall on its first period; then
    mark them cached (`app.loop.compiled_code`). Both controllers (arc, baseline) and the plant run
    a few periods, so every argument type the loop meets is compiled. Returns the seconds it
    took (≈ 80 s the first time on a machine, 0.1–0.5 s from the disk cache).
    """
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
    try:
        plant.step(1.0 / scenario.rate_hz)
    except PlantDivergedError:  # compiled and run all the same; the run reports the divergence
        pass
    Predictor(nominal)  # the prediction over a delay (the agent's, a delayed plant's): compiles
    mark_cached(LOOP)
    return time.perf_counter() - started


def compile_ahead(scenario: Scenario, who: str, *, hint: str = "") -> float:
    """`warm_up_compiled`, telling the user on stderr when it is the first compile on this
    machine (≈ 1–2 min, once: Numba caches it on disk), with the seconds elapsed on a terminal;
    `hint` is added to that line. Returns the seconds it took."""
    started = time.perf_counter()
    with compile_notice(who, enabled=not is_cached(LOOP), hint=hint):
        warm_up_compiled(scenario)
    return time.perf_counter() - started


def background_compile(scenario: Scenario) -> BackgroundCompile:
    """The scenario's loop code compiled in a child process and loaded here, while a loop
    runs on the Python engine (`app.loop.compiled_code`)."""
    return BackgroundCompile(scenario, warm_up_compiled)
