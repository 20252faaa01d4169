"""Friction models of the simulated plant: F̄(q, q̇) of eq. (5), in q1 coordinates, shape (5,).

Each model is a frozen dataclass with `reduced(q, dq1, S) -> F̄ (5,) [N·m]`, where q (6,) is
(x, y, θ, θ1, θ2, θ3), dq1 (5,) is q̇1 and S (6, 5) is S(q) of eq. (4). F̄ enters eq. (5) on the
left-hand side: M̄ q̈1 + C̄ q̇1 + Ḡ + F̄ + d̄ = τ.

Each model also has a private `_reduced_fast(dq1, rates, S_base)`, the same F̄ for the simulated
plant's inner loop, without q (none of these models needs it) or the (6, 5) array S: dq1 (5,) as an
array and as floats `rates`, and S_base = ((r/2) cos θ, (r/2) sin θ, r/R), the entries of S(q) that
are not 0 or 1 (eq. 4). `PaperFriction` computes Sᵀ F from them on floats, term by term in the
order of the matrix product (so with the same roundings), and math.sin/cos (which raise on ±inf,
where np.sin/cos give nan; the plant then falls back to `reduced`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from robot_description import DuctRobot


def _vector5(name: str, value, *, non_negative: bool = True) -> np.ndarray:
    array = np.asarray(value, dtype=float)
    if array.shape == ():
        array = np.full(5, float(array))
    if array.shape != (5,):
        raise ValueError(
            f"{name} must be a number or 5 numbers (q1 order), got shape {array.shape}"
        )
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite, got {array.tolist()}")
    if non_negative and np.any(array < 0):
        raise ValueError(f"{name} must be ≥ 0, got {array.tolist()}")
    array.setflags(write=False)
    return array


@dataclass(frozen=True)
class NoFriction:
    """F̄ = 0."""

    def reduced(self, q, dq1, S) -> np.ndarray:
        return np.zeros(5)

    def _reduced_fast(self, dq1, rates, S_base) -> np.ndarray:
        return np.zeros(5)


@dataclass(frozen=True)
class PaperFriction:
    """The friction of Sec. 5.1, as printed, in the generalised coordinates q and projected by Sᵀ:

        F(q̇) = [m0 g cos θ̇, 0, m1 g sin θ̇1, m2 sin θ̇2, 0, m3 g cos θ̇3]ᵀ,   F̄ = Sᵀ(q) F.

    Reproduced for the paper scenario only (NOTES.md): it is not physical — the cosine terms are
    large and non-zero at rest (m0 g ≈ 98 N on x, m3 g ≈ 39 N·m on θ3) and it does not oppose
    motion. Masses m0…m3 are the URDF's platform and link masses.
    """

    masses_kg: tuple[float, float, float, float]
    gravity_mps2: float = 9.81

    @classmethod
    def from_robot(cls, robot: DuctRobot) -> PaperFriction:
        links = robot.urdf.link_map
        masses = tuple(
            float(links[n].inertial.mass) for n in ("base_link", "link1", "link2", "link3")
        )
        return cls(masses_kg=masses)

    def reduced(self, q, dq1, S) -> np.ndarray:
        m0, m1, m2, m3 = self.masses_kg
        g = self.gravity_mps2
        theta_dot = S[2] @ dq1
        F = np.array(
            [
                m0 * g * np.cos(theta_dot),
                0.0,
                m1 * g * np.sin(dq1[2]),
                m2 * np.sin(dq1[3]),
                0.0,
                m3 * g * np.cos(dq1[4]),
            ]
        )
        return S.T @ F

    def _reduced_fast(self, dq1, rates, S_base) -> np.ndarray:
        m0, m1, m2, m3 = self.masses_kg
        g = self.gravity_mps2
        rate_left, rate_right, rate1, rate2, rate3 = rates
        half_r_cos, _, r_over_R = S_base
        theta_dot = -r_over_R * rate_left + r_over_R * rate_right  # row θ of S(q) times q̇1
        F_x = m0 * g * math.cos(theta_dot)
        F_theta = m1 * g * math.sin(rate1)
        # Sᵀ F with F_y = F_θ2 = 0: the wheel columns (r/2)(cos θ F_x + sin θ F_y) ∓ (r/R) F_θ,
        # then F_θ1, F_θ2, F_θ3.
        return np.array(
            [
                half_r_cos * F_x - r_over_R * F_theta,
                half_r_cos * F_x + r_over_R * F_theta,
                m2 * math.sin(rate2),
                0.0,
                m3 * g * math.cos(rate3),
            ]
        )


@dataclass(frozen=True)
class CoulombViscousFriction:
    """Joint friction F̄ = F_c tanh(q̇1 / v_s) + b q̇1, per joint in q1 order.

    coulomb_Nm (5,) ≥ 0, viscous_Nms (5,) ≥ 0 [N·m·s/rad], smoothing_radps v_s > 0: the Coulomb
    step is smoothed over ±v_s so that RK4 sees a Lipschitz right-hand side (departure from an
    ideal discontinuous Coulomb law, which a fixed-step integrator cannot resolve). The default
    values are plausible for a small geared arm and track drive; they are not from the paper.
    """

    coulomb_Nm: np.ndarray = field(default_factory=lambda: np.array([0.3, 0.3, 0.2, 0.5, 0.3]))
    viscous_Nms: np.ndarray = field(
        default_factory=lambda: np.array([0.05, 0.05, 0.02, 0.05, 0.03])
    )
    smoothing_radps: float = 0.05

    def __post_init__(self):
        object.__setattr__(self, "coulomb_Nm", _vector5("coulomb_Nm", self.coulomb_Nm))
        object.__setattr__(self, "viscous_Nms", _vector5("viscous_Nms", self.viscous_Nms))
        if not (np.isfinite(self.smoothing_radps) and 1e-4 <= self.smoothing_radps <= 10.0):
            raise ValueError(
                f"smoothing_radps must be in [1e-4, 10] rad/s, got {self.smoothing_radps}"
            )

    def reduced(self, q, dq1, S) -> np.ndarray:
        return self.coulomb_Nm * np.tanh(dq1 / self.smoothing_radps) + self.viscous_Nms * dq1

    def _reduced_fast(self, dq1, rates, S_base) -> np.ndarray:
        return self.coulomb_Nm * np.tanh(dq1 / self.smoothing_radps) + self.viscous_Nms * dq1


FrictionModel = NoFriction | PaperFriction | CoulombViscousFriction
