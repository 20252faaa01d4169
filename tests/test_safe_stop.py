"""The controlled stop's hold law (controller.safe_stop) against the simulated plant."""

from __future__ import annotations

import numpy as np
import pytest

from bridge.friction import CoulombViscousFriction
from bridge.interface import RobotState
from bridge.sim_plant import SimulatedPlant
from controller.exceptions import ControllerError
from controller.safe_stop import ControlledStop
from robot_description import DuctRobot


def held(payload_kg: float, dq1, seconds: float = 2.0):
    """Hold from θ2 = 0.3, θ3 = 0.6 moving at dq1, against a plant with Coulomb + viscous
    friction and an unknown payload: (largest brush drop [m], final state, torques)."""
    nominal = DuctRobot.load()
    plant = SimulatedPlant(
        friction=CoulombViscousFriction(),
        engine="pinocchio",
        initial_state=RobotState(
            0.0, np.zeros(3), np.array([0, 0, 0, 0.3, 0.6]), np.array(dq1, float)
        ),
    )
    plant.set_payload(payload_kg)
    stop = ControlledStop(nominal)
    state = plant.read_state()
    hold = stop.start(state, 0.0)
    z0 = nominal.brush_position(state.q)[2]
    drops, torques = [], []
    for _ in range(round(seconds * 1000)):
        tau, hold = stop.torque(hold, plant.read_state())
        torques.append(tau)
        plant.send_torque(tau)
        plant.step(1e-3)
        drops.append(z0 - nominal.brush_position(plant.true_state().q)[2])
    return max(drops), plant.true_state(), np.array(torques)


@pytest.mark.parametrize("payload_kg", [0.0, 1.5])
def test_the_arm_holds_against_gravity_and_the_wheels_brake(payload_kg):
    drop_m, final, torques = held(payload_kg, [4, 4, 0.5, -0.5, 0.5])
    assert drop_m < 0.005  # zero torque drops it 131 mm in 200 ms
    assert ControlledStop.settled(final.dq1)
    assert np.linalg.norm(final.base_pose[:2]) < 0.01  # braked from 0.2 m/s
    limits = DuctRobot.load().limits.effort_Nm
    assert np.all(np.abs(torques) <= limits + 1e-12)


def test_the_wheels_park_against_a_constant_force():
    """The paper's friction pushes the wheels even at rest (m0 g cos 0): a brake that only
    damps would let the platform creep; the park spring stops it."""
    from bridge.friction import PaperFriction

    nominal = DuctRobot.load()
    plant = SimulatedPlant(friction=PaperFriction.from_robot(nominal), engine="pinocchio")
    stop = ControlledStop(nominal)
    hold = stop.start(plant.read_state(), 0.0)
    for _ in range(3000):
        tau, hold = stop.torque(hold, plant.read_state())
        plant.send_torque(tau)
        plant.step(1e-3)
    assert ControlledStop.settled(plant.true_state().dq1)


def test_a_stop_at_rest_holds_still():
    drop_m, final, _ = held(0.0, np.zeros(5), seconds=1.0)
    assert drop_m < 1e-4 and ControlledStop.settled(final.dq1)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"bandwidth_radps": 0.0}, r"bandwidth_radps must be in \[1, 1000\]"),
        ({"damping_ratio": float("nan")}, "damping_ratio must be a number"),
        ({"wheel_brake_Nms": -1.0}, "wheel_brake_Nms must be in"),
    ],
)
def test_bad_hold_settings_name_the_field(kwargs, field):
    with pytest.raises(ControllerError, match=field):
        ControlledStop(DuctRobot.load(), **kwargs)


def test_a_non_finite_pose_is_refused():
    with pytest.raises(ControllerError, match="q must be 6 finite numbers"):
        nan_pose = RobotState(0.0, np.zeros(3), np.array([0, 0, 0, np.nan, 0]), np.zeros(5))
        ControlledStop(DuctRobot.load()).start(nan_pose, 0.0)


def test_the_hold_stays_stable_with_the_torque_5_periods_late():
    """The robot side may be a link away from the drives (the agent): τ applied 5 ms late, the
    hold evaluated at the state predicted for then (`controller.prediction`, as the robot side
    does)."""
    import collections

    from controller.prediction import predict_state

    nominal = DuctRobot.load()
    plant = SimulatedPlant(friction=CoulombViscousFriction(), engine="pinocchio")
    plant.reset(RobotState(0.0, np.zeros(3), np.array([0, 0, 0, 0.3, 0.6]), np.zeros(5)))
    stop = ControlledStop(nominal)
    hold = stop.start(plant.read_state(), 0.0)
    late = collections.deque([np.zeros(5)] * 5)
    for _ in range(3000):
        state = plant.read_state()
        pose, q1, dq1 = predict_state(nominal, state.base_pose, state.q1, state.dq1, late, 1e-3)
        tau, hold = stop.torque(hold, RobotState(state.t_s, pose, q1, dq1))
        late.append(tau)
        plant.send_torque(late.popleft())
        plant.step(1e-3)
    final = plant.true_state()
    assert ControlledStop.settled(final.dq1)
    np.testing.assert_allclose(final.q1[2:], [0, 0.3, 0.6], atol=0.01)


def test_a_reference_past_a_joint_limit_is_held_back_and_counted():
    """A reference that asks arm_joint2 for ±2.2 rad (its URDF limit ±1.75): the loop holds it
    back 0.05 rad inside the limit, at rest, counts the periods, and the joint stays inside its
    limit (no stop contact); both engines run the same held reference."""
    import dataclasses

    from app.formats.scenario import load_scenario
    from app.headless.simulate import simulate
    from app.loop.core import LoopCore
    from controller.reference import REFERENCE_LIMIT_MARGIN_RAD, SinusoidReference

    reference = SinusoidReference(
        amplitude_rad=[0.0, 0.0, 0.0, 2.2, 0.0], omega_radps=[1.0, 1.0, 1.0, 1.0, 1.0]
    )
    scenario = dataclasses.replace(
        load_scenario("paper"), reference=reference, duration_s=4.0, reference_period_s=None
    )
    limit = DuctRobot.load().limits.upper_rad[3]
    runs = [simulate(scenario, engine=e) for e in ("python", "compiled")]
    for run in runs:
        assert run.signals["q1d"][:, 3].max() == pytest.approx(limit - REFERENCE_LIMIT_MARGIN_RAD)
        assert run.signals["q1"][:, 3].max() < limit  # short of the stop
    np.testing.assert_allclose(runs[0].signals["q1d"], runs[1].signals["q1d"], atol=1e-12)
    core = LoopCore(scenario, engine="python")
    core.command("start")
    for _ in range(3000):
        core.tick()
    assert "arm_joint2" in core.reference_held_text()
    assert core.loop.reference_held_periods > 0


def test_after_a_stop_the_reference_goes_on_from_where_the_stop_began():
    """Stop at t1, hold for 1.5 s, Start: once blended in, the reference is the original one
    1.5 s (plus the stop's own ramp) late — not restarted, not skipped ahead."""
    from app.formats.scenario import load_scenario
    from app.loop.core import LoopCore
    from app.loop.reference import PATH_BLEND_S
    from controller.reference import PaperReference

    core = LoopCore(load_scenario("paper"), engine="python")
    dt = 1.0 / core.scenario.rate_hz
    core.command("start")
    for _ in range(2000):
        core.tick()
    stopped_at = core.sim_t_s
    core.command("stop")
    for _ in range(1500):
        core.tick()
    core.command("start")
    resumed_at = core.sim_t_s
    for _ in range(int((PATH_BLEND_S + 0.5) / dt)):
        core.tick()
    now = core.sim_t_s
    expected = PaperReference().sample(now - (resumed_at - stopped_at)).q1d
    np.testing.assert_allclose(core.loop.reference.sample(now).q1d, expected, atol=1e-9)
