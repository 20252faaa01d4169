"""ROS 2 over real DDS (rclpy + Fast DDS from the `ros` extra): the agent (`ductbot robot
--hardware ros2 --via dds`) in front of the simulated stock robot as a ROS 2 node (`--sim --stock
--via dds`), and in front of a ROS 2 node of this test's own — built from rclpy's message
classes, with ros2_control's QoS — each in a domain of its own (`ros_domain`), discovery on this
host only."""

from __future__ import annotations

import json
import re
import shlex
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from app.bench.link import free_port
from robot_description import Q1_JOINT_NAMES
from tests.ductbot_cli import REPO, ductbot_command, scenario_with_duration
from tests.test_agent import REALTIME, processes  # noqa: F401 (the fixture)

pytestmark = pytest.mark.zenoh


def test_the_agent_drives_the_ros2_stock_robot_over_dds(processes, ros_domain, tmp_path):  # noqa: F811
    """The three terminals of README "Wire your ROS 2 robot", with DDS between the agent and
    the robot: the onboard loop runs paper-coulomb-agent through the agent to the rclpy stock
    robot, the console's side on Zenoh — and a second console started the moment the first
    one finished is served too (it was once refused: "console lost")."""
    consoles = f"tcp/127.0.0.1:{free_port()}"
    scenario = ("--scenario", scenario_with_duration("paper-coulomb-agent", tmp_path, 6.0))
    domain = ("--via", "dds", "--domain", str(ros_domain))
    processes("robot", "--sim", "--stock", *domain, *scenario, *REALTIME, ready="over DDS")
    processes("robot", "--hardware", "ros2", *domain, "--listen", consoles, *scenario,
              *REALTIME, ready="guard")  # fmt: skip
    for run in ("first", "next"):
        out = tmp_path / run
        done = subprocess.run(
            [*ductbot_command(), "headless", "--robot", "zenoh", "--connect", consoles,
             *scenario, "--out", str(out), "--quiet", "--no-overlay"],
            capture_output=True, text=True, cwd=REPO, timeout=300,
        )  # fmt: skip
        assert done.returncode == 0, run + done.stdout[-1500:] + done.stderr[-2000:]
        metrics = json.loads((out / "metrics.json").read_text())
        rms = metrics["rms_error_after_transient"]
        print(f"{run} console through the agent over DDS, worst-joint RMS [rad]:", max(rms))
        assert metrics["control"] == "onboard" and not metrics.get("error"), metrics
        # exit 0: the whole run, not diverged, never lost; how well it tracks: the bench
        assert all(np.isfinite(rms)), rms


class RosRobot:
    """A ROS 2 robot of the test's own, in this process: rclpy's JointState objects on
    /joint_states at `rate_hz` (reliable, as joint_state_broadcaster publishes), and the
    effort controller's /effort_controller/commands read as Float64MultiArray objects with the
    system-default QoS (reliable), as forward_command_controller subscribes. It stands still
    whatever it is sent; `commands` collects (arrival [s], data) of every command taken."""

    def __init__(self, domain: int, rate_hz: float = 1000.0):
        import rclpy
        from rclpy.context import Context
        from rclpy.node import Node
        from rclpy.qos import qos_profile_system_default
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray

        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = Node("test_robot", context=self.context, start_parameter_services=False)
        self.JointState = JointState
        self.states = self.node.create_publisher(JointState, "/joint_states", 10)
        self.command_sub = self.node.create_subscription(
            Float64MultiArray, "/effort_controller/commands", lambda _m: None,
            qos_profile_system_default,
        )  # fmt: skip
        self.commands: list[tuple[float, list[float], str]] = []
        self.position = [0.0, 0.0, 0.0, 1.2, -2.0]
        self.dt_s = 1.0 / rate_hz
        self.publishing = threading.Event()
        self.publishing.set()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        epoch, n = time.monotonic(), 0
        while not self._stop.is_set():
            n += 1
            if self.publishing.is_set():
                msg = self.JointState(
                    name=list(reversed(Q1_JOINT_NAMES)),  # its own order: mapped by name
                    position=list(reversed(self.position)),
                    velocity=[0.0] * 5,
                    effort=[0.0] * 5,
                )
                now_ns = time.monotonic_ns()
                msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(now_ns, 1_000_000_000)
                self.states.publish(msg)
            with self.command_sub.handle:
                while (taken := self.command_sub.handle.take_message(
                        self.command_sub.msg_type, False)) is not None:  # fmt: skip
                    msg = taken[0]
                    label = msg.layout.dim[0].label if msg.layout.dim else ""
                    self.commands.append((time.monotonic(), list(msg.data), label))
            time.sleep(max(0.0, epoch + n * self.dt_s - time.monotonic()))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self.node.destroy_node()
        self.context.try_shutdown()


def wait_for(predicate, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, what
        time.sleep(0.02)


def test_a_ros2_node_of_its_own_is_held_and_e_stopped_by_the_agent(processes, ros_domain):  # noqa: F811
    """A plain rclpy robot (no ductbot code on its side): the agent finds it by DDS discovery,
    its commands reach a reliable system-default subscriber as five finite efforts with the
    link fields in the layout's label (the controlled stop holding where the robot stands);
    a console's E-STOP makes them zero and zero they stay; a robot that stops publishing gets
    no more commands after the guard's 100 ms."""
    from bridge.wire import LINK_LABEL, Wire
    from bridge.zenoh_client import ZenohRobot
    from bridge.zenoh_session import make_config, open_session
    from robot_description import DuctRobot

    robot = RosRobot(ros_domain)
    consoles = f"tcp/127.0.0.1:{free_port()}"
    session = None
    try:
        processes("robot", "--hardware", "ros2", "--via", "dds", "--domain", str(ros_domain),
                  "--listen", consoles, ready="guard")  # fmt: skip
        wait_for(lambda: len(robot.commands) > 200, 30, "no commands from the agent over DDS")
        _, data, label = robot.commands[-1]
        assert len(data) == 5 and all(np.isfinite(data)), data
        assert LINK_LABEL.match(label), label
        # the hold at a standing robot: gravity on the first pitch joint (4.4 N·m here), the
        # wheels braked with next to nothing (the arm's weight on the platform: 0.02 N·m)
        assert abs(data[0]) < 0.5 and abs(data[1]) < 0.5 and abs(data[3]) > 1.0, data

        session = open_session(make_config(connect=[consoles], listen=[]))
        console = ZenohRobot(session, Wire(), DuctRobot.load(), role="console")
        console.wait_for_robot(timeout_s=20)
        console.send_control("estop")
        sent = time.monotonic()
        wait_for(lambda: any(t > sent and not any(d) for t, d, _ in robot.commands), 5,
                 "no zero effort after the E-STOP")  # fmt: skip
        first_zero = next(t for t, d, _ in robot.commands if t > sent and not any(d))
        time.sleep(0.5)
        after = [d for t, d, _ in robot.commands if t > first_zero]
        assert after and all(not any(d) for d in after), "zero effort held after the E-STOP"
        print(f"E-STOP → zero effort at a plain ROS 2 node: {1e3 * (first_zero - sent):.1f} ms")

        robot.publishing.clear()  # the robot's states stop (a stalled controller manager)
        stopped = time.monotonic()
        time.sleep(1.0)
        late = [t for t, _, _ in robot.commands if t > stopped + 0.2]
        assert not late, f"{len(late)} commands after the robot's states stopped"
    finally:
        if session is not None:
            session.close()
        robot.close()


def test_via_dds_refuses_in_one_line_without_rclpy(tmp_path):
    """Without the extra, `--via dds` says how to get it (rclpy hidden from a child)."""
    hide = tmp_path / "hide"
    hide.mkdir()
    (hide / "rclpy.py").write_text("raise ImportError('hidden', name='rclpy')\n")
    code = "import sys; from app.cli import main; sys.exit(main(sys.argv[1:]))"
    for argv in (["robot", "--hardware", "ros2", "--via", "dds"],
                 ["robot", "--sim", "--stock", "--via", "dds"]):  # fmt: skip
        done = subprocess.run(
            [sys.executable, "-c", code, *argv], capture_output=True, text=True, cwd=REPO,
            env={"PYTHONPATH": f"{hide}:{REPO}", "PATH": "/usr/bin:/bin"}, timeout=120,
        )  # fmt: skip
        assert done.returncode == 2, done.stderr
        lines = [line for line in done.stderr.splitlines() if line.strip()]
        assert len(lines) == 1 and "pip install -e '.[ros]'" in lines[0], done.stderr


@pytest.mark.parametrize(
    "argv, says",
    [
        (["--hardware", "ros2", "--via", "dds", "--profile", "rmw_zenoh"], "--profile"),
        (["--hardware", "ros2", "--via", "dds", "--connect", "tcp/127.0.0.1:7447"], "--connect"),
        (["--sim", "--via", "dds"], "goes with --stock or --hardware"),
        (["--sim", "--stock", "--via", "dds", "--listen", "tcp/127.0.0.1:7447"], "opens no Zenoh"),
        (["--sim", "--stock", "--via", "dds", "--domain", "233"], "[0, 232]"),
    ],
)
def test_via_dds_refusals_name_the_option(argv, says, capsys, ros2):
    from app.cli import main

    assert main(["robot", *argv]) == 2
    assert says in capsys.readouterr().err


def test_ros_domain_id_from_the_environment(monkeypatch, capsys, ros2):
    from app.cli import main

    monkeypatch.setenv("ROS_DOMAIN_ID", "zero")
    assert main(["robot", "--sim", "--stock", "--via", "dds"]) == 2
    assert "ROS_DOMAIN_ID must be an integer in [0, 232], got 'zero'" in capsys.readouterr().err


def readme_ros2_commands() -> list[str]:
    readme = (REPO / "README.md").read_text()
    block = re.search(r"<!-- ros2-commands -->\n```\n(.+?)\n```\n<!-- /ros2-commands -->",
                      readme, re.DOTALL)  # fmt: skip
    assert block, "README.md needs its ROS 2 commands between <!-- ros2-commands --> markers"
    return [line.split("#")[0].strip() for line in block.group(1).splitlines() if line.strip()]


def test_readme_wire_your_ros2_robot_runs_as_written(tmp_path, ros2, monkeypatch):
    """README's three commands, as written (`.venv/bin/ductbot` is this checkout's ductbot),
    each in its own process from a directory of its own: the stock robot over DDS, the agent,
    a console's headless run of paper-coulomb-agent through them, to the end."""
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    commands = readme_ros2_commands()
    assert len(commands) == 3 and "--via dds" in commands[0] and "--via dds" in commands[1]

    def argv(command: str) -> list[str]:
        words = shlex.split(command)
        assert words[0] == ".venv/bin/ductbot", command
        return [*ductbot_command(), *words[1:]]

    started = []
    try:
        for command, ready in zip(commands[:2], ("over DDS", "guard"), strict=True):
            proc = subprocess.Popen(argv(command), cwd=tmp_path, stdout=subprocess.PIPE,
                                    stderr=subprocess.PIPE, text=True)  # fmt: skip
            started.append(proc)
            deadline = time.monotonic() + 90
            while ready not in (line := proc.stdout.readline()):
                assert line or proc.poll() is None, proc.stderr.read()
                assert time.monotonic() < deadline, f"no {ready!r} from {command}"
        done = subprocess.run(argv(commands[2]), cwd=tmp_path, capture_output=True, text=True,
                              timeout=300)  # fmt: skip
        assert done.returncode == 0, done.stdout[-1500:] + done.stderr[-2000:]
        metrics = json.loads((tmp_path / "runs/paper-coulomb-agent/metrics.json").read_text())
        assert metrics["control"] == "onboard" and not metrics.get("error"), metrics
        print("README's ROS 2 commands: worst-joint RMS", max(metrics["rms_error_after_transient"]))
    finally:
        for proc in started:
            proc.kill()
            proc.wait(10)


def test_the_controller_yaml_names_what_the_agent_reaches():
    """bridge/ros2_controllers.yaml: the effort controller over the URDF's joints in q1 order,
    on the topic the agent publishes, beside the joint state broadcaster."""
    import yaml

    from bridge.dds_link import topic
    from bridge.wire import Wire

    config = yaml.safe_load((REPO / "bridge/ros2_controllers.yaml").read_text())
    manager = config["controller_manager"]["ros__parameters"]
    assert manager["joint_state_broadcaster"]["type"] == (
        "joint_state_broadcaster/JointStateBroadcaster"
    )
    assert manager["effort_controller"]["type"] == ("effort_controllers/JointGroupEffortController")
    assert config["effort_controller"]["ros__parameters"]["joints"] == list(Q1_JOINT_NAMES)
    assert topic(Wire("ros2dds"), "effort_controller/commands") == "/effort_controller/commands"
