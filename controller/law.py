"""The adaptive robust control law of the paper, eq. (6)–(18), as pure functions of explicit state.

Per control period h, with the measured state (q, q̇1), the reference sample (q1d, q̇1d, q̈1d), the
gains and the controller state (Ŵ, ∫x2):

    e = q1d − q1,  x1 = e,  x2 = ė + α e                                   (6)–(7)
    f̂ = Ŵᵀ σ(u)                                                             (13)
    d̂ = K_d x2 / (‖x2‖ + δ)                                                  (16), boundary layer δ
    τ̄ = x1 + Λ x2 + f̂ + P ∫x2 + d̂                                           (15)
    τ = M̄(q) q̈1d + C̄(q, q̇) q̇1d + Ḡ(q) + τ̄        (B̄ = I)                   (8)
    Ŵ⁺ = exact solution over h of Ŵ̇ = K1 σ x2ᵀ − μ ‖x2‖ Ŵ                   (18)
    ∫x2⁺ = ∫x2 + h x2

Departures from the printed law, each for the sampled-data loop (README "Controller"):
- δ > 0: the printed d̂ = K_d x2/‖x2‖ is discontinuous at x2 = 0 and chatters at any finite rate.
- Eq. (18) is integrated exactly for σ, x2 held over the period:
  Ŵ⁺ = a Ŵ + (1 − a)/(μ‖x2‖) K1 σ x2ᵀ, a = exp(−μ‖x2‖h). The leakage can never overshoot
  (forward Euler is unstable once μ‖x2‖h > 2) and ‖Ŵ‖ stays bounded by K1 max‖σ‖ / μ.
- `discretisation="predictive"` (default): the terms x1, Λ x2 and d̂ are evaluated at the error the
  nominal model predicts for the middle of the hold, t + θh with θ = ½, given the torque being
  computed (a 5×5 solve; see `auxiliary_torque`). The zero-order hold delays the loop by about
  half a period on average; with the paper's Λ on this light arm (Λ M̄⁻¹ ≈ 1900 s⁻¹ on joint 3)
  that delay makes the printed, explicit evaluation unstable below ≈ 2 kHz. As h → 0 both agree.
  `discretisation="explicit"` evaluates everything at the sample, as printed.
- Torque saturates at the URDF effort limits; ∫x2 is frozen on a saturated joint (anti-windup).

The baseline is this law without f̂ and d̂: PID + computed torque with the same α, Λ, P, and the
same discretisation.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np
from scipy.linalg.lapack import dposv

from controller.exceptions import InvalidGain
from controller.gains import Gains
from controller.rbf import Network, network_input
from controller.reference import ReferenceSample
from robot_description import DuctRobot

Discretisation = Literal["predictive", "explicit"]
PREDICTION_FRACTION = 0.5  # θ: predict the error at the middle of the hold


class Measurement(Protocol):
    """What the law reads of the robot: q (6,), q1 (5,), q̇1 (5,) (e.g. bridge's RobotState)."""

    q: np.ndarray
    q1: np.ndarray
    dq1: np.ndarray


@dataclass(frozen=True)
class ControllerState:
    """What the controller carries from one period to the next.

    W_hat: Ŵ (k, 5), the network's output weights (eq. 13); zero at the start (the paper).
    integral_x2: ∫x2 (5,) [rad].
    """

    W_hat: np.ndarray
    integral_x2: np.ndarray

    @classmethod
    def initial(cls, n_hidden: int) -> ControllerState:
        return cls(np.zeros((n_hidden, 5)), np.zeros(5))


@dataclass(frozen=True)
class ControlOutput:
    """One period's command and the signals behind it, all (5,) in q1 order unless noted."""

    tau_cmd_Nm: np.ndarray  # after saturation: what is sent
    tau_unsaturated_Nm: np.ndarray
    saturated: np.ndarray  # bool (5,): the joint hit its effort limit
    e: np.ndarray  # q1d − q1 [rad]
    de: np.ndarray  # q̇1d − q̇1 [rad/s]
    x2: np.ndarray  # ė + α e [rad/s]
    f_hat_Nm: np.ndarray  # Ŵᵀσ
    d_hat_Nm: np.ndarray  # K_d x2 / (‖x2‖ + δ), at the evaluation point
    tau_bar_Nm: np.ndarray  # τ̄ of eq. (15)
    weight_norm: float  # ‖Ŵ‖ (Frobenius) after the update


def tracking_errors(ref: ReferenceSample, q1, dq1, alpha: float):
    """e, ė, x2 of eq. (6)–(7): e = q1d − q1, x2 = ė + α e. Shapes (5,)."""
    e = ref.q1d - q1
    de = ref.dq1d - dq1
    return e, de, de + alpha * e


def robust_gain(x2: np.ndarray, K_d: np.ndarray, delta: float) -> np.ndarray:
    """K_d / (‖x2‖ + δ) (5,): d̂ = robust_gain ∘ x2 is eq. (16) with a boundary layer δ."""
    return K_d / (float(np.linalg.norm(x2)) + delta)


def adapt_weights(
    W_hat: np.ndarray, sigma: np.ndarray, x2: np.ndarray, K1: float, mu: float, dt_s: float
) -> np.ndarray:
    """Ŵ after one period of eq. (18), Ŵ̇ = K1 σ x2ᵀ − μ ‖x2‖ Ŵ, with σ, x2 held (exact).

    W_hat (k, 5), sigma (k,), x2 (5,). Stable for any μ‖x2‖h: the decay a = exp(−μ‖x2‖h) ∈ (0, 1].
    """
    rate = mu * float(np.linalg.norm(x2))
    if rate * dt_s < 1e-12:
        return W_hat + dt_s * K1 * np.outer(sigma, x2)
    decay = np.exp(-rate * dt_s)
    return decay * W_hat + ((1.0 - decay) / rate * K1) * np.outer(sigma, x2)


def auxiliary_torque(
    gains: Gains,
    e: np.ndarray,
    de: np.ndarray,
    f_hat: np.ndarray,
    integral_x2: np.ndarray,
    robust: np.ndarray,
    M_bar: np.ndarray,
    horizon_s: float,
) -> tuple[np.ndarray, np.ndarray]:
    """τ̄ of eq. (15) and the d̂ inside it, with x1, x2 taken at the predicted error.

    robust: K_d/(‖x2‖+δ) (5,) or zeros (baseline). horizon_s = θh (0 = explicit, as printed).
    With K_v = Λ + robust and y = M̄⁻¹ τ̄ (the nominal error acceleration is −y), the error at
    t + θh is e_p = e + θh ė − ½(θh)² y, ė_p = ė − θh y, and
        τ̄ = e_p + K_v (ė_p + α e_p) + P ∫x2 + f̂
    is linear in y: (M̄ + D) y = K_e (e + θh ė) + K_v ė + P ∫x2 + f̂, τ̄ = M̄ y, with
    K_e = 1 + α K_v and D = diag(½ K_e (θh)² + K_v θh). Returns (τ̄, d̂ = robust ∘ x2_p).
    """
    K_v = gains.Lambda + robust
    K_e = 1.0 + gains.alpha * K_v
    rhs = K_e * (e + horizon_s * de) + K_v * de + gains.P * integral_x2 + f_hat
    if horizon_s == 0.0:
        return rhs, robust * (de + gains.alpha * e)
    D = 0.5 * K_e * horizon_s**2 + K_v * horizon_s
    _, y, info = dposv(M_bar + np.diag(D), rhs, lower=0)
    if info != 0:
        raise np.linalg.LinAlgError(f"M̄ + D not positive definite (info {info})")
    de_p = de - horizon_s * y
    e_p = e + horizon_s * de - 0.5 * horizon_s**2 * y
    return M_bar @ y, robust * (de_p + gains.alpha * e_p)


class AdaptiveRobustController:
    """The paper's controller (use_network, use_robust) or its baseline (neither).

    Holds what does not change during a run: the network's shape, the nominal model, the control
    period and the effort limits. Gains and state are passed in and returned, so the loop can
    swap gains between periods. The nominal model is the controller's own `DuctRobot` (no
    payload, no friction, no disturbance).
    """

    def __init__(
        self,
        network: Network | None,
        nominal: DuctRobot,
        *,
        rate_hz: float,
        use_network: bool = True,
        use_robust: bool = True,
        discretisation: Discretisation = "predictive",
        prediction_fraction: float = PREDICTION_FRACTION,
    ):
        if not (np.isfinite(rate_hz) and 10.0 <= rate_hz <= 100_000.0):
            raise InvalidGain(f"rate_hz must be in [10, 100000] Hz, got {rate_hz}")
        if discretisation not in ("predictive", "explicit"):
            raise InvalidGain(
                f"discretisation must be 'predictive' or 'explicit', got {discretisation!r}"
            )
        if use_network and network is None:
            raise InvalidGain("use_network needs a network")
        self.network = network
        self.nominal = nominal
        self.rate_hz = float(rate_hz)
        self.dt_s = 1.0 / self.rate_hz
        self.use_network = use_network
        self.use_robust = use_robust
        self.discretisation = discretisation
        if not (np.isfinite(prediction_fraction) and 0.0 <= prediction_fraction <= 2.0):
            raise InvalidGain(f"prediction_fraction must be in [0, 2], got {prediction_fraction}")
        self.prediction_fraction = prediction_fraction if discretisation == "predictive" else 0.0
        self.horizon_s = self.prediction_fraction * self.dt_s
        self.effort_limit_Nm = nominal.limits.effort_Nm
        self.name = "arc" if (use_network or use_robust) else "baseline"

    @property
    def n_hidden(self) -> int:
        return self.network.n_hidden if self.network is not None else 0

    def initial_state(self) -> ControllerState:
        return ControllerState.initial(self.n_hidden)

    def step(
        self,
        state: ControllerState,
        gains: Gains,
        measured: Measurement,
        ref: ReferenceSample,
        *,
        adapt: bool = True,
    ) -> tuple[ControllerState, ControlOutput]:
        """One control period: the command for `measured` and the next controller state.

        adapt=False freezes Ŵ and ∫x2 (used when the link to the robot is lost).
        """
        q = measured.q
        e, de, x2 = tracking_errors(ref, measured.q1, measured.dq1, gains.alpha)
        M_bar, C_bar, G_bar = self.nominal.reduced_dynamics(q, measured.dq1)

        if self.use_network:
            dq = np.concatenate([self.nominal.base_velocity(q[2], measured.dq1), measured.dq1[2:]])
            sigma = self.network.features(
                network_input(self.network.inputs, q, dq, ref.q1d, ref.dq1d)
            )
            f_hat = state.W_hat.T @ sigma
        else:
            sigma, f_hat = None, np.zeros(5)
        robust = robust_gain(x2, gains.K_d, gains.delta) if self.use_robust else np.zeros(5)

        tau_bar, d_hat = auxiliary_torque(
            gains, e, de, f_hat, state.integral_x2, robust, M_bar, self.horizon_s
        )
        tau = M_bar @ ref.ddq1d + C_bar @ ref.dq1d + G_bar + tau_bar  # eq. (8), B̄ = I
        limit = self.effort_limit_Nm
        tau_cmd = np.clip(tau, -limit, limit)
        saturated = np.abs(tau) > limit

        W_hat, integral = state.W_hat, state.integral_x2
        if adapt:
            if self.use_network:
                W_hat = adapt_weights(W_hat, sigma, x2, gains.K1, gains.mu, self.dt_s)
            integral = integral + np.where(saturated, 0.0, self.dt_s * x2)
        new_state = ControllerState(W_hat, integral)
        output = ControlOutput(
            tau_cmd, tau, saturated, e, de, x2, f_hat, d_hat, tau_bar, float(np.linalg.norm(W_hat))
        )
        return new_state, output
