"""What the brush has cleaned: a grid of ≈ 1 cm cells over every inner surface of the duct.

Each surface is unrolled along the centre line: a cell is (s, u) with s the centre-line arc
length [m] of the nearest station and u across the surface — the lateral offset from the centre
line (+ to the left, [−w/2, w/2]) on the floor and the ceiling, the height z ([0, h]) on the
walls. In an elbow the walls' own arc lengths differ from the centre line's (the inner wall is
shorter), so there a cell's s side is the centre line's, not the wall's: coverage fractions stay
fractions of cells, not of square metres (a departure worth knowing, not worth a curved grid).

The brush (the URDF's cylinder, radius 45 mm, length 50 mm, centred on the brush frame) cleans a
surface where its end face touches it: where the brush frame is within half its length plus a
tolerance of the surface, the disk of the brush's radius around the frame's foot on the surface is
clean. The brush's orientation is not used (the planner keeps it facing the wall it cleans; a
brush skimming a surface sideways counts as touching it when its centre is that close).

Pure geometry and numpy: `CoverageGrid.add(p_world_brush (n, 3))` marks cells, `fractions()`
gives the cleaned share per surface and segment, `image(surface)` a (n_u, n_s) uint8 picture.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from robot_description.duct import DuctScene, Surface

CELL_M = 0.01
TOUCH_TOLERANCE_M = 0.01  # the brush's end within this of a surface touches it
BRUSH_RADIUS_M = 0.045  # the URDF's bristles (robot_description.parameters)
BRUSH_HALF_LENGTH_M = 0.025


class CoverageGrid:
    """Cleaned cells on each inner surface of `scene` (module docstring)."""

    def __init__(self, scene: DuctScene, *, cell_m: float = CELL_M,
                 brush_radius_m: float = BRUSH_RADIUS_M,
                 brush_half_length_m: float = BRUSH_HALF_LENGTH_M,
                 tolerance_m: float = TOUCH_TOLERANCE_M):  # fmt: skip
        for name, value, low, high in (
            ("cell_m", cell_m, 0.001, 0.1),
            ("brush_radius_m", brush_radius_m, 0.001, 0.5),
            ("brush_half_length_m", brush_half_length_m, 0.0, 0.5),
            ("tolerance_m", tolerance_m, 0.0, 0.1),
        ):
            if not (math.isfinite(value) and low <= value <= high):
                raise ValueError(f"{name} must be in [{low}, {high}] m, got {value!r}")
        self.scene, self.cell_m = scene, float(cell_m)
        self.radius_m, self.reach_m = float(brush_radius_m), brush_half_length_m + tolerance_m
        layout = scene.layout
        self.width_m, self.height_m = float(layout.width_m), float(layout.height_m)
        self.n_s = max(1, math.ceil(scene.length_m / cell_m))
        across = {Surface.FLOOR: self.width_m, Surface.CEILING: self.width_m,
                  Surface.LEFT_WALL: self.height_m, Surface.RIGHT_WALL: self.height_m}  # fmt: skip
        self.n_u = {surface: max(1, math.ceil(span / cell_m)) for surface, span in across.items()}
        self.cleaned = {s: np.zeros((self.n_s, n), dtype=bool) for s, n in self.n_u.items()}
        s_m = np.linspace(0.0, scene.length_m, max(2, int(scene.length_m / 0.001) + 1))
        poses = [scene.centerline_pose(float(s)) for s in s_m]
        self._s_table = s_m
        self._xy_table = np.array([xy for xy, _ in poses])
        heading = np.array([h for _, h in poses])
        self._left_table = np.stack([-np.sin(heading), np.cos(heading)], axis=1)
        self._tree = cKDTree(self._xy_table)
        self.samples = 0
        self.touching_samples = 0
        self._offsets = self._disk_offsets()

    # ------------------------------------------------------------------ geometry
    def surface_coordinates(self, p_world_m: np.ndarray) -> dict[Surface, tuple]:
        """Per surface: (s (n,), u (n,), distance to the surface (n,)) [m] of points (n, 3)."""
        p = np.asarray(p_world_m, dtype=float).reshape(-1, 3)
        _, index = self._tree.query(p[:, :2])
        s = self._s_table[index]
        lateral = np.sum((p[:, :2] - self._xy_table[index]) * self._left_table[index], axis=1)
        z, half = p[:, 2], self.width_m / 2.0
        return {
            Surface.FLOOR: (s, lateral + half, z),
            Surface.CEILING: (s, lateral + half, self.height_m - z),
            Surface.LEFT_WALL: (s, z, half - lateral),
            Surface.RIGHT_WALL: (s, z, half + lateral),
        }

    # ------------------------------------------------------------------ cleaning
    def add(self, p_world_brush_m: np.ndarray) -> int:
        """Mark the cells the brush at each position (n, 3) [m] touches; the count of positions
        that touched any surface. Non-finite positions are refused (ValueError)."""
        p = np.asarray(p_world_brush_m, dtype=float).reshape(-1, 3)
        if not np.all(np.isfinite(p)):
            raise ValueError("p_world_brush_m must be finite")
        self.samples += len(p)
        touched = np.zeros(len(p), dtype=bool)
        offsets = self._offsets
        for surface, (s, u, distance) in self.surface_coordinates(p).items():
            touching = (distance <= self.reach_m) & (distance >= -self.reach_m)
            if not touching.any():
                continue
            touched |= touching
            i = np.floor(s[touching] / self.cell_m).astype(int)[:, None] + offsets[:, 0]
            j = np.floor(u[touching] / self.cell_m).astype(int)[:, None] + offsets[:, 1]
            inside = (i >= 0) & (i < self.n_s) & (j >= 0) & (j < self.n_u[surface])
            self.cleaned[surface][i[inside], j[inside]] = True
        self.touching_samples += int(touched.sum())
        return int(touched.sum())

    def _disk_offsets(self) -> np.ndarray:
        """(k, 2) cell offsets within the brush radius of a cell's centre."""
        r = math.ceil(self.radius_m / self.cell_m)
        di, dj = np.meshgrid(np.arange(-r, r + 1), np.arange(-r, r + 1), indexing="ij")
        keep = (di**2 + dj**2) * self.cell_m**2 <= self.radius_m**2
        return np.stack([di[keep], dj[keep]], axis=1)

    # ------------------------------------------------------------------ reading
    def cells(self, surface: Surface, s_range_m=None, u_range_m=None) -> np.ndarray:
        """The cleaned mask of `surface` within s and u ranges [m] (None: all)."""
        grid = self.cleaned[Surface(surface)]
        i0, i1 = self._index_range(s_range_m, self.n_s)
        j0, j1 = self._index_range(u_range_m, grid.shape[1])
        return grid[i0:i1, j0:j1]

    def _index_range(self, bounds, n: int) -> tuple[int, int]:
        if bounds is None:
            return 0, n
        low, high = sorted(float(b) for b in bounds)
        return max(0, round(low / self.cell_m)), min(n, round(high / self.cell_m))

    def fraction(self, surface: Surface, s_range_m=None, u_range_m=None) -> float:
        cells = self.cells(surface, s_range_m, u_range_m)
        return float(cells.mean()) if cells.size else 0.0

    def fractions(self) -> dict:
        """{surface name: {"all": share, "segments": [share per layout segment]}}, and the
        cleaned area [m²] per surface (cells × cell²)."""
        bounds = self.scene.segment_bounds_s_m
        out = {}
        for surface in Surface:
            name = surface.name.lower()
            out[name] = {
                "all": self.fraction(surface),
                "segments": [
                    self.fraction(surface, (bounds[k], bounds[k + 1]))
                    for k in range(len(bounds) - 1)
                ],
                "cleaned_m2": float(self.cleaned[surface].sum() * self.cell_m**2),
            }
        return out

    def image(self, surface: Surface) -> np.ndarray:
        """(n_u, n_s) uint8: 255 clean, 60 dusty; row 0 at the top (the ceiling side of a
        wall, the left side of the floor and the ceiling)."""
        grid = self.cleaned[Surface(surface)]
        return np.where(grid.T[::-1], 255, 60).astype(np.uint8)

    def cell_centres_world(self, surface: Surface) -> np.ndarray:
        """(k, 3) world positions [m] of the cleaned cells' centres on `surface`, lifted 2 mm
        off it into the duct (for drawing)."""
        surface = Surface(surface)
        i, j = np.nonzero(self.cleaned[surface])
        s = (i + 0.5) * self.cell_m
        u = (j + 0.5) * self.cell_m
        k = np.clip(np.round(s / (self._s_table[1] - self._s_table[0])).astype(int), 0,
                    len(self._s_table) - 1)  # fmt: skip
        xy, left = self._xy_table[k], self._left_table[k]
        half, lift = self.width_m / 2.0, 0.002
        if surface in (Surface.FLOOR, Surface.CEILING):
            z = np.full(len(s), lift if surface == Surface.FLOOR else self.height_m - lift)
            return np.column_stack([xy + (u - half)[:, None] * left, z])
        side = (half - lift) * (1.0 if surface == Surface.LEFT_WALL else -1.0)
        return np.column_stack([xy + side * left, u])

    def clear(self) -> None:
        for grid in self.cleaned.values():
            grid[:] = False
        self.samples = self.touching_samples = 0
