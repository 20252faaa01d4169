"""Teleoperation as a reference: jog commands integrated into a smooth, rate-limited q1d.

The operator holds a button: the platform drives (v [m/s], ω [rad/s]) or the brush jogs at a
Cartesian velocity in the platform frame (3,) [m/s]. `TeleopReference` turns the latest command
into joint-velocity targets (the differential drive's inverse kinematics for the wheels, the
arm's Jacobian for the brush), and each joint's velocity follows its target with bounded
acceleration and bounded jerk, so q1d, q̇1d and q̈1d are continuous — the controller tracks it
like any other reference. A command older than `deadman_s` counts as a stop (the button was
released, or its holder went away), as does `stop()`.

State is explicit and advanced only by `sample(t)` with non-decreasing t (the control loop's
clock); `command(t, …)` records when the command arrived on that clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controller.exceptions import InvalidReference
from controller.reference import ReferenceSample

DEADMAN_S = 0.2


@dataclass(frozen=True)
class TeleopLimits:
    """Rate limits of the jogged reference, per joint in q1 order (5,)."""

    velocity_radps: np.ndarray
    accel_radps2: np.ndarray
    jerk_radps3: np.ndarray
    lower_rad: np.ndarray
    upper_rad: np.ndarray
    limit_margin_rad: float = 0.05
    reach_fraction: float = 0.97  # keep the brush inside this share of the arm's reach


class TeleopReference:
    """q1d from jog commands (see the module docstring). `arm` an `ArmGeometry`; r, R the
    wheel radius and separation [m]; start_q1 (5,) where the reference starts, at rest."""

    def __init__(
        self,
        start_q1,
        arm,
        r_m: float,
        R_m: float,
        limits: TeleopLimits,
        *,
        deadman_s: float = DEADMAN_S,
    ):
        self.arm, self.r, self.R, self.limits = arm, float(r_m), float(R_m), limits
        self.deadman_s = float(deadman_s)
        self.q = np.array(start_q1, dtype=float)
        self.v = np.zeros(5)
        self.a = np.zeros(5)
        self.t = None
        self._command = (np.zeros(3), np.zeros(3))  # (v, ω, 0) and the brush velocity
        self._command_t = -math.inf
        self.commands = 0

    def command(self, t_s: float, forward_mps: float, turn_radps: float, brush_mps) -> None:
        """The latest jog, arriving at loop time t_s. Non-finite values are refused."""
        brush = np.asarray(brush_mps, dtype=float)
        values = (float(forward_mps), float(turn_radps), *brush.ravel().tolist())
        if brush.shape != (3,) or not all(math.isfinite(v) for v in values):
            raise InvalidReference(
                f"jog command must be finite (forward_mps, turn_radps, brush_mps (3,)), got "
                f"{values}"
            )
        self._command = (np.array([forward_mps, turn_radps, 0.0]), brush)
        self._command_t = float(t_s)
        self.commands += 1

    def stop(self) -> None:
        self._command_t = -math.inf

    def active(self, t_s: float) -> bool:
        return t_s - self._command_t <= self.deadman_s

    def _targets(self, t_s: float) -> np.ndarray:
        """Joint-velocity targets (5,) for the command in force at t_s."""
        target = np.zeros(5)
        if not self.active(t_s):
            return target
        (forward, turn, _), brush = self._command
        half = turn * self.R / 2
        target[0], target[1] = (forward - half) / self.r, (forward + half) / self.r
        if np.any(brush):
            arm_q = self.q[2:]
            p = self.arm.forward(arm_q)
            ahead = p + 0.05 * brush / max(np.linalg.norm(brush), 1e-9)
            reach = self.limits.reach_fraction * self.arm.reach_m
            now_m = np.linalg.norm(p - self.arm.p_base_shoulder)
            ahead_m = np.linalg.norm(ahead - self.arm.p_base_shoulder)
            if ahead_m <= reach or ahead_m <= now_m:  # never further out than the reach
                J = _arm_jacobian(self.arm, arm_q)
                damping = 1e-4
                target[2:] = J.T @ np.linalg.solve(J @ J.T + damping * np.eye(3), brush)
        lim = self.limits
        target = np.clip(target, -lim.velocity_radps, lim.velocity_radps)
        # brake before a joint limit: no velocity towards a limit inside the stopping distance
        stopping = self.v**2 / (2 * lim.accel_radps2) + lim.limit_margin_rad
        toward_upper = (target > 0) & (self.q + stopping >= lim.upper_rad)
        toward_lower = (target < 0) & (self.q - stopping <= lim.lower_rad)
        target[toward_upper | toward_lower] = 0.0
        return target

    def sample(self, t_s: float) -> ReferenceSample:
        t_s = float(t_s)
        if self.t is None:
            self.t = t_s
        dt_total = t_s - self.t
        if dt_total > 0:
            steps = max(1, math.ceil(dt_total / 0.001))
            dt = dt_total / steps
            lim = self.limits
            for k in range(steps):
                target = self._targets(self.t + (k + 1) * dt)
                # jerk-limited, time-optimal approach: arrive at the target with a = 0
                dv = target - self.v
                a_wanted = np.sign(dv) * np.minimum(
                    lim.accel_radps2, np.sqrt(2.0 * lim.jerk_radps3 * np.abs(dv))
                )
                self.a += np.clip(a_wanted - self.a, -lim.jerk_radps3 * dt, lim.jerk_radps3 * dt)
                self.q += self.v * dt + 0.5 * self.a * dt * dt
                self.v += self.a * dt
                # come to rest exactly instead of creeping
                rest = (
                    (target == 0)
                    & (np.abs(self.v) < 1e-4)
                    & (np.abs(self.a) < lim.jerk_radps3 * dt)
                )
                self.v[rest] = 0.0
                self.a[rest] = 0.0
            self.t = t_s
        return ReferenceSample(self.q.copy(), self.v.copy(), self.a.copy())


def _arm_jacobian(arm, angles) -> np.ndarray:
    """∂p_base_brush/∂(θ1, θ2, θ3) (3, 3), analytic."""
    t1, t2, t3 = (float(a) for a in angles)
    l2, l3 = arm.l2_m, arm.l3_m
    rho = l2 * math.sin(t2) + l3 * math.sin(t2 + t3)
    drho2 = l2 * math.cos(t2) + l3 * math.cos(t2 + t3)
    drho3 = l3 * math.cos(t2 + t3)
    dh2 = -l2 * math.sin(t2) - l3 * math.sin(t2 + t3)
    dh3 = -l3 * math.sin(t2 + t3)
    c1, s1 = math.cos(t1), math.sin(t1)
    return np.array(
        [
            [-rho * s1, drho2 * c1, drho3 * c1],
            [rho * c1, drho2 * s1, drho3 * s1],
            [0.0, dh2, dh3],
        ]
    )
