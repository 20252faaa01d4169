"""Controller gains: a frozen dataclass validated on construction, and the paper's presets.

Every vector is in q1 order (θL, θR, θ1, θ2, θ3). Units follow from eq. (15): τ̄ [N·m] =
x1 + Λ x2 + f̂ + P ∫x2 + d̂ with x1 = e [rad], x2 = ė + α e [rad/s]; so Λ is in N·m·s/rad,
P in N·m/rad, K_d in N·m, δ (the boundary layer of d̂) in rad/s, α and μ in 1/s (μ‖x2‖ is a rate).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from controller.exceptions import InvalidGain

N_JOINTS = 5


def _positive_vector(name: str, value, *, allow_zero: bool = False) -> np.ndarray:
    array = np.asarray(value, dtype=float)
    if array.shape == ():
        array = np.full(N_JOINTS, float(array))
    if array.shape != (N_JOINTS,):
        raise InvalidGain(
            f"{name} must be a number or {N_JOINTS} numbers (the diagonal, q1 order), got shape "
            f"{array.shape}"
        )
    if not np.all(np.isfinite(array)):
        raise InvalidGain(f"{name} must be finite, got {array.tolist()}")
    if np.any(array < 0) or (not allow_zero and np.any(array == 0)):
        bound = "≥ 0" if allow_zero else "> 0 (positive definite)"
        raise InvalidGain(f"{name} must be diagonal with every entry {bound}, got {array.tolist()}")
    array.setflags(write=False)
    return array


def _positive_scalar(name: str, value, upper: float) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise InvalidGain(f"{name} must be a number, got {value!r}") from None
    if not (np.isfinite(number) and 0.0 < number <= upper):
        raise InvalidGain(f"{name} must be in (0, {upper:g}], got {value!r}")
    return number


@dataclass(frozen=True)
class Gains:
    """Gains of the adaptive robust law, eq. (15)–(18), with the boundary layer δ of d̂.

    alpha: α of eq. (7), x2 = ė + α e [1/s], > 0.
    Lambda: diagonal of Λ (5,) [N·m·s/rad], positive definite.
    P: diagonal of P (5,) [N·m/rad], positive definite (integral action on x2).
    K_d: diagonal of K_d (5,) [N·m], robust term d̂ = K_d x2 / (‖x2‖ + δ), ≥ 0.
    delta: boundary layer δ [rad/s], > 0 (the paper's d̂ = K_d x2/‖x2‖ is δ = 0; NOTES.md).
    mu: leakage μ of eq. (18) [1/s per rad/s... so μ‖x2‖ in 1/s], > 0.
    K1: learning rate of eq. (18), > 0 — a scalar here (the paper's 5×15 "random" K1 does not
        fit Ŵ̇ = K1 σ x2ᵀ; NOTES.md).
    """

    alpha: float
    Lambda: np.ndarray
    P: np.ndarray
    K_d: np.ndarray
    delta: float
    mu: float
    K1: float

    def __post_init__(self):
        set_ = object.__setattr__
        set_(self, "alpha", _positive_scalar("alpha", self.alpha, 1e4))
        set_(self, "Lambda", _positive_vector("Lambda", self.Lambda))
        set_(self, "P", _positive_vector("P", self.P))
        set_(self, "K_d", _positive_vector("K_d", self.K_d, allow_zero=True))
        set_(self, "delta", _positive_scalar("delta", self.delta, 1e4))
        set_(self, "mu", _positive_scalar("mu", self.mu, 1e4))
        set_(self, "K1", _positive_scalar("K1", self.K1, 1e6))

    def replace(self, **changes) -> Gains:
        """A new validated Gains with some fields changed."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, float | list[float]]:
        return {
            f.name: (v.tolist() if isinstance(v := getattr(self, f.name), np.ndarray) else v)
            for f in dataclasses.fields(self)
        }

    def __eq__(self, other) -> bool:
        return isinstance(other, Gains) and self.to_dict() == other.to_dict()

    def __hash__(self) -> int:
        return hash(repr(self.to_dict()))


# Sec. 5.1 (simulation): α, μ, Λ, P. The simulation gives no K_d: Sec. 5.2's is used. The paper
# has δ = 0 (d̂ = K_d x2/‖x2‖, which chatters) and K1 = random('unif', 0, 0.5, 5, 15), which does
# not fit eq. (18): δ = 2 (the thinnest layer an independent study found bounded at 1 kHz,
# NOTES.md) and K1 = 0.25 (that distribution's mean) stand in. With K1/μ this small the network
# learns almost nothing (NOTES.md); "sim-tuned" below is the set that works.
PAPER_SIM = Gains(
    alpha=13.0,
    Lambda=(1.5, 1.95, 3.18, 15.0, 27.0),
    P=(2.6132, 3.6721, 7.5628, 15.7323, 30.12),
    K_d=(5.0, 6.5, 10.7, 17.0, 30.0),
    delta=2.0,
    mu=12.0,
    K1=0.25,
)

# Sec. 5.2 (experiment).
PAPER_EXP = Gains(
    alpha=18.76,
    Lambda=(2.79, 1.95, 3.56, 16.78, 29.23),
    P=(2.851, 3.676, 8.785, 15.49, 30.25),
    K_d=(5.0, 6.5, 10.7, 17.0, 30.0),
    delta=2.0,
    mu=15.0,
    K1=0.25,  # random('unif', 0, 0.5, 5, 10): its mean, as for PAPER_SIM
)

# Sec. 5.1's α, Λ, P with ductbot's K_d, δ, μ, K1, for discretisation="gain-limited" (README
# "The model and its departures from the paper"): one set for 500 Hz – 2 kHz, used by the paper
# scenario.
# - δ = 20 keeps d̂ ≈ (K_d/δ) x2, a gain that barely moves with ‖x2‖, so joint 3's friction chatter
#   (‖x2‖ ≈ 2) does not modulate the other joints' gains; K_d/δ = (2.5, 3.25, 5.35, 8.5, 5) is the
#   paper's K_d over δ = 2 on the first four joints; more on joint 3 made joint 2 worse.
# - μ = 1 lets ‖Ŵ‖ reach the 20–100 that cancelling the friction and d(t) needs (‖Ŵ‖ settles
#   near K1‖σ‖/μ); K1 = 1000: 500 misses 0.2× on arm_joint2, 2000 saturates at 500 Hz.
SIM_TUNED = PAPER_SIM.replace(
    K_d=(50.0, 65.0, 107.0, 170.0, 100.0),
    delta=20.0,
    mu=1.0,
    K1=1000.0,
)

PRESETS: dict[str, Gains] = {
    "paper-sim": PAPER_SIM,
    "paper-exp": PAPER_EXP,
    "sim-tuned": SIM_TUNED,
}


def preset(name: str) -> Gains:
    try:
        return PRESETS[name]
    except KeyError:
        raise InvalidGain(
            f"unknown gains preset {name!r}; choose one of {sorted(PRESETS)}"
        ) from None
