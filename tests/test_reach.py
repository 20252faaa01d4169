"""The default duct is sized for the arm: from the centre line the brush reaches both walls and
the ceiling (checked with the URDF's kinematics and its joint limits)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import least_squares

from robot_description import DuctRobot
from robot_description.duct import DuctScene, Surface, default_layout


@pytest.fixture(scope="module")
def robot() -> DuctRobot:
    return DuctRobot.load()


def solve_arm(robot: DuctRobot, base_pose, p_world_target) -> tuple[np.ndarray, float]:
    """Arm angles (3,) within the URDF limits that put the brush nearest the target, and the
    remaining distance [m]."""
    lim = robot.limits
    lower, upper = lim.lower_rad[2:], lim.upper_rad[2:]
    best = None
    for guess in (
        [0.0, 0.5, 0.5],
        [1.5, 0.8, 0.6],
        [-1.5, 0.8, 0.6],
        [0.0, -0.5, -0.5],
        [1.5, -0.5, 1.5],
        [-1.5, -0.5, 1.5],
    ):
        fit = least_squares(
            lambda a: robot.brush_position(np.concatenate([base_pose, a])) - p_world_target,
            guess,
            bounds=(lower, upper),
            xtol=1e-14,
            ftol=1e-14,
            gtol=1e-14,
        )
        if best is None or fit.cost < best.cost:
            best = fit
    return best.x, float(np.linalg.norm(best.fun))


@pytest.mark.parametrize("s_m", [1.0, 4.5])  # in the first straight and in the last one
def test_brush_reaches_both_walls_and_the_ceiling_from_the_centre_line(robot, s_m):
    duct = DuctScene.build(default_layout())
    xy, heading = duct.centerline_pose(s_m)
    base_pose = np.array([xy[0], xy[1], heading])
    p_arm = robot.frame_pose(np.concatenate([base_pose, np.zeros(3)]), "link2")[:3, 3]
    left = np.array([-np.sin(heading), np.cos(heading), 0.0])
    half_width, height = duct.layout.width_m / 2, duct.layout.height_m
    targets = {
        Surface.LEFT_WALL: [p_arm + half_width * left + [0, 0, dz] for dz in (-0.1, 0.0, 0.1)],
        Surface.RIGHT_WALL: [p_arm - half_width * left + [0, 0, dz] for dz in (-0.1, 0.0, 0.1)],
        Surface.CEILING: [
            np.array([p_arm[0], p_arm[1], height]) + 0.12 * left * k for k in (-1, 0, 1)
        ],
    }
    for surface, points in targets.items():
        for target in points:
            hit = duct.raycast(p_arm, target - p_arm)
            assert hit is not None and hit.surface == surface
            np.testing.assert_allclose(hit.point_world_m, target, atol=1e-9)
            angles, miss_m = solve_arm(robot, base_pose, target)
            assert miss_m < 1e-6, (surface, target, angles)


def test_a_wall_point_beyond_the_arm_is_not_reached(robot):
    """Control for the test above: the solver does not 'reach' what l2 + l3 = 0.30 m cannot."""
    base_pose = np.zeros(3)
    p_arm = robot.frame_pose(np.zeros(6), "link2")[:3, 3]
    target = p_arm + [0.0, 0.25, 0.2]  # 0.32 m from the shoulder
    _, miss_m = solve_arm(robot, base_pose, target)
    assert miss_m == pytest.approx(np.linalg.norm(target - p_arm) - 0.30, abs=1e-6)
