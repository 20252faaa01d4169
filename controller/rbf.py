"""The neural network f̂ = Ŵᵀ σ(u) of eq. (11)–(13).

`RBFNetwork`: Gaussian radial basis functions σ_j(u) = exp(−‖ũ − c_j‖² / b_j²) of the scaled input
ũ = (u − offset) / scale, with centres c_j and widths b_j placed where the inputs actually go
(`RBFNetwork.along_reference`). Departure from the paper: its "RBF" hidden layer is
u_j = Σ_i x_i followed by a sigmoid, which gives every hidden node the same input and the same
output, so 96 nodes act as one feature (NOTES.md). `PaperSigmoidNetwork` reproduces it, selectable
only to show that it cannot learn.

Inputs (`inputs=`):
- "reference": (q1d, q̇1d), 10 numbers (default). Along a periodic reference this is a closed curve,
  so the network learns the friction and disturbance as functions of where on the path the robot
  is — which is what it has to cancel.
- "paper": the paper's pattern (q, q̇, q1d, q̇1d) = 6 + 6 + 5 + 5 = 22 numbers (the paper says 24).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from controller.exceptions import InvalidGain
from controller.reference import Reference

InputPattern = Literal["reference", "paper"]
INPUT_SIZES = {"reference": 10, "paper": 22}


def network_input(pattern: InputPattern, q, dq, q1d, dq1d) -> np.ndarray:
    """The network's raw input u. q, dq (6,) generalised coordinates and rates; q1d, dq1d (5,)."""
    if pattern == "reference":
        return np.concatenate([q1d, dq1d])
    return np.concatenate([q, dq, q1d, dq1d])


@dataclass(frozen=True)
class RBFNetwork:
    """Gaussian RBF features over scaled inputs.

    centres: (k, m) in scaled units; widths: (k,) b_j > 0; offset, scale: (m,) input scaling.
    """

    centres: np.ndarray
    widths: np.ndarray
    offset: np.ndarray
    scale: np.ndarray
    inputs: InputPattern = "reference"

    def __post_init__(self):
        c = np.asarray(self.centres, dtype=float)
        m = INPUT_SIZES.get(self.inputs)
        if m is None:
            raise InvalidGain(
                f"network inputs must be one of {sorted(INPUT_SIZES)}, got {self.inputs!r}"
            )
        if c.ndim != 2 or c.shape[1] != m or not 1 <= c.shape[0] <= 5000:
            raise InvalidGain(f"centres must have shape (k, {m}) with 1 ≤ k ≤ 5000, got {c.shape}")
        for name, value, shape in (
            ("widths", self.widths, (c.shape[0],)),
            ("offset", self.offset, (m,)),
            ("scale", self.scale, (m,)),
        ):
            array = np.asarray(value, dtype=float)
            if array.shape != shape or not np.all(np.isfinite(array)):
                raise InvalidGain(f"{name} must be finite with shape {shape}, got {array.shape}")
            if name in ("widths", "scale") and np.any(array <= 0):
                raise InvalidGain(f"{name} must be > 0")
            array.setflags(write=False)
            object.__setattr__(self, name, array)
        c.setflags(write=False)
        object.__setattr__(self, "centres", c)
        object.__setattr__(self, "_inv_width_sq", 1.0 / self.widths**2)
        object.__setattr__(self, "_inv_scale", 1.0 / self.scale)

    @property
    def n_hidden(self) -> int:
        return self.centres.shape[0]

    def features(self, u: np.ndarray) -> np.ndarray:
        """σ(u) (k,), eq. (11)–(13) with Gaussian hidden nodes; each σ_j ∈ (0, 1]."""
        scaled = (u - self.offset) * self._inv_scale
        difference = self.centres - scaled
        difference *= difference  # (c − ũ)², in place
        d2 = np.add.reduce(difference, axis=1)  # what np.sum(…, axis=1) calls
        np.negative(d2, out=d2)
        d2 *= self._inv_width_sq
        return np.exp(d2, out=d2)

    @classmethod
    def along_reference(
        cls,
        reference: Reference,
        duration_s: float,
        *,
        n_hidden: int = 64,
        inputs: InputPattern = "reference",
        width_factor: float = 2.0,
        wheel_radius_m: float = 0.05,
        wheel_separation_m: float = 0.2,
    ) -> RBFNetwork:
        """Centres spaced evenly in time along the reference over [0, duration_s) (one period
        for a periodic reference); each input scaled by its spread along the path; widths
        `width_factor` × the mean spacing of neighbouring centres, so neighbours overlap.

        For inputs="paper" the platform part (x, y, θ and rates) is the reference's, integrated
        through the differential drive (eq. 4).
        """
        if not (np.isfinite(duration_s) and duration_s > 0):
            raise InvalidGain(f"duration_s must be > 0, got {duration_s}")
        if not (isinstance(n_hidden, int) and 1 <= n_hidden <= 5000):
            raise InvalidGain(f"n_hidden must be an integer in [1, 5000], got {n_hidden}")
        if not (np.isfinite(width_factor) and 0 < width_factor <= 100):
            raise InvalidGain(f"width_factor must be in (0, 100], got {width_factor}")
        n_dense = max(20 * n_hidden, 2000)
        t = np.linspace(0.0, duration_s, n_dense, endpoint=False)
        samples = [reference.sample(ti) for ti in t]
        r, R = wheel_radius_m, wheel_separation_m
        pose = np.zeros(3)
        u = []
        dt = t[1] - t[0]
        for s in samples:
            v, w = r / 2 * (s.dq1d[0] + s.dq1d[1]), r / R * (s.dq1d[1] - s.dq1d[0])
            pose_rate = np.array([v * np.cos(pose[2]), v * np.sin(pose[2]), w])
            q = np.concatenate([pose, s.q1d[2:]])
            dq = np.concatenate([pose_rate, s.dq1d[2:]])
            u.append(network_input(inputs, q, dq, s.q1d, s.dq1d))
            pose = pose + dt * pose_rate
        u = np.array(u)
        offset = u.mean(axis=0)
        scale = np.maximum(u.std(axis=0), 1e-3)
        scaled = (u - offset) / scale
        centres = scaled[np.linspace(0, n_dense, n_hidden, endpoint=False).astype(int)]
        if n_hidden > 1:
            gaps = np.linalg.norm(np.diff(np.vstack([centres, centres[:1]]), axis=0), axis=1)
            spacing = float(np.mean(gaps))
        else:
            spacing = float(np.mean(np.linalg.norm(scaled - centres[0], axis=1)))
        widths = np.full(n_hidden, width_factor * max(spacing, 1e-3))
        return cls(centres, widths, offset, scale, inputs)


@dataclass(frozen=True)
class PaperSigmoidNetwork:
    """The paper's hidden layer as printed: σ_j = 1 / (1 + exp(−Σ_i u_i)) for every j.

    All k features are the same number, so Ŵᵀσ can only ever produce one direction per output
    scaled by one scalar function of Σ u. Kept to show why it fails; not for use.
    """

    n_hidden: int = 96
    inputs: InputPattern = "paper"

    def features(self, u: np.ndarray) -> np.ndarray:
        value = 1.0 / (1.0 + np.exp(-np.clip(np.sum(u), -500, 500)))
        return np.full(self.n_hidden, value)


Network = RBFNetwork | PaperSigmoidNetwork  # or a NetworkStack of them (below)


@dataclass(frozen=True)
class NetworkStack:
    """Several networks' features side by side: σ = (σ_1(u), σ_2(u), …), k = Σ k_i.

    How a running controller takes on a new reference without a torque jump: the centres laid
    along the new path are appended with zero weights, the old weights keep their features, so
    f̂ = Ŵᵀσ is continuous at the switch and the network learns on the new path from there.
    """

    parts: tuple

    def __post_init__(self):
        parts = tuple(self.parts)
        if not parts:
            raise InvalidGain("a NetworkStack needs at least one network")
        inputs = {part.inputs for part in parts}
        if len(inputs) != 1:
            raise InvalidGain(f"stacked networks must share their inputs, got {sorted(inputs)}")
        object.__setattr__(self, "parts", parts)

    @property
    def inputs(self) -> InputPattern:
        return self.parts[0].inputs

    @property
    def n_hidden(self) -> int:
        return sum(part.n_hidden for part in self.parts)

    def features(self, u: np.ndarray) -> np.ndarray:
        return np.concatenate([part.features(u) for part in self.parts])

    @staticmethod
    def parts_of(network) -> tuple:
        return network.parts if isinstance(network, NetworkStack) else (network,)
