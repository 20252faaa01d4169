"""Reference trajectories q1d(t), q̇1d(t), q̈1d(t), in q1 order, shapes (5,) [rad, rad/s, rad/s²].

Anything with `sample(t_s) -> ReferenceSample` is a reference: the paper's, sums of sinusoids,
and later sketched paths and teleoperation (issue #5) plug in through the same method.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from controller.exceptions import InvalidReference


@dataclass(frozen=True)
class ReferenceSample:
    """q1d, q̇1d, q̈1d at one time, each (5,)."""

    q1d: np.ndarray
    dq1d: np.ndarray
    ddq1d: np.ndarray


class Reference(Protocol):
    def sample(self, t_s: float) -> ReferenceSample: ...


@dataclass(frozen=True)
class PaperReference:
    """Sec. 5.1: q1d = (2 cos t, 2 sin t, cos 2t, sin 2t, −cos 2t). Period 2π s."""

    period_s: float = 2.0 * np.pi

    def sample(self, t_s: float) -> ReferenceSample:
        if isinstance(t_s, float) and math.isfinite(t_s):  # the loop's case: math on scalars
            c1, s1 = math.cos(t_s), math.sin(t_s)
            c2, s2 = math.cos(2 * t_s), math.sin(2 * t_s)
        else:
            c1, s1, c2, s2 = np.cos(t_s), np.sin(t_s), np.cos(2 * t_s), np.sin(2 * t_s)
        return ReferenceSample(
            np.array([2 * c1, 2 * s1, c2, s2, -c2]),
            np.array([-2 * s1, 2 * c1, -2 * s2, 2 * c2, 2 * s2]),
            np.array([-2 * c1, -2 * s1, -4 * c2, -4 * s2, 4 * c2]),
        )


def _rows(name: str, value, rows: int | None) -> np.ndarray:
    array = np.asarray(value, dtype=float)
    if array.ndim == 1:
        array = array[None, :]
    if array.ndim != 2 or array.shape[1] != 5:
        raise InvalidReference(
            f"{name} must be 5 numbers (q1 order) or a list of them, got shape {np.shape(value)}"
        )
    if rows is not None and array.shape[0] != rows:
        raise InvalidReference(
            f"{name} must have {rows} rows like amplitude_rad, got {array.shape[0]}"
        )
    if not np.all(np.isfinite(array)):
        raise InvalidReference(f"{name} must be finite, got {array.tolist()}")
    array.setflags(write=False)
    return array


@dataclass(frozen=True)
class SinusoidReference:
    """q1d(t) = offset + Σ_k a_k sin(ω_k t + φ_k), per joint; a, ω, φ (5,) or (K, 5)."""

    amplitude_rad: np.ndarray
    omega_radps: np.ndarray
    phase_rad: np.ndarray | None = None
    offset_rad: np.ndarray | None = None

    def __post_init__(self):
        a = _rows("amplitude_rad", self.amplitude_rad, None)
        w = _rows("omega_radps", self.omega_radps, a.shape[0])
        p = (
            np.zeros_like(a)
            if self.phase_rad is None
            else _rows("phase_rad", self.phase_rad, a.shape[0])
        )
        o = np.zeros(5) if self.offset_rad is None else _rows("offset_rad", self.offset_rad, 1)[0]
        if np.any(np.abs(w) > 1e3):
            raise InvalidReference(f"omega_radps must be within ±1000 rad/s, got {w.tolist()}")
        for name, value in (
            ("amplitude_rad", a),
            ("omega_radps", w),
            ("phase_rad", p),
            ("offset_rad", o),
        ):
            object.__setattr__(self, name, value)

    def sample(self, t_s: float) -> ReferenceSample:
        a, w = self.amplitude_rad, self.omega_radps
        angle = w * t_s + self.phase_rad
        s, c = np.sin(angle), np.cos(angle)
        return ReferenceSample(
            self.offset_rad + np.sum(a * s, axis=0),
            np.sum(a * w * c, axis=0),
            -np.sum(a * w * w * s, axis=0),
        )
