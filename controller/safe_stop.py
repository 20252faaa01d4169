"""The controlled stop: the wheels brake, the arm holds where it is against gravity — what Stop
(IEC 60204-1 category 2: held with power) holds with, and the first step of category 1 (then
parking, `plan_park`, then zero torque). Pure math, explicit state: `ControlledStop.start` gives
the `HoldState`, `ControlledStop.torque` the torque of a period.

Not in the paper, whose only stop is the end of a run. Zero torque is not a safe stop for this
arm: with Coulomb + viscous friction, from θ2 = 0.3, θ3 = 0.6 rad it drops the brush 6.7 mm in
50 ms and 131 mm in 200 ms, and the arm falls onto its stops within a second. The hold law:

    τ_arm   = Ḡ_arm(q) + K_p (θ_hold − θ) − K_d θ̇           (θ = θ1, θ2, θ3; Ḡ of eq. 5)
    τ_wheel = −b φ̇ + k (φ_park − φ)                         (φ, φ̇ the wheel angles, rates)

each joint clipped to its URDF effort limit, so braking and holding stay within what the drives
give. Ḡ is the nominal model's (the URDF), so what it does not know — a payload, the friction —
is held by the PD term: K_p and K_d are set per joint from the nominal M̄'s diagonal at the hold
pose for a natural frequency ω (40 rad/s) and a damping ratio ζ (1): K_p = I ω², K_d = 2 ζ I ω.
A 1.5 kg payload the model does not know then costs < 5 mm at the brush (tests/test_safe_stop).
b (1 N·m·s/rad) and k (20 N·m/rad) brake and park the wheels: φ_park follows a wheel while it
turns faster than 3 rad/s and stays where it is below, so the spring parks the wheel once it is
slow — a damper alone lets a constant force (the paper's F̄ has one at rest, m0 g cos 0) creep
the platform along at F/b for ever.

Why these gains: the hold runs wherever the robot side is, often one link away from the drives
(the agent and a stock robot's effort controller talk through the robot's own Zenoh: its torque
acts 1–3 periods after the state it answers). Evaluated at the measured state, ω = 40 rad/s was
the stiffest it tolerated — and still rang into the limits at 500 Hz with the torque 2–3 periods
late (29–61 mm of brush motion in 2 s against paper-coulomb with the paper's d(t), the arm
moving 0.3–0.5 rad/s when the stop began; 8.9 mm at 1–2 kHz, d(t)'s 4 N·m on arm_joint3 swaying
it). The robot side therefore evaluates it at the state *predicted* for when its torque lands
(`bridge.zenoh_robot.RobotNode._hold_state`, `controller.prediction`); then, simulated, the
delay costs nothing at 500–2000 Hz with 1–5 periods of delay (8.9 mm at ω = 40), and ω = 80
rad/s holds the same case within 2.3–2.4 mm (integral action on top, ω_i = 20 /s: 1.5 mm). ω
stays 40: at 80, behind the real agent on this 2-core machine (which misses 10–40 % of its 1 kHz
states, so the delay varies 1–5 periods), the hold chattered into the limits while waiting
(58–171 ms saturated in every half second); at 40 it did not. Where no delay is measured (the
simulated robot in its own process) the state is used as is.

Why PD about where the stop began and not a pure damper: a damper lets gravity's error (the
payload) pull the arm down at a steady rate; the spring stops it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from controller.exceptions import ControllerError

HOLD_BANDWIDTH_RADPS = 40.0
HOLD_DAMPING_RATIO = 1.0
WHEEL_BRAKE_NMS = 1.0
WHEEL_PARK_NMPRAD = 20.0
PARK_BELOW_RADPS = 3.0  # a wheel slower than this is parked where it is
AT_REST_RADPS = 0.02  # every arm joint slower than this (and the wheels parked): settled


@dataclass(frozen=True)
class HoldState:
    """A controlled stop in progress: the arm angles it holds θ_hold (3,) [rad], its gains
    K_p (3,) [N·m/rad] and K_d (3,) [N·m·s/rad] (from the pose where it began), the wheel
    angles it parks at φ_park (2,) [rad], and when it began (t_s, the caller's clock)."""

    theta_hold_rad: np.ndarray
    stiffness_Nmprad: np.ndarray
    damping_Nmsprad: np.ndarray
    started_s: float
    wheel_park_rad: np.ndarray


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

    def start(self, state, t_s: float) -> HoldState:
        """Begin holding at `state` (a RobotState: q (6,), q1 (5,)): the arm where it is."""
        q, q1 = np.asarray(state.q, dtype=float), np.asarray(state.q1, dtype=float)
        if q.shape != (6,) or not np.all(np.isfinite(q)) or not np.all(np.isfinite(q1)):
            raise ControllerError(f"q must be 6 finite numbers, got {q.tolist()}")
        inertia = np.diag(self.nominal.mass_matrix(q))[2:]
        w, zeta = self.bandwidth_radps, self.damping_ratio
        return HoldState(
            q[3:].copy(), inertia * w * w, 2.0 * zeta * inertia * w, float(t_s), q1[:2].copy()
        )

    def torque(self, hold: HoldState, state) -> tuple[np.ndarray, HoldState]:
        """(τ (5,) [N·m], the hold for the next period) at `state` (RobotState): the brake on
        the wheels, the hold on the arm, within the effort limits."""
        q = np.asarray(state.q, dtype=float)
        q1, dq1 = np.asarray(state.q1, dtype=float), np.asarray(state.dq1, dtype=float)
        turning = np.abs(dq1[:2]) > PARK_BELOW_RADPS
        park = np.where(turning, q1[:2], hold.wheel_park_rad)
        if np.any(turning):
            hold = replace(hold, wheel_park_rad=park)
        gravity = self.nominal.bias(q, np.zeros(5))  # Ḡ(q): C̄ q̇ left to the damper
        tau = np.empty(5)
        tau[:2] = -self.wheel_brake_Nms * dq1[:2] + WHEEL_PARK_NMPRAD * (park - q1[:2])
        tau[2:] = (
            gravity[2:]
            + hold.stiffness_Nmprad * (hold.theta_hold_rad - q[3:])
            - hold.damping_Nmsprad * dq1[2:]
        )
        return np.clip(tau, -self.effort_Nm, self.effort_Nm), hold

    @staticmethod
    def settled(dq1) -> bool:
        """The arm at rest (every joint slower than AT_REST_RADPS) and the wheels parked
        (slower than PARK_BELOW_RADPS: the park spring holds them, a constant force may sway
        them slowly about it)."""
        rates = np.abs(np.asarray(dq1, dtype=float))
        return bool(np.all(rates[2:] < AT_REST_RADPS) and np.all(rates[:2] < PARK_BELOW_RADPS))


# ------------------------------------------------------------------------------------ parking
PARK_POSE_RAD = (math.nan, 1.75, -2.5)
"""θ1, θ2, θ3 [rad] where zero torque leaves the arm where it is (without an external torque):
folded onto the pitch joints' stops (the URDF's limits, 1.75 and −2.5 rad), where gravity
presses arm_joint2 into its stop with 6.0 N·m and arm_joint3 into its own with 2.0 N·m (the
nominal Ḡ there), the brush 0.24 m above the floor and 0.15 m ahead of the axle. The yaw feels
no gravity: NaN, it stays where it is. A robot with another rest (a cradle, brakes) gives its
own (`--park-pose`)."""
PARK_BRUSH_SPEED_MPS = 0.045  # the plan's peak brush speed: the goal is ≤ 0.05 m/s
PARK_SAMPLES = 64  # brush positions checked along the parking motion
PARK_BLEND = 0.15  # the share of the motion spent speeding up (and again slowing down)


class ParkRefused(ControllerError):
    """A parking motion that would take the brush outside the duct (the message says where)."""


@dataclass(frozen=True)
class ParkPlan:
    """The arm from `start_rad` (3,) to `goal_rad` (3,) [rad] in joint space, s(τ) from 0 to 1
    at τ = (t − started_s) / duration_s: ds/dτ rises as (1 − cos) over the first PARK_BLEND of
    the motion, cruises at its peak 1 / (1 − PARK_BLEND), and falls the same way — the brush
    starts and ends at rest (no jump in speed) and spends most of the motion at its peak."""

    start_rad: np.ndarray
    goal_rad: np.ndarray
    started_s: float
    duration_s: float

    def target(self, t_s: float) -> np.ndarray:
        """θ_hold (3,) [rad] at t_s (the goal after the end)."""
        tau = min(1.0, max(0.0, (t_s - self.started_s) / self.duration_s))
        return self.start_rad + _progress(tau) * (self.goal_rad - self.start_rad)

    def done(self, t_s: float) -> bool:
        return t_s - self.started_s >= self.duration_s


def _progress(tau: float) -> float:
    """s(τ) of `ParkPlan` (0 → 1)."""
    a, peak = PARK_BLEND, 1.0 / (1.0 - PARK_BLEND)

    def rising(x: float) -> float:  # ∫ peak (1 − cos(π x / a)) / 2 dx from 0 to x ≤ a
        return peak * (x / 2.0 - a / (2.0 * math.pi) * math.sin(math.pi * x / a))

    if tau < a:
        return rising(tau)
    if tau > 1.0 - a:
        return 1.0 - rising(1.0 - tau)
    return rising(a) + peak * (tau - a)


def plan_park(
    nominal,
    base_pose,
    theta_rad,
    t_s: float,
    *,
    goal_rad=PARK_POSE_RAD,
    brush_speed_mps: float = PARK_BRUSH_SPEED_MPS,
    inside=None,
) -> ParkPlan:
    """The parking motion from the arm angles θ (3,) [rad] of a platform at `base_pose` (x, y,
    θ) to `goal_rad`: its duration makes the brush's peak speed `brush_speed_mps` — the largest
    ‖dp/ds‖ of the brush along the joint-space line, sampled at PARK_SAMPLES points, times the
    profile's peak 1 / (1 − PARK_BLEND), over the speed (at least 0.5 s). `inside(p_world
    (3,)) -> bool` (a `DuctScene.contains`, None: no duct known) is asked of the brush at every
    sample:
    ParkRefused names the first sample outside — unless the brush is outside already where it
    starts (the duct known is not where the robot is: nothing to check against)."""
    start = np.asarray(theta_rad, dtype=float)
    goal = np.asarray(goal_rad, dtype=float)
    if goal.shape == (3,):
        goal = np.where(np.isnan(goal), start, goal)  # NaN: that joint stays where it is
    pose = np.asarray(base_pose, dtype=float)
    if start.shape != (3,) or goal.shape != (3,) or not np.all(np.isfinite([*start, *goal])):
        raise ControllerError(
            f"park: θ and the park pose must be 3 finite angles, got {start}, {goal}"
        )
    if not (math.isfinite(brush_speed_mps) and 0.001 <= brush_speed_mps <= 1.0):
        raise ControllerError(
            f"park: brush_speed_mps must be in [0.001, 1] m/s, got {brush_speed_mps}"
        )
    s = np.linspace(0.0, 1.0, PARK_SAMPLES + 1)
    points = np.array(
        [nominal.brush_position(np.array([*pose, *(start + si * (goal - start))])) for si in s]
    )
    if inside is not None and inside(points[0]):
        for si, point in zip(s, points, strict=True):
            if not inside(point):
                raise ParkRefused(
                    f"park: the brush would leave the duct at {np.round(point, 3).tolist()} m "
                    f"({100 * si:.0f} % of the way to the park pose {goal.tolist()} rad)"
                )
    dp_ds = np.linalg.norm(np.diff(points, axis=0), axis=1).max() * PARK_SAMPLES
    duration = max(0.5, dp_ds / (1.0 - PARK_BLEND) / brush_speed_mps)
    return ParkPlan(start, goal, float(t_s), float(duration))
