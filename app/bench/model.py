"""Bench: the dynamics and the plant period against the bare Pinocchio algorithms they wrap.

- the cost of one reduced-dynamics call (M̄, C̄, Ḡ) and one forward-dynamics call;
- the cost of one plant step at 1 kHz for 1, 2 and 4 RK4 sub-steps, against a bare Pinocchio RK4
  step (crba + nle + Cholesky, no friction, disturbance or checks), and its real-time factor;
- the integration error of a stiff closed loop for 1, 2 and 4 sub-steps against 64.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pinocchio as pin
from scipy.linalg.lapack import dposv

from app.bench.figure import Figure, time_per_call_us
from bridge.disturbance import PaperDisturbance
from bridge.friction import PaperFriction
from bridge.interface import RobotState
from bridge.sim_accuracy import substep_errors
from bridge.sim_plant import SimulatedPlant
from robot_description import DuctRobot


def bare_rk4_step(robot: DuctRobot, substeps: int, dt_s: float) -> Callable[[], None]:
    """A bare Pinocchio RK4 plant step: the same state and equations, nothing else."""
    model, data, S_v = robot.model, robot.data, robot.S_v
    r, R = robot.wheel_radius_m, robot.wheel_separation_m
    q_pin = pin.neutral(model)
    root = model.joints[model.getJointId("root_joint")].idx_q
    arm_q = [
        model.joints[model.getJointId(n)].idx_q for n in ("arm_joint1", "arm_joint2", "arm_joint3")
    ]
    tau = np.array([0.5, -0.3, 0.2, 1.0, 0.4])
    x = np.array([0.1, -0.2, 0.3, 0, 0, 0.2, 0.5, -0.3, 1.0, 2.0, 1.0, 0.0, 3.0])
    h = dt_s / substeps
    lower = np.tril_indices(model.nv, -1)

    def f(x):
        q_pin[root : root + 4] = (x[0], x[1], np.cos(x[2]), np.sin(x[2]))
        q_pin[arm_q] = x[5:8]
        dq1 = x[8:13]
        M = pin.crba(model, data, q_pin)
        M[lower] = M.T[lower]
        nle = pin.nonLinearEffects(model, data, q_pin, S_v @ dq1)
        ddq1 = dposv(S_v.T @ M @ S_v, tau - S_v.T @ nle)[1]
        v = r / 2 * (dq1[0] + dq1[1])
        return np.concatenate(
            [(v * np.cos(x[2]), v * np.sin(x[2]), r / R * (dq1[1] - dq1[0])), dq1, ddq1]
        )

    def step():
        y = x
        for _ in range(substeps):
            k1 = f(y)
            k2 = f(y + h / 2 * k1)
            k3 = f(y + h / 2 * k2)
            k4 = f(y + h * k3)
            y = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)

    return step


def measure_model(quick: bool) -> list[Figure]:
    calls = 2000 if quick else 20000
    robot = DuctRobot.load()
    q = np.array([0.3, 0.2, 0.5, 0.1, 0.4, -0.3])
    dq1 = np.array([1.0, 2.0, 0.5, -0.3, 0.7])
    q_pin = robot.pin_configuration(q).copy()
    v = robot.S_v @ dq1
    model, data = robot.model, robot.data
    figures = []

    bare = time_per_call_us(
        lambda: (
            pin.crba(model, data, q_pin),
            pin.computeCoriolisMatrix(model, data, q_pin, v),
            pin.computeGeneralizedGravity(model, data, q_pin),
        ),
        calls,
    )
    value = time_per_call_us(lambda: robot.reduced_dynamics(q, dq1), calls)
    figures.append(Figure("reduced_dynamics call (M̄, C̄, Ḡ)", value, "µs", bare, value / bare))

    bare = time_per_call_us(
        lambda: (pin.crba(model, data, q_pin), pin.nonLinearEffects(model, data, q_pin, v)), calls
    )
    tau = np.ones(5)
    value = time_per_call_us(lambda: robot.forward_dynamics(q, dq1, tau), calls)
    figures.append(Figure("forward_dynamics call (q̈1)", value, "µs", bare, value / bare))

    dt_s = 1e-3
    start = RobotState(0.0, [0.1, -0.2, 0.3], [0, 0, 0.2, 0.5, -0.3], [1, 2, 1, 0, 3])
    for substeps in (1, 2, 4):
        plant = SimulatedPlant(
            friction=PaperFriction.from_robot(robot),
            disturbance=PaperDisturbance(),
            substeps=substeps,
            initial_state=start,
        )
        plant.send_torque([0.5, -0.3, 0.2, 1.0, 0.4])
        step_calls = max(200, calls // (10 * substeps))
        bare = time_per_call_us(bare_rk4_step(DuctRobot.load(), substeps, dt_s), step_calls)
        value = time_per_call_us(lambda plant=plant: plant.step(dt_s), step_calls)
        figures.append(
            Figure(
                f"plant step, 1 kHz, {substeps} RK4 sub-step(s)", value, "µs", bare, value / bare
            )
        )
        figures.append(
            Figure(f"plant real-time factor, {substeps} sub-step(s)", dt_s * 1e6 / value, "×")
        )

    for substeps, error in substep_errors((1, 2, 4), seconds=0.5 if quick else 1.0).items():
        figures.append(
            Figure(f"stiff-loop state error, {substeps} sub-step(s) vs 64", error, "rad")
        )
    return figures
