"""A sketch — platform waypoints and brush targets — and the path file that holds one
(`PathFile`, validated by pydantic; every refusal a `PlanningError` naming its field)."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BeforeValidator, ConfigDict, Field, ValidationError, WrapValidator

from controller.planning.limits import MAX_WAYPOINTS, PATH_FILE_VERSION, PlanningError
from robot_description.schema import COORDINATE_LIMIT, FileModel, Name, numbers, refusal, refused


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
