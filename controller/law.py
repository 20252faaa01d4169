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

Departures from the printed law, each for the sampled-data loop (README "The model and its
departures from the paper"):
- δ > 0: the printed d̂ = K_d x2/‖x2‖ is discontinuous at x2 = 0 and chatters at any finite rate.
- Eq. (18) is integrated exactly for σ, x2 held over the period:
  Ŵ⁺ = a Ŵ + (1 − a)/(μ‖x2‖) K1 σ x2ᵀ, a = exp(−μ‖x2‖h). The leakage can never overshoot
  (forward Euler is unstable once μ‖x2‖h > 2) and ‖Ŵ‖ stays bounded by K1 max‖σ‖ / μ.
- `discretisation="gain-limited"` (default): each joint evaluates x1, Λ x2 and d̂ at its own
  nominal prediction of its error a horizon τ_j ahead, the shortest horizons that keep the sampled
  loop's per-period velocity gains h·eig(M̄⁻¹K_v) ≤ g_max = 1.9 (`gain_limited_scaling`). With the
  paper's Λ on this light arm (1/(M̄⁻¹)_jj ≈ 0.014 kg·m² on joint 3), the printed, explicit
  evaluation has per-period gains up to ≈ 3 at 1 kHz, beyond the limit 2 of a zero-order-hold loop,
  and diverges below ≈ 2 kHz. τ_j = 0 — exactly the printed law — wherever the explicit gain is
  within the limit (every joint from ≈ 2 kHz up). Predicting with each joint's own inertia keeps
  τ̄ free of inertial coupling, as the printed τ̄ is. And f̂ = Ŵ⁺ᵀσ uses this period's weight update
  (backward Euler in Ŵ): the learning acts as integral action of gain ≈ K1‖σ‖² on x2, which the
  previous Ŵ would delay by a period; its h K1‖σ‖² x2 is counted in K_v. Both differences vanish
  as h → 0. `discretisation="explicit"` evaluates everything at the sample with the previous Ŵ,
  as printed.
- Torque saturates at the URDF effort limits; ∫x2 is frozen on a saturated joint (anti-windup).

The baseline is this law without f̂ and d̂: PID + computed torque with the same α, Λ, P, and the
same discretisation.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np
from scipy.linalg.lapack import dgesv as _dgesv
from scipy.linalg.lapack import dsyevd as _dsyevd

from controller.exceptions import InvalidGain
from controller.gains import Gains
from controller.law_compiled import law_step, pack_gains, pack_law
from controller.rbf import Network, network_input
from controller.reference import ReferenceSample
from robot_description import DuctRobot
from robot_description.model import is_plain_finite_state

Discretisation = Literal["gain-limited", "explicit"]
DISCRETISATIONS = ("gain-limited", "explicit")
_ONES, _ZEROS = np.ones(5), np.zeros(5)
_EYE = np.eye(5)
ENGINES = ("compiled", "python")
STEP_GAIN_LIMIT = 1.9  # g: largest nominal per-period velocity gain h K_v/m ("gain-limited")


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


def _norm(x: np.ndarray) -> float:
    """‖x‖ (Frobenius for a matrix) as `np.linalg.norm` computes it, √(x·x), in fewer calls."""
    x = x.ravel(order="K")
    return math.sqrt(x.dot(x))


def robust_gain(x2: np.ndarray, K_d: np.ndarray, delta: float) -> np.ndarray:
    """K_d / (‖x2‖ + δ) (5,): d̂ = robust_gain ∘ x2 is eq. (16) with a boundary layer δ."""
    return K_d / (float(np.linalg.norm(x2)) + delta)


def adapt_weights(
    W_hat: np.ndarray, sigma: np.ndarray, x2: np.ndarray, K1: float, mu: float, dt_s: float
) -> np.ndarray:
    """Ŵ after one period of eq. (18), Ŵ̇ = K1 σ x2ᵀ − μ ‖x2‖ Ŵ, with σ, x2 held (exact).

    W_hat (k, 5), sigma (k,), x2 (5,). Stable for any μ‖x2‖h: the decay a = exp(−μ‖x2‖h) ∈ (0, 1].
    """
    return _adapt_weights(W_hat, sigma, x2, float(np.linalg.norm(x2)), K1, mu, dt_s)


def _adapt_weights(W_hat, sigma, x2, norm_x2: float, K1: float, mu: float, dt_s: float):
    """`adapt_weights` given ‖x2‖."""
    rate = mu * norm_x2
    if rate * dt_s < 1e-12:
        return W_hat + dt_s * K1 * (sigma[:, None] * x2)  # σ x2ᵀ, as np.outer forms it
    decay = np.exp(-rate * dt_s)
    return decay * W_hat + ((1.0 - decay) / rate * K1) * (sigma[:, None] * x2)


def gain_limited_scaling(
    M_bar: np.ndarray, K_v: np.ndarray, K_e: np.ndarray, dt_s: float, step_gain_limit: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gain scaling s, prediction horizons τ [s] and inertias m of "gain-limited", each (5,).

    Joint j evaluates its own x1, Λx2 and d̂ at the error predicted τ_j ahead by its own nominal
    dynamics m_j ë_j = −τ̄_j, m_j = 1/(M̄⁻¹)_jj (its inertia with the other joints free). That
    scales its explicit τ̄_j by s_j = m_j / (m_j + D_j), D_j = ½ K_e,j τ_j² + K_v,j τ_j, and the
    nominal sampled loop's error rate evolves, per period h of zero-order hold, as
    ė⁺ ≈ (I − h M̄⁻¹ diag(s K_v)) ė. Explicit evaluation (s = 1, as printed) has per-period gains
    h·eig(M̄⁻¹K_v) up to ≈ 3 on the light arm at 1 kHz with the paper's Λ, beyond the limit 2
    (period-2 divergence). The horizons are the shortest that keep every gain ≤ g_max < 2:

        s_j = min(1, g_max / g_j⁰),  g_j⁰ = h K_v,j / m_j    each joint on its own, then
        s_j ← s_j · min(1, g_max / g(s))   for the coupled arm, on the fast joints g_j⁰ > g_max/2
                                           (three passes), then once on all joints if needed,

    g(s) = h λ_max((sK_v)^½ M̄⁻¹ (sK_v)^½) being the largest per-period gain,
    and τ_j ≥ 0 solves D_j = m_j (1/s_j − 1). s = 1, τ = 0 (exactly the printed law) on the
    joints whose explicit gain is within the limit (unless the last, uniform step is needed),
    and on all joints once h ≤ g_max / λ_max(M̄⁻¹K_v) (here from ≈ 2 kHz up).
    """
    # M̄⁻¹ and the eigenvalues by the LAPACK routines numpy.linalg.inv and eigvalsh call (dgesv
    # on I, dsyevd on the lower triangle), without their wrappers' overhead: the same numbers.
    _, _, M_inv, info = _dgesv(M_bar, _EYE)
    if info != 0:
        raise np.linalg.LinAlgError("Singular matrix")
    m = 1.0 / M_inv.diagonal()

    def largest_gain(scale):
        k = np.sqrt(scale * K_v)
        G = k[:, None] * M_inv * k  # a temporary, in M_inv's (Fortran) order: no copy
        eigenvalues, _, info = _dsyevd(G, compute_v=0, lower=1, overwrite_a=1)
        if info != 0:
            raise np.linalg.LinAlgError("Eigenvalues did not converge")
        return dt_s * float(eigenvalues[-1])

    explicit_gain = dt_s * K_v / m
    scale = np.minimum(1.0, step_gain_limit / explicit_gain)
    fast = explicit_gain > 0.5 * step_gain_limit  # the joints that make the coupled mode
    gain = None  # largest_gain(scale), while scale is unchanged
    if fast.any():
        for _ in range(3):
            if gain is None:
                gain = largest_gain(scale)
            factor = min(1.0, step_gain_limit / gain)
            if factor != 1.0:
                np.multiply(scale, factor, out=scale, where=fast)  # scale[fast] *= factor
                gain = None
    if gain is None:
        gain = largest_gain(scale)
    scale *= min(1.0, step_gain_limit / gain)
    D = m * (1.0 / scale - 1.0)
    horizon = 2.0 * D / (K_v + np.sqrt(K_v**2 + 2.0 * K_e * D))  # root of ½K_e τ² + K_v τ = D
    return scale, horizon, m


def auxiliary_torque(
    gains: Gains,
    e: np.ndarray,
    de: np.ndarray,
    f_hat: np.ndarray,
    integral_x2: np.ndarray,
    robust: np.ndarray,
    scale: np.ndarray,
    horizon_s: np.ndarray,
    m: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """τ̄ of eq. (15) and the d̂ inside it, each joint's x1, x2 taken at its predicted error.

    robust: K_d/(‖x2‖+δ) (5,), or zeros (baseline). With K_v = Λ + robust, K_e = 1 + α K_v and
    joint j's nominal error dynamics m_j ë_j = −τ̄_j over its horizon τ_j (`gain_limited_scaling`):
    e_p = e + τ ė − ½ τ² y, ė_p = ė − τ y, y = τ̄ / m, and
        τ̄ = e_p + K_v (ė_p + α e_p) + P ∫x2 + f̂  ⇔  τ̄ = s ∘ (K_e (e + τ ė) + K_v ė + P ∫x2 + f̂),
    s = m / (m + ½ K_e τ² + K_v τ). Returns (τ̄, d̂ = robust ∘ x2_p). scale = 1, horizon = 0 is the
    explicit, printed eq. (15). No inertial coupling (a coupled prediction M̄(M̄ + D)⁻¹ would feed
    the light joint 3's corrections into joint 2's torque).
    """
    K_v = gains.Lambda + robust
    K_e = 1.0 + gains.alpha * K_v
    rhs = K_e * (e + horizon_s * de) + K_v * de + gains.P * integral_x2 + f_hat
    tau_bar = scale * rhs
    y = tau_bar / m
    de_p = de - horizon_s * y
    e_p = e + horizon_s * de - 0.5 * horizon_s**2 * y
    return tau_bar, robust * (de_p + gains.alpha * e_p)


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
        discretisation: Discretisation = "gain-limited",
        step_gain_limit: float = STEP_GAIN_LIMIT,
        engine: str = "compiled",
    ):
        if not (np.isfinite(rate_hz) and 10.0 <= rate_hz <= 100_000.0):
            raise InvalidGain(f"rate_hz must be in [10, 100000] Hz, got {rate_hz}")
        if discretisation not in DISCRETISATIONS:
            raise InvalidGain(
                f"discretisation must be one of {list(DISCRETISATIONS)}, got {discretisation!r}"
            )
        if not (np.isfinite(step_gain_limit) and 0.0 < step_gain_limit < 2.0):
            raise InvalidGain(f"step_gain_limit must be in (0, 2), got {step_gain_limit}")
        self.step_gain_limit = float(step_gain_limit)
        if use_network and network is None:
            raise InvalidGain("use_network needs a network")
        self.network = network
        self.nominal = nominal
        self.rate_hz = float(rate_hz)
        self.dt_s = 1.0 / self.rate_hz
        self.use_network = use_network
        self.use_robust = use_robust
        self.discretisation = discretisation
        self.effort_limit_Nm = nominal.limits.effort_Nm
        self._negative_limit_Nm = -self.effort_limit_Nm
        self.name = "arc" if (use_network or use_robust) else "baseline"
        if engine not in ENGINES:
            raise InvalidGain(f"engine must be one of {list(ENGINES)}, got {engine!r}")
        # "compiled": `step` runs `controller.law_compiled.law_step` (the same law in Numba) when
        # the network and model have a compiled form; "python" always runs the code below.
        self._compiled = pack_law(self) if engine == "compiled" else None
        self.engine = "compiled" if self._compiled is not None else "python"
        self._packed_gains: tuple | None = None  # (gains, pack_gains(gains)) last used

    def with_engine(self, engine: str) -> AdaptiveRobustController:
        """This controller with `engine` ("compiled" or "python"): the same law, network and
        model; a `ControllerState` of one steps the other (the two are held to 1e-10)."""
        if engine not in ENGINES:
            raise InvalidGain(f"engine must be one of {list(ENGINES)}, got {engine!r}")
        other = copy.copy(self)
        other._compiled = pack_law(other) if engine == "compiled" else None
        other.engine = "compiled" if other._compiled is not None else "python"
        other._packed_gains = None
        return other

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
        q, dq1 = measured.q, measured.dq1
        if self._compiled is not None and is_plain_finite_state(q, dq1):
            return self._step_compiled(state, gains, measured, ref, adapt)
        e, de, x2 = tracking_errors(ref, measured.q1, dq1, gains.alpha)
        M_bar, C_bar, G_bar = self.nominal._reduced_dynamics_fast(q, dq1)
        norm_x2 = _norm(x2)

        if self.use_network:
            inputs = self.network.inputs
            dq = (
                None  # the "reference" input does not read q, q̇
                if inputs == "reference"
                else np.concatenate([self.nominal.base_velocity(q[2], dq1), dq1[2:]])
            )
            sigma = self.network.features(network_input(inputs, q, dq, ref.q1d, ref.dq1d))
            W_next = (
                _adapt_weights(state.W_hat, sigma, x2, norm_x2, gains.K1, gains.mu, self.dt_s)
                if adapt
                else state.W_hat
            )
            # "gain-limited" updates first, then uses: f̂ = Ŵ⁺ᵀσ (backward Euler in Ŵ). The
            # old Ŵ delays the learning, an integral action of gain ≈ K1‖σ‖², by a period.
            f_hat = (W_next if self.discretisation == "gain-limited" else state.W_hat).T @ sigma
        else:
            f_hat, W_next = np.zeros(5), state.W_hat
        robust = gains.K_d / (norm_x2 + gains.delta) if self.use_robust else np.zeros(5)
        if self.discretisation == "gain-limited":
            # Velocity gain of the sampled loop: Λ + d̂'s K_d/(‖x2‖+δ) + the network's, since
            # f̂ = Ŵ⁺ᵀσ holds h K1 ‖σ‖² x2 from this period's update.
            K_v = gains.Lambda + robust
            if self.use_network and adapt:
                K_v = K_v + self.dt_s * gains.K1 * float(sigma @ sigma)
            scale, horizon, m = gain_limited_scaling(
                M_bar, K_v, 1.0 + gains.alpha * K_v, self.dt_s, self.step_gain_limit
            )
        else:
            scale, horizon, m = _ONES, _ZEROS, _ONES
        tau_bar, d_hat = auxiliary_torque(
            gains, e, de, f_hat, state.integral_x2, robust, scale, horizon, m
        )
        tau = M_bar @ ref.ddq1d + C_bar @ ref.dq1d + G_bar + tau_bar  # eq. (8), B̄ = I
        limit = self.effort_limit_Nm
        tau_cmd = np.minimum(np.maximum(tau, self._negative_limit_Nm), limit)  # np.clip's result
        saturated = np.abs(tau) > limit

        W_hat, integral = W_next, state.integral_x2
        if adapt:
            integral = integral + np.where(saturated, 0.0, self.dt_s * x2)
        new_state = ControllerState(W_hat, integral)
        output = ControlOutput(
            tau_cmd, tau, saturated, e, de, x2, f_hat, d_hat, tau_bar, _norm(W_hat)
        )
        return new_state, output

    def _step_compiled(self, state, gains, measured, ref, adapt):
        """`step` by `controller.law_compiled.law_step`."""
        packed = self._packed_gains
        if packed is None or packed[0] is not gains:
            packed = self._packed_gains = (gains, pack_gains(gains))
        W_hat = state.W_hat
        if not (W_hat.flags.c_contiguous and W_hat.dtype == np.float64):
            W_hat = np.ascontiguousarray(W_hat, dtype=float)
        (tau_cmd, tau, saturated, e, de, x2, f_hat, d_hat, tau_bar, W_next, integral, norm) = (
            law_step(
                self._compiled, packed[1], measured.q, measured.q1, measured.dq1,
                ref.q1d, ref.dq1d, ref.ddq1d, W_hat, state.integral_x2, adapt,
            )
        )  # fmt: skip
        output = ControlOutput(tau_cmd, tau, saturated, e, de, x2, f_hat, d_hat, tau_bar, norm)
        return ControllerState(W_next, integral), output
