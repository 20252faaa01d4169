"""The simulated plant's control period compiled with Numba: `SimulatedPlant.step`'s RK4 of eq. (5)
with its friction and disturbance, without going back to Python between sub-steps.

`SimulatedPlant` uses it whenever its friction and disturbance have a compiled form
(`compiled_friction`, `compiled_disturbance`: all the models in `bridge.friction` and
`bridge.disturbance`) and the robot's model is one `robot_description.compiled` supports; the
plain Python/Pinocchio period stays as the reference (`engine="pinocchio"`), and the tests hold
the two to each other. The arithmetic is the same classical RK4 with the torque held over the
period (zero-order hold), d̄(t) evaluated at each stage's time, the joint stops (`joint_stops`)
acting past the URDF's position limits. `rk4_period_into` is the period,
compiled without reference counting (see `robot_description.compiled`); `rk4_period` wraps it
with a fresh array for Python.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from bridge.disturbance import (
    NoDisturbance,
    PaperDisturbance,
    SinusoidDisturbance,
    StepDisturbance,
    SumDisturbance,
)
from bridge.friction import CoulombViscousFriction, NoFriction, PaperFriction
from robot_description.compiled import forward_dynamics
from robot_description.numba_cache import configure as configure_numba_cache

configure_numba_cache()  # before any njit(cache=True): see robot_description.numba_cache
FRICTION_NONE, FRICTION_PAPER, FRICTION_COULOMB_VISCOUS = 0, 1, 2
STOP_STIFFNESS_MAX_NmPrad = 10000.0  # a joint stop's spring, at most (`joint_stops`)
STOP_DAMPING_RATIO = 0.7


def joint_stops(robot, h_s: float) -> np.ndarray:
    """The URDF's position limits as stiff one-sided spring–dampers, for an RK4 step of h_s:
    (4, 5) rows lower [rad], upper [rad], stiffness K [N·m/rad], damping C [N·m·s/rad] per q1
    joint (wheels: ±inf, no stop). Past a limit by p the joint feels −K p − C q̇, never pulling
    it back into the stop (a contact pushes only).

    K is 10⁴ N·m/rad unless the step is too long for it: the stop's frequency √(K/I) is kept ≤
    0.5/h_s with I half the joint's diagonal of M̄ at q = 0 (the yaw's 0.01 kg·m² is the least),
    so RK4 stays well inside its stability region (|h λ| ≲ 2.8) and a stop never makes the plant
    diverge; C gives a damping ratio of 0.7. At 1 kHz with 2 sub-steps every arm joint gets the
    full 10⁴ N·m/rad but the yaw (5000): gravity's ≈ 5 N·m presses a pitch joint 0.5 mrad past its
    limit."""
    limits = robot.limits
    inertia = 0.5 * np.diag(robot.mass_matrix(np.zeros(6)))
    stiffness = np.minimum(STOP_STIFFNESS_MAX_NmPrad, inertia * (0.5 / h_s) ** 2)
    limited = np.isfinite(limits.lower_rad) | np.isfinite(limits.upper_rad)
    stiffness = np.where(limited, stiffness, 0.0)
    damping = 2.0 * STOP_DAMPING_RATIO * np.sqrt(stiffness * inertia)
    return np.array([limits.lower_rad, limits.upper_rad, stiffness, damping], dtype=float)


@njit(cache=True, inline="always")
def stop_force(stops, j, q, dq):
    """The joint stop's generalised force on q1 joint j at (q, q̇) (`joint_stops`)."""
    if q > stops[1, j]:
        return min(0.0, -stops[2, j] * (q - stops[1, j]) - stops[3, j] * dq)
    if q < stops[0, j]:
        return max(0.0, -stops[2, j] * (q - stops[0, j]) - stops[3, j] * dq)
    return 0.0


def compiled_friction(friction) -> tuple[int, np.ndarray] | None:
    """(kind, parameters) of a friction model, or None if it has no compiled form.

    paper: (m0, m1, m2, m3, g); Coulomb–viscous: (F_c (5), b (5), v_s)."""
    if type(friction) is NoFriction:
        return FRICTION_NONE, np.zeros(1)
    if type(friction) is PaperFriction:
        return FRICTION_PAPER, np.array([*friction.masses_kg, friction.gravity_mps2])
    if type(friction) is CoulombViscousFriction:
        return FRICTION_COULOMB_VISCOUS, np.concatenate(
            [friction.coulomb_Nm, friction.viscous_Nms, [friction.smoothing_radps]]
        )
    return None


def compiled_disturbance(disturbance) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """d̄(t) as (sinusoids (K, 3, 5): amplitude, ω, phase of Σ a sin(ω t + φ); step times (J,);
    step values (J, 5)), or None if the model has no compiled form. The paper's cosines are
    sines with phase π/2."""
    sines, times, values = [], [], []

    def collect(model) -> bool:
        if type(model) is NoDisturbance:
            return True
        if type(model) is PaperDisturbance:
            quarter = math.pi / 2
            amplitude, omega = [3.0, 2.0, 0.8, 0.7, 4.0], [1.0, 1.0, 1.0, 3.0, 4.0]
            sines.append([amplitude, omega, [0.0, quarter, 0.0, quarter, 0.0]])
            return True
        if type(model) is SinusoidDisturbance:
            for a, w, p in zip(model.amplitude_Nm, model.omega_radps, model.phase_rad, strict=True):
                sines.append([a, w, p])
            return True
        if type(model) is StepDisturbance:
            times.extend(model.times_s.tolist())
            values.extend(model.values_Nm.tolist())
            return True
        if type(model) is SumDisturbance:
            return all(collect(part) for part in model.parts)
        return False

    if not collect(disturbance):
        return None
    return (
        np.array(sines, dtype=float).reshape(-1, 3, 5),
        np.array(times, dtype=float),
        np.array(values, dtype=float).reshape(-1, 5),
    )


@njit(cache=True, inline="always")
def disturbance_into(sines, step_times, step_values, t_s, d, row):
    """d̄(t) (5,) of `compiled_disturbance`'s arrays into d[row] (returns nothing)."""
    for j in range(5):
        d[row, j] = 0.0
    for k in range(sines.shape[0]):
        for j in range(5):
            d[row, j] += sines[k, 0, j] * np.sin(sines[k, 1, j] * t_s + sines[k, 2, j])
    for k in range(step_times.shape[0]):
        if step_times[k] <= t_s:
            for j in range(5):
                d[row, j] += step_values[k, j]


@njit(cache=True)
def disturbance_at(sines, step_times, step_values, t_s):
    """d̄(t) (5,) of `compiled_disturbance`'s arrays."""
    d = np.empty((1, 5))
    disturbance_into(sines, step_times, step_values, t_s, d, 0)
    return d[0]


@njit(cache=True, inline="always")
def friction_reduced(kind, params, dq1, half_r_cos, r_over_R, F):
    """F̄ (5,) of `bridge.friction`'s models (see there) into F (returns nothing), from q̇1 and
    S(q)'s entries."""
    for j in range(5):
        F[j] = 0.0
    if kind == FRICTION_PAPER:
        m0, m1, m2, m3, g = params[0], params[1], params[2], params[3], params[4]
        theta_dot = -r_over_R * dq1[0] + r_over_R * dq1[1]
        F_x = m0 * g * np.cos(theta_dot)
        F_theta = m1 * g * np.sin(dq1[2])
        F[0] = half_r_cos * F_x - r_over_R * F_theta
        F[1] = half_r_cos * F_x + r_over_R * F_theta
        F[2] = m2 * np.sin(dq1[3])
        F[4] = m3 * g * np.cos(dq1[4])
    elif kind == FRICTION_COULOMB_VISCOUS:
        v_s = params[10]
        for j in range(5):
            F[j] = params[j] * np.tanh(dq1[j] / v_s) + params[5 + j] * dq1[j]


@njit(cache=True, inline="always", _nrt=False)
def state_derivative(
    model, x, tau_Nm, d_Nm, d_row, friction_kind, friction_params, stops, half_r, r_over_R,
    xdot, row,
):  # fmt: skip
    """ẋ (13,) into xdot[row] (returns nothing) of the state x (13,) = (x, y, θ, θL, θR, θ1,
    θ2, θ3, q̇1) under τ, with d̄ = d_Nm[d_row] given and the joint stops `stops`."""
    cos_theta, sin_theta = np.cos(x[2]), np.sin(x[2])
    dq1 = x[8:13]
    force = xdot[row, 8:13]  # τ − F̄ − d̄, then q̈1 in its place
    friction_reduced(friction_kind, friction_params, dq1, half_r * cos_theta, r_over_R, force)
    for j in range(5):
        force[j] = tau_Nm[j] - force[j] - d_Nm[d_row, j]
        q = x[3 + j]
        if q > stops[1, j] or q < stops[0, j]:
            force[j] += stop_force(stops, j, q, dq1[j])
    forward_dynamics(model, x[0], x[1], cos_theta, sin_theta, x[5:8], dq1, force, force)
    forward = half_r * dq1[0] + half_r * dq1[1]
    xdot[row, 0] = forward * cos_theta
    xdot[row, 1] = forward * sin_theta
    xdot[row, 2] = -r_over_R * dq1[0] + r_over_R * dq1[1]
    for j in range(5):
        xdot[row, 3 + j] = dq1[j]


@njit(cache=True, _nrt=False)
def rk4_period_into(
    model, x, tau_Nm, t_s, dt_s, substeps, friction_kind, friction_params, stops,
    sines, step_times, step_values, half_r, r_over_R, x_out,
):  # fmt: skip
    """x after one control period dt_s of `substeps` classical RK4 steps, τ held, into x_out
    (13,) (returns nothing; x_out may be x). Raises ValueError if the reduced mass matrix stops
    being positive definite. Compiled without reference counting (`_nrt=False`, as
    `robot_description.compiled.forward_dynamics`); its scratch is the model's `work_rk4`,
    `work_stage`, `work_d`."""
    h = dt_s / substeps
    t = t_s
    k, x_stage, d = model.work_rk4, model.work_stage, model.work_d  # d rows: start, mid, end
    for i in range(13):
        x_out[i] = x[i]
    disturbance_into(sines, step_times, step_values, t, d, 0)
    for _ in range(substeps):
        disturbance_into(sines, step_times, step_values, t + 0.5 * h, d, 1)
        disturbance_into(sines, step_times, step_values, t + h, d, 2)
        for i in range(13):
            x_stage[i] = x_out[i]
        state_derivative(
            model, x_stage, tau_Nm, d, 0, friction_kind, friction_params, stops, half_r,
            r_over_R, k, 0,
        )  # fmt: skip
        for stage in range(1, 4):
            weight = h if stage == 3 else 0.5 * h
            for i in range(13):
                x_stage[i] = x_out[i] + weight * k[stage - 1, i]
            state_derivative(
                model, x_stage, tau_Nm, d, 2 if stage == 3 else 1, friction_kind,
                friction_params, stops, half_r, r_over_R, k, stage,
            )  # fmt: skip
        for i in range(13):
            x_out[i] = x_out[i] + (h / 6.0) * (k[0, i] + 2.0 * k[1, i] + 2.0 * k[2, i] + k[3, i])
        t = t + h
        for j in range(5):
            d[0, j] = d[2, j]


@njit(cache=True)
def rk4_period(
    model, x, tau_Nm, t_s, dt_s, substeps, friction_kind, friction_params, stops,
    sines, step_times, step_values, half_r, r_over_R,
):  # fmt: skip
    """`rk4_period_into` as a new array (13,)."""
    x_out = np.empty(13)
    rk4_period_into(
        model, x, tau_Nm, t_s, dt_s, substeps, friction_kind, friction_params, stops,
        sines, step_times, step_values, half_r, r_over_R, x_out,
    )  # fmt: skip
    return x_out
