"""The arm's kinematics read from the URDF (`ArmGeometry`: forward and closed-form inverse,
shapes and units in its docstring) and the platform's footprint."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controller.exceptions import ControllerError


# ------------------------------------------------------------------------------ the arm
@dataclass(frozen=True)
class ArmGeometry:
    """The arm's kinematics, read from the URDF: yaw joint at `p_base_joint1` (3,) [m] in the
    base frame (axis +z), a pitch shoulder `shoulder_offset_m` above it (axis +y of the yawed
    frame), links l2, l3 [m] straight up at zero, the brush frame at the tip of link 3.

    At θ2 = θ3 = 0 the arm points straight up; positive pitch tilts it towards the yawed +x.
    """

    p_base_joint1: np.ndarray
    shoulder_offset_m: float
    l2_m: float
    l3_m: float
    lower_rad: np.ndarray  # (3,)
    upper_rad: np.ndarray  # (3,)

    @classmethod
    def from_robot(cls, robot) -> ArmGeometry:
        """From a `DuctRobot`'s URDF; raises ValueError if the arm is not yaw–pitch–pitch with
        its links along the joint frames' z axes (the structure the closed form assumes)."""
        joints = {joint.name: joint for joint in robot.urdf.robot.joints}
        expected = {
            "arm_joint1": (0, 0, 1),
            "arm_joint2": (0, 1, 0),
            "arm_joint3": (0, 1, 0),
        }
        for name, axis in expected.items():
            if not np.allclose(joints[name].axis, axis):
                raise ValueError(
                    f"closed-form IK needs {name} axis {axis}, URDF has "
                    f"{joints[name].axis.tolist()}"
                )
        lengths = []
        for name in ("arm_joint2", "arm_joint3", "brush_joint"):
            origin = joints[name].origin
            if not (np.allclose(origin[:3, :3], np.eye(3)) and np.allclose(origin[:2, 3], 0)):
                raise ValueError(f"closed-form IK needs {name} offset along z only")
            lengths.append(float(origin[2, 3]))
        T_base_link1 = robot.urdf.get_transform("link1", "base_footprint")
        if not np.allclose(T_base_link1[:3, :3], np.eye(3)):
            raise ValueError("closed-form IK needs arm_joint1 aligned with the base frame")
        limits = robot.limits
        return cls(
            p_base_joint1=T_base_link1[:3, 3].copy(),
            shoulder_offset_m=lengths[0],
            l2_m=lengths[1],
            l3_m=lengths[2],
            lower_rad=limits.lower_rad[2:].copy(),
            upper_rad=limits.upper_rad[2:].copy(),
        )

    @property
    def p_base_shoulder(self) -> np.ndarray:
        return self.p_base_joint1 + np.array([0.0, 0.0, self.shoulder_offset_m])

    @property
    def reach_m(self) -> float:
        return self.l2_m + self.l3_m

    def forward(self, angles_rad) -> np.ndarray:
        """p_base_brush (3,) [m] for arm angles (θ1, θ2, θ3)."""
        t1, t2, t3 = (float(a) for a in angles_rad)
        rho = self.l2_m * math.sin(t2) + self.l3_m * math.sin(t2 + t3)
        h = self.l2_m * math.cos(t2) + self.l3_m * math.cos(t2 + t3)
        return self.p_base_shoulder + np.array([rho * math.cos(t1), rho * math.sin(t1), h])

    def world_positions(self, base_pose, angles_rad) -> np.ndarray:
        """p_world_brush (n, 3) [m] for platform poses (n, 3) (x, y, θ) and arm angles (n, 3)."""
        pose = np.asarray(base_pose, dtype=float).reshape(-1, 3)
        a = np.asarray(angles_rad, dtype=float).reshape(-1, 3)
        rho = self.l2_m * np.sin(a[:, 1]) + self.l3_m * np.sin(a[:, 1] + a[:, 2])
        h = self.l2_m * np.cos(a[:, 1]) + self.l3_m * np.cos(a[:, 1] + a[:, 2])
        sh = self.p_base_shoulder
        bx, by = sh[0] + rho * np.cos(a[:, 0]), sh[1] + rho * np.sin(a[:, 0])
        c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
        return np.column_stack(
            [pose[:, 0] + c * bx - s * by, pose[:, 1] + s * bx + c * by, sh[2] + h]
        )

    def inverse(self, p_base_target, *, elbow: str = "up", yaw_hint_rad: float = 0.0) -> np.ndarray:
        """Arm angles (3,) [rad] that put the brush frame at p_base_target (3,) [m].

        Of the (up to) four solutions — yaw towards the target or away from it (reaching back
        over the top), elbow above or below the shoulder–target line — the one with the asked
        elbow, within the joint limits, whose yaw is nearest `yaw_hint_rad`. Raises
        `ArmUnreachable` saying why (too far, or which limit every solution breaks).
        """
        d = np.asarray(p_base_target, dtype=float) - self.p_base_shoulder
        rho_abs, h = math.hypot(d[0], d[1]), float(d[2])
        distance = math.hypot(rho_abs, h)
        l2, l3 = self.l2_m, self.l3_m
        if distance > l2 + l3 + 1e-9:
            raise ArmUnreachable(
                f"is {distance:.3f} m from the shoulder; the arm reaches {l2 + l3:.3f} m"
            )
        if distance < abs(l2 - l3) - 1e-9:
            raise ArmUnreachable(
                f"is {distance:.3f} m from the shoulder; the arm folds no closer than "
                f"{abs(l2 - l3):.3f} m"
            )
        c3 = max(-1.0, min(1.0, (distance**2 - l2**2 - l3**2) / (2 * l2 * l3)))
        if rho_abs < 1e-9:
            branches = [(yaw_hint_rad, 0.0)]
        else:
            yaw = math.atan2(d[1], d[0])
            back = yaw - math.pi if yaw > 0 else yaw + math.pi
            branches = [(yaw, rho_abs), (back, -rho_abs)]
        candidates = []
        for yaw, rho in branches:
            solutions = []
            for sign in (1.0, -1.0):
                t3 = sign * math.acos(c3)
                t2 = math.atan2(rho, h) - math.atan2(l3 * math.sin(t3), l2 + l3 * math.cos(t3))
                solutions.append((l2 * math.cos(t2), t2, t3))  # elbow height above the shoulder
            solutions.sort(reverse=(elbow == "up"))
            _, t2, t3 = solutions[0]
            candidates.append(np.array([yaw, t2, t3]))
        lo, hi = self.lower_rad - 1e-9, self.upper_rad + 1e-9
        valid = [c for c in candidates if np.all(c >= lo) and np.all(c <= hi)]
        if not valid:
            worst = []
            for c in candidates:
                for j, name in enumerate(("arm_joint1", "arm_joint2", "arm_joint3")):
                    if not lo[j] <= c[j] <= hi[j]:
                        worst.append(
                            f"{name} = {c[j]:+.2f} rad (limits "
                            f"{self.lower_rad[j]:+.2f}..{self.upper_rad[j]:+.2f})"
                        )
            raise ArmUnreachable(f"with the elbow {elbow} needs {' or '.join(worst)}")
        return min(valid, key=lambda c: abs(c[0] - yaw_hint_rad))


class ArmUnreachable(ControllerError):
    """A brush position the arm cannot take (the message says why)."""


def platform_footprint_m(robot) -> np.ndarray:
    """(x_min, x_max, y_min, y_max) [m] of the platform's visuals in the base frame, from the
    URDF (boxes as placed, cylinders by their exact bounding box)."""
    extents = []
    for link in ("base_link", "left_wheel", "right_wheel"):
        T_base_link = robot.urdf.get_transform(link, "base_footprint")
        for visual in robot.urdf.link_map[link].visuals:
            origin = visual.origin if visual.origin is not None else np.eye(4)
            centre = (T_base_link @ origin)[:2, 3]
            geometry = visual.geometry
            if geometry.box is not None:
                half = np.asarray(geometry.box.size[:2]) / 2  # axis-aligned in this URDF
            elif geometry.cylinder is not None:  # exact box of a cylinder along its local z
                r, length = geometry.cylinder.radius, geometry.cylinder.length
                axis = (T_base_link @ origin)[:2, 2]
                half = np.abs(axis) * length / 2 + r * np.sqrt(np.clip(1 - axis**2, 0, 1))
            else:
                continue
            extents.append(np.concatenate([centre - half, centre + half]))
    e = np.array(extents)
    return np.array([e[:, 0].min(), e[:, 2].max(), e[:, 1].min(), e[:, 3].max()])
