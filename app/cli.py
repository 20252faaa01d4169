"""`ductbot`: the command line.

    ductbot serve      the operator console in the browser (embedded simulated robot)
    ductbot headless   the control loop without a browser: metrics, figures, logs
    ductbot robot      serve the robot side of the Zenoh wire (--sim: the simulated plant)
    ductbot bench      performance figures, each against a bare baseline measured in the same run
    ductbot describe   the robot model and a duct layout, as ductbot reads them
    ductbot schema     the JSON Schema of a file format: scenario, path or layout
    ductbot report     a run's cleaning report: one self-contained HTML file
    ductbot keys       a CA and certificates for a secure robot link (--secure DIR)
    ductbot tune       gains tuned over many simulated plant variants (optuna)

Exit codes: 0 success, 1 a run failed (e.g. diverged), 2 bad input or not available.
"""

from __future__ import annotations

import argparse
import math
import sys
import time

from app.link_options import add_link_options, link_spec

STARTED_S = time.monotonic()  # the command's start, before the heavy imports (time to controls)

# each command's modules are imported inside `main`'s dispatch, and bridge.zenoh_session only
# for --listen / --connect (`_refused_numbers`): `ductbot --help` answers in 0.1–0.3 s, loading
# neither the console, the loop nor zenoh


def _add_robot_choice(p) -> None:
    """serve and headless: which robot the loop drives, and the Zenoh options for it."""
    p.add_argument(
        "--robot",
        choices=("sim", "zenoh"),
        default="sim",
        help="sim: the simulated plant in-process (default); zenoh: a robot side over Zenoh "
        "(`ductbot robot --sim`, or the agent `ductbot robot --hardware ros2`)",
    )
    p.add_argument(
        "--control",
        choices=("onboard", "console"),
        default="onboard",
        help="--robot zenoh: where the control loop runs — on the robot side (default) or here, "
        "closing the torque loop across the wire",
    )
    add_link_options(p)


def _add_serve(sub) -> None:
    p = sub.add_parser(
        "serve",
        help="start the operator console (simulated robot, in-process)",
        description="Start the operator console. Binds 127.0.0.1 unless --host says otherwise.",
    )
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    p.add_argument(
        "--allow-remote",
        action="store_true",
        help="let --host be an address other machines reach (the console has no password and "
        "no TLS: put an SSH tunnel or a TLS reverse proxy with a password in front)",
    )
    p.add_argument("--port", type=int, default=8080, help="port (default 8080; 0 = any free)")
    p.add_argument("--token", default=None,
                   help="the console's token (default: a new random one; the printed URL carries "
                   "it, and a page without it gets no GUI)")  # fmt: skip
    p.add_argument("--no-token", action="store_true",
                   help="ask pages for no token (behind a reverse proxy that authenticates): "
                   "then no page takes control by itself")  # fmt: skip
    p.add_argument("--allow-origin", action="append", default=[], metavar="URL",
                   help="also admit pages from this origin (a reverse proxy's, e.g. "
                   "https://console.example); repeatable")  # fmt: skip
    p.add_argument("--trust-proxy-header", default=None, metavar="NAME",
                   help="the header in which a reverse proxy names the user (audited with "
                   "each page, e.g. X-Forwarded-User)")  # fmt: skip
    p.add_argument("--layout", default=None, help="duct layout JSON (default: packaged layout)")
    p.add_argument("--scenario", default="paper", help="'paper' or a scenario .toml file")
    p.add_argument("--gains", default=None, metavar="FILE.toml",
                   help="start from these gains (a [controller.gains] table: `ductbot tune`'s "
                   "gains.toml)")  # fmt: skip
    p.add_argument(
        "--loop",
        choices=("process", "thread"),
        default="process",
        help="run the control loop in its own process (default) or a thread",
    )
    _add_robot_choice(p)


def _add_headless(sub) -> None:
    p = sub.add_parser(
        "headless",
        help="run the control loop without a browser",
        description="Run a scenario's closed loop at a fixed control rate against "
        "the simulated plant; write metrics.json, log.mcap and the "
        "paper's figures. Exit 0 completed, 1 diverged, 2 bad input.",
    )
    p.add_argument("--scenario", default="paper", help="'paper' or a scenario .toml file")
    p.add_argument("--reset-estop", action="store_true",
                   help="--robot zenoh: reset the robot side's E-STOP before running (without it "
                   "a run on an e-stopped robot exits 1)")  # fmt: skip
    p.add_argument("--gains", default=None, metavar="FILE.toml",
                   help="the scenario with these gains (a [controller.gains] table: `ductbot "
                   "tune`'s gains.toml)")  # fmt: skip
    p.add_argument(
        "--path",
        default=None,
        metavar="FILE.json",
        help="run a saved cleaning path (README 'File formats') instead of the scenario's "
        "reference; the scenario still gives gains, friction, disturbance and rate",
    )
    p.add_argument("--layout", default=None, help="duct layout JSON the path is checked against")
    p.add_argument("--out", default=None, help="output directory (default runs/<scenario>)")
    p.add_argument(
        "--controller",
        choices=("arc", "baseline"),
        default=None,
        help="override the scenario's controller",
    )
    p.add_argument(
        "--disturbance",
        choices=("on", "off"),
        default=None,
        help="override d(t): off = none, on = the scenario's (or the paper's)",
    )
    p.add_argument("--rate", type=float, default=None, help="control rate [Hz] override")
    p.add_argument("--substeps", type=int, default=None, help="plant RK4 sub-steps override")
    p.add_argument(
        "--command-delay",
        type=int,
        default=None,
        metavar="K",
        help="the plant applies each torque K periods after it was commanded, in [0, 50] "
        "(the in-process baseline of a loop behind a link: through the agent 1–2)",
    )
    p.add_argument(
        "--no-delay-prediction",
        dest="predict_delay",
        action="store_false",
        default=None,
        help="with --command-delay, the law runs on the state measured, not on the one "
        "predicted for when its torque acts (the agent's way; scenario key "
        "[controller] predict_delay)",
    )
    p.add_argument(
        "--engine",
        choices=("compiled", "python"),
        default="compiled",
        help="compiled: the whole loop in Numba-compiled code (default); python: period by "
        "period through ControlLoop and SimulatedPlant, the reference implementation",
    )
    p.add_argument(
        "--compare",
        action="store_true",
        help="run ARC and the baseline, with and without d(t); print one table",
    )
    p.add_argument(
        "--no-overlay",
        action="store_true",
        help="skip the companion run with d(t) toggled that the figures overlay",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_robot_choice(p)


def _add_robot(sub) -> None:
    """robot: the simulated plant or the agent, what a lost link does with the arm, how the
    robot side runs, and the Zenoh options (the ROS 2 keys among them)."""
    p = sub.add_parser(
        "robot",
        help="the robot side of the Zenoh wire: --sim, --sim --stock, or the agent "
        "(--hardware ros2)",
        description="Serve the robot side of the Zenoh wire. --sim runs the simulated plant "
        "as its own process, guarded; --sim --stock as a stock ROS 2 effort-controlled robot "
        "(no guard); --hardware ros2 runs the agent beside a real ROS 2 robot reached through "
        "--connect. Listens for consoles on tcp/127.0.0.1:7448 unless told otherwise.",
    )
    p.add_argument("--sim", action="store_true", help="the simulated plant")
    p.add_argument(
        "--stock",
        action="store_true",
        help="with --sim: a stock ROS 2 robot (joint_state_broadcaster + "
        "JointGroupEffortController: the last effort applied forever)",
    )
    p.add_argument(
        "--hardware",
        choices=("ros2",),
        default=None,
        help="the agent: guard a ROS 2 robot reached through --connect, serve consoles on --listen",
    )
    p.add_argument(
        "--via",
        choices=("zenoh", "dds"),
        default="zenoh",
        help="--stock / --hardware: how the ROS 2 robot is reached — zenoh (default: its topics "
        "bridged to Zenoh by zenoh-bridge-ros2dds or rmw_zenoh, --profile, --connect) or dds "
        "(ROS 2 itself: rclpy and Fast DDS on ROS_DOMAIN_ID --domain; pip install -e '.[ros]'). "
        "The consoles' side is Zenoh either way",
    )
    _add_robot_release(p)
    _add_robot_process(p)
    _add_robot_run(p)
    add_link_options(p, ros_keys=True)


def _add_robot_release(p) -> None:
    """robot: what a lost link and the way out do with the arm (hold, park, zero torque)."""
    p.add_argument(
        "--hold-timeout",
        type=float,
        default=10.0,
        metavar="SECONDS",
        help="a lost link: hold the arm this long (controlled stop) before --on-release "
        "applies, in [0, 3600] (default 10)",
    )
    p.add_argument(
        "--on-release",
        choices=("hold", "park"),
        default="hold",
        help="after --hold-timeout: hold (default: the controlled stop goes on until an operator "
        "acts) or park (move the arm to --park-pose at ≤ 0.05 m/s brush speed, then zero "
        "torque). The way out (Ctrl-C, SIGTERM, --duration) always parks, then zeroes",
    )
    p.add_argument(
        "--park-pose",
        default=None,
        metavar="T1,T2,T3",
        help="the arm's rest (arm_joint1..3, rad) where zero torque leaves it: default "
        "nan,1.75,-2.5 (the yaw where it is; folded onto the pitch joints' stops, gravity "
        "pressing it there)",
    )


def _add_robot_process(p) -> None:
    """robot: the robot side's journal, its recording and its priority."""
    p.add_argument(
        "--record",
        default=None,
        metavar="DIR.rosbag2",
        help="the robot side's recording, a rosbag2 (MCAP: the states it read, the torques it "
        "sent, the guard's and the onboard loop's status) that ros2 bag, Foxglove and rosbags "
        "open; default runs/robot/<role>-<time>-<pid>.rosbag2 (≈ 50 KB a second at 1 kHz)",
    )
    p.add_argument("--no-record", action="store_true", help="no recording of this run")
    p.add_argument(
        "--journal",
        default=None,
        metavar="FILE.jsonl",
        help="the robot side's journal (JSON lines: modes, drivers, refusals, E-STOPs, gaps, "
        "floods, the way out); default runs/robot/<role>-<time>-<pid>.jsonl",
    )
    p.add_argument(
        "--realtime",
        action="store_true",
        help="--stock and the agent: run at real-time priority (SCHED_FIFO, where the OS allows), "
        "as a robot's ros2_control loop does — on a robot computer with cores to spare; on a "
        "small shared machine it starves the other processes",
    )


def _add_robot_run(p) -> None:
    """robot: the simulated robot's cameras, the scenario, when to stop, and how the simulated
    robot paces its periods against the answers."""
    p.add_argument(
        "--cameras",
        default="",
        metavar="NAMES",
        help="--sim: publish these cameras (comma-separated: front, brush) as JPEG "
        "CompressedImage on <ns>/camera/<name>/image_raw/compressed, rendered in a process of "
        "their own (≈ 0.5 core each at 10 fps)",
    )
    p.add_argument(
        "--camera-fps",
        type=float,
        default=10.0,
        help="--cameras: frames a second, in (0, 30]; --hardware: the most a second the "
        "agent relays of each of the robot's cameras to the consoles",
    )
    p.add_argument("--scenario", default="paper", help="'paper' or a scenario .toml file")
    p.add_argument("--duration", type=float, default=None, help="stop after SECONDS")
    p.add_argument(
        "--lockstep",
        action="store_true",
        help="simulated robot: step one period per answered state instead of in real time",
    )
    p.add_argument(
        "--answer-wait",
        type=float,
        default=0.6,
        metavar="FRACTION",
        help="real time: how long into each period the simulated robot waits for the command "
        "answering its state before it steps, as a fraction of the period, in (0, 0.95] "
        "(default 0.6); a later answer is applied from the next period",
    )


def _add_bench(sub) -> None:
    p = sub.add_parser("bench", help="measure performance figures against bare baselines")
    p.add_argument("--quick", action="store_true", help="short run (under 2 minutes)")
    p.add_argument("--json", dest="json_path", default=None, help="also write the figures here")
    p.add_argument(
        "--soak",
        type=float,
        nargs="?",
        const=600.0,
        default=0.0,
        metavar="SECONDS",
        help="also run the console this long and report its RSS growth (default off; 600 s "
        "when given without a value)",
    )


def _add_describe(sub) -> None:
    p = sub.add_parser("describe", help="print the robot model and a duct layout")
    p.add_argument("--layout", default=None, help="duct layout JSON to check and describe")
    p.add_argument("--urdf-path", action="store_true", help="print the packaged URDF's path only")


def _add_report(sub) -> None:
    p = sub.add_parser("report", help="write a run's cleaning report: one self-contained HTML")
    p.add_argument("run_dir", help="a run directory (ductbot headless --path … --out DIR)")
    p.add_argument("--out", default=None, help="the HTML file (default RUN_DIR/report.html)")


def _add_keys(sub) -> None:
    p = sub.add_parser(
        "keys",
        help="make a CA and certificates for a secure robot link (robot, console, agent)",
        description="Make a CA and the robot's, the console's and the agent's certificates in "
        "DIR, for --secure DIR. Copy ca.pem and a role's .pem and .key to its machine; keep "
        "ca.key apart (it signs new certificates: an existing CA in DIR is used).",
    )
    p.add_argument("dir", help="where the files go (created)")
    p.add_argument(
        "--host",
        action="append",
        default=None,
        help="the robot's host name or IP address, as consoles connect to it (repeatable; "
        "default localhost and 127.0.0.1)",
    )
    p.add_argument(
        "--add",
        action="append",
        default=[],
        metavar="NAME",
        help="one more certificate, common name NAME, in no role (repeatable)",
    )


def _add_tune(sub) -> None:
    p = sub.add_parser(
        "tune",
        help="tune the gains over many simulated plant variants (optuna)",
        description="Tune the gains with optuna over a Monte Carlo set of plant variants "
        "(payload, friction, d(t), rate, noise); write gains.toml, the study's figures and a "
        "table on held-out variants. Workers on other machines join with the same --storage "
        "and --study.",
    )
    p.add_argument("--scenario", default="paper", help="'paper' or a scenario .toml file")
    p.add_argument("--path", default=None, metavar="FILE.json", help="tune on a sketched path")
    p.add_argument("--gains", default=None, metavar="FILE.toml",
                   help="the gains to beat (the baseline; default the scenario's)")  # fmt: skip
    p.add_argument("--layout", default=None, help="duct layout JSON the path is checked against")
    p.add_argument("--trials", type=int, default=200, help="trials to run (default 200)")
    p.add_argument("--variants", type=int, default=16, help="plant variants (default 16)")
    p.add_argument("--workers", type=int, default=2, help="worker processes here (default 2)")
    p.add_argument("--threads", type=int, default=None, help="compiled threads per worker, "
                   "each running variants (default: this machine's cores ÷ workers)")  # fmt: skip
    p.add_argument("--duration", type=float, default=None, help="seconds per run (default: "
                   "the scenario's)")  # fmt: skip
    p.add_argument("--storage", default=None, help="optuna storage: sqlite:///FILE (default "
                   "OUT/study.db), postgresql://…, or journal:///FILE (a shared disk)")  # fmt: skip
    p.add_argument("--study", default=None, help="study name (default ductbot-<scenario>)")
    p.add_argument("--sampler", choices=("cmaes", "tpe", "random"), default="cmaes",
                   help="CMA-ES from the current gains (default) or TPE")  # fmt: skip
    p.add_argument("--space", choices=("per-joint", "scaled"), default="per-joint",
                   help="the parameters: every gain of every joint (per-joint, 35), or α, δ, "
                   "μ, K1 and one factor on each of the current per-joint Λ, P, K_d (scaled, "
                   "7)")  # fmt: skip
    p.add_argument("--seed", type=int, default=0, help="seeds the variants and the sampler")
    p.add_argument("--out", required=True, help="output directory")


def _add_schema(sub) -> None:
    p = sub.add_parser(
        "schema",
        help="print the JSON Schema of a file format (scenario TOML, path or layout JSON)",
    )
    p.add_argument("format", choices=("scenario", "path", "layout"), help="the file format")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ductbot",
        description="Operator console and adaptive robust RBF controller for a duct cleaning "
        "robot.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    _add_serve(sub)
    _add_headless(sub)
    _add_robot(sub)
    _add_bench(sub)
    _add_describe(sub)
    _add_schema(sub)
    _add_report(sub)
    _add_keys(sub)
    _add_tune(sub)
    return parser


SOAK_MAX_S = 86_400.0  # `ductbot bench --soak`: a day at the most


def _refused_numbers(args) -> str:
    """Why an option's value is refused before anything starts ("" if none is): the Zenoh
    endpoints of every sub-command that takes them (`check_endpoint_syntax`: a port beyond
    65535 would otherwise be refused by Zenoh only once a run or a server is under way), and
    bench's --soak. The sub-commands check their other numbers themselves, against the one
    range each is declared with (headless: --rate and --substeps against the scenario file's;
    serve: --port; robot: --duration, --hold-timeout, --camera-fps, --answer-wait; tune: its
    counts)."""
    if getattr(args, "listen", None) or getattr(args, "connect", None):
        from bridge.zenoh_session import ZenohConfigError, check_endpoint_syntax

        try:
            check_endpoint_syntax(args.listen or [], "--listen")
            check_endpoint_syntax(args.connect or [], "--connect")
        except ZenohConfigError as error:
            return str(error)
    soak = getattr(args, "soak", 0.0)
    if args.command == "bench" and not (math.isfinite(soak) and 0.0 <= soak <= SOAK_MAX_S):
        return f"--soak must be in [0, {SOAK_MAX_S:g}] s, got {soak}"
    return ""


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    refused = _refused_numbers(args)
    if refused:
        print(f"ductbot {args.command}: {refused}", file=sys.stderr)
        return 2
    if args.command == "headless":
        from app.headless.command import main as headless_main

        return headless_main(args)
    if args.command == "serve":
        from app.console.server import serve

        link = None
        if args.robot == "zenoh":
            link = link_spec(args)
        return serve(
            host=args.host,
            port=args.port,
            layout_path=args.layout,
            scenario_name=args.scenario,
            loop_mode=args.loop,
            link=link,
            command_started_s=STARTED_S,
            allow_remote=args.allow_remote,
            gains_path=args.gains,
            token=args.token,
            no_token=args.no_token,
            allow_origins=tuple(args.allow_origin),
            trust_proxy_header=args.trust_proxy_header,
        )
    if args.command == "robot":
        from app.robot.node import main as robot_main

        return robot_main(args)
    if args.command == "bench":
        from app.bench.report import run_bench

        return run_bench(quick=args.quick, json_path=args.json_path, soak_s=args.soak)
    if args.command == "report":
        from app.headless.report import main as report_main

        return report_main(args)
    if args.command == "tune":
        from app.tune.command import main as tune_main

        return tune_main(args)
    if args.command == "keys":
        from bridge.security import SecurityError, make_keys

        try:
            written = make_keys(args.dir, hosts=args.host or ("localhost", "127.0.0.1"),
                                add=args.add)  # fmt: skip
        except (SecurityError, OSError) as error:
            print(f"ductbot keys: {error}", file=sys.stderr)
            return 2
        print("\n".join(f"wrote {path}" for path in written) or "nothing new to write")
        return 0
    if args.command == "describe":
        from app.describe import describe

        return describe(layout_path=args.layout, urdf_path_only=args.urdf_path)
    if args.command == "schema":
        from robot_description.schema import print_json_schema

        if args.format == "scenario":
            from app.formats.scenario import ScenarioFile as model
        elif args.format == "path":
            from controller.planning import PathFile as model
        else:
            from robot_description.duct import LayoutFile as model
        return print_json_schema(model)
    raise AssertionError(args.command)


if __name__ == "__main__":
    sys.exit(main())
