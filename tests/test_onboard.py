"""The loop on the robot side (`app.robot.onboard`): `ductbot robot --sim` in a subprocess runs the
console's loop; the console's runner (here, in this process) only sends what an operator
changes and reads the status."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from app.formats.scenario import load_scenario
from app.headless.outputs import metrics
from app.headless.simulate import simulate
from app.loop.onboard_protocol import CommandError, decode_command
from app.loop.runner import LinkSpec, make_runner
from app.robot.onboard import OnboardLoop  # noqa: F401
from tests.test_zenoh import session_to

pytestmark = pytest.mark.zenoh


def message(op="start", args=None, *, sender="x", seq=10**6, status_seq=0) -> bytes:
    return json.dumps(
        {"sender": sender, "seq": seq, "status_seq": status_seq, "op": op, "args": args}
    ).encode()


def onboard_runner(robot, **kw):
    return make_runner(
        load_scenario("paper"), "process", link=LinkSpec(connect=(robot.endpoint,)), **kw
    )


@pytest.mark.slow
def test_onboard_the_paper_scenario_tracks_as_in_process(robot_process):
    """20 s of the paper scenario with the loop on the robot side, in real time: the worst
    joint's RMS error after the transient within 1.5× the in-process run's (the console's link
    is out of the loop)."""
    scenario = load_scenario("paper")
    local = np.array(metrics(simulate(scenario))["rms_error_after_transient"])
    robot = robot_process(duration_s=120)
    runner = onboard_runner(robot, history_s=30.0)
    try:
        runner.start()
        runner.wait_for(lambda s: s.sim_t_s >= 20.0, timeout=60)
        history = runner.history()
    finally:
        runner.close()
    after = history["t"] >= scenario.transient_s
    remote = np.sqrt(np.mean(history["e"][after] ** 2, axis=0))
    ratio = remote / local
    print("onboard / in-process RMS per joint:", np.round(ratio, 3).tolist())
    assert np.all(ratio <= 1.5), ratio


def test_onboard_stop_holds_start_resumes_and_a_lost_console_stops_the_robot(robot_process):
    """Stop: the loop on the robot decelerates the reference to rest and holds it (the law
    keeps commanding); Start resumes. A console gone quiet: the same stop, console commands
    refused until a re-arm, and after --hold-timeout the guard takes the robot over."""
    robot = robot_process("--hold-timeout", "1.0")
    runner = onboard_runner(robot)
    try:
        assert runner.snapshot().link["link_state"] == "onboard"
        runner.start()
        moving = runner.wait_for(lambda s: s.sim_t_s > 2.0, timeout=30)
        assert moving.link["robot"]["mode"] == "commanded" and np.abs(moving.e).max() < 0.05
        runner.stop()
        stopped = runner.wait_for(lambda s: s.stopped, timeout=5)
        time.sleep(1.0)
        held = runner.snapshot()
        assert held.link["robot"]["mode"] == "commanded"  # the law holds it, not the guard
        assert np.abs(held.state.dq1).max() < 0.05 and np.abs(held.e).max() < 0.01  # d(t) jiggles
        runner.start()  # resumes the reference from where it stopped, blended in
        resumed = runner.wait_for(
            lambda s: not s.stopped and s.sim_t_s > stopped.sim_t_s + 2.5, timeout=10
        )
        assert np.abs(resumed.e).max() < 0.05
        # the console goes quiet (its heartbeat stops, as when its process is frozen)
        runner._closed.set()
        runner._heartbeat.join(1.0)
        lost = runner.wait_for(lambda s: s.stopped, timeout=5)
        assert "console lost" in lost.error, lost.error
        time.sleep(2.0)  # past the hold time-out
        assert runner.snapshot().link["robot"]["mode"] in ("lost", "released")
    finally:
        runner.close()


def test_reset_then_start_later_needs_no_re_arm(robot_process):
    """An idle onboard loop (Reset, then nothing) is no lost link: the guard holds the robot
    waiting, and a Start a second later drives — before, the guard's "no valid command for
    100 ms" made it a loss that refused the Start until a Re-arm."""
    robot = robot_process()
    runner = onboard_runner(robot)
    try:
        runner.start()
        runner.wait_for(lambda s: s.sim_t_s > 1.0, timeout=30)
        runner.reset()
        time.sleep(1.0)
        idle = runner.snapshot()
        assert not idle.running and idle.link["robot"]["mode"] == "waiting", idle.link["robot"]
        runner.start()
        again = runner.wait_for(  # the robot side's figures come a status or two behind
            lambda s: s.running and s.sim_t_s > 1.0 and s.link["robot"]["mode"] == "commanded",
            timeout=20,
        )
        assert again.error == "", again.error
    finally:
        runner.close()


def test_malformed_stale_and_foreign_loop_commands_are_refused_and_counted(
    robot_process,
):
    robot = robot_process()
    runner = onboard_runner(robot)
    key = "ductbot/loop/command"
    bad = [
        b"",
        b"\xff\xfe",
        b"[]",
        json.dumps({"sender": "x", "seq": 1}).encode(),
        message(seq=-1),
        message("fly"),
        message("jog", [1, 2]),
        message("jog", [1, 2, 3, 4, float("nan")]),
        message("gains", {"alpha": 1}),
        message(status_seq=10**9),  # answers a status never sent: stale
        message(sender="intruder"),  # another sender while the console drives
    ]
    try:
        with session_to(robot.endpoint) as session:
            pub = session.declare_publisher(key)
            time.sleep(0.3)
            for payload in bad:
                pub.put(payload)
            time.sleep(0.5)
        onboard = runner.wait_for(lambda s: True).link  # the loop still answers
        deadline = time.monotonic() + 5
        while runner.onboard.get("refused", 0) < len(bad) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert runner.onboard["refused"] == len(bad), runner.onboard
        assert onboard["robot"]["mode"] == "waiting"
        assert not runner.snapshot().running  # nothing was started
        runner.start()  # the real console's commands still go through
        runner.wait_for(lambda s: s.running and s.sim_t_s > 0.5, timeout=10)
    finally:
        runner.close()


@pytest.mark.parametrize(
    ("payload", "field"),
    [
        (b"{ ", "not JSON"),
        (b'{"sender": "a", "seq": 1, "status_seq": 0, "op": "start", "args": 3}', "takes none"),
        (b'{"sender": "a", "seq": 1.5, "status_seq": 0, "op": "start", "args": null}', "integer"),
        (b'{"sender": "a", "seq": 1, "status_seq": 0, "op": "controller", "args": 0}', "one of"),
        (b'{"sender": "a", "seq": 1, "status_seq": 0, "op": "path", "args": {}}', "the keys"),
        (b'{"sender": "a b", "seq": 1, "status_seq": 0, "op": "start", "args": null}', "sender"),
    ],
)
def test_loop_commands_name_what_is_wrong(payload, field):
    with pytest.raises(CommandError, match=field):
        decode_command(payload)


@pytest.mark.slow
def test_onboard_the_console_links_delay_costs_nothing(robot_process):
    """The console's link through a delay proxy (`app.bench.netem`): with the loop on the
    robot side, 50 ± 20 ms one way costs no tracking — the worst joint's RMS error within 1.1×
    the run on loopback (the issue's goal). Each run on a fresh robot (the same start)."""
    from app.bench.netem import DelayProxy

    rms = {}
    for delay_s, jitter_s in ((0.0, 0.0), (0.050, 0.020)):
        robot = robot_process(duration_s=60)
        proxy = DelayProxy(f"127.0.0.1:{robot.port}", delay_s=delay_s, jitter_s=jitter_s)
        runner = make_runner(
            load_scenario("paper"), "process", link=LinkSpec(connect=(proxy.endpoint,)),
            history_s=20.0,
        )  # fmt: skip
        try:
            runner.start()
            runner.wait_for(lambda s: s.sim_t_s >= 12.0, timeout=60)
            history = runner.history()
            assert not runner.onboard.get("console_lost"), runner.onboard
        finally:
            runner.close()
            proxy.close()
            robot.stop()
        after = history["t"] >= 5.0
        rms[delay_s] = np.sqrt(np.mean(history["e"][after] ** 2, axis=0))
    ratio = rms[0.050] / rms[0.0]
    print("onboard, 50 ± 20 ms one way / loopback RMS per joint:", np.round(ratio, 3).tolist())
    assert np.all(ratio <= 1.1), ratio


def test_the_loop_moves_between_the_robot_and_the_console_and_back(robot_process):
    """The Link folder's switch (`PlacementSwitch`): refused while the robot moves; stopped,
    the loop moves to the console (the robot side releases it; the guard takes torques from
    the console's loop again, re-armed), tracks, and moves back on board — the gains with it."""
    import dataclasses

    from app.loop.runner import PlacementSwitch

    robot = robot_process(duration_s=120)
    scenario = load_scenario("paper")
    runner = PlacementSwitch(scenario, LinkSpec(connect=(robot.endpoint,)), history_s=20.0)
    try:
        runner.start()
        runner.wait_for(lambda s: s.running and s.sim_t_s > 1.0, timeout=30)
        with pytest.raises(ValueError, match="Stop or Pause first"):
            runner.switch("console")
        assert runner.control == "onboard"
        runner.stop()
        runner.wait_for(lambda s: s.stopped, timeout=10)
        gains = dataclasses.replace(scenario.gains, delta=2 * scenario.gains.delta)
        runner.set_gains(gains)
        time.sleep(0.3)
        runner.switch("console")
        assert runner.control == "console" and type(runner._runner).__name__ == "ProcessRunner"
        runner.wait_for(lambda s: s.gains.delta == gains.delta, timeout=5)
        runner.start()

        def applied(s):  # torques from the console's loop that the robot side's guard applied
            return ((s.link or {}).get("robot") or {}).get("commands_applied", 0)

        try:  # the loop here commands the robot (tracking across the wire is not the point:
            # under load a 1 kHz loop over Zenoh loses its link, README says so)
            runner.wait_for(lambda s: applied(s) > 200, timeout=30)
        except TimeoutError:
            snapshot = runner.snapshot()
            pytest.fail(f"console placement did not command: {snapshot.error} {snapshot.link}")
        runner.pause()
        runner.wait_for(lambda s: not s.running, timeout=10)
        time.sleep(0.3)  # the pause reaches the loop process
        runner.switch("onboard")
        assert runner.control == "onboard"
        runner.start()
        try:
            back = runner.wait_for(
                lambda s: s.running and s.sim_t_s > 1.0 and s.gains.delta == gains.delta,
                timeout=30,
            )
        except TimeoutError:
            s = runner.snapshot()
            pytest.fail(f"back on board: running {s.running} t {s.sim_t_s} delta "
                        f"{s.gains.delta} error {s.error!r} {runner.onboard}")  # fmt: skip
        assert not back.error, back.error
        assert runner.onboard["driver"], runner.onboard
    finally:
        runner.close()


def test_a_second_console_is_told_another_drives(robot_process):
    """Two consoles on one robot, loop on board: the first drives; the second's commands are
    refused on the robot side, and its status says so (it does not silently do nothing)."""
    robot = robot_process(duration_s=60)
    first = onboard_runner(robot)
    second = None
    try:
        first.start()
        first.wait_for(lambda s: s.running, timeout=30)
        second = onboard_runner(robot)
        second.pause()
        refused = second.wait_for(lambda s: "another console drives" in s.error, timeout=10)
        assert "refused" in refused.error
        time.sleep(0.3)
        assert first.snapshot().running and not first.snapshot().error  # the pause did nothing
    finally:
        first.close()
        if second is not None:
            second.close()
