"""The guard's modes that end in zero torque (`bridge.link_guard`): E-STOP latched until a
deliberate reset, a gap in the robot's states, parking before release (`controller.safe_stop.
plan_park`) — in-process against the simulated plant, as the drives feel it."""

from __future__ import annotations

import numpy as np
import pytest

from bridge.friction import CoulombViscousFriction
from bridge.interface import RobotState
from bridge.link_guard import LinkGuard
from bridge.sim_plant import SimulatedPlant
from controller.safe_stop import PARK_POSE_RAD, ControlledStop, ParkRefused, plan_park
from robot_description import DuctRobot
from robot_description.duct import DuctScene, default_layout

DT_S = 1e-3


def brush(nominal, q1) -> np.ndarray:
    return nominal.brush_position(np.array([0.0, 0.0, 0.0, *q1[2:]]))


def run_guard(guard, plant, nominal, seconds: float, command=None, t0: float = 0.0):
    """(times, brush positions (n, 3), torques (n, 5)) over `seconds` of the guard's torque."""
    times, points, torques = [], [], []
    t = t0
    for _ in range(round(seconds / DT_S)):
        state = plant.read_state()
        tau = guard.torque(t, state, command)
        plant.send_torque(tau)
        plant.step(DT_S)
        times.append(t)
        points.append(brush(nominal, state.q1))
        torques.append(tau)
        t += DT_S
    return np.array(times), np.array(points), np.array(torques)


@pytest.fixture
def setup():
    nominal = DuctRobot.load()
    plant = SimulatedPlant(
        DuctRobot.load(),
        friction=CoulombViscousFriction(),
        initial_state=RobotState(0.0, np.zeros(3), np.array([0, 0, 0.4, 0.3, 0.6]), np.zeros(5)),
    )
    return nominal, plant


def test_parking_moves_the_brush_slowly_to_the_rest_and_zero_torque_leaves_it_there(setup):
    """From a held pose: parking at ≤ 0.05 m/s brush speed (the goal), zero torque at the park
    pose, and after release the brush moves ≤ 2 mm over 2 s (Coulomb + viscous friction, no
    d(t): at the park pose gravity presses both pitch joints into their stops)."""
    nominal, plant = setup
    guard = LinkGuard(ControlledStop(nominal), hold_timeout_s=0.5, on_release="park")
    guard.torque(0.0, plant.read_state(), np.zeros(5))  # commanded once, then nothing
    run_guard(guard, plant, nominal, 1.0, t0=DT_S)
    assert guard.mode == "parking", guard.reason
    times, points, torques = run_guard(guard, plant, nominal, 30.0, t0=1.0)
    released = np.flatnonzero(~np.any(torques, axis=1))
    assert len(released), f"never released: {guard.mode} {guard.reason}"
    first = released[0]
    assert np.all(~np.any(torques[first:], axis=1))  # zero from then on
    speed = np.linalg.norm(np.diff(points[:first], axis=0), axis=1) / DT_S
    print(f"parking: {times[first] - 1.0:.1f} s, peak brush speed {speed.max() * 1e3:.1f} mm/s")
    assert speed.max() <= 0.05
    state = plant.read_state()
    assert np.allclose(state.q1[3:], PARK_POSE_RAD[1:], atol=0.05)
    assert abs(state.q1[2] - 0.4) < 0.05  # the yaw stayed where it was (NaN in the park pose)
    rest = points[first]
    _, after, _ = run_guard(guard, plant, nominal, 2.0, t0=times[-1])
    moved = np.linalg.norm(after - rest, axis=1).max()
    print(f"after release: the brush moved {moved * 1e3:.2f} mm over 2 s")
    assert moved <= 0.002


def test_a_parking_motion_through_a_wall_is_refused_and_the_stop_holds(setup):
    nominal, plant = setup
    scene = DuctScene.build(default_layout())
    with pytest.raises(ParkRefused, match="leave the duct"):  # down through the floor
        plan_park(nominal, np.zeros(3), np.array([0.0, 0.3, 0.6]), 0.0,
                  goal_rad=(0.0, 1.75, 1.5), inside=scene.contains)  # fmt: skip
    guard = LinkGuard(ControlledStop(nominal), park_pose_rad=(0.0, 1.75, 1.5),
                      inside=scene.contains)  # fmt: skip
    guard.park("test", 0.0)
    _, points, torques = run_guard(guard, plant, nominal, 1.0)
    assert guard.mode == "lost" and "leave the duct" in guard.reason
    assert np.all(np.any(torques, axis=1))  # holding, never zero
    assert np.linalg.norm(points - points[0], axis=1).max() < 0.005


def test_e_stop_is_latched_a_re_arm_does_not_clear_it_a_reset_does(setup):
    nominal, plant = setup
    guard = LinkGuard(ControlledStop(nominal))
    guard.estop(0.0)
    assert not np.any(guard.torque(0.0, plant.read_state(), np.ones(5)))  # command refused
    assert guard.rearm(0.1) is False and guard.mode == "estopped"
    assert not np.any(guard.torque(0.1, plant.read_state(), np.ones(5)))
    assert guard.reset_estop(0.2) and guard.mode == "waiting"
    assert np.allclose(guard.torque(0.3, plant.read_state(), np.ones(5)), 1.0)


def test_a_gap_in_the_robots_states_holds_from_the_state_after_it(setup):
    """After a gap the stop starts from the state read then, not from where it began before
    (never a torque computed for an old pose), and commands wait for a re-arm."""
    nominal, plant = setup
    guard = LinkGuard(ControlledStop(nominal))
    guard.torque(0.0, plant.read_state(), np.zeros(5))
    run_guard(guard, plant, nominal, 0.05)  # holding where it was
    guard.robot_gap("robot link: no joint state for 100 ms", 0.1)
    assert guard.mode == "lost"
    moved = RobotState(0.2, np.zeros(3), np.array([0, 0, 0.4, 0.5, 0.2]), np.zeros(5))
    plant.reset(moved)
    _, points, _ = run_guard(guard, plant, nominal, 0.5, command=np.ones(5), t0=0.2)
    assert guard.mode == "lost"  # the command was refused
    assert np.linalg.norm(points - brush(nominal, moved.q1), axis=1).max() < 0.005


def test_parking_plans_keep_the_brush_speed_within_the_goal_from_any_pose():
    nominal = DuctRobot.load()
    rng = np.random.default_rng(0)
    for _ in range(20):
        start = rng.uniform([-3, -1.7, -2.4], [3, 1.7, 2.4])
        plan = plan_park(nominal, np.zeros(3), start, 0.0)
        t = np.arange(0.0, plan.duration_s + DT_S, DT_S)
        points = np.array([brush(nominal, [0, 0, *plan.target(ti)]) for ti in t])
        speed = np.linalg.norm(np.diff(points, axis=0), axis=1) / DT_S
        assert speed.max() <= 0.05, (start, speed.max())
        assert np.allclose(plan.target(plan.duration_s)[1:], PARK_POSE_RAD[1:])
