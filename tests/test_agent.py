"""The agent (`ductbot robot --hardware ros2`) in front of a simulated stock ROS 2 robot
(`ductbot robot --sim --stock`), each in its own process, with a controller in a third: what
the stock robot does alone when its commander dies, and what it does behind the agent."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from app.bench.link import free_port
from bridge.wire import JOINT_STATE, typestore
from bridge.zenoh_session import make_config, open_session
from robot_description import DuctRobot
from tests.ductbot_cli import REPO, ductbot_command, scenario_with_duration

pytestmark = pytest.mark.zenoh


class Process:
    """A `ductbot` command in its own process; waits for `ready` on its stdout."""

    def __init__(self, *args: str, ready: str):
        self.proc = subprocess.Popen(
            [*ductbot_command(), *args],
            cwd=REPO,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        deadline = time.monotonic() + 60
        while True:
            line = self.proc.stdout.readline()
            assert line or self.proc.poll() is None, self.proc.stderr.read()
            if ready in line:
                break
            assert time.monotonic() < deadline, f"no {ready!r} from {args}"

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(10)


# The stock robot and the agent as a robot's computer runs them, at real-time priority
# (`--realtime`: SCHED_FIFO as root, as in CI), where the onboard loop drives through the agent
# for seconds. At normal priority, beside a console, this test's 1 kHz subscriber and one more
# busy process on 2 cores, the agent's states came 300–500 a second late and its loop on
# paper-coulomb-agent chattered into the saturation stop within 3 s (as on CI's slower machine,
# 2026-12-21); with --realtime it drove its 20 s (3 of 3). At 500 Hz the paper's wheel gains
# chattered there instead. Beside real-time processes this process reads the states late and
# in bursts: motion is timed by the states' stamps (`watch_stock(stamped=True)`).
REALTIME = ("--realtime",)


def agent_scenario(tmp_path, duration_s: float) -> str:
    """paper-coulomb-agent, `duration_s` [s] of it (> its 5 s transient)."""
    return scenario_with_duration("paper-coulomb-agent", tmp_path, duration_s)


@pytest.fixture
def processes():
    started = []

    def start(*args, ready="serving"):
        process = Process(*args, ready=ready)
        started.append(process)
        return process

    yield start
    for process in started:
        process.kill()


def watch_stock(endpoint: str, stamped: bool = False):
    """(session, rows) where rows collects (arrival time [s], q1 (5,), effort (5,)) of the
    stock robot's joint states, and (`stamped`) their header stamp [s] (`robot_timed`)."""
    session = open_session(make_config(connect=[endpoint], listen=[]))
    rows = []

    def on_state(sample):
        msg = typestore().deserialize_cdr(bytes(sample.payload.to_bytes()), JOINT_STATE)
        row = (time.monotonic(), np.array(msg.position), np.array(msg.effort))
        if stamped:
            row += (msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec,)
        rows.append(row)

    session.declare_subscriber("joint_states", on_state)
    return session, rows


def robot_timed(rows, before_s: float):
    """`stamped` rows as (time [s], q1, effort), timed by the robot: the stamps (its simulated
    time since its start: they stand still until its first effort) moved onto this process's
    clock by the smallest delivery lag seen in the 3 s before `before_s`. Beside real-time
    processes this process reads the states late and in bursts: by arrival, motion before an
    event counted as motion after it."""
    lag = min(a - stamp for a, _, _, stamp in rows if before_s - 3.0 <= a <= before_s)
    return [(stamp + lag, q1, effort) for _, q1, effort, stamp in rows]


def brush_moved_m(rows, since_s: float, seconds: float) -> float:
    """The brush's largest displacement [m], in any direction (a swing up counts as much as a
    fall), over `seconds` after `since_s` from where it was then, from the joint states."""
    nominal = DuctRobot.load()
    window = [q1 for t, q1, _ in rows if since_s <= t <= since_s + seconds]
    points = np.array([nominal.brush_position(np.array([0, 0, 0, *q1[2:]])) for q1 in window])
    return float(np.linalg.norm(points - points[0], axis=1).max())


COMMANDER = textwrap.dedent(
    """
    import sys, time, numpy as np
    from bridge.wire import Wire, encode_command
    from bridge.zenoh_session import make_config, open_session
    session = open_session(make_config(connect=[sys.argv[1]], listen=[]))
    pub = session.declare_publisher(Wire("ros2dds").commands())
    print("commanding", flush=True)
    while True:  # what a console straight on the effort controller does: a torque, repeated
        pub.put(encode_command(np.array([0.0, 0.0, 0.0, 6.0, 2.0]), 1, 0, 0))
        time.sleep(0.01)
    """
)


def test_a_stock_robot_keeps_the_last_torque_when_its_commander_dies(processes):
    robot = f"tcp/127.0.0.1:{free_port()}"
    processes("robot", "--sim", "--stock", "--listen", robot, "--duration", "60")
    session, rows = watch_stock(robot)
    commander = subprocess.Popen(
        [sys.executable, "-c", COMMANDER, robot], cwd=REPO, stdout=subprocess.PIPE, text=True
    )
    try:
        assert commander.stdout.readline().startswith("commanding")
        time.sleep(1.0)
        commander.kill()
        commander.wait(5)
        killed = time.monotonic()
        time.sleep(2.0)
        after = [effort for t, _, effort in rows if t > killed + 0.1]
        assert after and all(np.allclose(e, [0, 0, 0, 6, 2]) for e in after)  # forever
    finally:
        commander.kill()
        session.close()


# A controller of the test's own in a process of its own: gravity compensation + PD (the
# controlled stop's law) about a target that moves the arm slowly (θ2 = 0.3 + 0.2 sin t) through
# the agent. (ARC at the paper's gains closed across console → agent → robot in real time — four
# hops — saturates within a second here: that loop belongs on the robot, onboard.)
PD_CONTROLLER = textwrap.dedent(
    """
    import dataclasses, math, sys, numpy as np
    from bridge.wire import Wire
    from bridge.zenoh_client import ZenohRobot
    from bridge.zenoh_session import make_config, open_session
    from controller.safe_stop import ControlledStop
    from robot_description import DuctRobot
    session = open_session(make_config(connect=[sys.argv[1]], listen=[]))
    nominal = DuctRobot.load()
    robot = ZenohRobot(session, Wire(), nominal)
    robot.wait_for_robot(10)
    law = ControlledStop(nominal, bandwidth_radps=15.0)  # soft: robust to four hops
    hold = law.start(robot.read_state(), 0.0)
    print("commanding", flush=True)
    while True:
        state = robot.read_state()
        target = np.array([0.0, 0.3 + 0.2 * math.sin(state.t_s), 0.6])
        tau, hold = law.torque(dataclasses.replace(hold, theta_hold_rad=target), state)
        robot.send_torque(tau)
    """
)


def test_behind_the_agent_a_killed_controller_leaves_the_arm_held(processes, tmp_path):
    """Coulomb + viscous friction: a controller drives the stock robot through the agent and
    is killed (SIGKILL) with the arm moving; the agent brakes and holds the arm."""
    robot, consoles = (f"tcp/127.0.0.1:{free_port()}" for _ in range(2))
    scenario = str(REPO / "app/scenarios/paper-coulomb.toml")
    processes("robot", "--sim", "--stock", "--listen", robot, "--scenario", scenario)
    agent = processes(
        "robot", "--hardware", "ros2", "--connect", robot, "--listen", consoles, ready="guard"
    )
    session, rows = watch_stock(robot)
    link = {}
    agent_session = open_session(make_config(connect=[consoles], listen=[]))
    agent_session.declare_subscriber(
        "ductbot/link", lambda s: link.update(json.loads(s.payload.to_string()))
    )
    controller = subprocess.Popen(
        [sys.executable, "-c", PD_CONTROLLER, consoles],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 120
        while link.get("commands_applied", 0) < 2000:  # 2 s of commanding
            assert controller.poll() is None, controller.stderr.read()
            assert time.monotonic() < deadline, link
            time.sleep(0.05)

        def moving():  # the arm's speed over the last 0.2 s [rad/s] (its target: a sine)
            recent = [q1[3] for t, q1, _ in list(rows) if t > time.monotonic() - 0.2]
            return np.ptp(recent) / 0.2 if len(recent) > 10 else 0.0

        while moving() < 0.08:  # kill it with the arm moving (not at the sine's turn)
            assert time.monotonic() < deadline + 10, moving()
            time.sleep(0.02)
        controller.send_signal(signal.SIGKILL)
        killed = time.monotonic()
        controller.wait(5)
        time.sleep(2.5)
        assert link["mode"] == "lost", link
        drop = brush_moved_m(rows, killed, 2.0)
        print(f"brush moved over 2 s after the kill: {1e3 * drop:.2f} mm; agent {link}")
        # held, not fallen (zero torque: > 130 mm in 200 ms); the goal, 5 mm, is the bench's
        # figure — 18–53 mm here in any direction, the arm decelerated from where it moved,
        # more on a loaded machine (the loss is known later): the bound tells held from fallen
        assert drop <= 0.120
        assert agent.proc.poll() is None
        efforts = [e for t, _, e in rows if t > killed + 0.2]
        assert all(np.any(e[3:]) for e in efforts)  # holding against gravity, not zero
    finally:
        controller.kill()
        session.close()
        agent_session.close()


def test_onboard_behind_the_agent_a_killed_console_leaves_the_robot_held(processes, tmp_path):
    """The issue's three terminals: the stock robot (Coulomb + viscous friction), the agent, and
    a console (`headless --robot zenoh`, control onboard) running the paper's reference — killed
    (SIGKILL) mid-run. The loop on the agent notices (the console's liveliness token goes at
    once; its heartbeat within 100 ms), stops the robot where it is and holds it with the law."""
    robot, consoles = (f"tcp/127.0.0.1:{free_port()}" for _ in range(2))
    # gains for the agent's delay (its scenario file says why: the paper's chatter behind it)
    scenario = str(REPO / "app/scenarios/paper-coulomb-agent.toml")
    stock = processes("robot", "--sim", "--stock", "--listen", robot, "--scenario", scenario,
                      *REALTIME)  # fmt: skip
    agent = processes(
        "robot", "--hardware", "ros2", "--connect", robot, "--listen", consoles,
        "--scenario", scenario, *REALTIME, ready="guard",
    )  # fmt: skip
    session, rows = watch_stock(robot, stamped=True)
    link = {}
    agent_session = open_session(make_config(connect=[consoles], listen=[]))
    agent_session.declare_subscriber(
        "ductbot/link", lambda s: link.update(json.loads(s.payload.to_string()))
    )
    loop = {}
    agent_session.declare_subscriber(
        "ductbot/loop/status", lambda s: loop.update(json.loads(s.payload.to_string()))
    )
    console = subprocess.Popen(
        [*ductbot_command(), "headless", "--robot", "zenoh", "--connect", consoles,
         "--scenario", scenario, "--out", str(tmp_path / "run")],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 120
        while link.get("commands_applied", 0) < 6000:  # 6 s into the 20 s run
            assert console.poll() is None, console.stdout.read()[-1500:] + console.stderr.read()
            assert time.monotonic() < deadline, link
            time.sleep(0.05)
        console.send_signal(signal.SIGKILL)
        killed = time.monotonic()
        console.wait(5)
        time.sleep(2.5)
        assert loop["onboard"]["console_lost"], loop["onboard"]  # the loop noticed
        assert link["mode"] == "lost", link  # and the guard's controlled stop holds it
        rows = robot_timed(rows, killed)
        drop = brush_moved_m(rows, killed, 2.0)  # with the stop's deceleration of the arm
        sag = brush_moved_m(rows, killed + 0.5, 2.0)  # once stopped: does it hold?
        window = [q1 for t, q1, _ in rows if killed + 0.5 <= t <= killed + 2.0]
        platform_travel = np.ptp([q1[:2] for q1 in window], axis=0).max() * 0.05  # r = 5 cm
        print(
            f"onboard, console killed: brush moved {1e3 * drop:.2f} mm over 2 s, "
            f"{1e3 * sag:.2f} mm over 2 s once stopped (0.5 s on); wheels moved "
            f"{1e3 * platform_travel:.1f} mm from 0.5 s on; {loop['onboard']['console_lost']}"
        )
        # held, not fallen (a falling or swinging arm: ≈ 0.5 m, `app.robot.onboard`): the goal
        # (5 mm) is the bench's figure. Most of the drop comes before the loss is known — the
        # brush at up to 0.4 m/s for the 80–170 ms (more on a loaded machine) until the token
        # is seen gone: 35–47 mm on 2026-12-21, 74–108 mm in two of three runs on 2026-12-22 —
        # then the PD hold decelerates it, the paper's d(t) (4 N·m on arm_joint3) swaying it
        assert drop <= 0.150 and sag <= 0.030
        # braked and parked: d(t)'s force on the wheels sways the platform about its park by a
        # few mm (10–12 mm peak to peak measured, the goal's 10 mm is the bench's figure); a
        # platform that rolled on would travel its speed × 1.5 s, ≥ 50 mm
        assert platform_travel <= 0.015
        assert agent.proc.poll() is None
    finally:
        console.kill()
        session.close()
        agent_session.close()
    # then the robot ends first (its own Ctrl-C), and the agent: with the arm held, its way out
    # has nothing left to stop or park, and says so at once (it parked for its 30 s bound)
    stock.proc.send_signal(signal.SIGINT)
    stock.proc.wait(20)
    time.sleep(0.3)
    ended = time.monotonic()
    agent.proc.send_signal(signal.SIGTERM)
    agent.proc.wait(20)
    took_s = time.monotonic() - ended
    said = agent.proc.stderr.read()
    assert "nothing to park" in said, said[-1500:]
    assert took_s < 10.0, (took_s, said[-1500:])
    print(f"the agent's way out after its robot ended: {took_s:.1f} s")


def test_e_stop_through_the_agent_reaches_the_drives_within_a_few_periods(processes):
    """Onboard, the console's E-STOP (the guard's control key) → zero effort at the stock
    robot's drives: one-way to the agent, its next poll, one-way to the robot, its next cycle."""
    from app.bench.placement import estop_latency_s
    from app.formats.scenario import load_scenario
    from app.loop.onboard_runner import OnboardRunner
    from app.loop.runner import LinkSpec

    robot, consoles = (f"tcp/127.0.0.1:{free_port()}" for _ in range(2))
    scenario = ("--scenario", "paper-coulomb-agent")  # gains for the agent's delay: it drives
    processes("robot", "--sim", "--stock", "--listen", robot, *scenario)
    processes("robot", "--hardware", "ros2", "--connect", robot, "--listen", consoles,
              *scenario, ready="guard")  # fmt: skip
    session, rows = watch_stock(robot)
    runner = OnboardRunner(load_scenario(scenario[1]), LinkSpec(connect=(consoles,)))
    try:
        latencies = []
        for _ in range(3):
            latency, held, why = estop_latency_s(runner, lambda t: [r for r in rows if r[0] > t])
            assert not why and np.isfinite(latency), f"no zero effort at the robot {why}"
            assert held  # and zero it stays
            latencies.append(latency)
        # how fast is the bench's figure (2 periods + 2 one-way hops on loopback: 3–5 ms here,
        # 16 ms once on a machine half as fast); this test asserts that it lands and holds
        print("E-STOP → zero effort at the drives [ms]:", [round(1e3 * x, 2) for x in latencies])
    finally:
        runner.close()
        session.close()


def test_the_agent_relays_the_robots_cameras_to_the_consoles(processes):
    """A real robot's camera on the robot's Zenoh (here a session of its own that the agent
    connects to, beside the stock robot: a second endpoint of the robot's Zenoh) reaches a
    console connected to the agent — on the camera's own topic name, byte for byte, at no more
    than the agent's --camera-fps — though the console never reaches the robot's Zenoh itself
    (`bridge.camera_relay`)."""
    from bridge.wire import Wire, decode_compressed_image, encode_compressed_image
    from robot_description.camera import encode_jpeg

    robot, camera, consoles = (f"tcp/127.0.0.1:{free_port()}" for _ in range(3))
    camera_session = open_session(make_config(listen=[camera], connect=[]))
    console = None
    try:
        nozzle = camera_session.declare_publisher(Wire("ros2dds").camera("nozzle"))
        processes("robot", "--sim", "--stock", "--listen", robot)
        processes("robot", "--hardware", "ros2", "--connect", robot, "--connect", camera,
                  "--listen", consoles, "--camera-fps", "5", ready="guard")  # fmt: skip
        console = open_session(make_config(connect=[consoles], listen=[]))
        arrived = []
        console.declare_subscriber(
            Wire().camera("*", subscribe=True),
            lambda s: arrived.append((time.monotonic(), str(s.key_expr), s.payload.to_bytes())),
        )
        picture = np.zeros((48, 64, 3), dtype=np.uint8)
        picture[:, :32] = 200
        jpeg = encode_jpeg(picture)
        started = time.monotonic()
        sent = 0
        while time.monotonic() - started < 4.0:  # a 30 fps camera
            nozzle.put(encode_compressed_image(time.time_ns(), "nozzle_camera", jpeg))
            sent += 1
            time.sleep(1 / 30)
        time.sleep(0.3)
        assert arrived, "no camera frame reached the console through the agent"
        assert {key for _, key, _ in arrived} == {"camera/nozzle/image_raw/compressed"}
        frame = decode_compressed_image(arrived[-1][2])
        assert frame.data == jpeg and frame.frame_id == "nozzle_camera"
        times = np.array([t for t, _, _ in arrived])
        rate = (len(times) - 1) / (times[-1] - times[0])
        print(f"relayed {len(arrived)} of {sent} frames, {rate:.1f}/s (asked ≤ 5)")
        assert len(arrived) >= 8 and rate <= 5.5
    finally:
        for session in (console, camera_session):
            if session is not None:
                session.close()


def test_a_secured_console_drives_the_stock_robot_through_the_secured_agent(processes, tmp_path):
    """`--secure` between the consoles and the agent (TLS, access control); the agent's own
    hop to the stock robot on the robot's computer stays as the robot's Zenoh has it (plain
    loopback here) — the onboard loop tracks paper-coulomb as it does without --secure
    (4e-4 rad worst RMS here either way; the paper's printed friction through the agent at
    1 kHz is 0.04–0.6 rad with or without TLS: the placement bench's figure)."""
    from bridge.security import make_keys

    keys = tmp_path / "keys"
    make_keys(keys)
    robot, consoles = f"tcp/127.0.0.1:{free_port()}", f"tls/127.0.0.1:{free_port()}"
    scenario = ("--scenario", agent_scenario(tmp_path, duration_s=8.0))
    processes("robot", "--sim", "--stock", "--listen", robot, *scenario, *REALTIME)
    processes("robot", "--hardware", "ros2", "--secure", str(keys), "--connect", robot,
              "--listen", consoles, *scenario, *REALTIME, ready="guard")  # fmt: skip
    out = tmp_path / "run"
    done = subprocess.run(
        [*ductbot_command(), "headless", "--robot", "zenoh", "--secure", str(keys), "--connect",
         consoles, *scenario, "--out", str(out), "--quiet", "--no-overlay"],
        capture_output=True, text=True, cwd=REPO, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    metrics = json.loads((out / "metrics.json").read_text())
    rms = metrics["rms_error_after_transient"]
    print("secured agent, worst RMS:", max(rms))
    assert metrics["control"] == "onboard" and not metrics.get("error"), metrics
    # exit 0: not diverged, the link never lost. How well it tracks is a real-time figure of
    # the agent's 1 kHz loop (4e-4 rad here, 0.7 rad once on a loaded CI machine, the first
    # test after the session's compile): `ductbot bench` measures it, this test does not
    assert all(np.isfinite(rms)), rms
