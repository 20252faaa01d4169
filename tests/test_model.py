"""The robot model: URDF contents, Pinocchio reduced dynamics (eq. 4–5), kinematics."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from robot_description import Q1_JOINT_NAMES, DuctRobot, packaged_urdf_path
from robot_description.generate_urdf import build_urdf

N_CONFIGS = 300


@pytest.fixture(scope="module")
def robot() -> DuctRobot:
    return DuctRobot.load()


def random_states(n: int, seed: int = 0):
    """n random (q (6,), dq1 (5,)) pairs inside the URDF's arm limits."""
    rng = np.random.default_rng(seed)
    for _ in range(n):
        q = np.concatenate(
            [
                rng.uniform(-3, 3, 2),
                rng.uniform(-np.pi, np.pi, 1),
                rng.uniform([-3.1, -1.75, -2.5], [3.1, 1.75, 2.5]),
            ]
        )
        dq1 = rng.uniform(-5, 5, 5)
        yield q, dq1


def test_packaged_urdf_is_generated_from_parameters():
    assert packaged_urdf_path().read_text() == build_urdf(), (
        "stale URDF: run python -m robot_description.generate_urdf"
    )


def test_urdf_carries_table_1(robot):
    # The paper's Table 1, restated here as the specification this test checks.
    masses = {"base_link": 10.0, "link1": 1.0, "link2": 3.0, "link3": 4.0}
    links = robot.urdf.link_map
    for name, mass in masses.items():
        assert links[name].inertial.mass == mass
    assert links["base_link"].inertial.inertia[2, 2] == 0.1  # about the vertical through the CoM
    assert links["link1"].inertial.inertia[2, 2] == 0.01
    for rod, length in (("link2", 0.15), ("link3", 0.15)):
        inertia = links[rod].inertial.inertia
        assert inertia[0, 0] == inertia[1, 1] == 0.02  # perpendicular to the rod
        assert inertia[2, 2] == 0.0  # about the rod's own axis
        np.testing.assert_allclose(links[rod].inertial.origin[:3, 3], [0, 0, length / 2])
    for wheel in ("left_wheel", "right_wheel"):
        assert links[wheel].inertial is None  # massless
    assert robot.wheel_radius_m == 0.05
    assert robot.wheel_separation_m == pytest.approx(0.2)
    assert robot.arm_mount_offset_m == pytest.approx(0.10)
    assert robot.total_mass_kg() == pytest.approx(18.0)
    joints = robot.urdf.joint_map
    assert joints["arm_joint2"].origin[2, 3] == pytest.approx(0.05)  # l1
    assert joints["arm_joint3"].origin[2, 3] == pytest.approx(0.15)  # l2
    assert joints["brush_joint"].origin[2, 3] == pytest.approx(0.15)  # l3


def test_joint_types_axes_and_limits(robot):
    joints = robot.urdf.joint_map
    assert joints["left_wheel_joint"].type == joints["right_wheel_joint"].type == "continuous"
    assert joints["left_wheel_joint"].origin[1, 3] > 0 > joints["right_wheel_joint"].origin[1, 3]
    np.testing.assert_allclose(joints["arm_joint1"].axis, [0, 0, 1])
    np.testing.assert_allclose(joints["arm_joint2"].axis, [0, 1, 0])
    np.testing.assert_allclose(joints["arm_joint3"].axis, [0, 1, 0])
    lim = robot.limits
    assert lim.names == Q1_JOINT_NAMES
    # The paper's reference (Sec. 5.1) needs |θ1|, |θ2|, |θ3| ≤ 1 rad and |q̇| ≤ 2 rad/s.
    assert np.all(lim.lower_rad[2:] <= -1.0) and np.all(lim.upper_rad[2:] >= 1.0)
    assert np.all(lim.velocity_radps >= 2.0)
    assert np.all(lim.effort_Nm > 0)


def test_arm_zero_points_up_and_positive_angles_lean_forward(robot):
    base_height = robot.frame_pose(np.zeros(6), "link2")[2, 3]
    np.testing.assert_allclose(robot.brush_position(np.zeros(6)), [0.10, 0, base_height + 0.30])
    for joint in (4, 5):
        q = np.zeros(6)
        q[joint] = 0.3
        assert robot.brush_position(q)[0] > 0.10 + 0.01
    q = np.zeros(6)
    q[3], q[4] = np.pi / 2, 0.5  # yaw a quarter turn left: the arm leans towards +y
    p = robot.brush_position(q)
    assert p[1] > 0.05 and p[0] == pytest.approx(0.10)


def test_S_is_the_no_slip_differential_drive(robot):
    q = np.array([0.0, 0.0, 0.7, 0, 0, 0])
    r, R = 0.05, 0.2
    np.testing.assert_allclose(
        robot.S(q) @ [1, 1, 0, 0, 0], [r * np.cos(0.7), r * np.sin(0.7), 0, 0, 0, 0], atol=1e-15
    )
    np.testing.assert_allclose(
        robot.S(q) @ [-1, 1, 0, 0, 0], [0, 0, 2 * r / R, 0, 0, 0], atol=1e-15
    )
    # Pinocchio's velocity of the base frame in the world agrees with S(q) (eq. 4).
    for q, dq1 in random_states(20, seed=3):
        q_pin = robot.pin_configuration(q)
        pin.forwardKinematics(robot.model, robot.data, q_pin, robot.S_v @ dq1)
        frame = robot.model.getFrameId("base_footprint")
        v_world = pin.getFrameVelocity(robot.model, robot.data, frame, pin.LOCAL_WORLD_ALIGNED)
        xdot, ydot, thetadot = robot.S(q)[:3] @ dq1
        np.testing.assert_allclose(v_world.linear, [xdot, ydot, 0], atol=1e-12)
        np.testing.assert_allclose(v_world.angular, [0, 0, thetadot], atol=1e-12)


def test_mass_matrix_symmetric_positive_definite(robot):
    min_eig = np.inf
    for q, dq1 in random_states(N_CONFIGS):
        M_bar, _, _ = robot.reduced_dynamics(q, dq1)
        np.testing.assert_array_equal(M_bar, M_bar.T)
        min_eig = min(min_eig, np.linalg.eigvalsh(M_bar)[0])
    assert min_eig > 1e-3  # kg·m²: bounded away from singular (Property 1)


def test_mass_matrix_independent_of_platform_pose(robot):
    q = np.array([0.0, 0.0, 0.0, 0.4, -0.2, 0.9])
    shifted = q + [1.7, -2.2, 2.5, 0, 0, 0]
    np.testing.assert_allclose(robot.mass_matrix(q), robot.mass_matrix(shifted), atol=1e-14)


def test_Mdot_minus_2C_is_skew_symmetric(robot):
    """Property 2, with dM̄/dt by a central difference along q̇ = S(q) q̇1."""
    h = 1e-6
    worst = 0.0
    for q, dq1 in random_states(N_CONFIGS, seed=1):
        qdot = robot.S(q) @ dq1
        M_plus, _, _ = robot.reduced_dynamics(q + h * qdot, dq1)
        M_minus, _, _ = robot.reduced_dynamics(q - h * qdot, dq1)
        _, C_bar, _ = robot.reduced_dynamics(q, dq1)
        N = (M_plus - M_minus) / (2 * h) - 2 * C_bar
        worst = max(worst, np.abs(N + N.T).max() / max(1.0, np.abs(C_bar).max()))
    assert worst < 1e-7


def test_coriolis_matrix_matches_bias(robot):
    for q, dq1 in random_states(50, seed=2):
        _, C_bar, G_bar = robot.reduced_dynamics(q, dq1)
        np.testing.assert_allclose(C_bar @ dq1 + G_bar, robot.bias(q, dq1), atol=1e-12)


def test_gravity_matches_closed_form_of_notes(robot):
    """NOTES.md: G2 = −(½m2 + m3) g l2 s2 − ½ m3 g l3 s23, G3 = −½ m3 g l3 s23; the rest 0."""
    m2, m3, l2, l3, g = 3.0, 4.0, 0.15, 0.15, 9.81
    for q, dq1 in random_states(N_CONFIGS, seed=4):
        _, _, G_bar = robot.reduced_dynamics(q, dq1)
        s2, s23 = np.sin(q[4]), np.sin(q[4] + q[5])
        expected = [
            0,
            0,
            0,
            -(0.5 * m2 + m3) * g * l2 * s2 - 0.5 * m3 * g * l3 * s23,
            -0.5 * m3 * g * l3 * s23,
        ]
        np.testing.assert_allclose(G_bar, expected, atol=1e-12)


def test_input_matrix_is_identity(robot):
    np.testing.assert_array_equal(robot.S_v.T @ robot.B, np.eye(5))
    # The actuators act on the joints only, never on the platform's planar root.
    root_v = robot.model.joints[robot.model.getJointId("root_joint")].idx_v
    assert not robot.B[root_v : root_v + 3].any()


def test_kinetic_energy_and_inverse_dynamics_agree(robot):
    for q, dq1 in random_states(50, seed=5):
        M_bar, _, _ = robot.reduced_dynamics(q, dq1)
        assert robot.kinetic_energy(q, dq1) == pytest.approx(0.5 * dq1 @ M_bar @ dq1, rel=1e-12)
        ddq1 = np.linspace(-2, 3, 5)
        tau = robot.inverse_dynamics(q, dq1, ddq1)
        np.testing.assert_allclose(robot.forward_dynamics(q, dq1, tau), ddq1, atol=1e-9)


def test_yourdfpy_and_pinocchio_forward_kinematics_agree(robot):
    rng = np.random.default_rng(6)
    links = ["base_link", "left_wheel", "right_wheel", "link1", "link2", "link3", "brush"]
    for q, _ in random_states(50, seed=7):
        wheels = rng.uniform(-10, 10, 2)
        robot.urdf.update_cfg(robot.urdf_configuration(q, wheels))
        T_world_base = robot.T_world_base(q)
        for link in links:
            T_yourdfpy = T_world_base @ robot.urdf.get_transform(link, "base_footprint")
            T_pinocchio = robot.frame_pose(q, link, wheels)
            np.testing.assert_allclose(T_pinocchio, T_yourdfpy, atol=1e-12, err_msg=link)


def test_payload_adds_the_expected_gravity_torque(robot):
    loaded = DuctRobot.load(payload_kg=0.5)
    q = np.array([0, 0, 0, 0.3, 0.6, -0.4])
    s2, s23 = np.sin(0.6), np.sin(0.2)
    dG = loaded.reduced_dynamics(q, np.zeros(5))[2] - robot.reduced_dynamics(q, np.zeros(5))[2]
    np.testing.assert_allclose(
        dG, [0, 0, 0, -0.5 * 9.81 * 0.15 * (s2 + s23), -0.5 * 9.81 * 0.15 * s23], atol=1e-12
    )
    loaded.set_inertial_uncertainty(payload_kg=0.0, mass_scale=1.2)
    np.testing.assert_allclose(loaded.mass_matrix(q), 1.2 * robot.mass_matrix(q), rtol=1e-12)
    assert loaded.total_mass_kg() == pytest.approx(1.2 * 18.0)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"payload_kg": -1.0}, "payload_kg"),
        ({"payload_kg": float("nan")}, "payload_kg"),
        ({"mass_scale": 0.0}, "mass_scale"),
        ({"mass_scale": 11.0}, "mass_scale"),
    ],
)
def test_bad_uncertainty_is_refused(kwargs, field):
    with pytest.raises(ValueError, match=field):
        DuctRobot.load(**kwargs)


def test_bad_state_is_refused_with_the_field_name(robot):
    with pytest.raises(ValueError, match=r"q must have shape \(6,\)"):
        robot.reduced_dynamics(np.zeros(5), np.zeros(5))
    with pytest.raises(ValueError, match="dq1 must be finite"):
        robot.reduced_dynamics(np.zeros(6), [0, 0, np.nan, 0, 0])
    with pytest.raises(ValueError, match="unknown frame"):
        robot.frame_pose(np.zeros(6), "nope")
