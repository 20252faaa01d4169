"""The console's view of what the brush has cleaned (`robot_description.coverage`): the brush's
position from a snapshot 10 times a second (≤ 3 cm apart at the planner's 0.3 m/s, against a
9 cm brush; ≈ 50 µs each alone, 0.8 ms of wall time in the console's busy display thread)
marks the grid while the loop runs; the clean cells are drawn as a
point cloud over the duct surfaces (viser cannot recolour a mesh's vertices; a point cloud is
re-sent whole, so at most twice a second and only when cells were added); the status gets one
line per surface touched. Reset clears it."""

from __future__ import annotations

import time

import numpy as np
import viser

from robot_description.coverage import CoverageGrid
from robot_description.duct import Surface

DRAW_HZ = 2.0
CLEAN_RGB = (120, 220, 140)
MAX_TOUCHING = 200_000  # poses kept for the report's pictures (5.5 h of brushing at 10 Hz)


class CoverageView:
    def __init__(self, server: viser.ViserServer, duct, robot) -> None:
        self.server, self.robot = server, robot
        self.grid = CoverageGrid(duct)
        self._drawn_cells = 0
        self._next_draw = 0.0
        self._handle = None
        self.visible = True
        self.add_seconds = 0.0  # time spent marking cells (the cost, for the bench)
        self.adds = 0
        self.touching: list[tuple[float, np.ndarray]] = []  # (t [s], q (6,)) the brush touched

    def add(self, snapshot):
        """Mark what the brush touches at this snapshot (only while the loop runs); the pose q
        (6,) it used, or None."""
        if not snapshot.running or snapshot.estopped:
            return None
        state = snapshot.state
        q = np.array([*state.base_pose, *state.q1[2:]])
        if not np.all(np.isfinite(q)):
            return None
        started = time.perf_counter()
        if self.grid.add(self.robot.brush_position(q)) and len(self.touching) < MAX_TOUCHING:
            self.touching.append((snapshot.sim_t_s, q))
        self.add_seconds += time.perf_counter() - started
        self.adds += 1
        return q

    def cleaned_cells(self) -> int:
        return int(sum(g.sum() for g in self.grid.cleaned.values()))

    def draw(self) -> None:
        now = time.monotonic()
        cells = self.cleaned_cells()
        if now < self._next_draw or cells == self._drawn_cells:
            return
        self._next_draw = now + 1.0 / DRAW_HZ
        self._drawn_cells = cells
        points = np.concatenate([self.grid.cell_centres_world(s) for s in Surface])
        if not len(points):
            if self._handle is not None:
                self._handle.remove()
                self._handle = None
            return
        colors = np.tile(np.array(CLEAN_RGB, dtype=np.uint8), (len(points), 1))
        self._handle = self.server.scene.add_point_cloud(
            "/coverage", points=points.astype(np.float32), colors=colors,
            point_size=self.grid.cell_m, point_shape="square", precision="float32",
            visible=self.visible,
        )  # fmt: skip

    def set_visible(self, visible: bool) -> None:
        self.visible = visible
        if self._handle is not None:
            self._handle.visible = visible

    def clear(self) -> None:
        self.grid.clear()
        self.touching.clear()
        self._next_draw = 0.0

    def text(self) -> str:
        """'' or one line: the cleaned share of each surface the brush has touched."""
        shares = [
            (surface.name.lower().replace("_", " "), self.grid.fraction(surface))
            for surface in Surface
            if self.grid.cleaned[surface].any()
        ]
        if not shares:
            return ""
        area = self.grid.cell_m**2 * self.cleaned_cells()
        return (
            "cleaned "
            + ", ".join(f"{name} {100 * f:.1f} %" for name, f in shares)
            + (f" ({area:.2f} m²)")
        )
