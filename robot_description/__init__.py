"""The robot and its world: the URDF, the model built from it, and the duct scene.

from robot_description import DuctRobot
robot = DuctRobot.load()                              # the packaged URDF
M_bar, C_bar, G_bar = robot.reduced_dynamics(q, dq1)  # q: (6,), dq1: (5,)
p_world_brush = robot.brush_position(q)               # (3,) [m]
"""

from robot_description.model import (
    BRUSH_FRAME,
    Q1_JOINT_NAMES,
    Q_NAMES,
    DuctRobot,
    JointLimits,
    packaged_urdf_path,
)

__all__ = [
    "BRUSH_FRAME",
    "Q1_JOINT_NAMES",
    "Q_NAMES",
    "DuctRobot",
    "JointLimits",
    "packaged_urdf_path",
]
