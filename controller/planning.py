"""From a sketch (platform waypoints on the floor, brush targets on the walls) to the reference q1d.

Pure functions of their inputs; nothing here holds a thread or a socket.

    sketch ──► platform path: a C² cubic spline through the start and the waypoints, leaving
               along the start heading; heading from the tangent; arc length s
           ──► timing: cruise at a constant speed with cosine ramps (continuous acceleration),
               the cruise speed limited by the wheels' speed on the tightest curve
           ──► wheel angles, exactly: θL = θL0 + (s − R/2 Δθ)/r, θR = θR0 + (s + R/2 Δθ)/r
               (the differential drive's inverse kinematics integrated along the path: dθ = κ ds)
           ──► brush: each target is reached when the shoulder passes beside it (the platform
               station nearest it); the brush moves through the targets *in the platform frame*
               along a quintic spline in time (C⁴, at rest at both ends), so on a straight duct a
               brush on a wall stays on the wall between targets
           ──► arm angles by closed-form 3-DOF inverse kinematics (`ArmGeometry.inverse`) with
               one elbow for the whole path and the yaw branch nearest the previous sample; the
               approach from the start pose to the first target goes in joint space (minimum
               jerk) when the arm cannot follow the straight line
           ──► q1d: a quintic interpolating spline in time through dense samples (at rest with
               zero acceleration at both ends, so q1d, q̇1d, q̈1d are continuous, also into the
               hold that follows), then one uniform time scaling so that every joint stays
               within its velocity and acceleration limits.

A waypoint the arm cannot reach or that the platform cannot drive to is refused with a
`PlanningError` naming it (`brush_targets[2]`) and why; nothing is returned.

Units: m, rad, s. Shapes in the docstrings; q1 order (θL, θR, θ1, θ2, θ3) throughout.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BeforeValidator, ConfigDict, Field, ValidationError, WrapValidator
from scipy.interpolate import BSpline, CubicSpline, PPoly, make_interp_spline

from controller.exceptions import ControllerError
from controller.reference import ReferenceSample
from robot_description.schema import COORDINATE_LIMIT, FileModel, Name, numbers, refusal, refused

PATH_FILE_VERSION = 1
MAX_WAYPOINTS = 500
MAX_DURATION_S = 900.0
MIN_WAYPOINT_SPACING_M = 0.01
MIN_STATION_ADVANCE_M = 0.005
DENSE_RATE_HZ = 50.0


class PlanningError(ControllerError):
    """A sketch that cannot become a feasible q1d. `field` names the waypoint or setting
    (e.g. "brush_targets[2]"), `index` its position in its list (or None)."""

    def __init__(self, field_name: str, reason: str, *, index: int | None = None):
        super().__init__(f"{field_name}: {reason}")
        self.field = field_name
        self.reason = reason
        self.index = index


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


# ------------------------------------------------------------------------------ the sketch
class _RefusedAsPlanningError(type(FileModel)):
    """`PathSettings(...)` in code raises PlanningError naming the setting; inside a path file
    the file's refusal names it (pydantic builds nested models without calling the class)."""

    def __call__(cls, **settings: Any) -> Any:
        try:
            return super().__call__(**settings)
        except ValidationError as error:
            why = refusal(error, cls, settings)
            raise PlanningError(f"settings.{why.path}", why.reason) from None


class PathSettings(FileModel, metaclass=_RefusedAsPlanningError):
    """The operator's limits for a path: platform_speed_mps [m/s] and platform_accel_mps2
    [m/s²] along it, brush_speed_mps [m/s] (the brush's peak speed relative to the platform),
    wheel_accel_radps2 and arm_accel_radps2 [rad/s²], velocity_margin (the fraction of the URDF
    velocity limits a path may use) and the arm's elbow."""

    model_config = ConfigDict(frozen=True)

    platform_speed_mps: Annotated[float, Field(gt=0, le=1)] = 0.10
    platform_accel_mps2: Annotated[float, Field(gt=0, le=2)] = 0.20
    brush_speed_mps: Annotated[float, Field(gt=0, le=1)] = 0.30
    wheel_accel_radps2: Annotated[float, Field(gt=0, le=100)] = 10.0
    arm_accel_radps2: Annotated[float, Field(gt=0, le=100)] = 10.0
    velocity_margin: Annotated[float, Field(gt=0, le=1)] = 0.9
    elbow: Literal["up", "down"] = "up"


def _not_a_boolean(value: Any) -> Any:
    """JSON's true is no version number (in Python, True == 1)."""
    if isinstance(value, bool):
        raise refused(f"must be {PATH_FILE_VERSION}, got {value!r}")
    return value


def _at_the_list(point: str) -> WrapValidator:
    """A point of the wrong length is refused at its list (`platform_waypoints`), saying which."""

    def check(value: Any, handler: Any) -> Any:
        try:
            return handler(value)
        except ValidationError as error:
            for details in error.errors():
                if details["type"] in ("too_short", "too_long") and len(details["loc"]) == 1:
                    index, got = details["loc"][0], details["input"]
                    reason = f"must be a list of {point} points, got {got!r} at [{index}]"
                    raise refused(reason) from None
            raise

    return WrapValidator(check)


FloorPoints = Annotated[
    list[numbers(2, limit=COORDINATE_LIMIT)],
    Field(max_length=MAX_WAYPOINTS),
    _at_the_list("[x, y]"),
]
BrushPoints = Annotated[
    list[numbers(3, limit=COORDINATE_LIMIT)],
    Field(max_length=MAX_WAYPOINTS),
    _at_the_list("[x, y, z]"),
]


class PathStart(FileModel):
    """Where a path starts: the platform's base-frame pose (x, y, θ) [m, m, rad] and the five
    joint angles q1 (θL, θR, θ1, θ2, θ3) [rad] there, each within ±COORDINATE_LIMIT (the
    planner then keeps the pose on the duct's floor and the arm within its limits)."""

    pose: numbers(3, limit=COORDINATE_LIMIT)
    q1: numbers(5, limit=COORDINATE_LIMIT) = Field([0.0] * 5)


class PathFile(FileModel):
    """A path file (README "File formats"), in the world frame: format and version, a name, where
    the path starts, the floor points [x, y] [m] the platform's base frame drives through and
    the positions [x, y, z] [m] of the brush frame (the tip of link 3), each in order, and the
    operator's settings."""

    format: Literal["ductbot-path"]
    version: Annotated[Literal[PATH_FILE_VERSION], BeforeValidator(_not_a_boolean)]
    name: Name = "path"
    start: PathStart
    platform_waypoints: FloorPoints = Field([])
    brush_targets: BrushPoints = Field([])
    settings: PathSettings = PathSettings()


def _refuse_non_numbers(name: str, value) -> None:
    """Numbers only: a string or a boolean where a number belongs in a Sketch built in code is
    refused (NumPy would convert "0.1" and True silently; files are checked by PathFile)."""
    if isinstance(value, list | tuple):
        for i, item in enumerate(value):
            _refuse_non_numbers(f"{name}[{i}]", item)
    elif isinstance(value, bool | str) or value is None:
        raise PlanningError(name, f"must be a number, got {value!r}")


def _points(name: str, value, dim: int) -> np.ndarray:
    if value is None:
        value = []
    _refuse_non_numbers(name, value)
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise PlanningError(
            name, f"must be a list of [{'x, y' if dim == 2 else 'x, y, z'}] points in metres"
        ) from None
    if array.size == 0:
        return np.zeros((0, dim))
    if array.ndim != 2 or array.shape[1] != dim:
        raise PlanningError(
            name, f"must be a list of {dim}-number points, got shape {list(np.shape(array))}"
        )
    if len(array) > MAX_WAYPOINTS:
        raise PlanningError(name, f"has {len(array)} points; at most {MAX_WAYPOINTS}")
    bad = np.flatnonzero(~np.all(np.isfinite(array), axis=1))
    if len(bad):
        raise PlanningError(
            f"{name}[{bad[0]}]", f"must be finite, got {array[bad[0]].tolist()}", index=int(bad[0])
        )
    array.setflags(write=False)
    return array


def _vector(name: str, value, size: int) -> np.ndarray:
    _refuse_non_numbers(name, value)
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise PlanningError(name, f"must be {size} numbers, got {value!r}") from None
    if array.shape != (size,) or not np.all(np.isfinite(array)):
        raise PlanningError(name, f"must be {size} finite numbers, got {value!r}")
    array.setflags(write=False)
    return array


@dataclass(frozen=True)
class Sketch:
    """What the operator drew, in the world frame.

    start_pose: (x, y, θ) (3,) [m, m, rad] of the platform when the path starts;
    start_q1: (5,) q1 at the start (wheel angles and arm angles) [rad];
    platform_waypoints: (n, 2) floor points the platform's base frame drives through, in order;
    brush_targets: (m, 3) positions of the brush frame (the tip of link 3), in order.
    """

    start_pose: np.ndarray
    start_q1: np.ndarray
    platform_waypoints: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    brush_targets: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    settings: PathSettings = field(default_factory=PathSettings)
    name: str = "path"

    def __post_init__(self):
        object.__setattr__(self, "start_pose", _vector("start.pose", self.start_pose, 3))
        object.__setattr__(self, "start_q1", _vector("start.q1", self.start_q1, 5))
        object.__setattr__(
            self, "platform_waypoints", _points("platform_waypoints", self.platform_waypoints, 2)
        )
        object.__setattr__(self, "brush_targets", _points("brush_targets", self.brush_targets, 3))
        if not isinstance(self.settings, PathSettings):
            raise PlanningError("settings", "must be a PathSettings")

    def with_points(self, *, platform_waypoints=None, brush_targets=None) -> Sketch:
        return replace(
            self,
            platform_waypoints=(
                self.platform_waypoints if platform_waypoints is None else platform_waypoints
            ),
            brush_targets=self.brush_targets if brush_targets is None else brush_targets,
        )

    # ------------------------------------------------------------------ versioned JSON
    def to_dict(self) -> dict[str, Any]:
        """The path file's content (`PathFile`): versioned, plain JSON types."""
        return {
            "format": "ductbot-path",
            "version": PATH_FILE_VERSION,
            "name": self.name,
            "start": {"pose": self.start_pose.tolist(), "q1": self.start_q1.tolist()},
            "platform_waypoints": self.platform_waypoints.tolist(),
            "brush_targets": self.brush_targets.tolist(),
            "settings": self.settings.model_dump(),
        }

    @classmethod
    def from_dict(cls, data: Any) -> Sketch:
        """Parse a path file's content (`PathFile`); a refusal names the field (PlanningError)."""
        try:
            file = PathFile.model_validate(data)
        except ValidationError as error:
            why = refusal(error, PathFile, data)
            raise PlanningError(why.path or "(file)", why.reason) from None
        return cls(
            start_pose=file.start.pose,
            start_q1=file.start.q1,
            platform_waypoints=file.platform_waypoints,
            brush_targets=file.brush_targets,
            settings=file.settings,
            name=file.name,
        )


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
    """The sketch's q1d (see the module docstring). `robot` a DuctRobot (URDF geometry and
    limits), `duct` a DuctScene to keep the platform and the brush inside (optional).
    Raises PlanningError naming the waypoint or target and why."""
    settings = sketch.settings
    arm = arm or ArmGeometry.from_robot(robot)
    r, R = robot.wheel_radius_m, robot.wheel_separation_m
    v_limit = robot.limits.velocity_radps * settings.velocity_margin
    a_limit = np.array([settings.wheel_accel_radps2] * 2 + [settings.arm_accel_radps2] * 3)
    x0, y0, theta0 = sketch.start_pose.tolist()
    q1_start = sketch.start_q1
    _check_start_arm(arm, q1_start)
    if duct is not None:
        _check_start_in_duct(robot, duct, sketch.start_pose)

    # --- platform path: spline through start + waypoints, leaving along the start heading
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
    heading0 = np.array([math.cos(theta0), math.sin(theta0)])
    if len(points) >= 2:
        chords = np.linalg.norm(np.diff(points, axis=0), axis=1)
        u_knots = np.concatenate([[0.0], np.cumsum(chords)])
        _check_not_too_long(float(u_knots[-1]), settings.platform_speed_mps)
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
        s_dense = np.concatenate(
            [[0.0], np.cumsum(0.5 * (speed_u[1:] + speed_u[:-1]) * np.diff(u))]
        )
        heading = np.unwrap(np.arctan2(d1[:, 1], d1[:, 0]))
        heading += theta0 - heading[0]
        curvature = (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / speed_u**3
        knot_index = np.searchsorted(u, u_knots, side="left").clip(0, n_dense - 1)
    else:
        xy = np.array([[x0, y0]])
        s_dense, heading, curvature = np.zeros(1), np.array([theta0]), np.zeros(1)
        knot_index = np.zeros(1, dtype=int)
    length = float(s_dense[-1])
    if duct is not None and length > 0:
        _check_platform_in_duct(robot, duct, xy, heading, knot_index)

    # --- timing of the platform (nominal: the operator's speed, the wheels' limit on curves)
    kappa_max = float(np.max(np.abs(curvature)))
    v_wheels = float(min(v_limit[:2])) * r / (1 + kappa_max * R / 2)
    v_cruise = min(settings.platform_speed_mps, v_wheels)
    drive_s, s_of_t = _station_profile(length, v_cruise, settings.platform_accel_mps2)

    def pose_at_station(s):
        s = np.clip(s, 0.0, length)
        return (
            np.interp(s, s_dense, xy[:, 0]),
            np.interp(s, s_dense, xy[:, 1]),
            np.interp(s, s_dense, heading),
        )

    # --- brush targets: station (shoulder beside the target) and time
    targets = sketch.brush_targets
    m = len(targets)
    d_mount = float(arm.p_base_joint1[0])
    p_base_start = arm.forward(q1_start[2:])
    lead_in = 0.0
    knot_times = np.zeros(m)
    if m and length > 0:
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
        p1_base = _to_base(targets[0], *pose_at_station(stations[0]))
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

    def platform_at(t):
        return pose_at_station(s_of_t(np.asarray(t) - lead_in))

    # brush targets in the platform frame at their times, then a spline through them in time
    p_base_knots = [p_base_start]
    t_knots = [0.0]
    for k in range(m):
        xk, yk, thk = platform_at(knot_times[k])
        p_base = _to_base(targets[k], float(xk), float(yk), float(thk))
        try:  # each target itself first: the error names it, with its own distance
            arm.inverse(p_base, elbow=settings.elbow)
        except ArmUnreachable as error:
            raise PlanningError(
                f"brush_targets[{k}]",
                f"{np.round(p_base, 3).tolist()} (platform frame, when the platform is at "
                f"({xk:.3f}, {yk:.3f})) {error}",
                index=k,
            ) from None
        p_base_knots.append(p_base)
        t_knots.append(float(knot_times[k]))
    if m:
        speeds = np.linalg.norm(np.diff(p_base_knots, axis=0), axis=1) / np.diff(t_knots)
        # a minimum-jerk segment peaks at 15/8 of its mean speed
        brush_stretch = max(1.0, 1.875 * float(np.max(speeds)) / settings.brush_speed_mps)
        brush_spline = _MinimumJerkPolyline(np.array(t_knots), np.array(p_base_knots))
        # The approach to the first target: a straight line in the platform frame if the arm
        # can follow it, else in joint space (the brush is not cleaning yet, and a straight
        # line from an arbitrary arm pose may fold the arm past its limits).
        arm_first = arm.inverse(p_base_knots[1], elbow=settings.elbow, yaw_hint_rad=q1_start[2])
        approach_in_joints = not _line_reachable(
            arm, p_base_knots[0], p_base_knots[1], settings.elbow, float(q1_start[2])
        )
    else:
        brush_stretch = 1.0
        brush_spline = None

    # --- dense samples: platform pose, wheel angles, brush in the base frame, IK
    n = max(3, math.ceil(t_end_nominal * DENSE_RATE_HZ) + 1)
    t_nom = np.linspace(0.0, t_end_nominal, n)
    s_t = s_of_t(t_nom - lead_in)
    x_t, y_t, th_t = pose_at_station(s_t)
    q1 = np.empty((n, 5))
    q1[:, 0] = q1_start[0] + (s_t - R / 2 * (th_t - theta0)) / r
    q1[:, 1] = q1_start[1] + (s_t + R / 2 * (th_t - theta0)) / r
    brush_world = np.empty((n, 3))
    yaw = float(q1_start[2])
    for i in range(n):
        if brush_spline is None:
            angles = q1_start[2:]
        elif approach_in_joints and t_nom[i] < t_knots[1]:
            tau = t_nom[i] / t_knots[1]
            angles = q1_start[2:] + (arm_first - q1_start[2:]) * (
                tau**3 * (10 - 15 * tau + 6 * tau**2)
            )
        else:
            p_base = brush_spline(t_nom[i])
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
    if duct is not None and brush_spline is not None:
        outside = [i for i in range(0, n, max(1, n // 400)) if not duct.contains(brush_world[i])]
        if outside:
            i = outside[0]
            k = min(int(np.searchsorted(knot_times, t_nom[i])), m - 1)
            raise PlanningError(
                f"brush_targets[{k}]",
                f"the brush leaves the duct at {np.round(brush_world[i], 3)} on the way there",
                index=k,
            )

    # --- q1d spline, then one uniform time scaling into the velocity and acceleration limits
    scale = brush_stretch
    for _ in range(3):
        spline = _rest_to_rest_spline(t_nom * scale, q1)
        v_ratio, a_ratio = _peak_ratios(spline, t_nom[-1] * scale, v_limit, a_limit)
        need = max(1.0, float(np.max(v_ratio)), math.sqrt(float(np.max(a_ratio))))
        if need <= 1.0 + 1e-9:
            break
        scale *= need * 1.001
    duration = float(t_nom[-1] * scale)
    if duration > MAX_DURATION_S:
        raise PlanningError(
            "settings",
            f"the path takes {duration:.0f} s within the limits; "
            f"the longest allowed is {MAX_DURATION_S:.0f} s",
        )
    lower, upper = robot.limits.lower_rad, robot.limits.upper_rad
    check_t = np.linspace(0.0, duration, max(1000, int(duration * 200)))
    q_check = spline(check_t)
    for j in range(2, 5):
        if np.any(q_check[:, j] < lower[j] - 1e-9) or np.any(q_check[:, j] > upper[j] + 1e-9):
            raise PlanningError(
                "brush_targets",
                f"the interpolated path leaves the limits of {robot.limits.names[j]}",
            )
    pp = _ppoly(spline)
    return PlannedPath(
        sketch=sketch,
        duration_s=duration,
        q1_spline=pp,
        dq1_spline=pp.derivative(1),
        ddq1_spline=pp.derivative(2),
        t_dense=t_nom * scale,
        pose_dense=np.column_stack([x_t, y_t, th_t]),
        q1_dense=q1,
        brush_world_dense=brush_world,
        target_times_s=knot_times * scale,
        time_scale=scale,
        platform_length_m=length,
        peak_velocity_ratio=v_ratio,
        peak_accel_ratio=a_ratio,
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


# ------------------------------------------------------------------------------ wall pass
def wall_pass(
    duct,
    surface,
    corner_a,
    corner_b,
    *,
    pitch_m: float = 0.05,
    standoff_m: float = 0.025,
    mount_offset_m: float = 0.10,
    waypoint_spacing_m: float = 0.5,
    inset_m: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """A back-and-forth brush pattern filling the wall patch between two points on one wall.

    `inset_m`: keep the brush frame this far inside the patch's edges — the brush's radius, so
    its rim reaches the edges and cleans nothing outside the patch (the console passes it, with
    a pitch ≤ the radius: adjacent legs of the zig-zag are at most 2 × pitch apart along the
    duct, and each cleans a band ≥ 2 × radius wide, so no dust is left between them).

    The patch spans the centre-line stations and heights of `corner_a` and `corner_b` (world
    points on the wall `surface`, a `Surface.LEFT_WALL`/`RIGHT_WALL`). The brush zig-zags
    between the patch's lower and upper edge, advancing `pitch_m` along the duct per stroke;
    the platform drives along the centre line with its shoulder (`mount_offset_m` ahead of the
    base frame) beside the strokes. Returns (platform_waypoints (n, 2) every
    `waypoint_spacing_m`, brush_targets (m, 3)); the targets sit `standoff_m` off the wall (the
    brush's half length).
    """
    from robot_description.duct import Surface

    if surface not in (Surface.LEFT_WALL, Surface.RIGHT_WALL):
        raise PlanningError(
            "wall_pass.surface",
            f"must be the left or the right wall, got {Surface(surface).name.lower()}",
        )
    if not (0.005 <= pitch_m <= 0.5):
        raise PlanningError("wall_pass.pitch_m", f"must be in [0.005, 0.5] m, got {pitch_m}")
    if not (math.isfinite(inset_m) and 0.0 <= inset_m <= 0.5):
        raise PlanningError("wall_pass.inset_m", f"must be in [0, 0.5] m, got {inset_m}")
    s_a, s_b = duct.station_of(corner_a), duct.station_of(corner_b)
    s0, s1 = sorted((s_a, s_b))
    z0, z1 = sorted((float(corner_a[2]), float(corner_b[2])))
    s0, s1, z0, z1 = s0 + inset_m, s1 - inset_m, z0 + inset_m, z1 - inset_m
    if s1 - s0 < 2 * pitch_m:
        raise PlanningError(
            "wall_pass",
            f"the patch is {s1 - s0 + 2 * inset_m:.3f} m long; it needs at least two strokes of "
            f"{pitch_m} m" + (f" inside the brush's {inset_m} m inset" if inset_m else ""),
        )
    if z1 - z0 < 0.02:
        raise PlanningError(
            "wall_pass",
            f"the patch is {z1 - z0 + 2 * inset_m:.3f} m high; at least {0.02 + 2 * inset_m:g} m",
        )
    side = 1.0 if surface == Surface.LEFT_WALL else -1.0
    lateral = duct.layout.width_m / 2 - standoff_m
    stations = np.arange(s0, s1 + 1e-9, pitch_m)
    targets = []
    for k, s in enumerate(stations):
        xy, heading = duct.centerline_pose(float(s))
        left = np.array([-math.sin(heading), math.cos(heading)])
        p = xy + side * lateral * left
        targets.append([p[0], p[1], z0 if k % 2 == 0 else z1])
    first = max(0.0, s0 - mount_offset_m)
    last = max(first, s1 - mount_offset_m)
    count = max(1, math.ceil((last - first) / waypoint_spacing_m))
    waypoints = [duct.centerline_pose(float(s))[0] for s in np.linspace(first, last, count + 1)]
    return np.array(waypoints), np.array(targets)
