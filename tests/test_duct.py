"""Tests of the duct scene: layout validation, centre line, inner mesh, ray casting, shell."""

import json
import math

import numpy as np
import pytest

from robot_description.duct import (
    DuctLayout,
    DuctLayoutError,
    DuctScene,
    Elbow,
    Straight,
    Surface,
    default_layout,
    load_layout,
)

WIDTH_M = 0.5
HEIGHT_M = 0.4
HALF_WIDTH_M = WIDTH_M / 2.0
ELBOW_RADIUS_M = 0.6
ELBOW_CENTRE_XY_M = np.array([2.5, 0.6])  # the default layout's left elbow turns about this
ELBOW_LENGTH_M = ELBOW_RADIUS_M * math.pi / 2.0
DEFAULT_LENGTH_M = 3.0 + ELBOW_LENGTH_M + 2.0
ELBOW_STEP_RAD = math.radians(5.0)  # default arc resolution: 18 steps per elbow


@pytest.fixture(scope="module")
def scene() -> DuctScene:
    return DuctScene.build(default_layout())


def point_at(scene: DuctScene, s_m: float, lateral_m: float = 0.0, z_m: float = 0.2) -> np.ndarray:
    """(3,) world point [m] at arc length s, offset to the left of the centre line, at height z."""
    xy_m, heading_rad = scene.centerline_pose(s_m)
    left_unit = np.array([-math.sin(heading_rad), math.cos(heading_rad)])
    return np.array([*(xy_m + lateral_m * left_unit), z_m])


def frame_at(scene: DuctScene, s_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(3,) forward and (3,) left unit vectors of the centre line at s."""
    _, heading_rad = scene.centerline_pose(s_m)
    forward = np.array([math.cos(heading_rad), math.sin(heading_rad), 0.0])
    left = np.array([-math.sin(heading_rad), math.cos(heading_rad), 0.0])
    return forward, left


def lateral_offset_m(point_m: np.ndarray, segment_index: int) -> float:
    """Signed offset [m] to the left of the default layout's centre line, by hand geometry."""
    if segment_index == 0:  # from (-0.5, 0) along +x: left is +y
        return float(point_m[1])
    if segment_index == 1:  # left elbow about (2.5, 0.6): left is the inner side
        return ELBOW_RADIUS_M - float(np.linalg.norm(point_m[:2] - ELBOW_CENTRE_XY_M))
    assert segment_index == 2  # from (3.1, 0.6) along +y: left is -x
    return 3.1 - float(point_m[0])


# --- layout and centre line -----------------------------------------------------------------


def test_default_layout_values_and_scene_geometry(scene: DuctScene) -> None:
    layout = default_layout()
    assert layout == DuctLayout(
        segments=(Straight(3.0), Elbow("left", 0.6), Straight(2.0)),
        width_m=0.5,
        height_m=0.4,
        wall_thickness_m=0.02,
        start_xy_m=(-0.5, 0.0),
        start_heading_rad=0.0,
    )
    assert scene.length_m == pytest.approx(DEFAULT_LENGTH_M, abs=1e-9)
    np.testing.assert_allclose(
        scene.segment_bounds_s_m, [0.0, 3.0, 3.0 + ELBOW_LENGTH_M, DEFAULT_LENGTH_M], atol=1e-12
    )
    end_xy_m, end_heading_rad = scene.centerline_pose(scene.length_m)
    np.testing.assert_allclose(end_xy_m, [3.1, 2.6], atol=1e-9)
    assert end_heading_rad == pytest.approx(math.pi / 2.0, abs=1e-12)
    # the robot starts at the world origin facing +x, on the centre line of the first straight
    start_xy_m, start_heading_rad = scene.centerline_pose(0.5)
    np.testing.assert_allclose(start_xy_m, [0.0, 0.0], atol=1e-12)
    assert start_heading_rad == 0.0
    assert scene.contains([0.0, 0.0, 0.0])
    # x from the start plane to the last straight's right wall, y from the first straight's
    # right wall to the end plane; the faceted elbow stays inside that box
    np.testing.assert_allclose(
        scene.inner_mesh.bounds, [[-0.5, -HALF_WIDTH_M, 0.0], [3.35, 2.6, HEIGHT_M]], atol=1e-9
    )
    n_intervals = 1 + round((math.pi / 2) / ELBOW_STEP_RAD) + 1
    assert len(scene.inner_mesh.faces) == 8 * n_intervals
    assert scene.surface_of_face.shape == scene.segment_of_face.shape == (8 * n_intervals,)
    assert np.bincount(scene.segment_of_face).tolist() == [8, 8 * 18, 8]
    assert np.bincount(scene.surface_of_face).tolist() == [2 * n_intervals] * 4


def test_centerline_pose_in_elbow_and_after_turns(scene: DuctScene) -> None:
    xy_m, heading_rad = scene.centerline_pose(3.0 + ELBOW_LENGTH_M / 2.0)
    expected_m = ELBOW_CENTRE_XY_M + ELBOW_RADIUS_M * np.array(
        [math.cos(-math.pi / 4), math.sin(-math.pi / 4)]
    )
    np.testing.assert_allclose(xy_m, expected_m, atol=1e-12)
    assert heading_rad == pytest.approx(math.pi / 4, abs=1e-12)
    xy_m, heading_rad = scene.centerline_pose(3.0 + ELBOW_LENGTH_M + 0.1)
    np.testing.assert_allclose(xy_m, [3.1, 0.7], atol=1e-12)
    assert heading_rad == pytest.approx(math.pi / 2, abs=1e-12)

    right = DuctScene.build(
        DuctLayout(start_xy_m=(1.0, 2.0), segments=(Straight(1.0), Elbow("right", 0.5)))
    )
    xy_m, heading_rad = right.centerline_pose(right.length_m)
    np.testing.assert_allclose(xy_m, [2.5, 1.5], atol=1e-12)
    assert heading_rad == pytest.approx(-math.pi / 2, abs=1e-12)
    hit = right.raycast([2.0, 2.0, 0.2], [0.0, 1.0, 0.0])
    assert hit is not None and hit.surface is Surface.LEFT_WALL  # a right turn's outer wall
    assert hit.point_world_m[1] == pytest.approx(2.25, abs=1e-9)
    for s_m in np.linspace(1.0, right.length_m, 7):
        assert right.contains([*right.centerline_pose(s_m)[0], 0.2])
    assert not right.contains([2.0, 1.5, 0.2])  # the turn centre, inside the inner wall
    assert not right.contains([2.9, 1.4, 0.2])  # beyond the outer wall (r = 0.91)


def test_centerline_pose_is_continuous_at_joins(scene: DuctScene) -> None:
    for s_join_m in scene.segment_bounds_s_m[1:-1]:
        before_xy_m, before_heading = scene.centerline_pose(s_join_m - 1e-9)
        after_xy_m, after_heading = scene.centerline_pose(s_join_m + 1e-9)
        at_xy_m, _ = scene.centerline_pose(s_join_m)
        assert np.linalg.norm(after_xy_m - before_xy_m) < 3e-9
        assert np.linalg.norm(at_xy_m - before_xy_m) < 2e-9
        assert abs(after_heading - before_heading) < 1e-8
    # equal arc length steps give equal chord steps: no jumps anywhere along the line
    s_m = np.linspace(0.0, scene.length_m, 601)
    xy_m = np.array([scene.centerline_pose(s)[0] for s in s_m])
    steps_m = np.linalg.norm(np.diff(xy_m, axis=0), axis=1)
    assert steps_m.max() <= s_m[1] + 1e-12
    assert steps_m.min() > 0.999 * s_m[1]


@pytest.mark.parametrize("s_m", [-0.001, DEFAULT_LENGTH_M + 0.001, math.nan])
def test_centerline_pose_outside_range_names_s_and_range(scene: DuctScene, s_m: float) -> None:
    with pytest.raises(ValueError, match=r"s_m must be in \[0, 5\.94") as info:
        scene.centerline_pose(s_m)
    assert not isinstance(info.value, DuctLayoutError)


# --- ray casting ----------------------------------------------------------------------------

S_STATION_45_M = 3.0 + ELBOW_RADIUS_M * math.pi / 4  # an elbow mesh station (9 of 18 steps)
S_MID_WEDGE_M = 3.0 + ELBOW_RADIUS_M * 2.5 * ELBOW_STEP_RAD  # between two elbow stations


@pytest.mark.parametrize(
    ("s_m", "segment_index", "wall_tolerance_m"),
    [
        (1.0, 0, 1e-9),
        (S_STATION_45_M, 1, 1e-9),
        # mid-facet, a wall is a chord: at most R (1 - cos(step / 2)) closer to the centre line
        (S_MID_WEDGE_M, 1, 0.85 * (1 - math.cos(ELBOW_STEP_RAD / 2)) + 1e-9),
        (4.5, 2, 1e-9),
    ],
)
def test_rays_hit_each_surface(
    scene: DuctScene, s_m: float, segment_index: int, wall_tolerance_m: float
) -> None:
    origin_m = point_at(scene, s_m, lateral_m=0.05, z_m=0.3)
    _, left = frame_at(scene, s_m)
    down = scene.raycast(origin_m, [0.0, 0.0, -2.0])
    assert down is not None and down.surface is Surface.FLOOR
    assert down.point_world_m[2] == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(down.point_world_m[:2], origin_m[:2], atol=1e-9)
    np.testing.assert_allclose(down.normal_world, [0.0, 0.0, 1.0], atol=1e-9)
    assert down.distance_m == pytest.approx(0.3, abs=1e-9)
    assert down.segment_index == segment_index

    up = scene.raycast(origin_m, [0.0, 0.0, 1.0])
    assert up is not None and up.surface is Surface.CEILING
    assert up.point_world_m[2] == pytest.approx(HEIGHT_M, abs=1e-9)
    np.testing.assert_allclose(up.normal_world, [0.0, 0.0, -1.0], atol=1e-9)
    assert up.segment_index == segment_index

    for direction, surface, offset_m in (
        (left, Surface.LEFT_WALL, HALF_WIDTH_M),
        (-left, Surface.RIGHT_WALL, -HALF_WIDTH_M),
    ):
        hit = scene.raycast(origin_m, direction)
        assert hit is not None and hit.surface is surface
        assert hit.segment_index == segment_index
        measured_m = lateral_offset_m(hit.point_world_m, segment_index)
        assert abs(measured_m - offset_m) <= wall_tolerance_m
        assert hit.point_world_m[2] == pytest.approx(0.3, abs=1e-9)
        # the wall normal points back at the centre line (exactly so on the straights)
        assert hit.normal_world @ (-direction) > math.cos(ELBOW_STEP_RAD / 2) - 1e-12
        if segment_index != 1:
            np.testing.assert_allclose(hit.normal_world, -direction, atol=1e-9)


def test_rays_through_the_open_ends_miss(scene: DuctScene) -> None:
    _, heading_end = scene.centerline_pose(scene.length_m)
    assert scene.raycast(point_at(scene, 1.0), [-1.0, 0.0, 0.0]) is None
    along_end = [math.cos(heading_end), math.sin(heading_end), 0.0]
    assert scene.raycast(point_at(scene, 4.5), along_end) is None
    assert scene.raycast(point_at(scene, 4.5), [0.0, 1.0, 0.01]) is None
    # looking back along the first straight from the elbow: the ray leaves at x = -0.5
    assert scene.raycast(point_at(scene, 2.9), [-1.0, 0.0, 0.0]) is None


def _open_end_distance_m(scene: DuctScene, origin_m: np.ndarray, direction: np.ndarray) -> float:
    """Distance [m] at which a ray leaves through one of the two end openings, or inf."""
    best_m = math.inf
    for s_m, outward_sign in ((0.0, -1.0), (scene.length_m, 1.0)):
        forward, left = frame_at(scene, s_m)
        centre_m = point_at(scene, s_m, 0.0, 0.0)
        outward = outward_sign * forward
        speed = float(direction @ outward)
        if speed <= 0.0:
            continue
        t_m = float((centre_m - origin_m) @ outward) / speed
        crossing_m = origin_m + t_m * direction
        if (
            abs(float((crossing_m - centre_m) @ left)) <= HALF_WIDTH_M
            and 0.0 <= crossing_m[2] <= HEIGHT_M
        ):
            best_m = min(best_m, t_m)
    return best_m


def test_random_interior_rays_hit_the_surface_they_report(scene: DuctScene) -> None:
    rng = np.random.default_rng(20240611)
    n_rays = 300
    s_m = rng.uniform(0.0, scene.length_m, n_rays)
    lateral_m = rng.uniform(-HALF_WIDTH_M + 0.01, HALF_WIDTH_M - 0.01, n_rays)
    z_m = rng.uniform(0.01, HEIGHT_M - 0.01, n_rays)
    directions = rng.normal(size=(n_rays, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    sagitta_m = 0.85 * (1 - math.cos(ELBOW_STEP_RAD / 2)) + 1e-9
    n_open = 0
    surfaces_seen = set()
    for s, lateral, z, direction in zip(s_m, lateral_m, z_m, directions, strict=True):
        origin_m = point_at(scene, s, lateral, z)
        assert scene.contains(origin_m)
        hit = scene.raycast(origin_m, direction)
        open_m = _open_end_distance_m(scene, origin_m, direction)
        if hit is None:
            assert math.isfinite(open_m), f"ray from {origin_m} along {direction} leaked"
            n_open += 1
            continue
        # a ray that meets an opening's rectangle must have been stopped before getting there
        assert hit.distance_m < open_m, "a ray hit something beyond an open end"
        surfaces_seen.add(hit.surface)
        p_m = hit.point_world_m
        assert hit.distance_m == pytest.approx(float(np.linalg.norm(p_m - origin_m)), abs=1e-9)
        np.testing.assert_allclose(p_m, origin_m + hit.distance_m * direction, atol=1e-9)
        assert hit.normal_world @ direction < 0.0  # seen from inside, facing the ray
        assert np.linalg.norm(hit.normal_world) == pytest.approx(1.0, abs=1e-12)
        assert scene.contains(p_m)
        # the whole way to the hit stays inside: this is the nearest hit, not a later one
        for fraction in np.linspace(0.0, 1.0 - 1e-6, 9):
            assert scene.contains(origin_m + fraction * hit.distance_m * direction)
        offset_m = lateral_offset_m(p_m, hit.segment_index)
        tolerance_m = sagitta_m if hit.segment_index == 1 else 1e-9
        if hit.surface is Surface.FLOOR:
            assert p_m[2] == pytest.approx(0.0, abs=1e-9)
            assert abs(offset_m) <= HALF_WIDTH_M + 1e-9
        elif hit.surface is Surface.CEILING:
            assert p_m[2] == pytest.approx(HEIGHT_M, abs=1e-9)
            assert abs(offset_m) <= HALF_WIDTH_M + 1e-9
        else:
            expected_m = HALF_WIDTH_M if hit.surface is Surface.LEFT_WALL else -HALF_WIDTH_M
            assert abs(offset_m - expected_m) <= tolerance_m
            assert -1e-9 <= p_m[2] <= HEIGHT_M + 1e-9
    assert surfaces_seen == set(Surface)
    assert 0 < n_open < n_rays // 4


def test_rays_at_seams_and_mesh_edges_do_not_slip_through(scene: DuctScene) -> None:
    # every centre-line station of the mesh (segment joins and elbow facet edges)
    stations_s_m = np.concatenate(
        [[0.001], 3.0 + ELBOW_RADIUS_M * ELBOW_STEP_RAD * np.arange(19), [scene.length_m - 0.001]]
    )
    for s_m in stations_s_m:
        for lateral_m in (-HALF_WIDTH_M, -0.1, 0.0, 0.1, HALF_WIDTH_M):
            for z_m in (0.0, 0.2, HEIGHT_M):
                if abs(lateral_m) < HALF_WIDTH_M and z_m == 0.2:
                    continue  # not on the surface
                # a point on a section's edge: on the mesh exactly, also in the elbow
                target_m = point_at(scene, s_m, lateral_m, z_m)
                origin_m = point_at(scene, s_m, 0.02, 0.15)
                hit = scene.raycast(origin_m, target_m - origin_m)
                assert hit is not None, f"slipped through at s={s_m}, {lateral_m}, {z_m}"
                np.testing.assert_allclose(hit.point_world_m, target_m, atol=1e-9)
    # the floor quads' diagonals, crossed from above at a slant
    for s_m in (0.5, 3.0, 3.0 + ELBOW_LENGTH_M, 4.0):
        forward, _ = frame_at(scene, s_m)
        for lateral_m in np.linspace(-0.9 * HALF_WIDTH_M, 0.9 * HALF_WIDTH_M, 11):
            origin_m = point_at(scene, s_m, lateral_m * 0.5, 0.3)
            target_m = point_at(scene, s_m, lateral_m, 0.0)
            hit = scene.raycast(origin_m, target_m - origin_m + 0.001 * forward)
            assert hit is not None, f"slipped through the floor at s={s_m}, {lateral_m}"
            assert hit.surface is Surface.FLOOR
            assert hit.point_world_m[2] == pytest.approx(0.0, abs=1e-9)


def test_inner_mesh_is_one_tube_open_only_at_the_ends(scene: DuctScene) -> None:
    mesh = scene.inner_mesh
    edges, counts = np.unique(mesh.edges_sorted, axis=0, return_counts=True)
    assert set(counts.tolist()) == {1, 2}
    boundary = edges[counts == 1]
    assert len(boundary) == 8  # the two rectangular end openings, 4 edges each
    boundary_points_m = mesh.vertices[boundary.ravel()]
    at_start = np.isclose(boundary_points_m[:, 0], -0.5)
    at_end = np.isclose(boundary_points_m[:, 1], 2.6)
    assert np.all(at_start | at_end)
    assert mesh.is_winding_consistent


def test_inner_mesh_normals_face_inwards(scene: DuctScene) -> None:
    mesh = scene.inner_mesh
    normals = mesh.face_normals
    floor = scene.surface_of_face == Surface.FLOOR
    ceiling = scene.surface_of_face == Surface.CEILING
    assert np.all(normals[floor, 2] > 0.99)
    assert np.all(normals[ceiling, 2] < -0.99)
    walls = ~(floor | ceiling)
    assert np.all(np.abs(normals[walls, 2]) < 1e-12)
    for centroid_m, normal in zip(mesh.triangles_center, normals, strict=True):
        assert scene.contains(centroid_m + 1e-3 * normal)
        assert not scene.contains(centroid_m - 1e-3 * normal)


def test_raycast_surface_filter_and_rays_from_outside(scene: DuctScene) -> None:
    camera_m = np.array([1.0, 0.1, 2.0])
    through_ceiling = scene.raycast(camera_m, [0.0, 0.0, -1.0])
    assert through_ceiling is not None and through_ceiling.surface is Surface.CEILING
    assert through_ceiling.distance_m == pytest.approx(1.6, abs=1e-9)
    on_floor = scene.raycast(camera_m, [0.0, 0.0, -1.0], surfaces=[Surface.FLOOR])
    assert on_floor is not None and on_floor.surface is Surface.FLOOR
    np.testing.assert_allclose(on_floor.point_world_m, [1.0, 0.1, 0.0], atol=1e-9)
    assert scene.raycast(camera_m, [0.0, 0.0, 1.0]) is None
    assert scene.raycast([1.0, 0.1, 0.2], [0, 0, -1], surfaces=[Surface.CEILING]) is None
    with pytest.raises(ValueError, match="direction_world"):
        scene.raycast([1.0, 0.0, 0.2], [0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="origin_world_m"):
        scene.raycast([1.0, 0.0], [0.0, 0.0, 1.0])


# --- contains, surface meshes, shell --------------------------------------------------------


def test_contains(scene: DuctScene) -> None:
    for s_m in np.linspace(0.0, scene.length_m, 50):
        assert scene.contains(point_at(scene, s_m, 0.0, 0.2))
        assert scene.contains(point_at(scene, s_m, 0.24, 0.01))
        assert not scene.contains(point_at(scene, s_m, HALF_WIDTH_M + 0.01, 0.2))
        assert not scene.contains(point_at(scene, s_m, -HALF_WIDTH_M - 0.01, 0.2))
        assert not scene.contains(point_at(scene, s_m, 0.0, -0.01))
        assert not scene.contains(point_at(scene, s_m, 0.0, HEIGHT_M + 0.01))
    assert not scene.contains([-0.51, 0.0, 0.2])  # before the start opening
    assert not scene.contains([3.1, 2.61, 0.2])  # past the end opening
    assert not scene.contains([3.3, 0.0, 0.2])  # outside the elbow's outer wall (r = 1.0)
    assert not scene.contains([2.6, 0.5, 0.2])  # inside the elbow's inner wall (r = 0.14)
    assert not scene.contains([1.0, 1.0, 0.2])  # in the open space between the two straights


def test_surface_meshes(scene: DuctScene) -> None:
    floor = scene.surface_mesh(Surface.FLOOR)
    assert np.all(floor.face_normals[:, 2] == pytest.approx(1.0, abs=1e-12))
    assert np.all(floor.vertices[:, 2] == 0.0)
    outer_m, inner_m = ELBOW_RADIUS_M + HALF_WIDTH_M, ELBOW_RADIUS_M - HALF_WIDTH_M
    faceted_elbow_m2 = 18 * 0.5 * math.sin(ELBOW_STEP_RAD) * (outer_m**2 - inner_m**2)
    assert floor.area == pytest.approx(5.0 * WIDTH_M + faceted_elbow_m2, abs=1e-9)
    left = scene.surface_mesh(Surface.LEFT_WALL)
    inner_chords_m = 18 * 2 * inner_m * math.sin(ELBOW_STEP_RAD / 2)
    assert left.area == pytest.approx((5.0 + inner_chords_m) * HEIGHT_M, abs=1e-9)
    assert len(floor.faces) + len(left.faces) == 2 * len(scene.inner_mesh.faces) // 4


def test_wall_mesh_is_a_closed_thick_shell(scene: DuctScene) -> None:
    shell = scene.wall_mesh()
    assert shell.is_watertight
    assert shell.is_winding_consistent
    thickness_m = 0.02
    np.testing.assert_allclose(
        shell.bounds,
        [
            [-0.5, -HALF_WIDTH_M - thickness_m, -thickness_m],
            [3.35 + thickness_m, 2.6, HEIGHT_M + thickness_m],
        ],
        atol=1e-9,
    )
    # Pappus: section area times centre-line length (the faceted elbow is a little smaller)
    section_m2 = (WIDTH_M + 2 * thickness_m) * (HEIGHT_M + 2 * thickness_m) - WIDTH_M * HEIGHT_M
    assert shell.volume == pytest.approx(section_m2 * scene.length_m, rel=1e-3)
    assert shell.volume < section_m2 * scene.length_m


def test_arc_resolution(scene: DuctScene) -> None:
    fine = DuctScene.build(default_layout(), arc_resolution_rad=math.radians(1.0))
    assert np.bincount(fine.segment_of_face).tolist() == [8, 8 * 90, 8]
    hit = fine.raycast(point_at(fine, S_MID_WEDGE_M, 0.0, 0.2), frame_at(fine, S_MID_WEDGE_M)[1])
    assert hit is not None
    assert lateral_offset_m(hit.point_world_m, 1) == pytest.approx(HALF_WIDTH_M, abs=4e-5)
    with pytest.raises(ValueError, match="arc_resolution_rad"):
        DuctScene.build(default_layout(), arc_resolution_rad=0.0)


# --- validation and JSON --------------------------------------------------------------------


def _default_dict() -> dict:
    return default_layout().to_dict()


def _with(path: tuple, value: object) -> dict:
    data = _default_dict()
    target = data
    for key in path[:-1]:
        target = target[key]
    target[path[-1]] = value
    return data


def _without(path: tuple) -> dict:
    data = _default_dict()
    target = data
    for key in path[:-1]:
        target = target[key]
    del target[path[-1]]
    return data


CROSSING_SEGMENTS = [
    {"type": "straight", "length_m": 1.0},
    {"type": "elbow", "turn": "left", "radius_m": 0.25},
    {"type": "elbow", "turn": "left", "radius_m": 0.25},
    {"type": "straight", "length_m": 0.5},
    {"type": "elbow", "turn": "left", "radius_m": 0.25},
    {"type": "straight", "length_m": 0.1},
    {"type": "straight", "length_m": 1.0},  # runs down x = 0.25 across segments[0]
]
LOOP_SEGMENTS = [
    item
    for _ in range(4)
    for item in (
        {"type": "straight", "length_m": 0.1},
        {"type": "elbow", "turn": "left", "radius_m": 0.3},
    )
] + [{"type": "straight", "length_m": 0.5}]


@pytest.mark.parametrize(
    ("data", "expected"),
    [
        (_with(("width_m",), 0.05), ["width_m", "[0.1, 5] m", "0.05"]),
        (_with(("width_m",), "0.5"), ["width_m", "number", "'0.5'"]),
        (_with(("width_m",), math.nan), ["width_m", "finite"]),
        (_with(("height_m",), 6.0), ["height_m", "[0.1, 5] m", "6.0"]),
        (_with(("wall_thickness_m",), 0.0), ["wall_thickness_m", "(0, 0.5] m"]),
        (_with(("wall_thickness_m",), True), ["wall_thickness_m", "number"]),
        (_with(("start_xy_m",), [0.0]), ["start_xy_m"]),
        (_with(("start_xy_m",), [0.0, "a"]), ["start_xy_m[1]"]),
        (_with(("start_heading_rad",), math.inf), ["start_heading_rad"]),
        (_with(("segments",), []), ["segments", "1 to 1000"]),
        (_with(("segments",), "straight"), ["segments"]),
        (_with(("segments", 0, "length_m"), 0.0), ["segments[0].length_m", "(0, 1000] m"]),
        (_with(("segments", 2, "length_m"), 1000.5), ["segments[2].length_m", "1000.5"]),
        (_with(("segments", 2, "length_m"), None), ["segments[2].length_m", "number"]),
        (_with(("segments", 1, "radius_m"), 0.2), ["segments[1].radius_m", "[0.25, 100] m", "0.2"]),
        (_with(("segments", 1, "radius_m"), 101.0), ["segments[1].radius_m", "101.0"]),
        (_with(("segments", 1, "turn"), "up"), ["segments[1].turn", "'left' or 'right'", "'up'"]),
        (_with(("segments", 1, "type"), "bend"), ["segments[1].type", "'bend'"]),
        (_with(("segments", 1), 3.0), ["segments[1]", "object"]),
        (_with(("colour",), "grey"), ["'colour'", "allowed keys"]),
        (_with(("segments", 0, "radius_m"), 1.0), ["segments[0].radius_m", "unknown key"]),
        (_without(("segments", 1, "radius_m")), ["segments[1].radius_m", "missing"]),
        (_without(("segments",)), ["segments", "missing"]),
        (_with(("segments",), CROSSING_SEGMENTS), ["segments[0] and segments[6]", "width_m"]),
        (_with(("segments",), LOOP_SEGMENTS), ["segments[0] and segments[", "runs into itself"]),
    ],
)
def test_bad_layouts_name_the_field(data: dict, expected: list[str]) -> None:
    with pytest.raises(DuctLayoutError) as info:
        DuctLayout.from_dict(data)
    message = str(info.value)
    for fragment in expected:
        assert fragment in message, message


def test_bad_layouts_built_directly() -> None:
    with pytest.raises(DuctLayoutError, match=r"segments\[0\]\.length_m: must be in"):
        DuctLayout(segments=(Straight(-1.0),))
    with pytest.raises(DuctLayoutError, match=r"segments\[1\]: must be a Straight or an Elbow"):
        DuctLayout(segments=(Straight(1.0), {"type": "straight"}))  # type: ignore[arg-type]
    with pytest.raises(DuctLayoutError, match=r"segments\[0\]\.radius_m") as info:
        DuctLayout(width_m=1.0, segments=(Elbow("left", 0.45),))
    assert info.value.field_path == "segments[0].radius_m"


def test_layouts_that_come_close_but_do_not_overlap_are_accepted() -> None:
    # U-turn of two minimum-radius elbows: the two straights touch wall to wall
    u_turn = DuctLayout(
        segments=(Straight(2.0), Elbow("left", 0.25), Elbow("left", 0.25), Straight(2.0))
    )
    assert DuctScene.build(u_turn).contains([0.0, 0.25, 0.2])
    # a serpentine with two U-turns, and the one-elbow-short loop of the failing case
    DuctLayout(
        segments=(
            Straight(1.0),
            Elbow("left", 0.3),
            Elbow("left", 0.3),
            Straight(1.0),
            Elbow("right", 0.3),
            Elbow("right", 0.3),
            Straight(1.0),
        )
    )
    DuctLayout.from_dict(_with(("segments",), LOOP_SEGMENTS[:6]))
    # an elbow straight after a very short straight after an elbow
    DuctLayout(segments=(Elbow("left", 0.25), Straight(0.001), Elbow("left", 0.25)))


def test_json_round_trip(tmp_path) -> None:
    layout = DuctLayout(
        width_m=0.6,
        height_m=0.3,
        wall_thickness_m=0.01,
        start_xy_m=(1.25, -2.0),
        start_heading_rad=0.3,
        segments=(Straight(1.5), Elbow("right", 0.45), Straight(0.7), Elbow("left", 2.0)),
    )
    path = tmp_path / "layout.json"
    path.write_text(json.dumps(layout.to_dict()), encoding="utf-8")
    loaded = load_layout(path)
    assert loaded == layout
    assert DuctLayout.from_dict(json.loads(json.dumps(layout.to_dict()))) == layout
    assert isinstance(loaded.start_xy_m, tuple)
    # integers in JSON become floats, and the layout still compares equal
    assert DuctLayout.from_dict({"segments": [{"type": "straight", "length_m": 2}]}) == (
        DuctLayout(segments=(Straight(2.0),))
    )
    broken = tmp_path / "broken.json"
    broken.write_text("{not json", encoding="utf-8")
    with pytest.raises(DuctLayoutError, match="not a JSON file: line 1, column 2"):
        load_layout(broken)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(_with(("segments", 1, "radius_m"), 0.1)), encoding="utf-8")
    with pytest.raises(DuctLayoutError, match=r"bad\.json: segments\[1\]\.radius_m"):
        load_layout(bad)
