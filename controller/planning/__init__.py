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

The package, one job a module: `limits` (the planner's limits and `PlanningError`), `arm` (the
arm's kinematics from the URDF, the platform's footprint), `sketch` (the sketch and its path
file), `plan` (`plan_path` and its checks), `wall_pass` (a wall patch as brush targets).
"""

from controller.planning.arm import ArmGeometry, ArmUnreachable, platform_footprint_m
from controller.planning.limits import (
    DENSE_RATE_HZ,
    MAX_DURATION_S,
    MAX_WAYPOINTS,
    MIN_STATION_ADVANCE_M,
    MIN_WAYPOINT_SPACING_M,
    PATH_FILE_VERSION,
    PlanningError,
)
from controller.planning.plan import FOOTPRINT_CHECK_HEIGHT_M, PlannedPath, plan_path
from controller.planning.sketch import PathFile, PathSettings, PathStart, Sketch
from controller.planning.wall_pass import wall_pass

__all__ = [
    "DENSE_RATE_HZ",
    "FOOTPRINT_CHECK_HEIGHT_M",
    "MAX_DURATION_S",
    "MAX_WAYPOINTS",
    "MIN_STATION_ADVANCE_M",
    "MIN_WAYPOINT_SPACING_M",
    "PATH_FILE_VERSION",
    "ArmGeometry",
    "ArmUnreachable",
    "PathFile",
    "PathSettings",
    "PathStart",
    "PlannedPath",
    "PlanningError",
    "Sketch",
    "plan_path",
    "platform_footprint_m",
    "wall_pass",
]
