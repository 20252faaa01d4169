"""The simulated plant: eq. (5) of the paper integrated in time, behind `RobotInterface`.

    M̄(q) q̈1 + C̄(q, q̇) q̇1 + Ḡ(q) + F̄(q, q̇) + d̄(t) = τ + τ_stop(q1, q̇1)   (eq. 5, B̄ = I)
    (ẋ, ẏ, θ̇) = first three rows of S(q) q̇1                        (eq. 4)

τ_stop: the URDF's position limits as stiff spring–damper stops (`bridge.plant_compiled.
joint_stops`; not in the paper, whose plant has no limits: without them an arm left at zero torque
falls through its limits). Zero inside the limits, so a run that stays inside is unchanged.

State: base pose (x, y, θ), q1 (5,), q̇1 (5,) — 13 numbers. The torque is held constant over each
control period (zero-order hold, as a real drive applies it) and the period is integrated with
`substeps` classical RK4 steps. The dynamics come from a `DuctRobot` (Pinocchio, from the URDF)
that the plant owns; it may carry a payload and a mass scale the controller's nominal model does
not know (`set_payload`, `set_mass_scale`, changeable mid-run).

Why RK4 sub-steps: the open-loop plant is slow (the arm's pendulum modes are a few rad/s), but the
paper's gains close the loop at rates near 10³ s⁻¹, so a run sits near the sampled-data stability
edge, where integrator damping can hide or create chatter (NOTES.md). RK4 adds almost no numerical
damping at h·λ ≪ 1; `ductbot bench` measures its accuracy against a 64-sub-step reference, and
tests check 4th-order convergence and agreement with SciPy's DOP853.

Why 2 sub-steps (the default). In a stiff PD loop at 1 kHz (rates ≈ 500 s⁻¹, smoothed Coulomb
friction, the paper's d(t): `bridge.sim_accuracy`) the state error after 1 s against 64 sub-steps
is 3.6e-7 (1 sub-step), 2.8e-8 (2) and 3.8e-9 (4) rad — close to 4th order. Against DOP853 at
rtol 1e-12 over 1 s of open-loop motion with 4 sub-steps: 3.9e-8 without friction, 3.9e-5 with the
smoothed Coulomb law (its tanh has large higher derivatives where a velocity crosses zero). The
unforced frictionless plant drifts 4e-10 in energy (relative) over 5 s with 2 sub-steps (test
bound 1e-6). Two sub-steps cost 2× one, and the paper scenario's results do not change between 2
and 4 (`ductbot headless --compare` runs both).

Not thread-safe: one control loop owns a plant.
"""

from __future__ import annotations

import math

import numpy as np

from bridge.disturbance import DisturbanceModel, NoDisturbance
from bridge.friction import FrictionModel, NoFriction
from bridge.interface import PlantDivergedError, RobotState, TorqueCommandError
from bridge.plant_compiled import (
    compiled_disturbance,
    compiled_friction,
    joint_stops,
    rk4_period,
    stop_force,
)
from robot_description import Q1_JOINT_NAMES, DuctRobot
from robot_description.compiled import UnsupportedModel, compiled_model

STATE_SIZE = 13
MAX_SUBSTEPS = 64
ENGINES = ("compiled", "pinocchio")
_Q_OF_X = np.array([0, 1, 2, 5, 6, 7])  # q = (x, y, θ, θ1, θ2, θ3) within the state


class SimulatedPlant:
    """The paper's robot simulated in-process: read state, send torque, step.

    Args:
        robot: the plant's own model (default: the packaged URDF). Not shared with a controller.
        friction, disturbance: see `bridge.friction`, `bridge.disturbance`.
        substeps: RK4 steps per control period, 1…64.
        engine: "compiled" (default) integrates each period in Numba-compiled code
            (`bridge.plant_compiled`) when the friction, the disturbance and the model have a
            compiled form, else in Python; "pinocchio" always takes the Python/Pinocchio path
            (the reference the compiled one is tested against).
        measurement_noise: standard deviation of Gaussian noise added by `read_state` to q1 [rad]
            and q̇1 [rad/s] (0 = exact); drawn from a generator seeded with `seed`.
        initial_state: the state at t = 0 (default: at rest at the origin, arm upright).
        joint_stops: the URDF's position limits as stiff spring–damper stops (default); False
            for the paper's plant, which has none (the integration-accuracy tests use it: a
            stop dissipates energy and is not smooth).
    """

    def __init__(
        self,
        robot: DuctRobot | None = None,
        *,
        friction: FrictionModel | None = None,
        disturbance: DisturbanceModel | None = None,
        substeps: int = 2,
        measurement_noise: tuple[float, float] = (0.0, 0.0),
        seed: int = 0,
        initial_state: RobotState | None = None,
        engine: str = "compiled",
        joint_stops: bool = True,
    ):
        if engine not in ENGINES:
            raise ValueError(f"engine must be one of {list(ENGINES)}, got {engine!r}")
        self.engine = engine
        self._pending_engine: str | None = None  # `use_engine`: applied at the next step
        self.robot = robot if robot is not None else DuctRobot.load()
        self._kernel_model = None  # (payload, mass scale) it was built for, CompiledModel
        self.friction = friction if friction is not None else NoFriction()
        self.disturbance = disturbance if disturbance is not None else NoDisturbance()
        if not (isinstance(substeps, int) and 1 <= substeps <= MAX_SUBSTEPS):
            raise ValueError(f"substeps must be an integer in [1, {MAX_SUBSTEPS}], got {substeps}")
        self.substeps = substeps
        noise = np.asarray(measurement_noise, dtype=float)
        if noise.shape != (2,) or not np.all(np.isfinite(noise)) or np.any(noise < 0):
            raise ValueError(
                f"measurement_noise must be two standard deviations ≥ 0 (rad, rad/s), got "
                f"{measurement_noise}"
            )
        self.measurement_noise = noise
        self._seed = seed
        self._rng = np.random.default_rng(seed)
        self._effort_Nm = self.robot.limits.effort_Nm
        # Finite limits as floats for send_torque's fast check (empty: always the full check).
        limits = [float(limit) for limit in self._effort_Nm]
        self._effort_list = limits if all(map(math.isfinite, limits)) else []
        self._tau_cmd_Nm = np.zeros(5)
        self._t_s = 0.0
        self._x = np.zeros(STATE_SIZE)
        self.joint_stops = bool(joint_stops)
        self._stops_key = None
        self._use_stops(1e-3 / substeps)  # until the first step says its period
        self.reset(initial_state)

    # ------------------------------------------------------------------------- compiled path
    @property
    def friction(self) -> FrictionModel:
        return self._friction

    @friction.setter
    def friction(self, model: FrictionModel) -> None:
        self._friction = model
        self._friction_compiled = compiled_friction(model) if self.engine == "compiled" else None

    @property
    def disturbance(self) -> DisturbanceModel:
        return self._disturbance

    @disturbance.setter
    def disturbance(self, model: DisturbanceModel) -> None:
        self._disturbance = model
        self._disturbance_compiled = (
            compiled_disturbance(model) if self.engine == "compiled" else None
        )

    def use_engine(self, engine: str) -> None:
        """Run the periods from the next `step` on with `engine` ("compiled" or "pinocchio"),
        the state, torque and noise generator carried over. Safe to call from another thread
        while a loop steps the plant: the swap happens at the start of a step, between periods.
        (The compiled period compiles where it is first called, unless loaded: see
        `app.loop.compiled_code`.)"""
        if engine not in ENGINES:
            raise ValueError(f"engine must be one of {list(ENGINES)}, got {engine!r}")
        self._pending_engine = engine

    def _apply_pending_engine(self) -> None:
        engine, self._pending_engine = self._pending_engine, None
        self.engine = engine
        self._kernel_model = None
        self.friction, self.disturbance = self._friction, self._disturbance  # their forms

    @property
    def uses_compiled_engine(self) -> bool:
        """Whether `step` runs the compiled period (see `engine`)."""
        return self._compiled_model() is not None

    def _compiled_model(self):
        """The robot's CompiledModel, rebuilt when its payload or mass scale changed; None when
        the Python path must be taken."""
        if self._friction_compiled is None or self._disturbance_compiled is None:
            return None
        robot = self.robot
        key = (robot.payload_kg, robot.mass_scale)
        if self._kernel_model is None or self._kernel_model[0] != key:
            try:
                self._kernel_model = (key, compiled_model(robot))
            except UnsupportedModel:
                self._friction_compiled = None  # this robot: the Python path from now on
                return None
        return self._kernel_model[1]

    def _use_stops(self, h_s: float) -> None:
        """The joint stops (`bridge.plant_compiled.joint_stops`) for an RK4 step of h_s and the
        robot's inertias now; rebuilt only when either changed."""
        key = (h_s, self.robot.payload_kg, self.robot.mass_scale)
        if key != self._stops_key:
            self._stops = joint_stops(self.robot, h_s)
            if not self.joint_stops:  # no limits: never in contact
                self._stops[0], self._stops[1] = -np.inf, np.inf
            self._upper_list = self._stops[1].tolist()
            self._lower_list = self._stops[0].tolist()
            self._stops_key = key

    def _stop_forces(self, q1, dq1):
        """The joint stops' generalised forces (5,) at q1, q̇1 (lists), or None if no joint is
        past a limit (the common case: nothing is added, so nothing changes)."""
        if all(map(float.__le__, q1, self._upper_list)) and all(
            map(float.__ge__, q1, self._lower_list)
        ):
            return None
        stops = self._stops
        return np.array([stop_force.py_func(stops, j, q1[j], dq1[j]) for j in range(5)])

    # ---------------------------------------------------------------------------------- state
    def reset(self, state: RobotState | None = None) -> None:
        """Restart at `state` (default: at rest at the origin), zero torque, fresh noise seed."""
        if state is None:
            state = RobotState(0.0, np.zeros(3), np.zeros(5), np.zeros(5))
        if not state.is_finite():
            raise ValueError("initial state must be finite")
        self._t_s = state.t_s
        self._x = np.concatenate([state.base_pose, state.q1, state.dq1])
        self._tau_cmd_Nm = np.zeros(5)
        self._rng = np.random.default_rng(self._seed)

    @property
    def t_s(self) -> float:
        """Simulation time [s]."""
        return self._t_s

    def true_state(self) -> RobotState:
        """The exact state, without measurement noise."""
        return RobotState._from_state_vector(self._t_s, self._x)

    def read_state(self) -> RobotState:
        """The state as a sensor reports it (with `measurement_noise`, if any)."""
        x = self._x
        sigma_q, sigma_dq = self.measurement_noise
        if not (sigma_q > 0 or sigma_dq > 0):
            return RobotState._from_state_vector(self._t_s, x)
        q1, dq1 = x[3:8], x[8:13]
        if sigma_q > 0:
            q1 = q1 + self._rng.normal(0.0, sigma_q, 5)
        if sigma_dq > 0:
            dq1 = dq1 + self._rng.normal(0.0, sigma_dq, 5)
        return RobotState(self._t_s, x[0:3], q1, dq1)

    @property
    def applied_torque_Nm(self) -> np.ndarray:
        """The torque currently held (5,) [N·m]."""
        return self._tau_cmd_Nm.copy()

    # ---------------------------------------------------------------------------------- input
    def send_torque(self, tau_cmd_Nm) -> None:
        """Hold τ (5,) [N·m] from now on. Refuses non-finite values and values beyond the URDF
        effort limits with `TorqueCommandError` naming the joint; a refused command changes
        nothing (the previous command stays held)."""
        tau = np.asarray(tau_cmd_Nm, dtype=float)
        if tau.shape != (5,):
            raise TorqueCommandError(f"tau_cmd_Nm must have shape (5,), got {tau.shape}")
        # The common case in one pass over floats (false for nan, ±inf and beyond the limit);
        # otherwise the per-joint checks below find the joint and say what is wrong.
        if self._effort_list and all(map(float.__ge__, self._effort_list, map(abs, tau.tolist()))):
            self._tau_cmd_Nm = tau.copy()
            return
        for i, name in enumerate(Q1_JOINT_NAMES):
            if not np.isfinite(tau[i]):
                raise TorqueCommandError(f"tau_cmd_Nm[{i}] ({name}) is not finite: {tau[i]}")
            if abs(tau[i]) > self._effort_Nm[i]:
                raise TorqueCommandError(
                    f"tau_cmd_Nm[{i}] ({name}) = {tau[i]:.6g} N·m is outside the effort limit "
                    f"±{self._effort_Nm[i]:g} N·m"
                )
        self._tau_cmd_Nm = tau.copy()

    # -------------------------------------------------------------------------- uncertainties
    def set_payload(self, payload_kg: float) -> None:
        """A point mass at the brush [kg], 0…20."""
        self.robot.set_inertial_uncertainty(payload_kg=payload_kg, mass_scale=self.robot.mass_scale)

    def set_mass_scale(self, mass_scale: float) -> None:
        """Scale every body's mass and inertia, (0, 10]."""
        self.robot.set_inertial_uncertainty(payload_kg=self.robot.payload_kg, mass_scale=mass_scale)

    # ------------------------------------------------------------------------------ integrate
    def derivative(self, t_s: float, x: np.ndarray, tau_Nm: np.ndarray) -> np.ndarray:
        """ẋ (13,) of the state x (13,) at time t_s under actuator torque τ (5,)."""
        x = np.asarray(x, dtype=float)
        try:
            return self._derivative_fast(x, tau_Nm, self.disturbance.at(t_s))
        except ValueError:  # math.sin/cos of ±inf: the reference path gives nan as before
            return self._derivative_reference(t_s, x, tau_Nm)

    def _derivative_fast(self, x: np.ndarray, tau_Nm: np.ndarray, disturbance_Nm) -> np.ndarray:
        """`derivative` with d̄(t) given, in fewer NumPy calls: the kinematics of eq. (4) and the
        friction on floats (each sum term by term in the order the matrix products take, so
        with their roundings), math.cos/sin for the scalars, and q and S(q) as arrays only for a
        friction model without `_reduced_fast`. Raises ValueError where math.cos/sin meet ±inf.
        """
        robot = self.robot
        state = x.tolist()
        x_m, y_m, theta, _, _, arm1, arm2, arm3 = state[:8]
        rates = state[8:13]
        rate_left, rate_right = rates[0], rates[1]
        cos_theta, sin_theta = math.cos(theta), math.sin(theta)
        half_r, r_over_R = robot._half_r, robot._r_over_R
        half_r_cos, half_r_sin = half_r * cos_theta, half_r * sin_theta
        dq1 = x[8:13]
        friction = self.friction
        fast = getattr(friction, "_reduced_fast", None)
        if fast is not None:
            F = fast(dq1, rates, (half_r_cos, half_r_sin, r_over_R))
        else:
            F = friction.reduced(x[_Q_OF_X], dq1, robot.S_world(theta))
        force = tau_Nm - F - disturbance_Nm
        stop = self._stop_forces(state[3:8], rates)
        if stop is not None:
            force += stop
        ddq1 = robot._forward_dynamics_planar(
            x_m, y_m, cos_theta, sin_theta, arm1, arm2, arm3, dq1, force
        )
        # (ẋ, ẏ, θ̇) = the first three rows of S(q) q̇1 (eq. 4), then q̇1 and q̈1.
        state[0] = half_r_cos * rate_left + half_r_cos * rate_right
        state[1] = half_r_sin * rate_left + half_r_sin * rate_right
        state[2] = -r_over_R * rate_left + r_over_R * rate_right
        state[3:8] = rates
        state[8:13] = ddq1.tolist()
        return np.array(state)

    def _derivative_reference(self, t_s: float, x: np.ndarray, tau_Nm: np.ndarray) -> np.ndarray:
        """`derivative` written plainly with NumPy (also what a non-finite state takes)."""
        robot = self.robot
        q = x[(0, 1, 2, 5, 6, 7),]
        dq1 = x[8:13]
        S = robot.S_world(x[2])
        generalised_force = tau_Nm - self.friction.reduced(q, dq1, S) - self.disturbance.at(t_s)
        if np.all(np.isfinite(x[3:13])):
            stop = self._stop_forces(x[3:8].tolist(), x[8:13].tolist())
            if stop is not None:
                generalised_force = generalised_force + stop
        xdot = np.empty(STATE_SIZE)
        xdot[0:3] = S[0:3] @ dq1
        xdot[3:8] = dq1
        xdot[8:13] = robot.forward_dynamics(q, dq1, generalised_force)
        return xdot

    def step(self, dt_s: float) -> RobotState:
        """Advance one control period dt_s [s] (0 < dt_s ≤ 0.1) holding the commanded torque.

        Returns the new state as `read_state` reports it. If the state would become non-finite,
        raises `PlantDivergedError` and keeps the last finite state.
        """
        if not (math.isfinite(dt_s) and 0.0 < dt_s <= 0.1):
            raise ValueError(f"dt_s must be in (0, 0.1] s, got {dt_s}")
        if self._pending_engine is not None:
            self._apply_pending_engine()
        self._use_stops(dt_s / self.substeps)
        model = self._compiled_model()
        if model is not None:
            x, t = self._period_compiled(model, dt_s)
        else:
            with np.errstate(all="ignore"):  # (≈ 8 µs: not on the compiled path)
                x, t = self._period_python(dt_s)
        if not np.isfinite(x).all():  # no overflow warning, unlike x·x
            raise PlantDivergedError(
                f"state became non-finite between t = {self._t_s:.6f} s and {t:.6f} s; "
                "kept the last finite state"
            )
        self._x, self._t_s = x, self._t_s + dt_s
        return self.read_state()

    def _period_python(self, dt_s: float):
        """One period by `_rk4_fast` (or the plain RK4 loop where math.sin/cos meet ±inf):
        (x, t at its end). Raises PlantDivergedError if M̄ is singular."""
        h = dt_s / self.substeps
        t, x, tau = self._t_s, self._x, self._tau_cmd_Nm
        try:
            try:
                x, t = self._rk4_fast(t, x, tau, h)
            except ValueError:  # math.sin/cos of ±inf: redo the period the plain way
                t, x = self._t_s, self._x
                f = self._derivative_reference
                for _ in range(self.substeps):
                    k1 = f(t, x, tau)
                    k2 = f(t + h / 2, x + h / 2 * k1, tau)
                    k3 = f(t + h / 2, x + h / 2 * k2, tau)
                    k4 = f(t + h, x + h * k3, tau)
                    x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
                    t = t + h
        except np.linalg.LinAlgError as error:
            raise PlantDivergedError(f"singular mass matrix at t = {t:.6f} s") from error
        return x, t

    def _period_compiled(self, model, dt_s: float):
        """One period by `bridge.plant_compiled.rk4_period`: (x, t at its end). Raises
        PlantDivergedError if M̄ is singular."""
        kind, params = self._friction_compiled
        sines, step_times, step_values = self._disturbance_compiled
        robot = self.robot
        try:
            x = rk4_period(
                model, self._x, self._tau_cmd_Nm, self._t_s, dt_s, self.substeps, kind, params,
                self._stops, sines, step_times, step_values, robot._half_r, robot._r_over_R,
            )  # fmt: skip
        except ValueError as error:
            raise PlantDivergedError(f"singular mass matrix at t = {self._t_s:.6f} s") from error
        return x, self._t_s + dt_s

    def _rk4_fast(self, t: float, x: np.ndarray, tau: np.ndarray, h: float):
        """`substeps` classical RK4 steps from (t, x): the arithmetic of the plain loop in `step`
        (x + h/2 k1, …, x + h/6 (k1 + 2 k2 + 2 k3 + k4), sums reordered only where IEEE addition
        commutes), with d̄ evaluated once per distinct time (it is a function of t alone).
        Returns (x, t). Raises PlantDivergedError if M̄ is singular, at the failed sub-step."""
        f, at = self._derivative_fast, self.disturbance.at
        half_h, sixth_h = h / 2, h / 6
        d_start = at(t)
        try:
            for _ in range(self.substeps):
                t_mid, t_end = t + half_h, t + h
                d_mid, d_end = at(t_mid), at(t_end)
                k1 = f(x, tau, d_start)
                k2 = f(x + half_h * k1, tau, d_mid)
                k3 = f(x + half_h * k2, tau, d_mid)
                k4 = f(x + h * k3, tau, d_end)
                k2 *= 2
                k2 += k1
                k3 *= 2
                k2 += k3
                k2 += k4
                k2 *= sixth_h
                x = x + k2
                t, d_start = t_end, d_end
        except np.linalg.LinAlgError as error:
            raise PlantDivergedError(f"singular mass matrix at t = {t:.6f} s") from error
        return x, t

    def energy_J(self) -> tuple[float, float]:
        """(kinetic, potential) energy of the true state [J]; potential is zero at the floor."""
        state = self.true_state()
        return (self.robot.kinetic_energy(state.q, state.dq1), self.robot.potential_energy(state.q))
