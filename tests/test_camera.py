"""The robot's cameras (`robot_description.camera`): frames from the URDF, pictures by ray
casting that put the duct's surfaces where its geometry does, and the dust the brush removed."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest

from robot_description import DuctRobot
from robot_description.camera import CAMERAS, CameraIntrinsics, CameraRenderer, encode_jpeg
from robot_description.coverage import CoverageGrid
from robot_description.duct import DuctScene, Surface, default_layout


@pytest.fixture(scope="module")
def duct():
    return DuctScene.build(default_layout())


@pytest.fixture(scope="module")
def robot():
    return DuctRobot.load()


def test_the_camera_frames_are_the_urdfs(robot):
    q = np.zeros(6)
    T = robot.frame_pose(q, "front_camera")
    np.testing.assert_allclose(T[:3, 0], [1, 0, 0], atol=1e-12)  # looks ahead
    assert T[0, 3] > 0.1 and 0.05 < T[2, 3] < 0.15  # on the platform's nose
    T = robot.frame_pose(np.array([0, 0, 0, 0, 0.3, 0.6]), "brush_camera")
    brush = robot.brush_position(np.array([0, 0, 0, 0, 0.3, 0.6]))
    to_brush = (brush - T[:3, 3]) / np.linalg.norm(brush - T[:3, 3])
    assert to_brush @ T[:3, 0] > 0.8  # the brush is in front of it


def test_a_picture_puts_the_walls_floor_and_ceiling_where_the_geometry_does(duct, robot):
    """Each pixel's surface, from the renderer (embree, float32), against DuctScene.raycast
    (float64) for the same ray, on a grid of pixels; and the picture's layout."""
    renderer = CameraRenderer(duct)
    xy, heading = duct.centerline_pose(0.8)
    q = np.array([xy[0], xy[1], heading, 0.0, 0.3, 0.6])
    frame, intrinsics = CAMERAS["front"]
    T = robot.frame_pose(q, frame)
    seen = renderer.surfaces(T, intrinsics)
    h, w = seen.shape
    assert seen[0, w // 2] == Surface.CEILING and seen[-1, w // 2] == Surface.FLOOR
    assert seen[h // 2, 0] == Surface.LEFT_WALL and seen[h // 2, -1] == Surface.RIGHT_WALL
    directions = intrinsics.ray_directions().reshape(h, w, 3) @ T[:3, :3].T
    agree = total = 0
    for v in range(5, h, 23):
        for u in range(5, w, 29):
            hit = duct.raycast(T[:3, 3], directions[v, u])
            expected = -1 if hit is None else int(hit.surface)
            agree += int(seen[v, u] == expected)
            total += 1
    assert agree / total >= 0.98, (agree, total)  # edges may differ by float32


def test_dust_is_gone_where_the_brush_has_been(duct, robot):
    coverage = CoverageGrid(duct)
    renderer = CameraRenderer(duct, coverage)
    xy, heading = duct.centerline_pose(0.5)
    q = np.array([xy[0], xy[1], heading, 0.0, 0.3, 0.6])
    frame, intrinsics = CAMERAS["front"]
    T = robot.frame_pose(q, frame)
    before = renderer.render(T, intrinsics).astype(float)
    ahead, _ = duct.centerline_pose(0.9)
    for dy in np.linspace(-0.15, 0.15, 7):  # a band across the floor 0.4 m ahead
        coverage.add([ahead[0], ahead[1] + dy, 0.025])
    after = renderer.render(T, intrinsics).astype(float)
    changed = np.any(np.abs(after - before) > 1, axis=2)
    assert 0.002 < changed.mean() < 0.2  # that band, nothing else
    rows, _ = np.nonzero(changed)
    assert rows.min() > intrinsics.height_px // 2  # on the floor: below the horizon
    grey = after[changed].std(axis=1).mean()  # bare steel is grey, dust brown
    assert grey < before[changed].std(axis=1).mean()


def test_frames_encode_as_jpeg_of_their_size(duct, robot):
    from PIL import Image

    renderer = CameraRenderer(duct)
    frame, intrinsics = CAMERAS["brush"]
    image = renderer.render(robot.frame_pose(np.zeros(6), frame), intrinsics)
    data = encode_jpeg(image)
    assert data[:2] == b"\xff\xd8"
    assert Image.open(io.BytesIO(data)).size == (intrinsics.width_px, intrinsics.height_px)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [({"width_px": 8}, "width_px"), ({"horizontal_fov_rad": 3.5}, "horizontal_fov_rad")],
)
def test_bad_intrinsics_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        CameraIntrinsics(**{"width_px": 320, "height_px": 240, "horizontal_fov_rad": 1.5, **kwargs})


def test_a_bad_pose_is_refused(duct):
    renderer = CameraRenderer(duct)
    T = np.eye(4)
    T[0, 3] = np.nan
    with pytest.raises(ValueError, match="T_world_camera"):
        renderer.render(T, CAMERAS["front"][1])


@pytest.mark.zenoh
def test_the_simulated_robot_publishes_its_cameras_as_compressed_images(robot_process, tmp_path):
    """`ductbot robot --sim --cameras front,brush`: JPEG CompressedImage frames on
    `camera/<name>/image_raw/compressed`, at about the asked rate (2/s here: at 5/s a loaded CI
    machine rendered the two cameras too slowly to keep up), named by their URDF frame;
    and a console over Zenoh shows what arrives (`CameraPane` with a remote robot)."""
    import time

    from PIL import Image

    from bridge.wire import Wire, decode_compressed_image
    from bridge.zenoh_session import make_config, open_session

    robot = robot_process("--cameras", "front,brush", "--camera-fps", "2", duration_s=60)
    assert "cameras front, brush" in robot.banner
    wire = Wire()
    frames = {"front": [], "brush": []}
    with open_session(make_config(connect=[robot.endpoint], listen=[])) as session:
        for name in frames:
            session.declare_subscriber(
                wire.camera(name),
                lambda s, n=name: frames[n].append(
                    (time.monotonic(), decode_compressed_image(s.payload.to_bytes()))
                ),
            )
        deadline = time.monotonic() + 60
        while min(len(f) for f in frames.values()) < 5 and time.monotonic() < deadline:
            time.sleep(0.1)
        import viser

        from app.console.camera_pane import CameraPane
        from tests.ductbot_cli import raw_page

        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
        pane = CameraPane(server, None, remote=(session, wire))
        viewer = raw_page(server.get_port())  # frames are decoded for the cameras pages show
        try:
            deadline = time.monotonic() + 20
            while pane.frames < 2 and time.monotonic() < deadline:
                time.sleep(0.1)
            (shown,) = pane._pages.values()
            assert pane.frames >= 2 and "from the robot" in shown["age"].content, shown
            assert shown["image"].image.shape == (240, 320, 3)
            assert {"front", "brush"} <= set(pane.options)  # offered as they arrive
            # a console's report of a robot over Zenoh carries the robot's own pictures
            from app.console.report_panel import robot_photos
            from app.headless.report import build_report

            photos = robot_photos(pane, tmp_path)
            assert [p["camera"] for p in photos] == ["brush", "front"]
            (tmp_path / "metrics.json").write_text(json.dumps({"photos": photos}))
            page = build_report(tmp_path)
            assert "Pictures from the robot" in page and page.count("data:image/jpeg") == 2
        finally:
            viewer.close()
            pane.close()
            server.stop()
    for name, received in frames.items():
        assert len(received) >= 5, (name, len(received))
        times = np.array([t for t, _ in received[1:]])
        rate = (len(times) - 1) / (times[-1] - times[0])
        print(f"camera {name}: {rate:.1f} frames/s received (asked 2)")
        assert 1.0 <= rate <= 3.0  # asked 2: at least half of it, under load too
        frame = received[-1][1]
        assert frame.frame_id == f"{name}_camera" and frame.format == "jpeg"
        assert Image.open(io.BytesIO(frame.data)).size == (320, 240)


def test_camera_names_and_rates_are_checked():
    import subprocess

    from tests.ductbot_cli import ductbot_command

    cases = (
        (["--cameras", "rear"], "--cameras"),
        (["--camera-fps", "0"], "--camera-fps"),
        (["--stock", "--cameras", "front"], "--cameras"),
    )
    for args, field in cases:
        done = subprocess.run([*ductbot_command(), "robot", "--sim", *args], capture_output=True,
                              text=True, timeout=60)  # fmt: skip
        assert done.returncode == 2 and field in done.stderr, (args, done.stderr)
