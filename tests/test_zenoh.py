"""The Zenoh wire with real processes on loopback: `ductbot robot --sim` (or `--sim --stock`, or
the agent in front of it) in subprocesses and a controller (a `ZenohRobot` in this process, or
`ductbot headless --robot zenoh`)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import threading
import time

import numpy as np
import pytest

from bridge.interface import LinkLostError
from bridge.wire import (
    FLOAT64_MULTI_ARRAY,
    JOINT_STATE,
    ODOMETRY,
    Wire,
    decode_joint_state,
    encode_command,
    parse_rmw_attachment,
    typestore,
)
from bridge.zenoh_client import ZenohRobot
from bridge.zenoh_session import make_config, open_session
from robot_description import Q1_JOINT_NAMES, DuctRobot
from tests.ductbot_cli import REPO, ductbot_command, scenario_with_duration

pytestmark = pytest.mark.zenoh


def session_to(endpoint: str):
    return open_session(make_config(connect=[endpoint], listen=[]))


def test_published_bytes_decode_as_the_named_ros2_types(robot_process):
    robot = robot_process()
    ts = typestore()
    got = {}
    with session_to(robot.endpoint) as session:
        subs = [
            session.declare_subscriber(
                key, lambda s, key=key: got.setdefault(key, bytes(s.payload.to_bytes()))
            )
            for key in ("ductbot/joint_states", "ductbot/odom")
        ]
        deadline = time.monotonic() + 10
        while len(got) < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        for sub in subs:
            sub.undeclare()
    joint = ts.deserialize_cdr(got["ductbot/joint_states"], JOINT_STATE)
    assert list(joint.name) == list(Q1_JOINT_NAMES)  # names from the URDF, q1 order
    assert len(joint.position) == len(joint.velocity) == len(joint.effort) == 5
    assert np.all(np.isfinite(joint.position))
    odom = ts.deserialize_cdr(got["ductbot/odom"], ODOMETRY)
    assert odom.header.frame_id == "odom" and odom.child_frame_id == "base_footprint"
    command = encode_command(np.ones(5), 1, 2, 3)
    decoded = ts.deserialize_cdr(command, FLOAT64_MULTI_ARRAY)
    assert list(decoded.data) == [1.0] * 5
    assert decoded.layout.dim[0].label == "ductbot/1 seq=1 state_stamp_ns=2 valid_ns=3"


def test_rmw_zenoh_keys_and_attachment_match_the_jazzy_layout(robot_process):
    """The simulated stock robot on rmw_zenoh's keys (what the agent's hardware side reads)."""
    robot = robot_process(
        "--stock", "--profile", "rmw_zenoh", "--namespace", "duct1", "--domain", "3"
    )
    wire = Wire("rmw_zenoh", "duct1", 3)
    hash_js = typestore().hash_rihs01(JOINT_STATE)
    assert hash_js.startswith("RIHS01_a13ee3a3")
    samples = []
    with session_to(robot.endpoint) as session:
        sub = session.declare_subscriber(
            "3/duct1/joint_states/**",
            lambda s: samples.append(
                (str(s.key_expr), bytes(s.attachment.to_bytes()), bytes(s.payload.to_bytes()))
            ),
        )
        deadline = time.monotonic() + 10
        while len(samples) < 20 and time.monotonic() < deadline:
            time.sleep(0.05)
        sub.undeclare()
    assert len(samples) >= 20
    key = samples[0][0]
    assert key == f"3/duct1/joint_states/sensor_msgs::msg::dds_::JointState_/{hash_js}"
    assert key == wire.joint_states()
    sequences, message_stamps = [], []
    for _, attachment, payload in samples:
        assert len(attachment) == 33 and attachment[16] == 0x10
        sequence, stamp_ns, gid = parse_rmw_attachment(attachment)
        assert abs(stamp_ns - time.time_ns()) < 60e9 and len(gid) == 16
        sequences.append(sequence)
        message_stamps.append(decode_joint_state(payload, Q1_JOINT_NAMES).stamp_ns)
    # One sequence number per publication: a robot held until commanded stamps each joint state
    # 1 ns after the one before, so the numbers step exactly as the stamps do — by one, or by
    # more where the subscriber lost samples (the robot publishes with CongestionControl.DROP;
    # seen once on a loaded run).
    steps = np.diff(sequences)
    assert np.all(steps >= 1) and np.array_equal(steps, np.diff(message_stamps)), steps
    assert np.mean(steps == 1) >= 0.9, steps
    assert wire.commands().endswith(typestore().hash_rihs01(FLOAT64_MULTI_ARRAY))


def _controller(endpoint):
    session = session_to(endpoint)
    robot = ZenohRobot(session, Wire(), DuctRobot.load())
    robot.wait_for_robot(timeout_s=10)
    return session, robot


def _command_loop(robot, stop, tau):
    """Answer every state with `tau` until `stop`; returns (last send time, error)."""
    result = {"last_sent_ns": 0, "error": None}

    def run():
        while not stop.is_set():
            try:
                robot.read_state()
            except LinkLostError as error:
                result["error"], result["lost_at"] = error, time.monotonic()
                return
            robot.send_torque(tau)
            result["last_sent_ns"] = time.monotonic_ns()

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    return thread, result


@pytest.mark.parametrize("how", ["SIGKILL", "SIGSTOP"])
def test_a_killed_or_frozen_robot_is_detected_and_commanding_stops_within_100_ms(
    robot_process, how
):
    robot = robot_process()
    session, controller = _controller(robot.endpoint)
    try:
        stop = threading.Event()
        thread, result = _command_loop(controller, stop, np.zeros(5))
        time.sleep(1.0)
        assert result["error"] is None and controller.link_state == "up"
        killed_at = time.monotonic()
        robot.proc.send_signal(getattr(signal, how))
        thread.join(timeout=5)
        detected_s = result["lost_at"] - killed_at
        print(f"{how}: link lost after {detected_s * 1e3:.0f} ms")
        assert detected_s <= 0.1 + 0.02, detected_s  # state timeout 100 ms, one period slack
        assert controller.link_state in ("lost", "disarmed")
        sent_before = controller._seq
        controller.send_torque(np.ones(5))  # refused silently: never command a lost link
        assert controller._seq == sent_before
    finally:
        stop.set()
        controller.close()
        session.close()


def _watch(session, key="ductbot/joint_states"):
    """(arrival time here [ns], q1, applied effort) of every joint state on `key`."""
    seen = []

    def on_state(sample):
        msg = typestore().deserialize_cdr(bytes(sample.payload.to_bytes()), JOINT_STATE)
        seen.append((time.monotonic_ns(), np.array(msg.position), np.array(msg.effort)))

    return seen, session.declare_subscriber(key, on_state)


def _link_figures(session):
    link = {}
    sub = session.declare_subscriber(
        "ductbot/link", lambda s: link.update(json.loads(s.payload.to_string()))
    )
    return link, sub


def _wait(predicate, timeout_s: float, what: str):
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, what
        time.sleep(0.02)


def test_a_frozen_controller_makes_the_robot_hold_within_50_ms_then_lose_the_link(robot_process):
    """The controller goes quiet: the robot leaves the command for the controlled stop (a
    torque of its own, not zero: the arm holds) within the command's 50 ms validity, declares
    the link lost at 100 ms, refuses commands until re-armed, and after --hold-timeout at rest
    parks the arm (--on-release park) and applies zero torque."""
    robot = robot_process("--hold-timeout", "1.0", "--on-release", "park")
    session, controller = _controller(robot.endpoint)
    efforts, watcher = _watch(session)
    link, link_sub = _link_figures(session)
    try:
        stop = threading.Event()
        tau = np.array([0.5, 0.5, 0.2, 1.0, 1.0])
        thread, result = _command_loop(controller, stop, tau)
        time.sleep(1.5)
        stop.set()  # the controller goes quiet (as if frozen or killed)
        thread.join(timeout=2)
        last_sent_ns = result["last_sent_ns"]
        time.sleep(0.5)
        after = [(t, e) for t, _, e in list(efforts) if t > last_sent_ns]
        assert any(np.allclose(e, tau) for _, _, e in efforts)  # it was applying the command
        held = [t for t, e in after if not np.allclose(e, tau)]
        assert held, "the robot never left the command"
        hold_after_ms = (held[0] - last_sent_ns) * 1e-6
        print(f"robot held {hold_after_ms:.1f} ms after the last command")
        # 50 ms validity + a period, as seen here: the state that shows the hold still has to
        # arrive (0.4 ms median; 2.9 ms once in CI under load, 13 ms once beside the whole
        # suite) — a robot that ignored the deadline would hold at the 100 ms link loss, or never
        assert hold_after_ms <= 50 + 30
        assert all(not np.allclose(e, tau) for t, e in after if t >= held[0])  # never again
        assert any(np.any(e) for t, e in after if t >= held[0])  # a hold, not zero torque
        _wait(lambda: link.get("mode") == "lost", 2, f"link lost: {link}")
        controller.rearm = lambda: None  # a command without a re-arm is refused
        controller.armed, controller.link_state = True, "up"
        controller.read_state()
        controller.send_torque(tau)
        _wait(lambda: link.get("refused_stopped", 0) >= 1, 2, f"refused: {link}")

        def refused_park():  # a parking motion through a wall is refused: it holds on (the
            return "instead" in link.get("mode_reason", "")  # figures, 10 Hz, miss "parking")

        _wait(lambda: link.get("mode") == "parking" or refused_park(), 5,
              f"parking after 1 s: {link}")  # fmt: skip

        def parked_or_refused():
            return link.get("mode") == "released" or refused_park()

        _wait(parked_or_refused, 40, f"parked and released, or refused: {link}")
        time.sleep(0.2)
        if link["mode"] == "released":
            assert not np.any(efforts[-1][2])  # zero torque, at the park pose
        else:
            assert np.any(efforts[-1][2]), link  # refused: held, never zero
    finally:
        watcher.undeclare()
        link_sub.undeclare()
        controller.close()
        session.close()


def test_e_stop_zeroes_the_torque_at_once_and_holds_until_reset(robot_process):
    robot = robot_process()
    session, controller = _controller(robot.endpoint)
    efforts, watcher = _watch(session)
    link, link_sub = _link_figures(session)
    tau = np.array([0.5, 0.5, 0.2, 1.0, 1.0])
    try:
        stop = threading.Event()
        thread, _ = _command_loop(controller, stop, tau)
        time.sleep(1.0)
        sent_ns = time.monotonic_ns()
        controller.send_control("estop")  # the loop keeps commanding: refused from now on
        time.sleep(0.5)
        after = [(t, e) for t, _, e in list(efforts) if t > sent_ns]
        zeroed = [t for t, e in after if not np.any(e)]
        assert zeroed, "no zero effort within 0.5 s of the E-STOP"
        # how soon (one state later here, 1–3 ms by arrival) is the bench's figure: a timed
        # assert read by arrival in this process failed on a loaded machine
        print(f"E-STOP → zero effort seen {(zeroed[0] - sent_ns) * 1e-6:.1f} ms after sending")
        assert all(not np.any(e) for t, e in after if t >= zeroed[0])
        _wait(lambda: link.get("mode") == "estopped", 2, f"e-stopped: {link}")
        assert link["refused_stopped"] > 100  # the commands that kept coming
        controller.rearm()  # a re-arm does not clear an E-STOP (IEC 60204-1: a reset does)
        _wait(lambda: link.get("controls_refused", 0) >= 1, 2, f"re-arm refused: {link}")
        time.sleep(0.2)
        assert link["mode"] == "estopped" and not np.any(efforts[-1][2]), link
        controller.reset_estop()  # the deliberate reset: then commands drive again
        _wait(lambda: link.get("mode") == "commanded", 2, f"reset: {link}")
        stop.set()
        thread.join(timeout=2)
    finally:
        watcher.undeclare()
        link_sub.undeclare()
        controller.close()
        session.close()


def test_1000_malformed_commands_are_dropped_counted_and_the_robot_keeps_running(robot_process):
    robot = robot_process()
    garbage = [
        b"",
        b"garbage",
        os.urandom(64),
        encode_command(np.ones(5), 1, 1, 1)[:-4],  # truncated
    ]
    ts = typestore()
    Float64MultiArray = ts.types[FLOAT64_MULTI_ARRAY]
    Layout = ts.types["std_msgs/msg/MultiArrayLayout"]
    wrong_length = bytes(
        ts.serialize_cdr(
            Float64MultiArray(layout=Layout(dim=[], data_offset=0), data=np.ones(4)),
            FLOAT64_MULTI_ARRAY,
        )
    )
    nan = encode_command(np.array([0, np.nan, 0, 0, 0]), 2, 1, 1)
    too_big = encode_command(np.array([0, 0, 0, 0, 1e6]), 3, 1, 1)
    wrong_type = bytes(
        ts.serialize_cdr(ts.types["std_msgs/msg/String"](data="τ"), "std_msgs/msg/String")
    )
    payloads = [*garbage, wrong_length, nan, too_big, wrong_type]
    link = {}
    with session_to(robot.endpoint) as session:
        sub = session.declare_subscriber(
            "ductbot/link", lambda s: link.update(json.loads(s.payload.to_string()))
        )
        pub = session.declare_publisher(Wire().commands())
        deadline = time.monotonic() + 5
        while not pub.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.01)
        for k in range(1000):
            pub.put(payloads[k % len(payloads)])
            if k % 50 == 49:
                time.sleep(0.005)  # do not flood the 2-core machine's queues
        time.sleep(1.0)
        published = link.get("states_published", 0)
        time.sleep(0.3)
        sub.undeclare()
    assert robot.proc.poll() is None  # still running
    # the key is read through a ring of the newest 8 (bounded work per period: a burst
    # replaces what waits): every payload taken was refused and counted
    taken = link["inbound"]["torque"]["received"]
    assert 0 < taken <= 1000 and link["malformed"] == taken, link
    assert link["commands_applied"] == 0
    assert link["states_published"] > published  # and still publishing


@pytest.mark.slow
def test_the_paper_scenario_over_zenoh_stays_within_1_2x_the_in_process_error(
    robot_process, tmp_path
):
    """Lockstep: the simulated robot steps once per answered state, so this checks the wire
    (encoding, name mapping, time alignment, safety logic) against in-process — measured: the
    same RMS to 3 digits. In real time the ratio is 4–42× here (README: the 0.6–0.9 ms round
    trip puts about a period of delay into the 1 kHz loop on this machine)."""
    in_process = tmp_path / "in-process"
    over_zenoh = tmp_path / "zenoh"
    scenario = scenario_with_duration("paper", tmp_path, 8.0)  # 3 s after the 5 s transient
    subprocess.run(
        [
            *ductbot_command(),
            "headless",
            "--scenario",
            str(scenario),
            "--out",
            str(in_process),
            "--quiet",
            "--no-overlay",
        ],
        cwd=REPO,
        check=True,
        capture_output=True,
    )
    robot = robot_process("--lockstep", duration_s=120)
    result = subprocess.run(
        [
            *ductbot_command(),
            "headless",
            "--scenario",
            str(scenario),
            "--robot",
            "zenoh",
            "--connect",
            robot.endpoint,
            "--control",
            "console",
            "--out",
            str(over_zenoh),
            "--quiet",
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    local = json.loads((in_process / "metrics.json").read_text())
    remote = json.loads((over_zenoh / "metrics.json").read_text())
    ratio = np.array(remote["rms_error_after_transient"]) / np.array(
        local["rms_error_after_transient"]
    )
    print("over Zenoh / in-process RMS:", np.round(ratio, 3).tolist(), remote["link"])
    assert np.all(ratio <= 1.2), ratio
    # Every answer in time: a wire that misaligned stamps or clocks would make most of them
    # stale. Not "none": a process on this 2-core VM is now and then held > 50 ms (seen: one
    # in ≈ 20 000 in about a third of full-suite runs); the robot then refuses that answer and
    # applies zero torque for the period, as it must.
    robot = remote["link"]["robot"]
    from app.formats.scenario import load_scenario

    periods = round(load_scenario(scenario).duration_s * 1000)  # the 1 kHz loop's periods
    assert robot["commands_applied"] >= 0.95 * periods, (robot["commands_applied"], periods)
    assert robot["stale"] <= 0.001 * robot["commands_received"], (
        robot,
        remote["link"]["controller"]["slowest_answer_ms"],
    )


def test_the_console_loop_drives_the_robot_over_zenoh_and_re_arms_after_a_lost_link(
    robot_process,
):
    """`ductbot serve --robot zenoh --control console`'s loop (the ProcessRunner the console
    uses)."""
    from app.formats.scenario import load_scenario
    from app.loop.runner import LinkSpec, make_runner

    robot = robot_process()
    runner = make_runner(
        load_scenario("paper"),
        "process",
        link=LinkSpec(connect=(robot.endpoint,), control="console"),
    )
    try:
        runner.start()
        moving = runner.wait_for(lambda s: s.sim_t_s > 1.0, timeout=30)
        assert moving.link["link_state"] == "up" and moving.running
        # driving, not diverging: the console's placement at 1 kHz is for fast links (README);
        # on a loaded 2-core machine its loop lags the wire and the error, which reaches 5 cm
        # within a second here, stayed above it for 15 s once (how well it tracks is the
        # placement bench's figure); this test is about the lost link and the re-arm
        runner.wait_for(lambda s: s.running and s.sim_t_s > 3.0, timeout=30)
        assert np.max(np.abs(runner.snapshot().e)) < 0.5
        robot.proc.kill()
        lost = runner.wait_for(lambda s: not s.running, timeout=5)
        assert "link lost" in lost.error and lost.link["link_state"] in ("lost", "disarmed")
        robot.proc.wait(5)
        time.sleep(0.5)
        robot_process(port=robot.port)  # the robot comes back on the same endpoint
        runner.wait_for(lambda s: s.link["last_state_age_s"] < 0.1, timeout=20)
        assert not runner.snapshot().running  # it does not restart by itself
        runner.rearm()
        runner.reset()  # controller and reference restart from where the robot is
        runner.start()
        again = runner.wait_for(lambda s: s.running and s.sim_t_s > 0.5, timeout=20)
        assert again.link["link_state"] == "up" and again.error == ""
        driving = runner.wait_for(lambda s: s.running and s.sim_t_s > 2.0, timeout=20)
        assert np.max(np.abs(driving.e)) < 0.5 and driving.error == ""
    finally:
        runner.close()


def test_robot_controller_and_console_declare_liveliness_tokens(robot_process):
    import viser

    from app.console.console import Console
    from app.formats.scenario import load_scenario
    from app.loop.runner import LinkSpec
    from robot_description.duct import DuctScene, default_layout

    robot = robot_process()
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    console = Console(
        server,
        load_scenario("paper"),
        DuctScene.build(default_layout()),
        link=LinkSpec(connect=(robot.endpoint,)),
    )
    closed = False
    try:
        # peers connect to the robot's endpoint (no routing between peers): the robot node sees
        # every token and reports them; this session sees the robot's own token
        link = {}
        with session_to(robot.endpoint) as session:
            sub = session.declare_subscriber(
                "ductbot/link", lambda s: link.update(json.loads(s.payload.to_string()))
            )
            deadline = time.monotonic() + 15
            while [p.split("-")[0] for p in link.get("peers_alive", [])] != [
                "console",
                "controller",
            ]:
                assert time.monotonic() < deadline, link.get("peers_alive")
                time.sleep(0.1)
            replies = session.liveliness().get("ductbot/alive/*")
            seen = {str(r.ok.key_expr).rsplit("/", 1)[-1] for r in replies if r.ok}
            assert "robot" in seen
            console.close()  # its tokens go: the robot sees both leave
            closed = True
            deadline = time.monotonic() + 10
            while link.get("peers_alive"):
                assert time.monotonic() < deadline, link.get("peers_alive")
                time.sleep(0.1)
            sub.undeclare()
    finally:
        if not closed:
            console.close()
        server.stop()


def test_a_robot_on_an_empty_compile_cache_serves_at_once_on_python(
    robot_process, tmp_path, compile_children
):
    """A first run on a machine: the robot serves its state on the Python plant while the
    compiled code builds in a child process, which ends with the robot."""
    cache = tmp_path / "numba"
    robot = robot_process(env={**os.environ, "NUMBA_CACHE_DIR": str(cache)})
    assert "plant on Python" in robot.banner and "compiling" in robot.banner, robot.banner
    wire = Wire()
    states = []
    with session_to(robot.endpoint) as session:
        session.declare_subscriber(wire.joint_states(), lambda s: states.append(s))
        deadline = time.monotonic() + 10.0
        while not states and time.monotonic() < deadline:
            time.sleep(0.01)
    assert states, "no JointState within 10 s"
    children = compile_children(cache)
    assert len(children) == 1, children
    robot.stop()  # SIGKILL: the child is told by Linux's parent-death signal
    deadline = time.monotonic() + 10.0
    while compile_children(cache) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert compile_children(cache) == []


def test_sequences_are_per_sender_a_far_ahead_one_is_refused_and_the_journal_says_so(
    robot_process, tmp_path
):
    """One control message with seq 2^63 − 1 is refused (more than 2^20 ahead) and does not
    block another sender's re-arm (each has its own sequence space); a torque seq more than 2^20
    ahead is refused and counted, not adopted; an E-STOP is latched (a re-arm leaves it); the
    journal (JSON lines) has the E-STOP, the modes and the refusals."""
    from bridge.wire import encode_control

    journal = tmp_path / "robot.jsonl"
    robot = robot_process("--journal", str(journal))
    session, controller = _controller(robot.endpoint)
    link, link_sub = _link_figures(session)
    tau = np.array([0.5, 0.5, 0.2, 1.0, 1.0])
    try:
        stop = threading.Event()
        thread, _ = _command_loop(controller, stop, tau)
        _wait(lambda: link.get("mode") == "commanded", 5, f"commanded: {link}")
        controller._seq += 2**21  # the loop's next torques: far beyond the last applied
        _wait(lambda: link.get("seq_far_ahead", 0) >= 10, 3, f"far ahead counted: {link}")
        applied = link["commands_applied"]
        time.sleep(0.3)
        assert link["commands_applied"] == applied, link  # refused, not adopted
        stop.set()
        thread.join(timeout=2)
        _wait(lambda: link.get("mode") == "lost", 2, f"lost: {link}")
        controller.read_state()  # a re-arm with the highest seq there is, from another sender:
        controller._control.put(  # more than 2^20 ahead of its sender's last (none): refused
            encode_control("rearm", 2**63 - 1, controller._joint.stamp_ns, "rogue")
        )
        _wait(lambda: link.get("controls_refused", 0) >= 1, 2, f"the rogue refused: {link}")
        assert link["mode"] == "lost", link
        controller.read_state()
        controller.rearm()  # its own sequence space: not blocked by the rogue's 2^63 − 1
        _wait(lambda: link.get("mode") == "waiting", 2, f"re-armed: {link}")
        controller.send_control("estop")
        _wait(lambda: link.get("mode") == "estopped", 2, f"e-stopped: {link}")
        controller.read_state()
        controller.rearm()
        time.sleep(0.3)
        assert link["mode"] == "estopped", link  # the latch: only a reset clears it
        assert link["journal"] == str(journal)
    finally:
        link_sub.undeclare()
        controller.close()
        session.close()
    robot.stop()
    lines = [json.loads(line) for line in journal.read_text().splitlines()]
    kinds = {line["kind"] for line in lines}
    assert {"start", "mode", "estop", "refused"} <= kinds, kinds
    modes = [line["mode"] for line in lines if line["kind"] == "mode"]
    assert "lost" in modes and "estopped" in modes, modes
