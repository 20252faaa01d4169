"""`ductbot serve`: the operator console.

This is the console's first stage (issue #2): the duct scene and the robot from its URDF, posed
with sliders, so the model can be inspected in the browser. The background control loop, live
plots, gain sliders and the e-stop arrive with issue #4.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import viser
from viser.extras import ViserUrdf

from robot_description import DuctRobot
from robot_description.duct import DuctLayoutError, DuctScene, default_layout, load_layout

DUCT_COLOUR = (150, 160, 170)


def _wxyz_about_z(angle_rad: float) -> tuple[float, float, float, float]:
    return (float(np.cos(angle_rad / 2)), 0.0, 0.0, float(np.sin(angle_rad / 2)))


class PreviewConsole:
    """The scene and a pose panel on a running `viser.ViserServer`."""

    def __init__(self, server: viser.ViserServer, robot: DuctRobot, duct: DuctScene):
        self.server, self.robot, self.duct = server, robot, duct
        self._lock = threading.Lock()
        server.scene.set_up_direction("+z")
        server.initial_camera.position = (-0.75, -0.85, 0.85)
        server.initial_camera.look_at = (0.35, 0.0, 0.15)
        server.initial_camera.up = (0.0, 0.0, 1.0)
        walls = duct.wall_mesh()
        server.scene.add_mesh_simple(
            "/duct",
            np.asarray(walls.vertices, dtype=np.float32),
            np.asarray(walls.faces, dtype=np.uint32),
            color=DUCT_COLOUR,
            opacity=0.35,
            side="double",
            cast_shadow=False,
        )
        self.base_frame = server.scene.add_frame("/robot", show_axes=False)
        self.urdf_view = ViserUrdf(server, robot.urdf, root_node_name="/robot")
        self._joint_order = self.urdf_view.get_actuated_joint_names()
        self._build_gui()
        self.update_pose()

    def _build_gui(self) -> None:
        gui = self.server.gui
        gui.add_markdown(
            "**ductbot** — scene preview. The control loop, plots, gains and "
            "e-stop arrive with the next release."
        )
        with gui.add_folder("Pose"):
            self.s_slider = gui.add_slider(
                "Along duct (m)",
                min=0.0,
                max=round(self.duct.length_m, 2),
                step=0.01,
                initial_value=0.5,
            )
            lim = self.robot.limits
            self.arm_sliders = [
                gui.add_slider(
                    f"θ{i + 1} (rad)",
                    min=float(lim.lower_rad[2 + i]),
                    max=float(lim.upper_rad[2 + i]),
                    step=0.01,
                    initial_value=v,
                )
                for i, v in enumerate((0.0, 0.4, 0.6))
            ]
        self.readout = gui.add_markdown("")
        for handle in (self.s_slider, *self.arm_sliders):
            handle.on_update(lambda _event: self.update_pose())

    def update_pose(self) -> None:
        with self._lock:
            xy, heading = self.duct.centerline_pose(float(self.s_slider.value))
            q = np.array([xy[0], xy[1], heading, *(s.value for s in self.arm_sliders)])
            wheel = float(self.s_slider.value) / self.robot.wheel_radius_m
            by_name = self.robot.urdf_configuration(q, (wheel, wheel))
            self.base_frame.position = (float(xy[0]), float(xy[1]), 0.0)
            self.base_frame.wxyz = _wxyz_about_z(heading)
            self.urdf_view.update_cfg(np.array([by_name[n] for n in self._joint_order]))
            p = self.robot.brush_position(q)
            inside = "inside" if self.duct.contains(p) else "**outside**"
            self.readout.content = (
                f"brush at ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m, {inside} the duct"
            )


def serve(*, host: str, port: int, layout_path: str | None) -> int:
    try:
        layout = load_layout(layout_path) if layout_path else default_layout()
    except (DuctLayoutError, OSError) as error:
        print(f"ductbot serve: bad layout {layout_path}: {error}")
        return 2
    server = viser.ViserServer(host=host, port=port, label="ductbot", verbose=False)
    PreviewConsole(server, DuctRobot.load(), DuctScene.build(layout))
    print(f"ductbot console: http://{host}:{server.get_port()}  (Ctrl-C to stop)", flush=True)
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()
    return 0
