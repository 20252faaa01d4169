"""`plan_path`: a sketch to the reference q1d (the steps in `controller.planning`'s docstring),
and the checks that refuse what the platform or the arm cannot do."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import BSpline, CubicSpline, PPoly, make_interp_spline

from controller.planning.arm import ArmGeometry, ArmUnreachable, platform_footprint_m
from controller.planning.limits import (
    DENSE_RATE_HZ,
    MAX_DURATION_S,
    MIN_STATION_ADVANCE_M,
    MIN_WAYPOINT_SPACING_M,
    PlanningError,
)
from controller.planning.sketch import Sketch
from controller.reference import ReferenceSample


# ------------------------------------------------------------------------------ the plan
@dataclass(frozen=True)
class PlannedPath:
    """A feasible q1d(t) for t ∈ [0, duration_s], at rest before and after (a `Reference`).

    q1_spline: a PPoly of q1d, shape (5,) per time; its first and second derivatives give
    q̇1d, q̈1d. t_dense (N,) [s] and the planned pose_dense (N, 3), brush_world_dense (N, 3),
    q1_dense (N, 5) are for previews and checks. target_times_s (m,): when each brush target
    is reached. time_scale: how much the limits stretched the nominal timing (≥ 1).
    """

    sketch: Sketch
    duration_s: float
    q1_spline: PPoly
    dq1_spline: PPoly
    ddq1_spline: PPoly
    t_dense: np.ndarray
    pose_dense: np.ndarray
    q1_dense: np.ndarray
    brush_world_dense: np.ndarray
    target_times_s: np.ndarray
    time_scale: float
    platform_length_m: float
    peak_velocity_ratio: np.ndarray  # (5,) max |q̇1d| / velocity limit
    peak_accel_ratio: np.ndarray  # (5,) max |q̈1d| / acceleration limit

    @property
    def start_pose(self) -> np.ndarray:
        """(x, y, θ) (3,) of the platform where the path starts (as a `SampledReference`'s)."""
        return self.sketch.start_pose

    def sample(self, t_s: float) -> ReferenceSample:
        t = min(max(float(t_s), 0.0), self.duration_s)
        if t <= 0.0 or t >= self.duration_s:
            return ReferenceSample(self.q1_spline(t), np.zeros(5), np.zeros(5))
        return ReferenceSample(self.q1_spline(t), self.dq1_spline(t), self.ddq1_spline(t))

    def platform_pose(self, t_s: float) -> np.ndarray:
        """The planned (x, y, θ) (3,) at t (linear between the dense samples)."""
        t = min(max(float(t_s), 0.0), self.duration_s)
        return np.array([np.interp(t, self.t_dense, self.pose_dense[:, i]) for i in range(3)])


def _station_profile(length_m: float, v_max: float, a_max: float):
    """s(t) for driving `length_m` from rest to rest: cosine speed ramps (peak acceleration
    a_max, continuous) around a cruise at v_max. Returns (duration_s, s_of_t)."""
    if length_m <= 0:
        return 0.0, lambda t: np.zeros_like(np.asarray(t, dtype=float))
    v = v_max
    ramp = math.pi * v / (2 * a_max)
    if length_m < v * ramp:  # no room to cruise: lower the top speed
        v = math.sqrt(2 * a_max * length_m / math.pi)
        ramp = math.pi * v / (2 * a_max)
    cruise = (length_m - v * ramp) / v
    total = 2 * ramp + cruise

    def ramp_up(t):
        return v / 2 * (t - ramp / math.pi * np.sin(math.pi * t / ramp))

    def s_of_t(t):
        t = np.clip(np.asarray(t, dtype=float), 0.0, total)
        up = ramp_up(np.minimum(t, ramp))
        mid = v * np.clip(t - ramp, 0.0, cruise)
        down = np.where(t > ramp + cruise, v * ramp / 2 - ramp_up(total - t), 0.0)
        return np.where(t >= total, length_m, up + mid + down)

    return total, s_of_t


def _unit(v):
    return v / np.linalg.norm(v)


def plan_path(sketch: Sketch, robot, duct=None, *, arm: ArmGeometry | None = None) -> PlannedPath:
    """The sketch's q1d (see `controller.planning`'s docstring), in its five steps: the
    platform's path, its timing, the brush targets in time, the dense samples with the arm's
    inverse kinematics, and one time scaling into the limits. `robot` a DuctRobot (URDF geometry
    and limits), `duct` a DuctScene to keep the platform and the brush inside (optional).
    Raises PlanningError naming the waypoint or target and why."""
    settings = sketch.settings
    arm = arm or ArmGeometry.from_robot(robot)
    v_limit = robot.limits.velocity_radps * settings.velocity_margin
    a_limit = np.array([settings.wheel_accel_radps2] * 2 + [settings.arm_accel_radps2] * 3)
    _check_start_arm(arm, sketch.start_q1)
    if duct is not None:
        _check_start_in_duct(robot, duct, sketch.start_pose)
    path = _platform_path(sketch)
    if duct is not None and path.length_m > 0:
        _check_platform_in_duct(robot, duct, path.xy, path.heading, path.knot_index)
    # timing of the platform (nominal: the operator's speed, the wheels' limit on curves)
    kappa_max = float(np.max(np.abs(path.curvature)))
    r, R = robot.wheel_radius_m, robot.wheel_separation_m
    v_wheels = float(min(v_limit[:2])) * r / (1 + kappa_max * R / 2)
    v_cruise = min(settings.platform_speed_mps, v_wheels)
    drive_s, s_of_t = _station_profile(path.length_m, v_cruise, settings.platform_accel_mps2)
    brush = _brush_in_time(sketch, arm, path, drive_s, s_of_t)
    t_nom, pose, q1, brush_world = _dense_samples(sketch, arm, robot, path, s_of_t, brush)
    if duct is not None and brush.spline is not None:
        _check_brush_in_duct(duct, brush, t_nom, brush_world)
    spline, scale, v_ratio, a_ratio = _time_scaled(t_nom, q1, brush.stretch, v_limit, a_limit)
    duration = float(t_nom[-1] * scale)
    if duration > MAX_DURATION_S:
        raise PlanningError(
            "settings",
            f"the path takes {duration:.0f} s within the limits; "
            f"the longest allowed is {MAX_DURATION_S:.0f} s",
        )
    _check_arm_limits(robot, spline, duration)
    pp = _ppoly(spline)
    return PlannedPath(
        sketch=sketch,
        duration_s=duration,
        q1_spline=pp,
        dq1_spline=pp.derivative(1),
        ddq1_spline=pp.derivative(2),
        t_dense=t_nom * scale,
        pose_dense=pose,
        q1_dense=q1,
        brush_world_dense=brush_world,
        target_times_s=brush.knot_times * scale,
        time_scale=scale,
        platform_length_m=path.length_m,
        peak_velocity_ratio=v_ratio,
        peak_accel_ratio=a_ratio,
    )


@dataclass(frozen=True)
class _PlatformPath:
    """The platform's path, sampled densely: xy (n, 2) [m], arc length s (n,) [m], heading (n,)
    [rad], curvature (n,) [1/m], and the sample index of each knot (start + waypoints)."""

    xy: np.ndarray
    s: np.ndarray
    heading: np.ndarray
    curvature: np.ndarray
    knot_index: np.ndarray

    @property
    def length_m(self) -> float:
        return float(self.s[-1])

    def pose_at_station(self, s):
        """(x, y, heading) at arc length s (scalar or (k,)), clipped to the path."""
        s = np.clip(s, 0.0, self.length_m)
        return (
            np.interp(s, self.s, self.xy[:, 0]),
            np.interp(s, self.s, self.xy[:, 1]),
            np.interp(s, self.s, self.heading),
        )


def _platform_path(sketch: Sketch) -> _PlatformPath:
    """Step 1: a C² cubic spline through the start and the waypoints, leaving along the start
    heading, sampled every ≈ 2 mm of its parameter (chord length)."""
    x0, y0, theta0 = sketch.start_pose.tolist()
    points = np.vstack([[x0, y0], sketch.platform_waypoints])
    for i in range(1, len(points)):
        gap = float(np.linalg.norm(points[i] - points[i - 1]))
        if gap < MIN_WAYPOINT_SPACING_M:
            what = "the start" if i == 1 else f"platform_waypoints[{i - 2}]"
            raise PlanningError(
                f"platform_waypoints[{i - 1}]",
                f"is {gap:.3f} m from {what}; waypoints must be ≥ {MIN_WAYPOINT_SPACING_M} m apart",
                index=i - 1,
            )
    if len(points) < 2:
        return _PlatformPath(np.array([[x0, y0]]), np.zeros(1), np.array([theta0]), np.zeros(1),
                             np.zeros(1, dtype=int))  # fmt: skip
    heading0 = np.array([math.cos(theta0), math.sin(theta0)])
    chords = np.linalg.norm(np.diff(points, axis=0), axis=1)
    u_knots = np.concatenate([[0.0], np.cumsum(chords)])
    _check_not_too_long(float(u_knots[-1]), sketch.settings.platform_speed_mps)
    spline = CubicSpline(u_knots, points, bc_type=((1, heading0 * 1.0), (2, np.zeros(2))))
    n_dense = int(max(400, u_knots[-1] / 0.002))
    u = np.linspace(0.0, u_knots[-1], n_dense)
    xy, d1, d2 = spline(u), spline(u, 1), spline(u, 2)
    speed_u = np.linalg.norm(d1, axis=1)
    if np.any(speed_u < 1e-6):
        raise PlanningError(
            "platform_waypoints",
            "the spline through them has a cusp; space the waypoints more evenly",
        )
    s_dense = np.concatenate([[0.0], np.cumsum(0.5 * (speed_u[1:] + speed_u[:-1]) * np.diff(u))])
    heading = np.unwrap(np.arctan2(d1[:, 1], d1[:, 0]))
    heading += theta0 - heading[0]
    curvature = (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / speed_u**3
    knot_index = np.searchsorted(u, u_knots, side="left").clip(0, n_dense - 1)
    return _PlatformPath(xy, s_dense, heading, curvature, knot_index)


@dataclass(frozen=True)
class _BrushInTime:
    """Step 3's result: when each target is reached (knot_times (m,) [s], after `lead_in_s`),
    the nominal end, the brush's knots in the platform frame (t_knots (m+1,), p_base_knots
    (m+1, 3), the start first), their minimum-jerk `spline` (None without targets), how much
    the brush's speed limit stretches time, and the joint-space approach to the first target."""

    lead_in_s: float
    knot_times: np.ndarray
    t_end_nominal: float
    t_knots: list
    p_base_knots: list
    spline: _MinimumJerkPolyline | None
    stretch: float
    arm_first: np.ndarray | None
    approach_in_joints: bool


def _brush_in_time(sketch: Sketch, arm: ArmGeometry, path: _PlatformPath, drive_s: float,
                   s_of_t) -> _BrushInTime:  # fmt: skip
    """Step 3: each target's station (the shoulder beside it) and time; the approach from the
    start arm pose gets enough time; the targets in the platform frame at their times, each
    checked reachable (the error names it, with its own distance)."""
    settings = sketch.settings
    x0, y0, theta0 = sketch.start_pose.tolist()
    q1_start = sketch.start_q1
    targets = sketch.brush_targets
    m = len(targets)
    d_mount = float(arm.p_base_joint1[0])
    p_base_start = arm.forward(q1_start[2:])
    lead_in = 0.0
    knot_times = np.zeros(m)
    length = path.length_m
    if m and length > 0:
        xy, heading, s_dense = path.xy, path.heading, path.s
        shoulder_xy = xy + d_mount * np.column_stack([np.cos(heading), np.sin(heading)])
        stations = np.array(
            [s_dense[int(np.argmin(np.linalg.norm(shoulder_xy - p[:2], axis=1)))] for p in targets]
        )
        for k in range(1, m):
            if stations[k] < stations[k - 1] + MIN_STATION_ADVANCE_M:
                raise PlanningError(
                    f"brush_targets[{k}]",
                    f"is beside platform station {stations[k]:.3f} m, not ahead of "
                    f"brush_targets[{k - 1}] (at {stations[k - 1]:.3f} m): while the platform "
                    f"drives, brush targets must advance along its path by ≥ "
                    f"{MIN_STATION_ADVANCE_M} m",
                    index=k,
                )
        t_grid = np.linspace(0.0, drive_s, max(2, int(drive_s * 1000)))
        s_grid = s_of_t(t_grid)
        knot_times = np.interp(stations, s_grid, t_grid)
        # The approach from the start arm pose to the first target gets enough time.
        p1_base = _to_base(targets[0], *path.pose_at_station(stations[0]))
        approach = 1.875 * float(np.linalg.norm(p1_base - p_base_start)) / settings.brush_speed_mps
        lead_in = max(0.0, approach - knot_times[0])
    elif m:
        gaps = np.linalg.norm(
            np.diff(
                np.vstack([p_base_start, [_to_base(p, x0, y0, theta0) for p in targets]]), axis=0
            ),
            axis=1,
        )
        knot_times = np.cumsum(np.maximum(gaps, 1e-3) * 1.875 / settings.brush_speed_mps)
    knot_times = knot_times + lead_in
    t_end_nominal = max(lead_in + drive_s, (knot_times[-1] if m else 0.0) + (0.5 if m else 0.0))
    if t_end_nominal <= 0:
        raise PlanningError(
            "platform_waypoints",
            "the sketch has no platform waypoint and no brush target: nothing to do",
        )
    # brush targets in the platform frame at their times, then a spline through them in time
    p_base_knots = [p_base_start, *_targets_in_platform_frame(sketch, arm, path, s_of_t,
                                                              knot_times, lead_in)]  # fmt: skip
    t_knots = [0.0, *(float(t) for t in knot_times)]
    if not m:
        return _BrushInTime(lead_in, knot_times, t_end_nominal, t_knots, p_base_knots, None, 1.0,
                            None, False)  # fmt: skip
    speeds = np.linalg.norm(np.diff(p_base_knots, axis=0), axis=1) / np.diff(t_knots)
    # a minimum-jerk segment peaks at 15/8 of its mean speed
    stretch = max(1.0, 1.875 * float(np.max(speeds)) / settings.brush_speed_mps)
    spline = _MinimumJerkPolyline(np.array(t_knots), np.array(p_base_knots))
    # The approach to the first target: a straight line in the platform frame if the arm can
    # follow it, else in joint space (the brush is not cleaning yet, and a straight line from
    # an arbitrary arm pose may fold the arm past its limits).
    arm_first = arm.inverse(p_base_knots[1], elbow=settings.elbow, yaw_hint_rad=q1_start[2])
    approach_in_joints = not _line_reachable(
        arm, p_base_knots[0], p_base_knots[1], settings.elbow, float(q1_start[2])
    )
    return _BrushInTime(lead_in, knot_times, t_end_nominal, t_knots, p_base_knots, spline,
                        stretch, arm_first, approach_in_joints)  # fmt: skip


def _targets_in_platform_frame(sketch: Sketch, arm: ArmGeometry, path: _PlatformPath, s_of_t,
                               knot_times, lead_in_s: float) -> list:  # fmt: skip
    """Each brush target (3,) in the platform frame when the platform passes it, checked
    reachable on its own first: the error names it, with its own distance."""
    p_base_knots = []
    for k, target in enumerate(sketch.brush_targets):
        xk, yk, thk = path.pose_at_station(s_of_t(np.asarray(knot_times[k]) - lead_in_s))
        p_base = _to_base(target, float(xk), float(yk), float(thk))
        try:
            arm.inverse(p_base, elbow=sketch.settings.elbow)
        except ArmUnreachable as error:
            raise PlanningError(
                f"brush_targets[{k}]",
                f"{np.round(p_base, 3).tolist()} (platform frame, when the platform is at "
                f"({xk:.3f}, {yk:.3f})) {error}",
                index=k,
            ) from None
        p_base_knots.append(p_base)
    return p_base_knots


def _dense_samples(sketch: Sketch, arm: ArmGeometry, robot, path: _PlatformPath, s_of_t,
                   brush: _BrushInTime):  # fmt: skip
    """Step 4, at DENSE_RATE_HZ of nominal time: the platform's pose (n, 3), the wheel angles
    (the differential drive's inverse kinematics integrated along the path), the brush in the
    base frame and the arm's angles by its inverse kinematics (one elbow, the yaw branch
    nearest the previous sample). Returns (t_nom (n,), pose (n, 3), q1 (n, 5), brush_world
    (n, 3))."""
    settings, q1_start = sketch.settings, sketch.start_q1
    theta0 = float(sketch.start_pose[2])
    r, R = robot.wheel_radius_m, robot.wheel_separation_m
    knot_times, t_knots, m = brush.knot_times, brush.t_knots, len(sketch.brush_targets)
    n = max(3, math.ceil(brush.t_end_nominal * DENSE_RATE_HZ) + 1)
    t_nom = np.linspace(0.0, brush.t_end_nominal, n)
    s_t = s_of_t(t_nom - brush.lead_in_s)
    x_t, y_t, th_t = path.pose_at_station(s_t)
    q1 = np.empty((n, 5))
    q1[:, 0] = q1_start[0] + (s_t - R / 2 * (th_t - theta0)) / r
    q1[:, 1] = q1_start[1] + (s_t + R / 2 * (th_t - theta0)) / r
    brush_world = np.empty((n, 3))
    yaw = float(q1_start[2])
    for i in range(n):
        if brush.spline is None:
            angles = q1_start[2:]
        elif brush.approach_in_joints and t_nom[i] < t_knots[1]:
            tau = t_nom[i] / t_knots[1]
            angles = q1_start[2:] + (brush.arm_first - q1_start[2:]) * (
                tau**3 * (10 - 15 * tau + 6 * tau**2)
            )
        else:
            p_base = brush.spline(t_nom[i])
            try:
                angles = arm.inverse(p_base, elbow=settings.elbow, yaw_hint_rad=yaw)
            except ArmUnreachable as error:
                k = int(np.searchsorted(knot_times, t_nom[i] - 1e-9))
                where = (
                    f"brush_targets[{k}]"
                    if k < m and abs(knot_times[k] - t_nom[i]) < 0.05
                    else f"brush_targets[{max(k - 1, 0)}]"
                    if k >= m
                    else f"the way to brush_targets[{k}]"
                )
                raise PlanningError(
                    where,
                    f"the brush position {np.round(p_base, 3).tolist()} (platform frame) {error}",
                    index=min(k, m - 1),
                ) from None
            yaw = float(angles[0])
        q1[i, 2:] = angles
        brush_world[i] = _to_world(arm.forward(angles), x_t[i], y_t[i], th_t[i])
    return t_nom, np.column_stack([x_t, y_t, th_t]), q1, brush_world


def _check_brush_in_duct(duct, brush: _BrushInTime, t_nom, brush_world) -> None:
    n, m = len(t_nom), len(brush.knot_times)
    outside = [i for i in range(0, n, max(1, n // 400)) if not duct.contains(brush_world[i])]
    if outside:
        i = outside[0]
        k = min(int(np.searchsorted(brush.knot_times, t_nom[i])), m - 1)
        raise PlanningError(
            f"brush_targets[{k}]",
            f"the brush leaves the duct at {np.round(brush_world[i], 3)} on the way there",
            index=k,
        )


def _time_scaled(t_nom, q1, stretch: float, v_limit, a_limit):
    """Step 5: the q1d spline, at rest at both ends, then one uniform time scaling (≥ the
    brush's `stretch`) into the velocity and acceleration limits. Returns (spline, scale,
    peak velocity ratios (5,), peak acceleration ratios (5,))."""
    scale = stretch
    for _ in range(3):
        spline = _rest_to_rest_spline(t_nom * scale, q1)
        v_ratio, a_ratio = _peak_ratios(spline, t_nom[-1] * scale, v_limit, a_limit)
        need = max(1.0, float(np.max(v_ratio)), math.sqrt(float(np.max(a_ratio))))
        if need <= 1.0 + 1e-9:
            break
        scale *= need * 1.001
    return spline, scale, v_ratio, a_ratio


def _check_arm_limits(robot, spline, duration: float) -> None:
    lower, upper = robot.limits.lower_rad, robot.limits.upper_rad
    check_t = np.linspace(0.0, duration, max(1000, int(duration * 200)))
    q_check = spline(check_t)
    for j in range(2, 5):
        if np.any(q_check[:, j] < lower[j] - 1e-9) or np.any(q_check[:, j] > upper[j] + 1e-9):
            raise PlanningError(
                "brush_targets",
                f"the interpolated path leaves the limits of {robot.limits.names[j]}",
            )


def _check_start_arm(arm: ArmGeometry, q1_start: np.ndarray) -> None:
    for j, name in enumerate(("arm_joint1", "arm_joint2", "arm_joint3")):
        value = q1_start[2 + j]
        if not arm.lower_rad[j] - 1e-9 <= value <= arm.upper_rad[j] + 1e-9:
            raise PlanningError(
                "start.q1",
                f"{name} = {value:.3f} rad is outside its limits "
                f"{arm.lower_rad[j]:.2f}..{arm.upper_rad[j]:.2f}",
            )


FOOTPRINT_CHECK_HEIGHT_M = 0.05  # the footprint's corners are tested this high above the floor


def _footprint_corners(footprint_m: np.ndarray, xy, heading: float) -> np.ndarray:
    """The world (x, y) (4, 2) [m] of the corners of the platform's footprint
    (`platform_footprint_m`) with its base frame at `xy` (2,) heading `heading` [rad]."""
    x_min, x_max, y_min, y_max = footprint_m
    corners = np.array([[x_min, y_min], [x_min, y_max], [x_max, y_min], [x_max, y_max]])
    c, s = math.cos(heading), math.sin(heading)
    return np.asarray(xy, dtype=float) + corners @ np.array([[c, s], [-s, c]])


def _check_start_in_duct(robot, duct, start_pose: np.ndarray) -> None:
    """The platform's footprint at the start pose on the duct's floor, as at every station of
    its path (`_check_platform_in_duct`): the path's spline, the run and its figures all start
    there (a start 1e308 m away overflowed them)."""
    footprint_m = platform_footprint_m(robot)
    for corner in _footprint_corners(footprint_m, start_pose[:2], float(start_pose[2])):
        if not duct.contains([corner[0], corner[1], FOOTPRINT_CHECK_HEIGHT_M]):
            (x_lo, y_lo, _), (x_hi, y_hi, _) = duct.inner_mesh.bounds
            raise PlanningError(
                "start.pose",
                f"must put the platform's footprint on the duct's floor (which spans x "
                f"[{x_lo:.3f}, {x_hi:.3f}] m, y [{y_lo:.3f}, {y_hi:.3f}] m in this layout), "
                f"got {np.round(start_pose, 3).tolist()}: its corner at ({corner[0]:.3f}, "
                f"{corner[1]:.3f}) is outside",
            )


def _check_not_too_long(chords_m: float, speed_mps: float) -> None:
    """The path through the waypoints is at least as long as its chords, so it takes at least
    chords_m / platform_speed_mps: beyond MAX_DURATION_S it is refused before it is sampled
    every 2 mm (1e6 m of waypoints would be 5e8 samples)."""
    if chords_m > speed_mps * MAX_DURATION_S:
        raise PlanningError(
            "platform_waypoints",
            f"span {chords_m:.4g} m: at platform_speed_mps = {speed_mps:g} m/s that takes more "
            f"than {MAX_DURATION_S:.0f} s, the longest allowed (at most "
            f"{speed_mps * MAX_DURATION_S:.0f} m)",
        )


def _check_platform_in_duct(robot, duct, xy, heading, knot_index) -> None:
    footprint_m = platform_footprint_m(robot)
    step = max(1, len(xy) // 600)
    for i in range(0, len(xy), step):
        for corner in _footprint_corners(footprint_m, xy[i], float(heading[i])):
            if not duct.contains([corner[0], corner[1], FOOTPRINT_CHECK_HEIGHT_M]):
                k = int(np.searchsorted(knot_index, i, side="left"))
                name = f"platform_waypoints[{max(k - 1, 0)}]"
                raise PlanningError(
                    name,
                    f"the platform's footprint leaves the duct at ({corner[0]:.3f}, "
                    f"{corner[1]:.3f}) on the way there",
                    index=max(k - 1, 0),
                )


def _to_base(p_world, x, y, theta) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    dx, dy = p_world[0] - x, p_world[1] - y
    return np.array([c * dx + s * dy, -s * dx + c * dy, p_world[2]])


def _to_world(p_base, x, y, theta) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array(
        [x + c * p_base[0] - s * p_base[1], y + s * p_base[0] + c * p_base[1], p_base[2]]
    )


def _line_reachable(arm: ArmGeometry, a, b, elbow: str, yaw: float, samples: int = 60) -> bool:
    for tau in np.linspace(0.0, 1.0, samples):
        try:
            yaw = float(arm.inverse(a + (b - a) * tau, elbow=elbow, yaw_hint_rad=yaw)[0])
        except ArmUnreachable:
            return False
    return True


class _MinimumJerkPolyline:
    """p(t) (3,) through knots p_k at t_k along straight lines, each segment with the
    minimum-jerk profile 10τ³ − 15τ⁴ + 6τ⁵ (at rest with zero acceleration at every knot, so
    C² everywhere and no overshoot); held at the last knot after t_k[-1]."""

    def __init__(self, t_knots: np.ndarray, p_knots: np.ndarray):
        self.t, self.p = t_knots, p_knots

    def __call__(self, t: float) -> np.ndarray:
        t_k, p_k = self.t, self.p
        if t >= t_k[-1]:
            return p_k[-1].copy()
        k = max(0, int(np.searchsorted(t_k, t, side="right")) - 1)
        tau = (t - t_k[k]) / (t_k[k + 1] - t_k[k])
        phase = tau**3 * (10 - 15 * tau + 6 * tau**2)
        return p_k[k] + (p_k[k + 1] - p_k[k]) * phase


def _rest_to_rest_spline(t: np.ndarray, values: np.ndarray):
    """Interpolating spline through (t, values), at rest with zero acceleration at both ends:
    quintic where there are enough points, else the quintic/cubic that the points allow."""
    zeros = np.zeros(values.shape[1:])
    if len(t) >= 2:
        return make_interp_spline(
            t, values, k=5, bc_type=([(1, zeros), (2, zeros)], [(1, zeros), (2, zeros)])
        )
    raise ValueError("need at least two samples")


def _ppoly(spline) -> PPoly:
    """The vector-valued BSpline as one PPoly (fast scalar evaluation; scipy converts only
    scalar-valued splines, so joint by joint)."""
    parts = [
        PPoly.from_spline(BSpline(spline.t, spline.c[:, j], spline.k))
        for j in range(spline.c.shape[1])
    ]
    return PPoly(np.stack([part.c for part in parts], axis=-1), parts[0].x)


def _peak_ratios(spline, duration_s, v_limit, a_limit):
    t = np.linspace(0.0, duration_s, max(2000, int(duration_s * 500)))
    v = np.max(np.abs(spline(t, 1)), axis=0)
    a = np.max(np.abs(spline(t, 2)), axis=0)
    return v / v_limit, a / a_limit
