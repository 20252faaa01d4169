"""The robot's physical parameters: the one place where Table 1 of the paper lives.

Only the URDF generator (`robot_description.generate_urdf`) reads this module. Everything that
runs (dynamics, kinematics, the plant, the viewer) reads the generated URDF
`robot_description/urdf/ductbot.urdf`; a test checks that the URDF is current.

Units: kg, m, kg·m², rad, rad/s, N·m.

Modelling choices (the paper leaves them open; see README "The model and its departures from
the paper"):
- base frame at the drive-axle midpoint on the ground, platform centre of mass above it
  (the paper: "the centric of the mobile platform is at the center of drive axis");
- wheels massless (Table 1 gives them no mass); the tracks are the equivalent differential drive;
- arm mount offset d = 0.10 m ahead of the axle (the paper gives no value);
- links 2 and 3 are thin rods: Table 1's inertia is the moment about any axis through the centre of
  mass perpendicular to the link, and the moment about the link's own axis is 0;
- platform and link 1 only ever rotate about the vertical, so only their vertical moment (Table 1)
  enters the dynamics; their other two moments are set to valid values that have no effect.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Table1:
    """Table 1 of the paper, "Parameters of mobile manipulator", verbatim."""

    platform_mass_kg: float = 10.0
    link1_mass_kg: float = 1.0
    link2_mass_kg: float = 3.0
    link3_mass_kg: float = 4.0
    platform_inertia_kgm2: float = 0.1
    link1_inertia_kgm2: float = 0.01
    link2_inertia_kgm2: float = 0.02
    link3_inertia_kgm2: float = 0.02
    wheel_radius_m: float = 0.05
    wheel_separation_m: float = 0.2
    link1_length_m: float = 0.05
    link2_length_m: float = 0.15
    link3_length_m: float = 0.15


@dataclass(frozen=True)
class Geometry:
    """Choices the paper leaves open: mounting, heights and visual sizes [m]."""

    arm_mount_offset_m: float = 0.10  # d: drive-axle centre -> arm base, along the platform's +x
    platform_top_height_m: float = 0.11  # arm base sits on the platform top
    platform_com_height_m: float = 0.065
    body_length_m: float = 0.30
    body_width_m: float = 0.14
    body_bottom_height_m: float = 0.02
    track_width_m: float = 0.04
    track_length_m: float = 0.30  # sprocket centre to sprocket centre + 2 r
    link_radius_m: float = 0.018
    brush_radius_m: float = 0.045
    brush_length_m: float = 0.05
    # cameras (frames in the URDF; x forward, y left, z up; intrinsics: robot_description.camera)
    front_camera_xyz_m: tuple[float, float, float] = (0.155, 0.0, 0.04)  # on base_link, the nose
    front_camera_pitch_rad: float = 0.0
    brush_camera_xyz_m: tuple[float, float, float] = (
        -0.03,
        0.0,
        0.09,
    )  # on link3, behind the brush
    brush_camera_pitch_rad: float = -1.3  # looks along link 3, tilted 0.27 rad towards its tip


@dataclass(frozen=True)
class Limits:
    """Joint limits, in q1 order (θL, θR, θ1, θ2, θ3).

    Position: the paper's reference (Sec. 5.1) needs |θ1|, |θ2|, |θ3| ≤ 1 rad; the limits leave
    room for sketched paths that reach the walls and the ceiling. Velocity: the paper's reference
    needs ≤ 2 rad/s on every joint. Effort: inverse dynamics along the paper's reference, with its
    friction as printed and d(t), needs at most (6.8, 6.2, 3.6, 11.4, 41.9) N·m (41.9 because the
    printed friction puts m3 g ≈ 39 N·m on joint 3); the limits leave ≥ 1.9× headroom.
    """

    arm_lower_rad: tuple[float, float, float] = (-3.1, -1.75, -2.5)
    arm_upper_rad: tuple[float, float, float] = (3.1, 1.75, 2.5)
    wheel_velocity_radps: float = 20.0  # 1 m/s at r = 0.05 m
    arm_velocity_radps: tuple[float, float, float] = (5.0, 5.0, 5.0)
    wheel_effort_Nm: float = 20.0
    arm_effort_Nm: tuple[float, float, float] = (20.0, 80.0, 80.0)


TABLE_1 = Table1()
GEOMETRY = Geometry()
LIMITS = Limits()
