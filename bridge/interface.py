"""The robot boundary: what every robot — simulated in-process, simulated over Zenoh, or real —
offers the control loop. Read state, send torque; nothing else crosses.

Torque and state are in q1 order (θL, θR, θ1, θ2, θ3), joint names from the URDF
(`robot_description.Q1_JOINT_NAMES`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np


class TorqueCommandError(ValueError):
    """A torque command was refused (wrong shape, non-finite, or beyond the effort limits)."""


class PlantDivergedError(RuntimeError):
    """The simulated state became non-finite; the plant kept its last finite state."""


def _frozen(name: str, array, shape: tuple[int, ...]) -> np.ndarray:
    out = np.array(array, dtype=float)
    if out.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {out.shape}")
    out.setflags(write=False)
    return out


@dataclass(frozen=True)
class RobotState:
    """One sample of the robot's state.

    t_s: time of the sample [s] (simulation time for the simulated plant).
    base_pose: (x, y, θ) of the base frame in the world [m, m, rad], shape (3,).
    q1: (θL, θR, θ1, θ2, θ3) [rad], shape (5,).
    dq1: q̇1 [rad/s], shape (5,).
    """

    t_s: float
    base_pose: np.ndarray
    q1: np.ndarray
    dq1: np.ndarray

    def __post_init__(self):
        object.__setattr__(self, "t_s", float(self.t_s))
        object.__setattr__(self, "base_pose", _frozen("base_pose", self.base_pose, (3,)))
        object.__setattr__(self, "q1", _frozen("q1", self.q1, (5,)))
        object.__setattr__(self, "dq1", _frozen("dq1", self.dq1, (5,)))

    @classmethod
    def _from_state_vector(cls, t_s: float, x: np.ndarray) -> RobotState:
        """The sample (t_s, x[0:3], x[3:8], x[8:13]) of a float (13,) state vector x, as the
        constructor makes it (copied, read-only) but without its checks and with one copy: for
        the simulated plant's inner loop."""
        x = x.copy()
        x.flags.writeable = False  # and so are its views
        state = object.__new__(cls)
        set_ = object.__setattr__
        set_(state, "t_s", float(t_s))
        set_(state, "base_pose", x[0:3])
        set_(state, "q1", x[3:8])
        set_(state, "dq1", x[8:13])
        return state

    @property
    def q(self) -> np.ndarray:
        """Generalised coordinates (x, y, θ, θ1, θ2, θ3), shape (6,)."""
        return np.concatenate([self.base_pose, self.q1[2:]])

    @property
    def wheel_angles(self) -> np.ndarray:
        """(θL, θR) [rad]."""
        return self.q1[:2]

    @property
    def arm_angles(self) -> np.ndarray:
        """(θ1, θ2, θ3) [rad]."""
        return self.q1[2:]

    def is_finite(self) -> bool:
        return bool(
            np.isfinite(self.t_s)
            and np.all(np.isfinite(self.base_pose))
            and np.all(np.isfinite(self.q1))
            and np.all(np.isfinite(self.dq1))
        )


class RobotInterface(Protocol):
    """What the control loop needs from a robot."""

    def read_state(self) -> RobotState:
        """The latest state sample."""
        ...

    def send_torque(self, tau_cmd_Nm: np.ndarray) -> None:
        """Command joint torques (5,) [N·m], held until the next command.

        Raises TorqueCommandError for a wrong shape, a non-finite value or a value beyond the
        URDF effort limits; a refused command changes nothing.
        """
        ...


class LinkLostError(RuntimeError):
    """A remote robot's state stopped arriving (or it left): commanding has stopped."""
