"""The console's background loop, in a thread and in a process: commands, e-stop, gains."""

from __future__ import annotations

import time

import numpy as np
import pytest

from app.formats.scenario import load_scenario
from app.loop.core import LoopCore
from app.loop.runner import ProcessRunner, ThreadRunner
from controller.exceptions import UnstableGains


@pytest.fixture(scope="module")
def scenario():
    return load_scenario("paper")


def test_core_estop_is_immediate_and_latched(scenario):
    core = LoopCore(scenario)
    core.command("start")
    for _ in range(50):
        core.tick()
    assert core.plant.applied_torque_Nm.any()
    core.command("estop", sent_at=time.perf_counter())
    np.testing.assert_array_equal(core.plant.applied_torque_Nm, np.zeros(5))
    assert core.estop_latency_s >= 0
    t = core.sim_t_s
    core.command("start")  # refused while e-stopped
    core.tick()
    assert core.sim_t_s == t and not core.running
    np.testing.assert_array_equal(core.plant.applied_torque_Nm, np.zeros(5))
    core.command("reset")
    assert not core.estopped and core.sim_t_s == 0.0
    core.command("start")
    core.tick()
    assert core.running and core.sim_t_s > 0


def test_core_swaps_gains_and_controller_between_ticks(scenario):
    core = LoopCore(scenario)
    core.command("start")
    core.tick()
    new = scenario.gains.replace(alpha=10.0)
    core.command("gains", new)
    core.tick()
    assert core.loop.gains is new and core.snapshot().gains is new
    core.command("controller", "baseline")
    core.tick()
    assert core.snapshot().controller == "baseline"
    assert core.snapshot().weight_norm == 0.0  # the baseline has no network


def test_core_history_is_at_100_hz(scenario):
    core = LoopCore(scenario)
    core.command("start")
    for _ in range(1000):
        core.tick()
    assert len(core.history) == 100 and core.history.count == 100
    t = np.array([row[0] for row in core.history])
    np.testing.assert_allclose(np.diff(t), 0.01)


@pytest.mark.parametrize("runner_class", [ThreadRunner, ProcessRunner])
def test_runner_commands_estop_and_gains(scenario, runner_class):
    runner = runner_class(scenario)
    try:

        def wait_for(predicate, timeout=10.0):
            deadline = time.monotonic() + timeout
            while time.monotonic() < deadline:
                snapshot = runner.snapshot()
                if predicate(snapshot):
                    return snapshot
                time.sleep(0.005)
            raise AssertionError("timed out")

        runner.start()
        wait_for(lambda s: s.sim_t_s > 0.3 and s.tau_cmd_Nm.any())
        refused = scenario.gains.replace(alpha=200.0)  # the check refuses it at 1 kHz
        with pytest.raises(UnstableGains, match="UNSTABLE at 1000 Hz"):
            runner.set_gains(refused)
        accepted = scenario.gains.replace(alpha=12.0)
        runner.set_gains(accepted)
        wait_for(lambda s: s.gains == accepted)
        runner.estop()
        s = wait_for(lambda s: s.estopped)
        np.testing.assert_array_equal(s.tau_cmd_Nm, np.zeros(5))
        assert s.estop_latency_s < 0.5  # the benchmark reports it; here: it was measured
        t = s.sim_t_s
        runner.start()  # latched
        time.sleep(0.1)
        s = runner.snapshot()
        assert s.estopped and s.sim_t_s == pytest.approx(t)
        np.testing.assert_array_equal(s.tau_cmd_Nm, np.zeros(5))
        runner.reset()
        wait_for(lambda s: not s.estopped and s.sim_t_s == 0.0)
        # The process runner refreshes its timing at 2 Hz: wait for a figure over > 100 periods.
        deadline = time.monotonic() + 10.0
        while runner.timing().periods <= 100 and time.monotonic() < deadline:
            time.sleep(0.05)
        timing = runner.timing()
        assert timing.periods > 100 and timing.mean_rate_hz > 0
        assert len(runner.history()["t"]) > 0 or runner.snapshot().sim_t_s == 0.0
    finally:
        runner.close()


def test_core_started_on_python_swaps_to_compiled_mid_run_without_a_step_in_tau(scenario):
    """engine="background": the loop runs on the Python law and Pinocchio plant while a child
    process compiles (here: loads the session's cache) and a thread loads the compiled code;
    it swaps at a period boundary. Run beside a core compiled from the start, period for
    period: the two stay together, and τ at the swap changes by no more than the engines
    differ (1e-10)."""
    swapping = LoopCore(scenario, engine="background")
    compiled = LoopCore(scenario, engine="compiled")
    assert swapping.snapshot().engine == "python" and "compiling" in swapping.engine_status()
    assert compiled.snapshot().engine == "compiled" and compiled.snapshot().engine_swap is None
    for core in (swapping, compiled):
        core.command("start")
    deadline = time.monotonic() + 120.0  # a warm cache: a few seconds
    largest = 0.0
    ticks_after = 0
    while ticks_after < 300:
        assert time.monotonic() < deadline, swapping.engine_status()
        swapping.tick()
        compiled.tick()
        if swapping.engine == "compiled":
            ticks_after += 1
        a, b = swapping.snapshot(), compiled.snapshot()
        assert a.sim_t_s == b.sim_t_s
        largest = max(largest, float(np.max(np.abs(a.tau_cmd_Nm - b.tau_cmd_Nm))))
    swap = swapping.snapshot().engine_swap
    assert swap is not None and swap["sim_t_s"] > 0  # it swapped while running
    assert swap["tau_engine_diff_Nm"] <= 1e-9, swap
    assert swapping.plant.uses_compiled_engine
    assert all(c.engine == "compiled" for c in swapping.controllers.values())
    assert largest <= 1e-6, largest  # Python and compiled, closed loop, side by side
    np.testing.assert_allclose(
        swapping.plant.true_state().q, compiled.plant.true_state().q, atol=1e-9
    )
    swapping.close()
    compiled.close()


def test_core_on_the_python_engine_stays_there(scenario):
    core = LoopCore(scenario, engine="python")
    core.command("start")
    for _ in range(20):
        core.tick()
    snapshot = core.snapshot()
    assert snapshot.engine == "python" and snapshot.engine_status == ""
    assert not core.plant.uses_compiled_engine and snapshot.tau_cmd_Nm.any()
    with pytest.raises(ValueError, match="engine must be one of"):
        LoopCore(scenario, engine="fast")
