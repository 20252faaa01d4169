"""External disturbances d̄(t) of the simulated plant, in q1 coordinates, shape (5,) [N·m].

d̄ enters eq. (5) on the left-hand side, M̄ q̈1 + C̄ q̇1 + Ḡ + F̄ + d̄ = τ, the sign of eq. (1) and (5).
(Eq. (10) writes −d(t) where (9) implies +d̄(t); ductbot keeps the sign of (1) and (5) throughout.)
The paper's d(t) of Sec. 5.1 is five-dimensional, so it is already d̄ in q1 coordinates.

Each model is a frozen dataclass with `at(t_s) -> (5,)`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def _matrix(name: str, value, *, rows: int | None = None) -> np.ndarray:
    array = np.asarray(value, dtype=float)
    if array.ndim == 1:
        array = array[None, :]
    if array.ndim != 2 or array.shape[1] != 5:
        raise ValueError(
            f"{name} must be 5 numbers (q1 order) or a list of them, got shape {np.shape(value)}"
        )
    if rows is not None and array.shape[0] != rows:
        raise ValueError(f"{name} must have {rows} rows, got {array.shape[0]}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite, got {array.tolist()}")
    array.setflags(write=False)
    return array


@dataclass(frozen=True)
class NoDisturbance:
    """d̄ = 0."""

    def at(self, t_s: float) -> np.ndarray:
        return np.zeros(5)


@dataclass(frozen=True)
class PaperDisturbance:
    """d(t) of Sec. 5.1: (3 sin t, 2 cos t, 0.8 sin t, 0.7 cos 3t, 4 sin 4t) [N·m]."""

    def at(self, t_s: float) -> np.ndarray:
        t = t_s
        if isinstance(t, float) and math.isfinite(t):  # the plant's inner loop: math on scalars
            sin_t = math.sin(t)
            return np.array(
                [
                    3.0 * sin_t,
                    2.0 * math.cos(t),
                    0.8 * sin_t,
                    0.7 * math.cos(3 * t),
                    4.0 * math.sin(4 * t),
                ]
            )
        return np.array(
            [
                3.0 * np.sin(t),
                2.0 * np.cos(t),
                0.8 * np.sin(t),
                0.7 * np.cos(3 * t),
                4.0 * np.sin(4 * t),
            ]
        )


@dataclass(frozen=True)
class SinusoidDisturbance:
    """d̄(t) = Σ_k a_k sin(ω_k t + φ_k), per joint. Each of amplitude_Nm, omega_radps, phase_rad is
    (5,) for one term or (K, 5) for K terms."""

    amplitude_Nm: np.ndarray
    omega_radps: np.ndarray
    phase_rad: np.ndarray | None = None

    def __post_init__(self):
        a = _matrix("amplitude_Nm", self.amplitude_Nm)
        w = _matrix("omega_radps", self.omega_radps, rows=a.shape[0])
        p = (
            np.zeros_like(a)
            if self.phase_rad is None
            else _matrix("phase_rad", self.phase_rad, rows=a.shape[0])
        )
        if np.any(np.abs(w) > 1e4):
            raise ValueError(f"omega_radps must be within ±1e4 rad/s, got {w.tolist()}")
        object.__setattr__(self, "amplitude_Nm", a)
        object.__setattr__(self, "omega_radps", w)
        object.__setattr__(self, "phase_rad", p)

    def at(self, t_s: float) -> np.ndarray:
        return np.sum(self.amplitude_Nm * np.sin(self.omega_radps * t_s + self.phase_rad), axis=0)


@dataclass(frozen=True)
class StepDisturbance:
    """d̄(t) = Σ_k value_k · [t ≥ time_k]: steps that add up, at times_s (K,), values_Nm (K, 5)."""

    times_s: np.ndarray
    values_Nm: np.ndarray

    def __post_init__(self):
        times = np.atleast_1d(np.asarray(self.times_s, dtype=float))
        if times.ndim != 1 or not np.all(np.isfinite(times)) or np.any(times < 0):
            raise ValueError(f"times_s must be finite times ≥ 0 s, got {self.times_s}")
        values = _matrix("values_Nm", self.values_Nm, rows=times.shape[0])
        times.setflags(write=False)
        object.__setattr__(self, "times_s", times)
        object.__setattr__(self, "values_Nm", values)

    def at(self, t_s: float) -> np.ndarray:
        return np.sum(self.values_Nm[self.times_s <= t_s], axis=0)


@dataclass(frozen=True)
class SumDisturbance:
    """The sum of several disturbances."""

    parts: tuple

    def at(self, t_s: float) -> np.ndarray:
        total = np.zeros(5)
        for part in self.parts:
            total += part.at(t_s)
        return total


DisturbanceModel = (
    NoDisturbance | PaperDisturbance | SinusoidDisturbance | StepDisturbance | SumDisturbance
)
