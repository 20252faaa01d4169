"""The controlled stop (IEC 60204-1 stop category 1): the wheels brake, the arm holds where it is
against gravity. Pure math, explicit state: `ControlledStop.start` gives the `HoldState`,
`ControlledStop.torque` the torque of a period.

Not in the paper, whose only stop is the end of a run. Zero torque is not a safe stop for this
arm: with Coulomb + viscous friction, from θ2 = 0.3, θ3 = 0.6 rad it drops the brush 6.7 mm in
50 ms and 131 mm in 200 ms, and the arm falls onto its stops within a second. The hold law:

    τ_arm   = Ḡ_arm(q) + K_p (θ_hold − θ) − K_d θ̇           (θ = θ1, θ2, θ3; Ḡ of eq. 5)
    τ_wheel = −b φ̇                                         (φ̇ the wheel rates)

each joint clipped to its URDF effort limit, so braking and holding stay within what the drives
give. Ḡ is the nominal model's (the URDF), so what it does not know — a payload, the friction —
is held by the PD term: K_p and K_d are set per joint from the nominal M̄'s diagonal at the hold
pose for a natural frequency ω (60 rad/s) and a damping ratio ζ (1): K_p = I ω², K_d = 2 ζ I ω.
A 1.5 kg payload the model does not know (≈ 3 N·m more on arm_joint3) then costs ≈ 20 mrad,
≈ 4 mm at the brush. b (default 5 N·m·s/rad) brakes a wheel turning at 4 rad/s (0.2 m/s on
0.05 m wheels) with its full 20 N·m.

Why PD about where the stop began and not a pure damper: a damper lets gravity's error (the
payload) pull the arm down at a steady rate; the spring stops it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controller.exceptions import ControllerError

HOLD_BANDWIDTH_RADPS = 60.0
HOLD_DAMPING_RATIO = 1.0
WHEEL_BRAKE_NMS = 5.0
AT_REST_RADPS = 0.02  # every joint slower than this: settled (`ControlledStop.settled`)


@dataclass(frozen=True)
class HoldState:
    """A controlled stop in progress: the arm angles it holds θ_hold (3,) [rad], its gains
    K_p (3,) [N·m/rad] and K_d (3,) [N·m·s/rad] (from the pose where it began), and when it
    began (t_s, the caller's clock)."""

    theta_hold_rad: np.ndarray
    stiffness_Nmprad: np.ndarray
    damping_Nmsprad: np.ndarray
    started_s: float


class ControlledStop:
    """The hold law of the module docstring for a nominal model (`robot_description.DuctRobot`,
    not the plant's: it knows no payload)."""

    def __init__(
        self,
        nominal,
        *,
        bandwidth_radps: float = HOLD_BANDWIDTH_RADPS,
        damping_ratio: float = HOLD_DAMPING_RATIO,
        wheel_brake_Nms: float = WHEEL_BRAKE_NMS,
    ):
        for name, value, low, high in (
            ("bandwidth_radps", bandwidth_radps, 1.0, 1000.0),
            ("damping_ratio", damping_ratio, 0.1, 10.0),
            ("wheel_brake_Nms", wheel_brake_Nms, 0.0, 1000.0),
        ):
            if not (isinstance(value, int | float) and math.isfinite(value)):
                raise ControllerError(f"{name} must be a number in [{low:g}, {high:g}]")
            if not low <= value <= high:
                raise ControllerError(f"{name} must be in [{low:g}, {high:g}], got {value!r}")
        self.nominal = nominal
        self.bandwidth_radps = float(bandwidth_radps)
        self.damping_ratio = float(damping_ratio)
        self.wheel_brake_Nms = float(wheel_brake_Nms)
        self.effort_Nm = np.asarray(nominal.limits.effort_Nm, dtype=float)

    def start(self, q, t_s: float) -> HoldState:
        """Begin holding the arm at the angles of q (6,) = (x, y, θ, θ1, θ2, θ3)."""
        q = np.asarray(q, dtype=float)
        if q.shape != (6,) or not np.all(np.isfinite(q)):
            raise ControllerError(f"q must be 6 finite numbers, got {q.tolist()}")
        inertia = np.diag(self.nominal.mass_matrix(q))[2:]
        w, zeta = self.bandwidth_radps, self.damping_ratio
        return HoldState(q[3:].copy(), inertia * w * w, 2.0 * zeta * inertia * w, float(t_s))

    def torque(self, hold: HoldState, q, dq1) -> np.ndarray:
        """τ (5,) [N·m] at q (6,), q̇1 (5,): the brake on the wheels, the hold on the arm,
        within the effort limits."""
        q = np.asarray(q, dtype=float)
        dq1 = np.asarray(dq1, dtype=float)
        gravity = self.nominal.bias(q, np.zeros(5))  # Ḡ(q): C̄ q̇ left to the damper
        tau = np.empty(5)
        tau[:2] = -self.wheel_brake_Nms * dq1[:2]
        tau[2:] = (
            gravity[2:]
            + hold.stiffness_Nmprad * (hold.theta_hold_rad - q[3:])
            - hold.damping_Nmsprad * dq1[2:]
        )
        return np.clip(tau, -self.effort_Nm, self.effort_Nm)

    @staticmethod
    def settled(dq1) -> bool:
        """Every joint at rest (slower than AT_REST_RADPS)."""
        return bool(np.all(np.abs(np.asarray(dq1, dtype=float)) < AT_REST_RADPS))
