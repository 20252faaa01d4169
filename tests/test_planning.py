"""Path planning (`controller.planning`): the arm's closed-form kinematics against Pinocchio,
the platform's wheel angles against the differential drive, q1d's continuity and limits, the
brush on its targets, refusals that name the field, path files, reference blending and the
wall-pass pattern. Real URDF, real default duct, no mocks."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from app.formats.paths import PathFileError, load_path_file, save_path_file
from controller.exceptions import InvalidReference
from controller.planning import (
    ArmGeometry,
    ArmUnreachable,
    PathSettings,
    PlanningError,
    Sketch,
    plan_path,
    wall_pass,
)
from controller.reference import BlendedReference, HoldReference, PaperReference
from robot_description import DuctRobot
from robot_description.duct import DuctScene, Surface, default_layout

REPO = Path(__file__).resolve().parents[1]
DEMO_PATH_FILE = REPO / "app" / "scenarios" / "demo-wall-pass.json"
DT_S = 1e-3  # sampling step of the continuity checks [s]
STOWED_Q1 = (0.0, 0.0, 0.0, 0.3, 0.6)  # the demo's start: brush forward, under the ceiling
ELBOW_STATIONS_M = (2.9, 3.4, 3.9, 4.4)  # the default duct's elbow spans stations 3.0..3.94


# ------------------------------------------------------------------------------ fixtures
@pytest.fixture(scope="module")
def robot() -> DuctRobot:
    return DuctRobot.load()


@pytest.fixture(scope="module")
def duct() -> DuctScene:
    return DuctScene.build(default_layout())


@pytest.fixture(scope="module")
def arm(robot) -> ArmGeometry:
    return ArmGeometry.from_robot(robot)


@pytest.fixture(scope="module")
def demo_sketch() -> Sketch:
    return load_path_file(DEMO_PATH_FILE)


@pytest.fixture(scope="module")
def demo_path(demo_sketch, robot, duct):
    return plan_path(demo_sketch, robot, duct)


@pytest.fixture(scope="module")
def elbow_sketch(duct) -> Sketch:
    """Through the elbow on the centre line, no brush targets; wheel angles start non-zero."""
    xy, heading = duct.centerline_pose(2.4)
    return Sketch(
        start_pose=[xy[0], xy[1], heading],
        start_q1=[1.0, -2.0, *STOWED_Q1[2:]],
        platform_waypoints=[duct.centerline_pose(s)[0] for s in ELBOW_STATIONS_M],
        name="elbow",
    )


@pytest.fixture(scope="module")
def elbow_path(elbow_sketch, robot, duct):
    return plan_path(elbow_sketch, robot, duct)


@pytest.fixture(scope="module")
def tight_path(demo_sketch, robot, duct):
    """The demo with low limits, so that the uniform time scaling has to stretch it."""
    settings = PathSettings(wheel_accel_radps2=2.0, arm_accel_radps2=1.0, velocity_margin=0.3)
    return plan_path(replace(demo_sketch, settings=settings, name="tight"), robot, duct)


@pytest.fixture(scope="module")
def paths(demo_path, elbow_path, tight_path):
    return {"demo": demo_path, "elbow": elbow_path, "tight": tight_path}


@pytest.fixture(scope="module")
def dense(paths):
    """name -> (t, q1d, q̇1d, q̈1d) sampled through `sample` every 1 ms from −0.5 s to the end
    + 0.5 s (computed once per path)."""
    cache = {}

    def get(name):
        if name not in cache:
            path = paths[name]
            cache[name] = sample_every_ms(path, -0.5, path.duration_s + 0.5)
        return cache[name]

    return get


# ------------------------------------------------------------------------------ helpers
def sample_every_ms(reference, t0_s: float, t1_s: float):
    t = t0_s + DT_S * np.arange(round((t1_s - t0_s) / DT_S) + 1)
    rows = [reference.sample(float(ti)) for ti in t]
    return (
        t,
        np.array([r.q1d for r in rows]),
        np.array([r.dq1d for r in rows]),
        np.array([r.ddq1d for r in rows]),
    )


def derivative_mismatch(t, x, dx):
    """Per joint, max |(x[i+1] − x[i]) / h − (dx[i] + dx[i+1]) / 2| (trapezoid rule: O(h²) for a
    smooth signal; a jump J in x shows as J / h, a jump J in dx as J / 2)."""
    h = np.diff(t)[:, None]
    return np.max(np.abs(np.diff(x, axis=0) / h - (dx[1:] + dx[:-1]) / 2), axis=0)


def acceleration_limits(settings: PathSettings) -> np.ndarray:
    return np.array([settings.wheel_accel_radps2] * 2 + [settings.arm_accel_radps2] * 3)


def base_to_world(pose, p_base) -> np.ndarray:
    return (DuctRobot.T_world_base(pose) @ np.append(p_base, 1.0))[:3]


def elbow_height(arm: ArmGeometry, angles) -> float:
    """Height of the elbow (the arm_joint3 axis) above the shoulder [m]."""
    return arm.l2_m * math.cos(angles[1])


def within_limits(arm: ArmGeometry, angles) -> bool:
    return bool(np.all(angles >= arm.lower_rad) and np.all(angles <= arm.upper_rad))


def expect_planning_error(sketch, robot, duct) -> PlanningError:
    result = None
    with pytest.raises(PlanningError) as caught:
        result = plan_path(sketch, robot, duct)
    assert result is None
    return caught.value


def lateral_offset_m(duct: DuctScene, p) -> float:
    """Signed distance [m] of a point's (x, y) from the centre line, + to the left."""
    s0 = duct.station_of([p[0], p[1], 0.0])
    stations = np.clip(np.linspace(s0 - 0.003, s0 + 0.003, 601), 0.0, duct.length_m)
    poses = [duct.centerline_pose(float(s)) for s in stations]
    xy, heading = min(poses, key=lambda pose: float(np.linalg.norm(pose[0] - p[:2])))
    return float((np.asarray(p[:2]) - xy) @ np.array([-math.sin(heading), math.cos(heading)]))


class Switched:
    """The old reference before t_switch, the new one from it on (what the loop tracks)."""

    def __init__(self, old, new, t_switch_s: float):
        self.old, self.new, self.t_switch_s = old, new, t_switch_s

    def sample(self, t_s: float):
        return (self.old if t_s < self.t_switch_s else self.new).sample(t_s)


def sketch_at_origin(**points) -> Sketch:
    return Sketch(start_pose=[0.0, 0.0, 0.0], start_q1=STOWED_Q1, **points)


# ------------------------------------------------------------------------------ 1. forward
def test_forward_kinematics_agree_with_pinocchio_for_random_poses(robot, arm):
    rng = np.random.default_rng(20240601)
    n = 200
    angles = rng.uniform(arm.lower_rad, arm.upper_rad, size=(n, 3))
    poses = np.column_stack(
        [rng.uniform(-3.0, 3.0, n), rng.uniform(-3.0, 3.0, n), rng.uniform(-np.pi, np.pi, n)]
    )
    pinocchio = np.array(
        [robot.brush_position(np.concatenate([p, a])) for p, a in zip(poses, angles, strict=True)]
    )
    forward = np.array(
        [base_to_world(p, arm.forward(a)) for p, a in zip(poses, angles, strict=True)]
    )
    np.testing.assert_allclose(forward, pinocchio, rtol=0, atol=1e-12)
    np.testing.assert_allclose(arm.world_positions(poses, angles), pinocchio, rtol=0, atol=1e-12)
    # the geometry read from the URDF: shoulder 0.16 m up, 0.1 m ahead; two 0.15 m links
    np.testing.assert_allclose(arm.p_base_shoulder, [0.1, 0.0, 0.16], atol=1e-12)
    assert arm.reach_m == pytest.approx(0.30, abs=1e-12)


# ------------------------------------------------------------------------------ 2. inverse
def test_inverse_recovers_random_arm_angles_with_their_own_elbow(arm):
    rng = np.random.default_rng(7)
    recovered = 0
    for angles in rng.uniform(arm.lower_rad, arm.upper_rad, size=(300, 3)):
        p = arm.forward(angles)
        solutions = {}
        for elbow in ("up", "down"):
            try:
                solutions[elbow] = arm.inverse(p, elbow=elbow, yaw_hint_rad=angles[0])
            except ArmUnreachable:
                continue
            assert within_limits(arm, solutions[elbow]), (angles, elbow)
            np.testing.assert_allclose(arm.forward(solutions[elbow]), p, rtol=0, atol=1e-12)
        # the sampled angles are a solution with one of the two elbows: that one finds them
        assert any(np.max(np.abs(s - angles)) < 1e-9 for s in solutions.values()), angles
        recovered += 1
        if len(solutions) == 2 and abs(solutions["up"][0] - solutions["down"][0]) < 1e-12:
            assert elbow_height(arm, solutions["up"]) >= elbow_height(arm, solutions["down"])
    assert recovered == 300


def test_inverse_round_trips_every_target_it_accepts_on_a_shell_grid(arm):
    min_fold_m = arm.l2_m * math.sqrt(2 + 2 * math.cos(arm.upper_rad[2]))  # 0.0947 m
    accepted = 0
    for radius in np.linspace(0.02, 0.299, 12):
        for elevation in np.linspace(-np.pi / 2, np.pi / 2, 11):
            for azimuth in np.linspace(-np.pi, np.pi, 16, endpoint=False):
                direction = np.array(
                    [
                        math.cos(elevation) * math.cos(azimuth),
                        math.cos(elevation) * math.sin(azimuth),
                        math.sin(elevation),
                    ]
                )
                p = arm.p_base_shoulder + radius * direction
                for elbow in ("up", "down"):
                    try:
                        angles = arm.inverse(p, elbow=elbow)
                    except ArmUnreachable as error:
                        assert "arm_joint" in str(error) and "limits" in str(error)
                        # the upper half shell beyond the folding limit is all reachable
                        assert not (elbow == "up" and elevation >= 0 and radius > min_fold_m)
                        continue
                    assert radius >= min_fold_m - 1e-9  # closer needs arm_joint3 past ±2.5
                    assert within_limits(arm, angles)
                    np.testing.assert_allclose(arm.forward(angles), p, rtol=0, atol=1e-12)
                    accepted += 1
    assert accepted > 1500  # of 4224 tries (measured 1728)


@pytest.mark.parametrize("distance_m", [0.301, 0.35, 0.4, 0.5])
@pytest.mark.parametrize("direction", [(1, 0, 0), (0, -1, 0), (0.6, 0.0, 0.8), (-0.6, 0.48, -0.64)])
def test_inverse_refuses_points_beyond_reach(arm, distance_m, direction):
    p = arm.p_base_shoulder + distance_m * np.array(direction, dtype=float)
    for elbow in ("up", "down"):
        with pytest.raises(ArmUnreachable, match="reaches") as caught:
            arm.inverse(p, elbow=elbow)
        assert f"is {distance_m:.3f} m from the shoulder" in str(caught.value)
        assert "0.300 m" in str(caught.value)


def test_inverse_refuses_straight_down_naming_arm_joint2_and_its_limits(arm):
    p = arm.p_base_shoulder + np.array([0.0, 0.0, -0.29])
    for elbow in ("up", "down"):
        with pytest.raises(ArmUnreachable) as caught:
            arm.inverse(p, elbow=elbow)
        message = str(caught.value)
        assert "arm_joint2" in message and "limits -1.75..+1.75" in message
        assert f"elbow {elbow}" in message


def test_inverse_up_elbow_is_above_the_down_elbow_for_a_target_ahead(arm):
    p = arm.p_base_shoulder + np.array([0.28, 0.0, 0.06])
    up, down = arm.inverse(p, elbow="up"), arm.inverse(p, elbow="down")
    for angles in (up, down):
        np.testing.assert_allclose(arm.forward(angles), p, rtol=0, atol=1e-12)
        assert angles[0] == pytest.approx(0.0, abs=1e-12)  # yaw towards the target
    assert up[2] == pytest.approx(-down[2], abs=1e-12)  # mirror images about the line
    # measured: the up elbow 74 mm above the shoulder, the down one 14 mm below it
    assert elbow_height(arm, up) > 0.0 > elbow_height(arm, down)
    assert elbow_height(arm, up) - elbow_height(arm, down) > 0.05


def test_inverse_yaw_hint_picks_the_branch_nearest_it(arm):
    # up and slightly ahead at azimuth 0.5: reachable leaning forward (yaw 0.5) or back over the
    # top (yaw 0.5 − π, within arm_joint1's ±3.1)
    p = arm.p_base_shoulder + np.array([0.05 * math.cos(0.5), 0.05 * math.sin(0.5), 0.2])
    for elbow in ("up", "down"):
        for hint, expected in (
            (0.0, 0.5),
            (2.5, 0.5),
            (-2.0, 0.5 - math.pi),
            (-3.0, 0.5 - math.pi),
        ):
            angles = arm.inverse(p, elbow=elbow, yaw_hint_rad=hint)
            assert angles[0] == pytest.approx(expected, abs=1e-12), (elbow, hint)
            np.testing.assert_allclose(arm.forward(angles), p, rtol=0, atol=1e-12)
    # the two branches are one physical pose: yaw turned by π, both pitches negated
    forward, back = arm.inverse(p, yaw_hint_rad=0.0), arm.inverse(p, yaw_hint_rad=-3.0)
    np.testing.assert_allclose(back[1:], -forward[1:], atol=1e-12)
    assert elbow_height(arm, forward) == pytest.approx(elbow_height(arm, back), abs=1e-12)


# ------------------------------------------------------------------------------ 3. wheels
def test_planned_wheel_rates_drive_the_platform_along_the_planned_path(robot, elbow_path):
    path = elbow_path
    r, R = robot.wheel_radius_m, robot.wheel_separation_m
    n = math.ceil(path.duration_s / DT_S)
    t = np.linspace(0.0, path.duration_s, n + 1)
    h = t[1] - t[0]

    def wheel_rates(times):
        return np.array([path.sample(float(ti)).dq1d[:2] for ti in times])

    at_nodes, at_midpoints = wheel_rates(t), wheel_rates(t[:-1] + h / 2)

    def f(state, rates):
        forward = r / 2 * (rates[0] + rates[1])
        return np.array(
            [
                forward * math.cos(state[2]),
                forward * math.sin(state[2]),
                r / R * (rates[1] - rates[0]),
            ]
        )

    state = np.array(path.sketch.start_pose, dtype=float)
    worst_xy = worst_theta = 0.0
    visited = []
    for i in range(n):  # RK4 at 1 kHz
        k1 = f(state, at_nodes[i])
        k2 = f(state + h / 2 * k1, at_midpoints[i])
        k3 = f(state + h / 2 * k2, at_midpoints[i])
        k4 = f(state + h * k3, at_nodes[i + 1])
        state = state + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        if (i + 1) % 10 == 0 or i == n - 1:
            planned = path.platform_pose(t[i + 1])
            worst_xy = max(worst_xy, float(np.linalg.norm(state[:2] - planned[:2])))
            worst_theta = max(worst_theta, abs(float(state[2] - planned[2])))
            visited.append(state[:2].copy())
    # measured: 4.6e-6 m and 2.8e-6 rad over the whole path (asked: 2 mm, 0.01 rad)
    assert worst_xy < 1e-4 and worst_theta < 1e-4
    last = path.sketch.platform_waypoints[-1]
    assert np.linalg.norm(state[:2] - last) < 1e-4  # measured 7e-7 m
    # the platform passes through every waypoint (poses every 10 ms, ~1 mm apart)
    visited = np.array(visited)
    for waypoint in path.sketch.platform_waypoints:
        assert np.min(np.linalg.norm(visited - waypoint, axis=1)) < 1.5e-3
    # the turn: the elbow turns the centre line by π/2 (the spline ends with its own tangent)
    assert state[2] - path.sketch.start_pose[2] == pytest.approx(np.pi / 2, abs=0.15)


def test_final_wheel_angles_are_the_exact_differential_drive_inverse(robot, elbow_path):
    path = elbow_path
    r, R = robot.wheel_radius_m, robot.wheel_separation_m
    start, end = path.sample(0.0).q1d, path.sample(path.duration_s).q1d
    turn = float(path.platform_pose(path.duration_s)[2] - path.sketch.start_pose[2])
    length = path.platform_length_m
    assert length == pytest.approx(2.0, abs=0.05)  # 2 m of centre line, cut a little inside
    np.testing.assert_allclose(start, path.sketch.start_q1, atol=1e-12)
    assert end[0] - start[0] == pytest.approx((length - R / 2 * turn) / r, abs=1e-9)
    assert end[1] - start[1] == pytest.approx((length + R / 2 * turn) / r, abs=1e-9)
    np.testing.assert_allclose(end[2:], path.sketch.start_q1[2:], atol=1e-12)  # no targets


# ------------------------------------------------------------------------------ 4. q1d
@pytest.mark.parametrize("name", ["demo", "elbow", "tight"])
def test_q1d_is_twice_continuously_differentiable_through_start_and_end(name, dense, paths):
    t, q, dq, ddq = dense(name)
    a_limit = acceleration_limits(paths[name].sketch.settings)
    # measured (demo / elbow / tight): q̇ mismatch ≤ 5.3e-6 / 1.5e-6 / 4.7e-7 rad/s, q̈ mismatch
    # ≤ 5.9e-4 / 1.8e-3 / 2.3e-5 rad/s², q̈ step per ms ≤ 0.22 / 0.018 / 0.0056 rad/s² (the
    # demo: 46 short strokes, arm_joint2 at its acceleration limit, jerk ≈ 215 rad/s³)
    assert np.all(derivative_mismatch(t, q, dq) < 1e-4)  # a jump in q of 1e-7 rad breaks this
    assert np.all(derivative_mismatch(t, dq, ddq) < 1e-3 * a_limit)
    assert np.all(np.max(np.abs(np.diff(ddq, axis=0)), axis=0) <= 0.03 * a_limit)


@pytest.mark.parametrize("name", ["demo", "elbow", "tight"])
def test_q1d_is_at_rest_before_the_start_and_after_the_end(name, dense, paths):
    path = paths[name]
    t, q, dq, ddq = dense(name)
    before, after = t <= 0.0, t >= path.duration_s
    assert before.sum() >= 500 and after.sum() >= 500
    np.testing.assert_allclose(
        q[before], np.tile(path.sketch.start_q1, (before.sum(), 1)), atol=1e-12
    )
    np.testing.assert_array_equal(q[after], np.tile(q[after][0], (after.sum(), 1)))
    for derivative in (dq, ddq):
        np.testing.assert_array_equal(derivative[before | after], 0.0)
    # …and leaves and reaches rest smoothly: q̈ grows linearly from 0 (q̈(2h) = 2 q̈(h)) and q̇
    # quadratically (q̇(2h) = 4 q̇(h)); measured ≤ 1.1e-4 rad/s² and 4e-8 rad/s off (a jump of
    # q̈ at either end, e.g. a wrong boundary condition, shows here)
    for h1, h2 in ((DT_S, 2 * DT_S), (path.duration_s - DT_S, path.duration_s - 2 * DT_S)):
        one, two = path.sample(h1), path.sample(h2)
        assert np.max(np.abs(two.ddq1d - 2 * one.ddq1d)) < 1e-3
        assert np.max(np.abs(two.dq1d - 4 * one.dq1d)) < 1e-6
    end = path.sample(path.duration_s).q1d
    np.testing.assert_allclose(path.sample(path.duration_s + 100.0).q1d, end, atol=0)


@pytest.mark.parametrize("name", ["demo", "elbow", "tight"])
def test_q1d_stays_within_the_velocity_acceleration_and_position_limits(name, dense, paths, robot):
    path = paths[name]
    settings = path.sketch.settings
    _, q, dq, ddq = dense(name)
    v_limit = robot.limits.velocity_radps * settings.velocity_margin
    a_limit = acceleration_limits(settings)
    v_peak, a_peak = np.max(np.abs(dq), axis=0), np.max(np.abs(ddq), axis=0)
    assert np.all(v_peak <= v_limit) and np.all(a_peak <= a_limit)
    assert np.all(q[:, 2:] >= robot.limits.lower_rad[2:])
    assert np.all(q[:, 2:] <= robot.limits.upper_rad[2:])
    assert np.all(path.peak_velocity_ratio <= 1.0) and np.all(path.peak_accel_ratio <= 1.0)
    # the reported ratios are the ones the path has
    np.testing.assert_allclose(path.peak_velocity_ratio, v_peak / v_limit, rtol=1e-3, atol=1e-9)
    np.testing.assert_allclose(path.peak_accel_ratio, a_peak / a_limit, rtol=1e-3, atol=1e-9)
    assert path.time_scale >= 1.0
    if name == "tight":  # the scaling stretched it just enough: the binding limit is reached
        assert path.time_scale > 2.0  # measured 2.29
        peak = max(np.max(v_peak / v_limit), np.max(a_peak / a_limit))
        assert peak > 0.99  # measured 0.998 (arm_joint2's acceleration)
    # the platform within the operator's speed and acceleration (from the wheel rates)
    r = robot.wheel_radius_m
    speed, accel = r / 2 * (dq[:, 0] + dq[:, 1]), r / 2 * (ddq[:, 0] + ddq[:, 1])
    # measured on the elbow path: 0.1000038 m/s (the quintic through the 50 Hz samples
    # overshoots the cruise by 4e-5 of it) and 0.19999985 m/s²
    assert np.max(np.abs(speed)) <= settings.platform_speed_mps * (1 + 1e-4)
    assert np.max(np.abs(accel)) <= settings.platform_accel_mps2 * (1 + 1e-4)
    assert path.duration_s >= path.platform_length_m / settings.platform_speed_mps


# ------------------------------------------------------------------------------ 5. brush
def test_demo_brush_is_on_each_target_at_its_time(demo_path, demo_sketch, arm):
    path = demo_path
    times = path.target_times_s
    assert len(times) == len(demo_sketch.brush_targets) == 46
    assert np.all(np.diff(times) > 0) and 0 < times[0] and times[-1] < path.duration_s
    poses = np.array([path.platform_pose(t) for t in times])
    angles = np.array([path.sample(t).q1d[2:] for t in times])
    errors = np.linalg.norm(arm.world_positions(poses, angles) - demo_sketch.brush_targets, axis=1)
    assert np.max(errors) < 1e-5  # measured 1.2e-6 m (asked: 1 cm)


def test_demo_brush_and_targets_stay_inside_the_duct(demo_path, demo_sketch, arm, duct):
    path = demo_path
    assert all(duct.contains(p) for p in demo_sketch.brush_targets)
    times = np.arange(0.0, path.duration_s, 0.01)
    poses = np.array([path.platform_pose(t) for t in times])
    angles = np.array([path.sample(t).q1d[2:] for t in times])
    brush = arm.world_positions(poses, angles)
    assert all(duct.contains(p) for p in brush)
    assert brush[:, 2].max() < duct.layout.height_m  # measured 0.3965 m under a 0.4 m ceiling
    # the planner's own preview is the same forward kinematics
    np.testing.assert_allclose(
        path.brush_world_dense,
        arm.world_positions(path.pose_dense, path.q1_dense[:, 2:]),
        atol=1e-12,
    )


# ------------------------------------------------------------------------------ 6. refusals
def test_refuses_an_unreachable_brush_target_naming_it(robot, duct, arm):
    far = arm.p_base_shoulder + np.array([0.4, 0.0, 0.0])  # 0.4 m ahead, inside the duct
    assert duct.contains(far)
    sketch = sketch_at_origin(brush_targets=[[0.15, 0.2, 0.2], far])
    error = expect_planning_error(sketch, robot, duct)
    assert error.field == "brush_targets[1]"
    assert "0.400 m from the shoulder" in error.reason


def test_refuses_an_unreachable_brush_target_with_its_index_and_reach(robot, duct, arm):
    far = arm.p_base_shoulder + np.array([0.4, 0.0, 0.0])
    sketch = sketch_at_origin(brush_targets=[[0.15, 0.2, 0.2], far])
    error = expect_planning_error(sketch, robot, duct)
    assert error.index == 1 and "brush_targets[1]" in error.field
    assert "the arm reaches 0.300 m" in error.reason


def test_refuses_a_reachable_brush_target_outside_the_duct(robot, duct):
    outside = [0.15, 0.27, 0.2]  # 0.28 m from the shoulder, 2 cm beyond the left wall
    assert not duct.contains(outside)
    error = expect_planning_error(
        sketch_at_origin(brush_targets=[[0.15, 0.2, 0.2], outside]), robot, duct
    )
    assert error.field == "brush_targets[1]" and error.index == 1
    assert "leaves the duct" in error.reason


@pytest.mark.parametrize("waypoint", [(1.0, 0.6), (1.0, 0.2), (1.0, -0.2)])
def test_refuses_a_platform_waypoint_whose_footprint_leaves_the_duct(robot, duct, waypoint):
    sketch = sketch_at_origin(platform_waypoints=[(0.5, 0.0), waypoint, (1.5, 0.0)])
    error = expect_planning_error(sketch, robot, duct)
    assert error.field == "platform_waypoints[1]" and error.index == 1
    assert "footprint leaves the duct" in error.reason


@pytest.mark.parametrize("start_pose", [(0.0, -0.2, 0.0), (0.0, -1e5, 0.0), (-0.45, 0.0, 0.0)])
def test_refuses_a_start_pose_whose_footprint_is_off_the_duct_floor(robot, duct, start_pose):
    """The start is checked as every station of the path is — also with no platform waypoint
    (brush targets only), where no path is sampled: before issue 19 such a start ran, and one
    1e308 m away went on until the figures failed."""
    brush_only = Sketch(start_pose=start_pose, start_q1=STOWED_Q1,
                        brush_targets=[[0.15, 0.2, 0.2]])  # fmt: skip
    error = expect_planning_error(brush_only, robot, duct)
    assert error.field == "start.pose", error
    assert "must put the platform's footprint on the duct's floor (which spans x" in error.reason
    assert "is outside" in error.reason


def test_refuses_waypoints_too_far_apart_to_drive_in_the_longest_path(robot):
    """Chords beyond platform_speed_mps × MAX_DURATION_S are refused before the path is sampled
    every 2 mm (1e6 m of waypoints would be 5e8 samples)."""
    far = sketch_at_origin(platform_waypoints=[(50.0, 0.0), (1e6, 0.0)])
    error = expect_planning_error(far, robot, None)
    assert error.field == "platform_waypoints"
    assert "takes more than 900 s" in error.reason and "at most 90 m" in error.reason


def test_refuses_waypoints_closer_than_1_cm(robot, duct):
    error = expect_planning_error(
        sketch_at_origin(platform_waypoints=[(0.5, 0.0), (0.505, 0.0), (1.5, 0.0)]), robot, duct
    )
    assert error.field == "platform_waypoints[1]" and error.index == 1
    assert "0.005 m from platform_waypoints[0]" in error.reason and "0.01 m" in error.reason
    error = expect_planning_error(
        sketch_at_origin(platform_waypoints=[(0.005, 0.0), (1.5, 0.0)]), robot, duct
    )
    assert error.field == "platform_waypoints[0]" and "from the start" in error.reason


@pytest.mark.parametrize(
    ("targets", "offender"),
    [
        ([(0.5, 0.2, 0.1), (0.3, 0.2, 0.2)], 1),  # backwards
        ([(0.5, 0.2, 0.1), (0.6, 0.2, 0.2), (0.6, 0.2, 0.1)], 2),  # level with the previous one
    ],
)
def test_refuses_brush_targets_that_do_not_advance_while_driving(robot, duct, targets, offender):
    sketch = sketch_at_origin(platform_waypoints=[(0.5, 0.0), (1.0, 0.0)], brush_targets=targets)
    error = expect_planning_error(sketch, robot, duct)
    assert error.field == f"brush_targets[{offender}]" and error.index == offender
    assert f"not ahead of brush_targets[{offender - 1}]" in error.reason


@pytest.mark.parametrize(
    ("points", "field", "why"),
    [
        (
            {"platform_waypoints": [(0.5, 0.0), (1.0, float("nan"))]},
            "platform_waypoints[1]",
            "finite",
        ),
        ({"brush_targets": [(0.1, 0.2, float("inf"))]}, "brush_targets[0]", "finite"),
        ({"platform_waypoints": [(0.5, 0.0, 0.0)]}, "platform_waypoints", "2-number points"),
        ({"brush_targets": [(0.1, 0.2)]}, "brush_targets", "3-number points"),
        ({"platform_waypoints": [(0.5, 0.0), (1.0, 0.0, 0.0)]}, "platform_waypoints", "[x, y]"),
        ({"start_pose": (0.0, 0.0)}, "start.pose", "3 finite numbers"),
        ({"start_pose": (0.0, float("nan"), 0.0)}, "start.pose", "3 finite numbers"),
        ({"start_q1": (0.0,) * 4}, "start.q1", "5 finite numbers"),
    ],
)
def test_refuses_non_finite_values_and_wrong_shapes_naming_the_field(points, field, why):
    arguments = {"start_pose": (0.0, 0.0, 0.0), "start_q1": STOWED_Q1, **points}
    with pytest.raises(PlanningError) as caught:
        Sketch(**arguments)
    assert caught.value.field == field
    assert why in caught.value.reason


def test_refuses_a_start_arm_pose_outside_the_joint_limits(robot, duct):
    sketch = Sketch(start_pose=(0, 0, 0), start_q1=(0, 0, 0, 2.0, 0), platform_waypoints=[(1, 0)])
    error = expect_planning_error(sketch, robot, duct)
    assert error.field == "start.q1" and "arm_joint2" in error.reason


@pytest.mark.parametrize(
    ("setting", "value", "why"),
    [
        ("platform_speed_mps", -0.1, "must be in (0, 1]"),
        ("platform_speed_mps", 0.0, "must be in (0, 1]"),
        ("velocity_margin", 1.5, "must be in (0, 1]"),
        ("arm_accel_radps2", float("nan"), "must be in (0, 100]"),
        ("wheel_accel_radps2", float("inf"), "must be in (0, 100]"),
        ("velocity_margin", True, "must be a number"),
        ("brush_speed_mps", "0.3", "must be a number"),
        ("elbow", "sideways", "'up' or 'down'"),
    ],
)
def test_refuses_bad_settings_naming_them(setting, value, why):
    with pytest.raises(PlanningError) as caught:
        PathSettings(**{setting: value})
    assert caught.value.field == f"settings.{setting}"
    assert why in caught.value.reason


def test_refuses_an_empty_sketch(robot, duct):
    error = expect_planning_error(sketch_at_origin(), robot, duct)
    assert error.field == "platform_waypoints" and "nothing to do" in error.reason


# ------------------------------------------------------------------------------ 7. files
def test_sketch_survives_a_json_round_trip(demo_sketch):
    sketch = Sketch(
        start_pose=demo_sketch.start_pose,
        start_q1=demo_sketch.start_q1,
        platform_waypoints=demo_sketch.platform_waypoints,
        brush_targets=demo_sketch.brush_targets,
        settings=PathSettings(platform_speed_mps=0.07, elbow="down", velocity_margin=0.5),
        name="round trip",
    )
    again = Sketch.from_dict(json.loads(json.dumps(sketch.to_dict())))
    for name in ("start_pose", "start_q1", "platform_waypoints", "brush_targets"):
        np.testing.assert_array_equal(getattr(again, name), getattr(sketch, name))
    assert again.settings == sketch.settings and again.name == "round trip"
    assert again.settings.elbow == "down" and again.settings.platform_speed_mps == 0.07


def test_path_file_save_then_load_round_trips(demo_sketch, tmp_path):
    written = save_path_file(demo_sketch, tmp_path / "sub" / "path.json")
    assert written == tmp_path / "sub" / "path.json"
    assert [p.name for p in written.parent.iterdir()] == ["path.json"]  # no temporary left
    loaded = load_path_file(written)
    for name in ("start_pose", "start_q1", "platform_waypoints", "brush_targets"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(demo_sketch, name))
    assert loaded.settings == demo_sketch.settings and loaded.name == demo_sketch.name
    assert json.loads(written.read_text())["format"] == "ductbot-path"


def demo_data() -> dict:
    return json.loads(DEMO_PATH_FILE.read_text())


def with_change(change) -> dict:
    data = demo_data()
    change(data)
    return data


BAD_FILES = {
    "format": (lambda d: d.update(format="ductbot-route"), "format"),
    "version": (lambda d: d.update(version=2), "version"),
    "unknown key": (lambda d: d.update(colour="red"), "colour"),
    "unknown setting": (lambda d: d["settings"].update(speed=0.1), "settings.speed"),
    "setting out of range": (
        lambda d: d["settings"].update(platform_speed_mps=5.0),
        "settings.platform_speed_mps",
    ),
    "start missing": (lambda d: d.pop("start"), "start"),
    "waypoint of 3 numbers": (
        lambda d: d["platform_waypoints"].__setitem__(1, [0.3, 0.0, 0.0]),
        "platform_waypoints",
    ),
    "null in a point": (
        lambda d: d["platform_waypoints"].__setitem__(2, [0.8, None]),
        "platform_waypoints[2]",
    ),
    "'nan' in a point": (
        lambda d: d["brush_targets"].__setitem__(3, ["nan", 0.2, 0.1]),
        "brush_targets[3]",
    ),
    "NaN token in a point": (
        lambda d: d["brush_targets"].__setitem__(4, [float("nan"), 0.2, 0.1]),
        "brush_targets[4]",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_bad_path_files_are_refused_naming_the_file_and_the_field(case, tmp_path):
    change, field = BAD_FILES[case]
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(with_change(change)))  # json writes float("nan") as NaN
    with pytest.raises(PathFileError) as caught:
        load_path_file(path)
    message = str(caught.value)
    assert message.startswith(f"path file {path}: {field}"), message


def test_a_file_that_is_not_json_is_refused_with_the_position(tmp_path):
    path = tmp_path / "broken.json"
    path.write_text('{"format": "ductbot-path",\n "version": 1,,}')
    with pytest.raises(PathFileError, match="not a JSON file: line 2, column 15") as caught:
        load_path_file(path)
    assert str(path) in str(caught.value)
    with pytest.raises(PathFileError, match="cannot be read"):
        load_path_file(tmp_path / "missing.json")


@pytest.mark.parametrize(
    "change",
    [
        lambda d: d["platform_waypoints"].__setitem__(0, ["-0.1", 0.0]),
        lambda d: d["start"].__setitem__("pose", [True, 0.0, 0.0]),
        lambda d: d.update(version=True),
    ],
    ids=["string in a waypoint", "boolean in the start pose", "version true"],
)
def test_path_files_refuse_numbers_that_are_not_json_numbers(change):
    with pytest.raises(PlanningError):
        Sketch.from_dict(with_change(change))


@pytest.mark.parametrize(
    ("change", "field"),
    [
        (lambda d: d["platform_waypoints"].__setitem__(1, [0.3, 0.0, 0.0]), "platform_waypoints"),
        (lambda d: d["platform_waypoints"].__setitem__(2, [0.85, 0.2]), "platform_waypoints[2]"),
    ],
    ids=["bad schema", "infeasible"],
)
def test_headless_with_a_bad_path_file_exits_2_and_writes_nothing(change, field, tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(with_change(change)))
    out = tmp_path / "out"
    result = subprocess.run(
        [sys.executable, "-m", "app.cli", "headless", "--path", str(bad), "--out", str(out)]
        + ["--quiet", "--no-overlay"],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=REPO,
    )
    assert result.returncode == 2, result.stderr
    assert f"path file {bad}: {field}:" in result.stderr
    assert result.stdout == "" and not out.exists()


# ------------------------------------------------------------------------------ 8. blending
def test_blended_reference_switches_from_the_paper_reference_to_a_path_smoothly(demo_path):
    old, t_switch, blend = PaperReference(), 2.0, 2.0
    blended = BlendedReference(demo_path, t_switch, old.sample(t_switch), blend_s=blend)
    at_switch, before = blended.sample(t_switch), old.sample(t_switch)
    for name in ("q1d", "dq1d", "ddq1d"):
        np.testing.assert_allclose(getattr(at_switch, name), getattr(before, name), atol=1e-12)
    for t in np.linspace(t_switch + blend, t_switch + demo_path.duration_s + 1.0, 50):
        got, new = blended.sample(float(t)), demo_path.sample(float(t) - t_switch)
        for name in ("q1d", "dq1d", "ddq1d"):
            np.testing.assert_array_equal(getattr(got, name), getattr(new, name))
    # what the loop tracks: the old reference up to the switch, the blend from it on
    t, q, dq, ddq = sample_every_ms(
        Switched(old, blended, t_switch), t_switch - 0.5, t_switch + blend + 0.5
    )
    a_scale = np.max(np.abs(ddq), axis=0)  # measured 4.0 .. 8.0 rad/s²
    # measured: q̇ mismatch ≤ 4.5e-6 rad/s, q̈ mismatch ≤ 2.9e-4 rad/s², q̈ step ≤ 0.054 rad/s²
    assert np.all(derivative_mismatch(t, q, dq) < 1e-4)
    assert np.all(derivative_mismatch(t, dq, ddq) < 1e-3 * a_scale)
    assert np.all(np.max(np.abs(np.diff(ddq, axis=0)), axis=0) <= 0.02 * a_scale)


@pytest.mark.parametrize("blend_s", [0.0, -1.0, 60.5, float("nan"), float("inf")])
def test_blended_reference_refuses_a_blend_time_outside_0_to_60_s(blend_s):
    hold = HoldReference(np.zeros(5))
    with pytest.raises(InvalidReference, match="blend_s"):
        BlendedReference(hold, 0.0, hold.sample(0.0), blend_s=blend_s)
    BlendedReference(hold, 0.0, hold.sample(0.0), blend_s=60.0)  # the upper end is allowed


# ------------------------------------------------------------------------------ 9. wall pass
@pytest.mark.parametrize(
    ("surface", "corner_a", "corner_b", "side"),
    [
        (Surface.LEFT_WALL, (0.0, 0.25, 0.08), (1.9, 0.25, 0.24), 1.0),
        (Surface.RIGHT_WALL, (1.6, -0.25, 0.3), (0.4, -0.25, 0.05), -1.0),  # corners reversed
    ],
)
def test_wall_pass_zig_zags_along_a_straight_wall(duct, surface, corner_a, corner_b, side):
    pitch, standoff = 0.1, 0.025
    waypoints, targets = wall_pass(
        duct, surface, corner_a, corner_b, pitch_m=pitch, standoff_m=standoff
    )
    z0, z1 = sorted((corner_a[2], corner_b[2]))
    np.testing.assert_array_equal(targets[0::2, 2], z0)
    np.testing.assert_array_equal(targets[1::2, 2], z1)
    s0, s1 = sorted((duct.station_of(corner_a), duct.station_of(corner_b)))
    stations = np.array([duct.station_of(p) for p in targets])
    assert len(targets) == math.floor((s1 - s0) / pitch + 1e-9) + 1
    np.testing.assert_allclose(np.diff(targets[:, 0]), pitch, atol=1e-12)  # along +x
    assert stations[0] == pytest.approx(s0, abs=1e-3)
    for p in targets:  # standoff off the wall: the ray to the wall is that long
        hit = duct.raycast(p, [0.0, side, 0.0], surfaces=[surface])
        assert hit is not None and hit.distance_m == pytest.approx(standoff, abs=1e-9)
        assert duct.contains(p)
    for w in waypoints:
        assert abs(w[1]) < 1e-12  # the centre line of the first straight is y = 0
    np.testing.assert_allclose(np.diff(waypoints[:, 0]), np.diff(waypoints[:, 0])[0], atol=1e-12)
    assert np.all(np.diff(waypoints[:, 0]) <= 0.5 + 1e-12)
    assert waypoints[0, 0] == pytest.approx(targets[0, 0] - 0.10, abs=1e-3)  # shoulder beside


def test_wall_pass_reproduces_the_demo_path_file(duct, demo_sketch):
    waypoints, targets = wall_pass(
        duct,
        Surface.LEFT_WALL,
        (0.0, 0.25, 0.08),
        (1.9, 0.25, 0.24),
        pitch_m=0.04,
        inset_m=0.045,
    )  # the console's wall pass: the brush's radius inside the patch
    np.testing.assert_allclose(waypoints, demo_sketch.platform_waypoints, atol=1e-4)
    np.testing.assert_allclose(targets, demo_sketch.brush_targets, atol=1e-4)


def test_wall_pass_follows_the_outer_wall_around_the_elbow(duct):
    pitch, standoff = 0.05, 0.03
    a, _ = duct.centerline_pose(3.0)
    b, heading_b = duct.centerline_pose(3.9)
    right_b = b - 0.25 * np.array([-math.sin(heading_b), math.cos(heading_b)])
    waypoints, targets = wall_pass(
        duct,
        Surface.RIGHT_WALL,
        (a[0], -0.25, 0.1),
        (*right_b, 0.3),
        pitch_m=pitch,
        standoff_m=standoff,
    )
    stations = np.array([duct.station_of(p) for p in targets])
    np.testing.assert_allclose(np.diff(stations), pitch, atol=1.1e-3)  # station_of: 1 mm
    for p in targets:
        assert lateral_offset_m(duct, p) == pytest.approx(-(0.25 - standoff), abs=1e-4)
        assert duct.contains(p)
    for w in waypoints:
        assert lateral_offset_m(duct, w) == pytest.approx(0.0, abs=1e-4)
    assert np.all(np.linalg.norm(np.diff(waypoints, axis=0), axis=1) <= 0.5 + 1e-9)


@pytest.mark.parametrize("surface", [Surface.FLOOR, Surface.CEILING])
def test_wall_pass_refuses_the_floor_and_the_ceiling(duct, surface):
    with pytest.raises(PlanningError) as caught:
        wall_pass(duct, surface, (0.0, 0.25, 0.1), (1.0, 0.25, 0.2))
    assert caught.value.field == "wall_pass.surface"
    assert surface.name.lower() in caught.value.reason


def test_wall_pass_refuses_a_patch_shorter_than_two_strokes(duct):
    with pytest.raises(PlanningError) as caught:
        wall_pass(duct, Surface.LEFT_WALL, (0.0, 0.25, 0.1), (0.09, 0.25, 0.2), pitch_m=0.05)
    assert caught.value.field == "wall_pass" and "two strokes" in caught.value.reason
    _, targets = wall_pass(duct, Surface.LEFT_WALL, (0.0, 0.25, 0.1), (0.1, 0.25, 0.2))
    assert len(targets) == 3  # exactly two strokes is enough
