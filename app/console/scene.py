"""The console's 3D scene: the duct, the robot from its URDF (moved by the loop's state), and
trails of the brush and the platform, actual and desired."""

from __future__ import annotations

import numpy as np
import viser
from viser.extras import ViserUrdf

from robot_description import DuctRobot
from robot_description.duct import DuctScene

DUCT_COLOUR = (150, 160, 170)
TRAIL_POINTS = 300
TRAIL_COLOURS = {
    "brush": (230, 120, 20),
    "brush_desired": (40, 40, 40),
    "base": (20, 120, 230),
    "base_desired": (120, 120, 120),
}


def wxyz_about_z(angle_rad: float) -> tuple[float, float, float, float]:
    return (float(np.cos(angle_rad / 2)), 0.0, 0.0, float(np.sin(angle_rad / 2)))


class SceneView:
    """The duct and the robot in the scene; `update` moves the robot, `update_trails` extends
    the trails, `set_visible` hides or shows it all."""

    def __init__(self, server: viser.ViserServer, duct: DuctScene, robot: DuctRobot):
        self.server, self.robot = server, robot
        scene = server.scene
        scene.set_up_direction("+z")
        server.initial_camera.position = (-0.75, -0.85, 0.85)
        server.initial_camera.look_at = (0.35, 0.0, 0.15)
        server.initial_camera.up = (0.0, 0.0, 1.0)
        # No shadow maps and no environment map: in software WebGL (SwiftShader) they made a
        # frame of this scene take 0.2–1 s, and the client applies GUI updates (the plots)
        # only with frames; measured: ≈ 0.6 → 4.5 frames/s. The hemisphere light does the rest.
        scene.configure_default_lights(enabled=True, cast_shadow=False)
        scene.configure_environment_map(None)
        scene.add_light_hemisphere("/light", intensity=1.2)
        walls = duct.wall_mesh()
        self.duct_handle = scene.add_mesh_simple(
            "/duct",
            np.asarray(walls.vertices, dtype=np.float32),
            np.asarray(walls.faces, dtype=np.uint32),
            color=DUCT_COLOUR,
            opacity=0.35,
            side="double",
            cast_shadow=False,
        )
        self.base_frame = scene.add_frame("/robot", show_axes=False)
        self.urdf_view = ViserUrdf(server, robot.urdf, root_node_name="/robot")
        self._joint_order = self.urdf_view.get_actuated_joint_names()
        self._trails = {key: [] for key in TRAIL_COLOURS}
        self._trail_handles = {}

    def update(self, snapshot, *, follow=()) -> None:
        """The robot where the snapshot has it (and the cameras of the pages in `follow`,
        ClientHandles, after it)."""
        state = snapshot.state
        pose = state.base_pose
        with self.server.atomic():
            self.base_frame.position = (float(pose[0]), float(pose[1]), 0.0)
            self.base_frame.wxyz = wxyz_about_z(float(pose[2]))
            by_name = self.robot.urdf_configuration(state.q, state.wheel_angles)
            self.urdf_view.update_cfg(np.array([by_name[n] for n in self._joint_order]))
        for client in follow:
            try:
                client.camera.look_at = (float(pose[0]), float(pose[1]), 0.15)
            except Exception:  # the page closed meanwhile
                pass

    def set_visible(self, visible: bool) -> None:
        """Show or hide the duct, the robot and the trails."""
        with self.server.atomic():
            self.duct_handle.visible = visible
            self.base_frame.visible = visible
            for handle in self._trail_handles.values():
                handle.visible = visible

    def clear_trails(self) -> None:
        for trail in self._trails.values():
            trail.clear()

    def update_trails(self, snapshot) -> None:
        points = {
            "brush": self.robot.brush_position(snapshot.state.q),
            "brush_desired": self.robot.brush_position(snapshot.q_desired),
            "base": np.array([*snapshot.state.base_pose[:2], 0.005]),
            "base_desired": np.array([*snapshot.q_desired[:2], 0.005]),
        }
        for key, point in points.items():
            trail = self._trails[key]
            if trail and np.linalg.norm(trail[-1] - point) < 2e-3:
                continue
            trail.append(point)
            del trail[:-TRAIL_POINTS]
            if len(trail) < 2:
                continue
            segments = np.stack([np.array(trail[:-1]), np.array(trail[1:])], axis=1)
            self._trail_handles[key] = self.server.scene.add_line_segments(
                f"/trails/{key}", segments.astype(np.float32), TRAIL_COLOURS[key], thickness=0.004
            )
