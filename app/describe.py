"""`ductbot describe`: the robot model and a duct layout, as ductbot reads them."""

from __future__ import annotations

import sys

import numpy as np

from robot_description import Q1_JOINT_NAMES, DuctRobot, packaged_urdf_path
from robot_description.duct import DuctLayoutError, DuctScene, default_layout, load_layout


def describe(*, layout_path: str | None, urdf_path_only: bool) -> int:
    if urdf_path_only:
        print(packaged_urdf_path())
        return 0
    try:
        layout = load_layout(layout_path) if layout_path else default_layout()
    except (DuctLayoutError, OSError) as error:
        print(f"ductbot describe: bad layout: {error}", file=sys.stderr)  # it names the file
        return 2
    robot = DuctRobot.load()
    lim = robot.limits
    print(f"URDF: {robot.urdf_path}")
    print(
        f"wheel radius r = {robot.wheel_radius_m} m, wheel separation R = "
        f"{robot.wheel_separation_m} m, arm mount offset d = {robot.arm_mount_offset_m} m, "
        f"total mass {robot.total_mass_kg():g} kg"
    )
    print("q1 joints (order of τ, q1, q̇1):")
    for i, name in enumerate(Q1_JOINT_NAMES):
        position = (
            "continuous"
            if not np.isfinite(lim.lower_rad[i])
            else f"[{lim.lower_rad[i]:g}, {lim.upper_rad[i]:g}] rad"
        )
        print(
            f"  {i}  {name:18s} {position:22s} |q̇| ≤ {lim.velocity_radps[i]:g} rad/s   "
            f"|τ| ≤ {lim.effort_Nm[i]:g} N·m"
        )
    print(f"brush at rest: {np.round(robot.brush_position(np.zeros(6)), 4).tolist()} m")
    scene = DuctScene.build(layout)
    print(
        f"duct: {layout.width_m} m wide × {layout.height_m} m high, centre line "
        f"{scene.length_m:.3f} m, {len(layout.segments)} segments, "
        f"{len(scene.inner_mesh.faces)} inner faces"
    )
    for i, segment in enumerate(layout.segments):
        print(f"  segment {i}: {segment}")
    return 0
