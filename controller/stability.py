"""Sampled-data stability of the control loop: are these gains safe at this control rate?

The loop is linearised about the reference. With the computed-torque part of eq. (8) cancelling the
nominal dynamics, the tracking error obeys M̄(q) ë = −τ̄ between samples, τ̄ held over each period h
(zero-order hold). The law's linear part, eq. (15):
    τ̄ = x1 + K_v x2 + P_eff ∫x2,      K_v = Λ + K_d/δ,      P_eff = P + K1 max‖σ‖²,
- d̂ = K_d x2/(‖x2‖ + δ) is taken at its largest gain, K_d/δ at x2 = 0 (the network shrinks ‖x2‖, so
  a working network drives the robust term towards this gain; NOTES.md);
- the network's learning acts on f̂ = Ŵᵀσ like integral action on x2 with gain K1‖σ‖²
  (d f̂/dt = K1 ‖σ‖² x2 for slowly moving σ, leakage off at x2 = 0), taken at its largest ‖σ‖²;
- with the gain-limited discretisation, τ̄ = s ∘ (K_e (e + τ ė) + K_v ė + P_eff ∫x2 + h K1‖σ‖² x2),
  s and the per-joint horizons τ from `controller.law.gain_limited_scaling` at the configuration
  (the last term: f̂ = Ŵ⁺ᵀσ uses this period's update); linear in the state, included exactly.
The per-period map of the error state s = (e, ė, ∫x2) (15 numbers) is then exact for the linear
model, s⁺ = Φ(M̄) s; the loop is accepted if the spectral radius ρ(Φ) < 1 at every configuration
sampled along the reference, with a margin stated as a slowest decay rate −ln(ρ)·f ≥ σ_min
[1/s] (a margin on ρ itself would depend on the rate f). Ignored: C̄ (small at the reference's
speeds), the friction and disturbance (inputs, not feedback), the mismatch between nominal and
real masses.

What being linear misses, on the paper scenario. The printed friction m3 g cos θ̇3 on joint 3 has a
slope down to −39 N·m·s/rad, steeper than Λ3 = 27: wherever joint 3's reference speed exceeds
≈ 1 rad/s its velocity runs away within milliseconds and is pulled back — a relaxation chatter
that no fixed-gain sampled law removes at 1 kHz (at 2 kHz it mostly goes), that couples into
arm_joint2 and makes the torques chatter there (±50 N·m on joint 3), where the paper's Fig. 14
(its experiment) shows smooth torques. With Coulomb + viscous friction they are smooth. The
check accepts the paper scenario's gains at 500 Hz – 2 kHz (48 configurations) and refuses them
at 250 Hz, marginally (ρ = 1.0002: an 11 Hz mode of the network's integral action on the
wheels); run anyway, that loop misbehaves without running away — RMS errors 5–20× the 1 kHz
ones, ‖Ŵ‖ bursting to ≈ 300, 1.8 % of periods saturated — and without the printed friction it
would be fine.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controller.exceptions import UnstableGains
from controller.gains import Gains
from controller.law import STEP_GAIN_LIMIT, gain_limited_scaling
from controller.reference import Reference
from robot_description import DuctRobot

MIN_DECAY_RATE_PER_S = 0.01  # σ_min: the slowest mode must decay at least this fast
N_CONFIGURATIONS = 48


def period_map(
    M_bar: np.ndarray,
    gains: Gains,
    dt_s: float,
    *,
    robust: bool,
    learning_gain: float,
    discretisation: str = "gain-limited",
    step_gain_limit: float = STEP_GAIN_LIMIT,
) -> np.ndarray:
    """Φ (15, 15): s⁺ = Φ s for s = (e, ė, ∫x2), one period dt_s of the linearised loop.

    learning_gain: K1 max‖σ‖² (0 without the network). robust: include K_d/δ.
    "gain-limited": τ̄ = s ∘ (K_e (e + τ ė) + K_v ė + P_eff ∫x2 + h K1‖σ‖² x2) with s, τ from
    `gain_limited_scaling` (the last term: f̂ = Ŵ⁺ᵀσ uses this period's update); "explicit":
    s = 1, τ = 0 and the previous Ŵ.
    """
    n = 5
    K_v = gains.Lambda + (gains.K_d / gains.delta if robust else 0.0)
    K_e = 1.0 + gains.alpha * K_v
    P_eff = gains.P + learning_gain
    M_inv = np.linalg.inv(M_bar)
    if discretisation == "gain-limited":
        extra = dt_s * learning_gain
        K_loop = K_v + extra
        scale, th, _ = gain_limited_scaling(
            M_bar, K_loop, 1.0 + gains.alpha * K_loop, dt_s, step_gain_limit
        )
    else:
        extra, scale, th = 0.0, np.ones(n), np.zeros(n)
    feedback = scale[:, None] * np.hstack(
        [np.diag(K_e + gains.alpha * extra), np.diag(K_e * th + K_v + extra), np.diag(P_eff)]
    )
    identity = np.eye(n)
    Phi = np.zeros((3 * n, 3 * n))
    Phi[0:n, 0:n] = identity
    Phi[0:n, n : 2 * n] = dt_s * identity
    Phi[0:n] -= 0.5 * dt_s**2 * M_inv @ feedback
    Phi[n : 2 * n, n : 2 * n] = identity
    Phi[n : 2 * n] -= dt_s * M_inv @ feedback
    Phi[2 * n :, 0:n] = dt_s * gains.alpha * identity
    Phi[2 * n :, n : 2 * n] = dt_s * identity
    Phi[2 * n :, 2 * n :] = identity
    return Phi


@dataclass(frozen=True)
class StabilityReport:
    rate_hz: float
    spectral_radius: float
    worst_time_s: float  # where along the reference ρ was largest
    min_decay_rate_per_s: float = MIN_DECAY_RATE_PER_S

    @property
    def decay_rate_per_s(self) -> float:
        """−ln(ρ)·f [1/s]: how fast the slowest mode decays (negative: it grows)."""
        return -float(np.log(self.spectral_radius)) * self.rate_hz

    @property
    def stable(self) -> bool:
        return self.decay_rate_per_s >= self.min_decay_rate_per_s

    def reason(self) -> str:
        verdict = "stable" if self.stable else "UNSTABLE"
        return (
            f"{verdict} at {self.rate_hz:g} Hz: the sampled loop linearised about the "
            f"reference has spectral radius {self.spectral_radius:.6f} (slowest mode decays "
            f"at {self.decay_rate_per_s:.3g}/s, required ≥ {self.min_decay_rate_per_s:g}/s), "
            f"worst at t = {self.worst_time_s:.2f} s of the reference"
        )


def check_gains(
    gains: Gains,
    rate_hz: float,
    nominal: DuctRobot,
    reference: Reference,
    duration_s: float,
    *,
    robust: bool,
    learning_gain: float,
    discretisation: str = "gain-limited",
    min_decay_rate_per_s: float = MIN_DECAY_RATE_PER_S,
    step_gain_limit: float = STEP_GAIN_LIMIT,
) -> StabilityReport:
    """ρ(Φ) over configurations sampled along the reference over [0, duration_s)."""
    dt_s = 1.0 / rate_hz
    r, R = nominal.wheel_radius_m, nominal.wheel_separation_m
    worst, worst_t = 0.0, 0.0
    for t in np.linspace(0.0, duration_s, N_CONFIGURATIONS, endpoint=False):
        sample = reference.sample(float(t))
        theta = r / R * (sample.q1d[1] - sample.q1d[0])  # heading does not change M̄
        q = np.concatenate([[0.0, 0.0, theta], sample.q1d[2:]])
        Phi = period_map(
            nominal.mass_matrix(q),
            gains,
            dt_s,
            robust=robust,
            learning_gain=learning_gain,
            discretisation=discretisation,
            step_gain_limit=step_gain_limit,
        )
        rho = float(np.max(np.abs(np.linalg.eigvals(Phi))))
        if rho > worst:
            worst, worst_t = rho, float(t)
    return StabilityReport(float(rate_hz), worst, worst_t, min_decay_rate_per_s)


def require_stable(report: StabilityReport) -> StabilityReport:
    """Return the report if stable; raise UnstableGains with its reason otherwise."""
    if not report.stable:
        raise UnstableGains(
            report.reason() + ": refused before reaching the loop; lower Λ, K_d/δ "
            "or K1, or raise the control rate"
        )
    return report
