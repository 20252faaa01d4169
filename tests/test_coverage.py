"""What the brush cleaned (`robot_description.coverage`): the grid's geometry, and the demo wall
pass run headless, against the patch its corners chose."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from robot_description.coverage import BRUSH_HALF_LENGTH_M, BRUSH_RADIUS_M, CoverageGrid
from robot_description.duct import DuctScene, Surface, default_layout
from tests.ductbot_cli import REPO


@pytest.fixture(scope="module")
def duct():
    return DuctScene.build(default_layout())


def test_the_brush_dimensions_are_the_urdfs():
    urdf = ET.parse(REPO / "robot_description" / "urdf" / "ductbot.urdf").getroot()
    cylinder = urdf.find("link[@name='brush']/visual/geometry/cylinder")
    assert float(cylinder.get("radius")) == BRUSH_RADIUS_M
    assert float(cylinder.get("length")) / 2 == BRUSH_HALF_LENGTH_M


def test_a_brush_on_the_floor_cleans_its_disk_and_one_above_it_nothing(duct):
    grid = CoverageGrid(duct)
    xy, _ = duct.centerline_pose(1.0)
    assert grid.add([xy[0], xy[1], 0.3]) == 0  # 30 cm up: touches nothing
    assert not any(g.any() for g in grid.cleaned.values())
    assert grid.add([xy[0], xy[1], BRUSH_HALF_LENGTH_M]) == 1
    floor = grid.cleaned[Surface.FLOOR]
    area = floor.sum() * grid.cell_m**2
    assert area == pytest.approx(np.pi * BRUSH_RADIUS_M**2, rel=0.1)
    rows, cols = np.nonzero(floor)
    assert rows.mean() * grid.cell_m == pytest.approx(1.0, abs=0.01)  # around s = 1 m
    assert cols.mean() * grid.cell_m == pytest.approx(duct.layout.width_m / 2, abs=0.01)
    assert not grid.cleaned[Surface.CEILING].any() and not grid.cleaned[Surface.LEFT_WALL].any()


def test_a_brush_beside_the_left_wall_cleans_that_wall_at_its_height(duct):
    grid = CoverageGrid(duct)
    xy, heading = duct.centerline_pose(0.6)
    left = np.array([-np.sin(heading), np.cos(heading)])
    p = [*(xy + (duct.layout.width_m / 2 - 0.025) * left), 0.2]
    grid.add(p)
    wall = grid.cleaned[Surface.LEFT_WALL]
    _, cols = np.nonzero(wall)
    assert cols.mean() * grid.cell_m == pytest.approx(0.2, abs=0.01)
    assert not grid.cleaned[Surface.RIGHT_WALL].any()


def test_non_finite_positions_and_bad_settings_are_refused(duct):
    grid = CoverageGrid(duct)
    with pytest.raises(ValueError, match="finite"):
        grid.add([np.nan, 0.0, 0.0])
    with pytest.raises(ValueError, match="cell_m"):
        CoverageGrid(duct, cell_m=0.0)


@pytest.mark.slow
def test_the_demo_wall_pass_cleans_its_patch_and_nothing_else(demo_run, duct):
    """`ductbot headless --path demo-wall-pass.json`: ≥ 95 % of the patch between the corners
    its wall pass was made from, ≤ 2 % of the rest of that wall; coverage in metrics.json and a
    picture per surface."""
    out = demo_run
    metrics = json.loads((out / "metrics.json").read_text())
    coverage = metrics["coverage"]
    for name in coverage["images"]:
        assert (out / name).stat().st_size > 100
    # the corners (x 0 … 1.9 m, z 0.08 … 0.24 m on the left wall; tests/test_planning.py) in
    # the grid's coordinates: s = x + the layout's start offset
    s0 = CoverageGrid(duct).surface_coordinates(np.array([[0.0, 0.25, 0.1]]))[Surface.LEFT_WALL]
    s_start = float(s0[0][0])
    grid = CoverageGrid(duct)
    cell = grid.cell_m
    i0, i1 = round(s_start / cell), round((s_start + 1.9) / cell)
    j0, j1 = round(0.08 / cell), round(0.24 / cell)
    # rebuild the wall's mask from the saved picture (255 clean, rows from the top)
    import matplotlib.image

    picture = matplotlib.image.imread(out / "coverage_left_wall.png")[..., 0]
    wall = picture[::-1].T > 0.5
    patch = wall[i0:i1, j0:j1].mean()
    rest = wall.copy()
    rest[i0:i1, j0:j1] = False
    rest_share = rest.sum() / (wall.size - (i1 - i0) * (j1 - j0))
    share = coverage["surfaces"]["left_wall"]["all"]
    print(f"demo wall pass: patch {100 * patch:.1f} % clean, the rest of the wall "
          f"{100 * rest_share:.2f} %; metrics: {share:.3f}")  # fmt: skip
    assert patch >= 0.95 and rest_share <= 0.02
    assert coverage["surfaces"]["left_wall"]["all"] == pytest.approx(wall.mean(), abs=1e-9)
    assert coverage["surfaces"]["right_wall"]["all"] == 0.0
