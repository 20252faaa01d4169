"""The planner's limits (waypoints, duration, spacing, the dense sampling rate) and its error,
`PlanningError`, which names the waypoint or setting it refuses."""

from __future__ import annotations

from controller.exceptions import ControllerError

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
