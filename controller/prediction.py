"""The state a torque will meet: prediction across a known delay (not in the paper, whose loop has
none). Pure math.

When the torque computed now reaches the drives k periods later than in a loop without delay
(the agent and a stock robot's effort controller talk through the robot's own Zenoh; the paper's
gains at 1 kHz sit near the sampled-data stability edge, where one period of delay already makes
the torques chatter into their limits), the law is evaluated at the state predicted for the moment
the torque takes effect: the measured state carried k periods forward through the nominal model
(eq. 5 without friction, disturbance or payload: `robot_description.DuctRobot`) under the torques
already sent and still on their way, which will act meanwhile — a Smith predictor with the model
the law already holds. The reference is sampled at the predicted time too (`t_s + k·dt`).

The nominal model alone predicts badly: the friction and d(t) it leaves out change q̇1 by as much
as the torques do in a period (paper scenario, 1 ms: arm_joint3's q̇ changed by −0.001 rad/s,
the model said −0.139), and through the law's velocity gains that error made a one-period delay
10× worse with the predictor than without (worst-joint RMS 0.071 vs 0.0073 rad: the paper
scenario in-process, each torque held back one period). So the
prediction adds the last period's **velocity residual** (`velocity_residual`): what the measured
q̇1 did beyond the nominal model under the effort the drives reported — a disturbance observer of
one period, which holds while friction and d(t) change slowly against the period. With it the
one-period delay costs nothing on Coulomb + viscous friction (RMS 1.00× the undelayed run) and
≤ 2.5× on the paper's printed friction, whose sign(q̇) jumps at each reversal.

`delay_from_effort` measures k: a ROS 2 joint state reports the effort its drives apply at the
sample; it is the torque sent k + 1 periods before (k = 0: as in-process, a torque acts from the
sample it answers). The effort values come back bit-exact through CDR.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from robot_description.compiled import UnsupportedModel, compiled_model, forward_dynamics

MAX_DELAY_PERIODS = 8


def predict_state(nominal, base_pose, q1, dq1, torques_Nm, dt_s: float, residual_dq1=None):
    """(base pose (3,), q1 (5,), q̇1 (5,)) after len(torques_Nm) periods of dt_s [s] from the
    given state, each period under its torque (k, 5) [N·m] held (semi-implicit Euler on the
    nominal eq. 5; the platform by eq. 4 at the period's mean rates), plus `residual_dq1` (5,)
    [rad/s] per period (`velocity_residual`; None: the model alone).

    Scalars for the platform and `DuctRobot._forward_dynamics_planar` for q̈1: ≈ 15 µs a
    period here, where building each period's q and rates as arrays cost ≈ 40 µs (the agent
    predicts every period, `app.robot.onboard.OnboardPlant`)."""
    x, y, theta = (float(v) for v in base_pose)
    q1 = np.array(q1, dtype=float)
    dq1 = np.array(dq1, dtype=float)
    residual = np.zeros(5) if residual_dq1 is None else np.asarray(residual_dq1, dtype=float)
    half_r = 0.5 * nominal.wheel_radius_m
    r_over_R = nominal.wheel_radius_m / nominal.wheel_separation_m
    for tau in np.asarray(torques_Nm, dtype=float).reshape(-1, 5):
        ddq1 = nominal._forward_dynamics_planar(
            x, y, math.cos(theta), math.sin(theta), q1[2], q1[3], q1[4], dq1, tau
        )
        dq1_next = dq1 + dt_s * ddq1 + residual
        mean = 0.5 * (dq1 + dq1_next)
        left, right = float(mean[0]), float(mean[1])
        forward = half_r * (left + right)
        x += dt_s * forward * math.cos(theta)
        y += dt_s * forward * math.sin(theta)
        theta += dt_s * r_over_R * (right - left)
        q1 += dt_s * mean
        dq1 = dq1_next
    return np.array([x, y, theta]), q1, dq1


def velocity_residual(nominal, base_pose, q1, dq1, dq1_now, effort_Nm, dt_s: float, periods=1):
    """The change of q̇1 (5,) [rad/s] per period that the nominal model did not explain: from
    the state one sample ago (pose (3,), q1, q̇1) to q̇1 now, `periods` periods of dt_s apart,
    under the effort (5,) [N·m] the drives reported for them."""
    theta = float(base_pose[2])
    ddq1 = nominal._forward_dynamics_planar(
        float(base_pose[0]), float(base_pose[1]), math.cos(theta), math.sin(theta),
        q1[2], q1[3], q1[4], np.asarray(dq1, dtype=float), np.asarray(effort_Nm, dtype=float),
    )  # fmt: skip
    change = np.asarray(dq1_now, dtype=float) - dq1
    return (change - periods * dt_s * ddq1) / periods


def delay_from_effort(effort_Nm, sent_Nm) -> int | None:
    """k such that the reported effort (5,) is the torque sent k + 1 periods ago — `sent_Nm`
    (n, 5), the newest last — or None if no torque or more than one matches (a robot that
    scales or clamps; a torque held constant)."""
    effort = np.asarray(effort_Nm, dtype=float)
    if effort.shape != (5,):
        return None
    sent = np.asarray(sent_Nm, dtype=float).reshape(-1, 5)
    window = sent[::-1][: MAX_DELAY_PERIODS + 1]
    matches = np.flatnonzero((window == effort).all(axis=1))
    return int(matches[0]) if len(matches) == 1 else None


@njit(cache=True, _nrt=False)
def _forward(model, x_m, y_m, theta, arm_rad, dq1, tau_Nm, out):
    """q̈1 into out: `forward_dynamics` inlined once, here (each kernel below inlining it took
    ≈ 15 s of compiling on this machine)."""
    forward_dynamics(model, x_m, y_m, math.cos(theta), math.sin(theta), arm_rad, dq1, tau_Nm, out)


@njit(cache=True)
def _predict_kernel(model, pose, q1, dq1, torques, dt_s, residual, half_r, r_over_R, out):
    """`predict_state`'s arithmetic, compiled: out (13,) = pose (3), q1 (5), q̇1 (5)."""
    x, y, theta = pose[0], pose[1], pose[2]
    q = q1.copy()
    v = dq1.copy()
    ddq1 = np.empty(5)
    arm = np.empty(3)
    for k in range(torques.shape[0]):
        arm[0], arm[1], arm[2] = q[2], q[3], q[4]
        _forward(model, x, y, theta, arm, v, torques[k], ddq1)
        left = right = 0.0
        for j in range(5):
            v_next = v[j] + dt_s * ddq1[j] + residual[j]
            mean = 0.5 * (v[j] + v_next)
            if j == 0:
                left = mean
            elif j == 1:
                right = mean
            q[j] += dt_s * mean
            v[j] = v_next
        forward = half_r * (left + right)
        x += dt_s * forward * math.cos(theta)
        y += dt_s * forward * math.sin(theta)
        theta += dt_s * r_over_R * (right - left)
    out[0], out[1], out[2] = x, y, theta
    out[3:8] = q
    out[8:13] = v


@njit(cache=True)
def _residual_kernel(model, pose, q1, dq1, dq1_now, effort, dt_s, periods, out):
    """`velocity_residual`'s arithmetic, compiled, into out (5,)."""
    arm = np.empty(3)
    arm[0], arm[1], arm[2] = q1[2], q1[3], q1[4]
    _forward(model, pose[0], pose[1], pose[2], arm, dq1, effort, out)
    for j in range(5):
        out[j] = (dq1_now[j] - dq1[j] - periods * dt_s * out[j]) / periods


def _plain(values) -> np.ndarray:
    """A writable, C-contiguous float64 copy: one type for Numba whatever comes in (a
    RobotState's read-only arrays, a ring's rows) — a second type was a second compile, in the
    first period that met it."""
    return np.array(values, dtype=np.float64, order="C")


class Predictor:
    """`predict_state` and `velocity_residual` for one nominal model, compiled
    (`robot_description.compiled`: the same algorithms as Pinocchio, tested to ≈ 1e-12) where
    the model allows, else through Pinocchio (the functions above). The agent predicts every
    period: through Pinocchio's Python binding the prediction over three periods and the
    residual took a sixth of the agent's time at 1 kHz (py-spy, 2026-12-22); compiled they take
    a few µs. Compiles (or loads from the cache) when built: not in a running loop's period.
    Not for concurrent use (the compiled model's scratch)."""

    def __init__(self, nominal):
        self.nominal = nominal
        self._half_r = 0.5 * nominal.wheel_radius_m
        self._r_over_R = nominal.wheel_radius_m / nominal.wheel_separation_m
        self._key = None
        self._model = None
        self._out13, self._out5 = np.empty(13), np.empty(5)
        self._refresh()
        if self._model is not None:  # compiled now, not in the first period that predicts
            rest = np.zeros(5)
            self.state(np.zeros(3), rest, rest, np.zeros((1, 5)), 1e-3, rest)
            self.residual(np.zeros(3), rest, rest, rest, rest, 1e-3, 1)

    def _refresh(self) -> None:
        key = (self.nominal.payload_kg, self.nominal.mass_scale)
        if key != self._key:
            try:
                self._model = compiled_model(self.nominal)
            except UnsupportedModel:
                self._model = None
            self._key = key

    def state(self, base_pose, q1, dq1, torques_Nm, dt_s: float, residual_dq1=None):
        """`predict_state` (the same arguments after `nominal`; new arrays out)."""
        self._refresh()
        if self._model is None:
            return predict_state(self.nominal, base_pose, q1, dq1, torques_Nm, dt_s, residual_dq1)
        residual = np.zeros(5) if residual_dq1 is None else residual_dq1
        out = self._out13
        _predict_kernel(
            self._model, _plain(base_pose), _plain(q1), _plain(dq1),
            _plain(torques_Nm).reshape(-1, 5), float(dt_s), _plain(residual), self._half_r,
            self._r_over_R, out,
        )  # fmt: skip
        return out[0:3].copy(), out[3:8].copy(), out[8:13].copy()

    def residual(self, base_pose, q1, dq1, dq1_now, effort_Nm, dt_s: float, periods=1):
        """`velocity_residual` (the same arguments after `nominal`; a new array out)."""
        self._refresh()
        if self._model is None:
            return velocity_residual(
                self.nominal, base_pose, q1, dq1, dq1_now, effort_Nm, dt_s, periods
            )
        _residual_kernel(
            self._model, _plain(base_pose), _plain(q1), _plain(dq1), _plain(dq1_now),
            _plain(effort_Nm), float(dt_s), int(periods), self._out5,
        )  # fmt: skip
        return self._out5.copy()
