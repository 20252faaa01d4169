"""The plant's command delay (`bridge.command_delay`): each torque acts K periods after it was
commanded, in the Python plant, the compiled loop and the scenario format alike."""

from __future__ import annotations

import dataclasses
import subprocess

import numpy as np
import pytest

from app.formats.scenario import ScenarioError, load_scenario, parse_scenario
from app.headless.outputs import metrics
from app.headless.simulate import simulate
from bridge.command_delay import CommandDelay
from bridge.sim_plant import SimulatedPlant
from robot_description import DuctRobot
from tests.ductbot_cli import ductbot_command


@pytest.mark.parametrize("engine", ["compiled", "pinocchio"])
def test_the_plant_applies_each_torque_k_periods_late(engine):
    """A plant with K = 3 fed τ0, τ1, … moves exactly as one without a delay fed 0, 0, 0, τ0,
    τ1, …; it reports the torque acting, not the one commanded."""
    rng = np.random.default_rng(7)
    torques = rng.uniform(-1.0, 1.0, (40, 5)) * np.array([2.0, 2.0, 1.0, 3.0, 1.0])
    delayed = SimulatedPlant(DuctRobot.load(), engine=engine, command_delay_periods=3)
    direct = SimulatedPlant(DuctRobot.load(), engine=engine)
    shifted = np.vstack([np.zeros((3, 5)), torques])
    for k, tau in enumerate(torques):
        delayed.send_torque(tau)
        direct.send_torque(shifted[k])
        a, b = delayed.step(1e-3), direct.step(1e-3)
        np.testing.assert_array_equal(a.q1, b.q1)
        np.testing.assert_array_equal(a.dq1, b.dq1)
        np.testing.assert_array_equal(delayed.applied_torque_Nm, shifted[k])
    delayed.reset()  # nothing commanded any more: zero acts for the next three periods
    delayed.send_torque(torques[0])
    delayed.step(1e-3)
    np.testing.assert_array_equal(delayed.applied_torque_Nm, np.zeros(5))


def test_command_delay_refuses_what_is_not_a_whole_number_of_periods_in_range():
    for bad in (-1, 51, 1.5, True, "2"):
        with pytest.raises(ValueError, match="command delay"):
            CommandDelay(bad)


def test_the_compiled_loop_delays_like_the_python_loop():
    scenario = dataclasses.replace(
        load_scenario("paper-coulomb"), duration_s=2.0, transient_s=1.0, command_delay_periods=2,
        predict_delay=False,
    )  # fmt: skip
    compiled, python = simulate(scenario), simulate(scenario, engine="python")
    assert (compiled.extra["engine"], python.extra["engine"]) == ("compiled", "python")
    # period by period for 0.5 s; later the delay makes arm_joint3's torque chatter (its error
    # alternates sign each period from ≈ 0.75 s), where rounding differences grow (1e-6 at 0.75 s)
    for signal in ("e", "q1", "tau"):
        np.testing.assert_allclose(
            compiled.signals[signal][:500], python.signals[signal][:500], rtol=1e-6, atol=1e-6,
            err_msg=signal,
        )  # fmt: skip
    np.testing.assert_allclose(
        metrics(compiled)["rms_error_after_transient"],
        metrics(python)["rms_error_after_transient"], rtol=0.05,
    )  # fmt: skip
    undelayed = simulate(dataclasses.replace(scenario, command_delay_periods=0))
    assert not np.allclose(undelayed.signals["q1"], compiled.signals["q1"], atol=1e-6)
    assert metrics(compiled)["plant_command_delay_periods"] == 2
    assert "plant_command_delay_periods" not in metrics(undelayed)  # today's keys without one


def test_the_loop_predicts_over_the_delay_as_the_agent_does():
    """With a delay (and [controller] predict_delay, the default) the law runs on the state
    predicted for when its torque acts (`bridge.delay_prediction`): two periods late cost
    paper-coulomb ≈ 1.2× the undelayed run's error, where the law on the measured state is
    ≥ 20× worse; what is recorded is the error measured now, e = q1d − q1."""
    base = dataclasses.replace(load_scenario("paper-coulomb"), duration_s=4.0, transient_s=2.0)
    delayed = dataclasses.replace(base, command_delay_periods=2)
    runs = {
        "undelayed": simulate(base),
        "predicted": simulate(delayed),
        "measured": simulate(dataclasses.replace(delayed, predict_delay=False)),
    }
    rms = {name: max(metrics(run)["rms_error_after_transient"]) for name, run in runs.items()}
    assert rms["predicted"] <= 1.5 * rms["undelayed"], rms
    assert rms["measured"] >= 20 * rms["undelayed"], rms
    predicted = runs["predicted"]
    assert predicted.extra["engine"] == "period by period (compiled law and plant)"
    np.testing.assert_array_equal(
        predicted.signals["e"], predicted.signals["q1d"] - predicted.signals["q1"]
    )
    assert metrics(predicted)["delay_predicted"] is True
    assert metrics(runs["measured"])["delay_predicted"] is False


def test_the_delay_is_a_scenario_key_and_a_headless_option(tmp_path):
    key = "plant_command_delay_periods"
    assert parse_scenario({key: 3}, name="delayed").command_delay_periods == 3
    assert parse_scenario({}, name="paper").command_delay_periods == 0
    assert parse_scenario({}, name="paper").predict_delay is True
    assert not parse_scenario({"controller": {"predict_delay": False}}, name="x").predict_delay
    with pytest.raises(ScenarioError, match="predict_delay"):
        parse_scenario({"controller": {"predict_delay": "yes please"}}, name="x")
    with pytest.raises(ScenarioError, match=key):
        parse_scenario({key: 51}, name="too late")
    done = subprocess.run(
        [*ductbot_command(), "headless", "--command-delay", "-1", "--out", str(tmp_path / "x")],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert done.returncode == 2 and "--command-delay" in done.stderr and "[0, 50]" in done.stderr
    assert not (tmp_path / "x").exists()
