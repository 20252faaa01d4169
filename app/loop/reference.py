"""Which reference the console's loop follows — the scenario's own ("paper"), a sketched path,
or teleoperation — and the switches between them with no jump in q1d, q̇1d, q̇̇1d (so none in the
torque). A new path's RBF centres join the old network's active parts (`stack_path_network`)."""

from __future__ import annotations

import numpy as np

from controller.law import AdaptiveRobustController, ControllerState
from controller.planning import ArmGeometry
from controller.rbf import NetworkStack, network_input
from controller.reference import BlendedReference, ReferenceSample
from controller.teleop import TeleopLimits, TeleopReference
from robot_description import DuctRobot

PATH_BLEND_S = 1.0  # a new path is blended in over this time (no torque jump)
MAX_NETWORK_PARTS = 3  # networks stacked at most (old paths' centres that are still active)
KINDS = ("paper", "path", "teleop")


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


class ReferenceSwitch:
    """The reference's kind, since when (sim s), the path in force; the switches act on a
    `LoopCore` (its loop, controllers, plant and desired pose) between two periods."""

    def __init__(self, nominal: DuctRobot, arm: ArmGeometry):
        self._nominal, self._arm = nominal, arm
        self.kind, self.t0_s, self.path = "paper", 0.0, None

    def changed(self, kind: str, now_s: float) -> None:
        self.kind, self.t0_s = kind, now_s

    def progress(self, now_s: float) -> float:
        """A path's share of its duration done, [0, 1]; 0 for the other kinds."""
        if self.kind != "path":
            return 0.0
        return min(1.0, (now_s - self.t0_s) / self.path.duration_s)

    @staticmethod
    def start_from(core) -> ReferenceSample:
        """Where a new reference starts from. Running: the reference in force (q1d, q̇1d, q̈1d
        continuous, so the torque does not jump). Paused or reset: the robot's measured state
        (the plant is frozen; blending from a reference that was moving would steer the
        platform off the new path, which no later wheel-angle correction undoes)."""
        if core.running:
            return core.loop.reference.sample(core.sim_t_s)
        state = core.plant.read_state()
        return ReferenceSample(state.q1.copy(), state.dq1.copy(), np.zeros(5))

    def to_path(self, core, path, network) -> None:
        """Blend from the reference in force into `path` (planned from the robot's state now);
        the network's centres along the path join the old ones with zero weights."""
        now = core.sim_t_s
        old = self.start_from(core)
        self._stack_network(core, network, old)
        core.loop.reference = BlendedReference(path, now, old, blend_s=PATH_BLEND_S)
        core.q_desired[:3] = path.start_pose  # a PlannedPath, or one sampled over the wire
        self.path = path
        core.reference_changed("path")

    def _stack_network(self, core, network, old) -> None:
        arc = core.controllers["arc"]
        W = core.loop.state.W_hat if core.controller == "arc" else np.zeros((arc.n_hidden, 5))
        q = core.plant.true_state().q
        stacked = stack_path_network(arc, network, W, q, old, engine=core.engine)
        if stacked is None:
            return
        controller, W_new = stacked
        core.controllers["arc"] = controller
        if core.controller == "arc":
            core.loop.controller = controller
            core.loop.state = ControllerState(W_new, core.loop.state.integral_x2)

    def to_teleop(self, core) -> None:
        """Teleoperation from the reference in force: same q1d, q̇1d, q̈1d now, so nothing
        jumps; at rest until a jog arrives (and again 200 ms after the last one)."""
        old = self.start_from(core)
        nominal = self._nominal
        teleop = TeleopReference(
            old.q1d,
            self._arm,
            nominal.wheel_radius_m,
            nominal.wheel_separation_m,
            teleop_limits(nominal),
        )
        teleop.v, teleop.a = np.array(old.dq1d, dtype=float), np.array(old.ddq1d, dtype=float)
        teleop.sample(core.sim_t_s)
        core.loop.reference = teleop
        core.reference_changed("teleop")

    @staticmethod
    def jog(core, *args) -> None:
        """A jog (teleop only; ignored on another reference)."""
        if isinstance(core.loop.reference, TeleopReference):
            core.loop.reference.command(core.sim_t_s, *args)

    @staticmethod
    def jog_stop(core) -> None:
        if isinstance(core.loop.reference, TeleopReference):
            core.loop.reference.stop()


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
