"""Placement figures (issue #15): where the loop runs against the console–robot link's delay.

    python -m app.bench.placement [--seconds 12] [--quick]

Each run: `ductbot robot --sim` in its own process, a delay proxy (`app.bench.netem`, one-way
delay ± uniform jitter, both directions) between it and the console's session here, and the
console's runner from `app.loop.runner.make_runner` — "onboard" (the loop on the robot side; this
side sends commands and reads the 100 Hz status) or "console" (the torque loop here, paced by
the robot's states, the guard on the robot side). The figure is the worst joint's RMS error
after the transient from the runner's history, beside the in-process run of the same scenario
and length (`app.headless.simulate`). Every run starts a fresh robot (the same initial state).

Also, through the agent (`ductbot robot --hardware ros2` in front of `ductbot robot --sim
--stock`, three processes): onboard tracking, E-STOP latency to the drives, and a 300 ms outage
of the console's link in the middle of the demo wall pass.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from app.bench.figure import Figure, with_goal
from app.bench.link import free_port
from app.bench.netem import DelayProxy
from app.formats.paths import plan_path_file
from app.formats.scenario import load_scenario, packaged_scenario_path
from app.headless.outputs import metrics
from app.headless.simulate import simulate
from app.loop.runner import LinkSpec, make_runner
from bridge.wire import JOINT_STATE, typestore
from bridge.zenoh_session import make_config, open_session
from robot_description import Q1_JOINT_NAMES

DELAYS_S = ((0.0, 0.0), (0.002, 0.001), (0.010, 0.005), (0.050, 0.020))
REPO = Path(__file__).resolve().parents[2]


def ductbot(*args: str, ready: str = "serving", timeout_s: float = 120.0) -> subprocess.Popen:
    """A `ductbot` command in its own process, returned once `ready` is on its stdout."""
    script = Path(sys.executable).with_name("ductbot")
    command = [str(script)] if script.exists() else [sys.executable, "-m", "app.cli"]
    proc = subprocess.Popen(
        [*command, *args], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    deadline = time.monotonic() + timeout_s
    while ready not in (line := proc.stdout.readline()):
        if (not line and proc.poll() is not None) or time.monotonic() > deadline:
            stop(proc)
            raise RuntimeError(f"ductbot {' '.join(args)}: no {ready!r}: {proc.stderr.read()}")
    return proc


def stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGCONT)
        proc.kill()
    proc.wait(10)


def in_process_rms(scenario_name: str, seconds: float, delay_periods: int = 0) -> np.ndarray:
    """RMS per joint after the transient of the scenario in-process, each torque acting
    `delay_periods` late (`bridge.command_delay`: the honest baseline of a link's delay)."""
    scenario = dataclasses.replace(
        load_scenario(scenario_name), duration_s=seconds, command_delay_periods=delay_periods
    )
    return np.array(metrics(simulate(scenario))["rms_error_after_transient"])


def placement_run(scenario_name: str, control: str, delay_s: float, jitter_s: float,
                  seconds: float) -> dict:  # fmt: skip
    """One run over the proxy: RMS error per joint after the scenario's transient."""
    scenario = load_scenario(scenario_name)
    port = free_port()
    robot = ductbot("robot", "--sim", "--listen", f"tcp/127.0.0.1:{port}", "--scenario",
                    scenario_name, "--duration", str(seconds + 60))  # fmt: skip
    # Loopback: straight to the robot (the proxy's own forwarding, ≈ 0.1–0.5 ms a hop in Python,
    # is not the loopback's)
    proxy = DelayProxy(f"127.0.0.1:{port}", delay_s=delay_s, jitter_s=jitter_s) if delay_s else None
    endpoint = proxy.endpoint if proxy else f"tcp/127.0.0.1:{port}"
    runner = None
    try:
        runner = make_runner(
            scenario, "process", history_s=seconds + 5.0,
            link=LinkSpec(connect=(endpoint,), control=control),
        )  # fmt: skip
        runner.start()
        try:
            snapshot = runner.wait_for(
                lambda s: s.sim_t_s >= seconds or s.error or s.estopped or _lost(s),
                timeout=seconds * 3 + 30,
            )
        except TimeoutError:
            snapshot = runner.snapshot()
        history = runner.history()
        lost = dict(getattr(runner, "onboard", {})).get("console_lost")
        robot_link = dict(snapshot.link.get("robot", {})) if snapshot.link else {}
    finally:
        if runner is not None:
            runner.close()
        if proxy is not None:
            proxy.close()
        stop(robot)
    after = (history["t"] >= scenario.transient_s) & (history["t"] <= seconds)
    e = history["e"][after]
    error = snapshot.error or (
        ""
        if snapshot.sim_t_s >= seconds
        else "link lost"
        if _lost(snapshot)
        else f"reached only {snapshot.sim_t_s:.1f} s"
    )
    rms = np.sqrt(np.mean(e**2, axis=0)) if len(e) else np.full(5, np.nan)
    print(f"  placement {control}, {1e3 * delay_s:g} ± {1e3 * jitter_s:g} ms: RMS "
          f"{np.round(rms, 5).tolist()} {error}", file=sys.stderr, flush=True)  # fmt: skip
    return {
        "rms": rms,
        "error": error,
        "console_lost": lost,
        "guard": {k: robot_link.get(k) for k in ("mode", "commands_stale", "holding_periods")},
    }


def _lost(snapshot) -> bool:
    return bool(snapshot.link and snapshot.link.get("link_state") == "lost")


def placement_table(scenario_name: str, seconds: float, delays=DELAYS_S,
                    controls=("onboard", "console")) -> dict:  # fmt: skip
    """Every placement at every delay, with the in-process run: {control: [run, …]}."""
    table = {"scenario": scenario_name, "seconds": seconds, "delays_s": delays}
    table["in_process"] = in_process_rms(scenario_name, seconds)
    for control in controls:
        table[control] = [placement_run(scenario_name, control, d, j, seconds) for d, j in delays]
    return table


def _worst(rms: np.ndarray, base: np.ndarray) -> tuple[int, float]:
    ratio = rms / np.maximum(base, 1e-12)
    j = int(np.nanargmax(ratio)) if np.any(np.isfinite(ratio)) else 0
    return j, float(ratio[j])


def placement_figures(table: dict) -> list[Figure]:
    figures = []
    name, base = table["scenario"], table["in_process"]
    for control in ("onboard", "console"):
        runs = table.get(control)
        if not runs:
            continue
        # the delay's cost against the loopback run, where there is one (quick has none)
        at_zero = runs[0]["rms"] if table["delays_s"][0][0] == 0 else None
        for (delay, jitter), run in zip(table["delays_s"], runs, strict=True):
            j, ratio = _worst(run["rms"], base)
            link = "loopback" if delay == 0 else f"{1e3 * delay:g} ± {1e3 * jitter:g} ms one way"
            note = f"; stopped: {run['error']}" if run["error"] else ""
            figure = Figure(
                f"{name}, loop {control}, {link}: RMS error of {Q1_JOINT_NAMES[j]} "
                f"(baseline: in-process){note}",
                float(run["rms"][j]), "rad", float(base[j]), ratio,
            )  # fmt: skip
            if control == "onboard" and (delay == 0 or at_zero is None):
                figure = with_goal(figure, ratio <= 1.5, "≤ 1.5× in-process")
            elif control == "onboard":
                _, vs_zero = _worst(run["rms"], at_zero)
                figure.goal = f"≤ 1.1× onboard at 0 ms (is {vs_zero:.3g}×)"
                figure.met = bool(vs_zero <= 1.1)
            figures.append(figure)
    return figures


# ---------------------------------------------------------------- through the agent
def _agent_chain(scenario_file: str, realtime: tuple[str, ...] = ("--realtime",),
                 via: str = "zenoh", domain: int = 0):  # fmt: skip
    """The stock robot and the agent in front of it (as on a robot's computer: at real-time
    priority), over the robot's Zenoh or (`via` "dds") ROS 2 itself on `domain`: (processes,
    consoles endpoint, robot endpoint or None)."""
    robot, consoles = (f"tcp/127.0.0.1:{free_port()}" for _ in range(2))
    if via == "dds":
        where, ready, robot = ("--via", "dds", "--domain", str(domain)), "over DDS", None
    else:
        where, ready = ("--listen", robot), "serving"
    stock = ductbot("robot", "--sim", "--stock", *where, "--scenario", scenario_file,
                    *realtime, ready=ready)  # fmt: skip
    agent_where = where[:4] if via == "dds" else ("--connect", robot)
    try:
        agent = ductbot("robot", "--hardware", "ros2", *agent_where, "--listen", consoles,
                        "--scenario", scenario_file, *realtime, "--no-record",
                        ready="guard")  # fmt: skip
    except Exception:
        stop(stock)
        raise
    return (stock, agent), consoles, robot


class StockWatch:
    """The stock robot's joint states as (arrival time, position, effort) rows while `armed`:
    over its Zenoh (robot endpoint) or, robot None, over DDS on `domain` (a raw rclpy
    subscription taken by a thread of its own). Disarmed, nothing is kept; armed, the bytes are
    kept with their arrival time and decoded only when `rows` is asked for. Armed only around an
    E-STOP: a watch that decoded the robot's 1 kHz joint states for the whole trial (in the
    console's process: the bench runs the console) took the GIL from the console's heartbeat and
    status threads — one of the loads behind a 1 kHz trial over DDS that ended on CI's machine
    on the console's "no status for 300 ms" (the agent, CPU-bound then, was another)."""

    def __init__(self, robot, domain: int = 0):
        self._raw: list = []
        self.armed = False
        if robot is not None:
            self._session = open_session(make_config(connect=[robot], listen=[]))
            self._session.declare_subscriber("joint_states", self._on_sample)
            self.close = self._session.close
            return
        from bridge.dds_link import DdsParticipant, take

        participant = DdsParticipant(domain, "bench_watch")
        subscription = participant.subscription(JOINT_STATE, "/joint_states", "states_in")
        done = threading.Event()

        def run():
            while not done.is_set():
                while (data := take(subscription)) is not None:
                    if self.armed:
                        self._raw.append((time.monotonic(), bytes(data)))
                time.sleep(0.0005 if self.armed else 0.02)  # disarmed: the depth-1 queue drained

        thread = threading.Thread(target=run, name="bench-dds-watch", daemon=True)
        thread.start()

        def close():
            done.set()
            thread.join(2)
            participant.close()

        self.close = close

    def _on_sample(self, sample) -> None:
        if self.armed:
            self._raw.append((time.monotonic(), sample.payload.to_bytes()))

    def rows(self, since_s: float) -> list:
        """(arrival time, position, effort) of the joint states kept while armed that arrived
        after `since_s` (time.monotonic)."""
        rows = []
        for t, data in list(self._raw):
            if t > since_s:
                msg = typestore().deserialize_cdr(data, JOINT_STATE)
                rows.append((t, np.array(msg.position), np.array(msg.effort)))
        return rows


def _at_rate(name: str, rate_hz: float) -> str:
    """A packaged scenario at another control rate, as a scenario file (its path)."""
    text = re.sub(r"(?m)^rate_hz\s*=.*$", "", packaged_scenario_path(name).read_text())
    path = Path(tempfile.mkdtemp()) / f"{name}-{rate_hz:g}hz.toml"
    path.write_text(f"rate_hz = {rate_hz}\n" + text)
    return str(path)


def agent_figures(scenario_name: str, seconds: float, estops: int = 3, via: str = "zenoh",
                  baselines: bool = True, console_delay_s: float = 0.0,
                  console_jitter_s: float = 0.0) -> dict:  # fmt: skip
    """Onboard through the agent (to the stock robot over its Zenoh, or over DDS): RMS per joint
    after the transient; the in-process run undelayed and with the command delay the agent's
    loop measured most often (`in_process`, `in_process_delayed`: predicting over it, as the
    agent does, `bridge.delay_prediction`); the agent's work per period (from the state taken
    to the next torque computed); and the E-STOP latency from the console's call to the first
    zero effort in the stock robot's joint states. `console_delay_s` ± `console_jitter_s`: the
    console's link to the agent through a delay proxy (`app.bench.netem`, one way)."""
    scenario = load_scenario(scenario_name)
    path = str(packaged_scenario_path(scenario_name)) if "/" not in scenario_name else scenario_name
    domain = 100 + os.getpid() % 133
    env_range = os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    processes, consoles, robot = _agent_chain(path, via=via, domain=domain)
    watch = StockWatch(robot, domain)
    proxy = None
    if console_delay_s:
        proxy = DelayProxy(consoles.removeprefix("tcp/"), delay_s=console_delay_s,
                           jitter_s=console_jitter_s)  # fmt: skip
    endpoint = proxy.endpoint if proxy else consoles
    runner = make_runner(scenario, "process", history_s=seconds + 5.0,
                         link=LinkSpec(connect=(endpoint,)))  # fmt: skip
    try:
        runner.start()
        snapshot = runner.wait_for(
            lambda s: s.sim_t_s >= seconds or s.error or s.estopped, timeout=seconds * 3 + 30
        )
        history = runner.history()
        robot_figures = (snapshot.link or {}).get("robot", {})
        work_ms = [robot_figures.get(f"work_ms_{p}") for p in ("p50", "p99", "max")]
        delays = dict(runner.onboard).get("delays_last_200", {})
        watch.armed = True  # only now: see StockWatch
        trials = [estop_latency_s(runner, watch.rows) for _ in range(estops)]
    finally:
        runner.close()
        watch.close()
        if proxy is not None:
            proxy.close()
        for proc in processes:
            stop(proc)
    after = (history["t"] >= scenario.transient_s) & (history["t"] <= seconds)
    e = history["e"][after]
    delay = max(delays, key=delays.get, default="0")  # the delay measured most often
    return {
        "rms": np.sqrt(np.mean(e**2, axis=0)) if len(e) else np.full(5, np.nan),
        "in_process": in_process_rms(scenario_name, seconds) if baselines else None,
        "in_process_delayed": (
            in_process_rms(scenario_name, seconds, int(delay)) if baselines else None
        ),
        "delay_periods": int(delay),
        "error": snapshot.error,
        "estop_latency_s": [latency for latency, _, why in trials if not why],
        "estop_not_tried": [why for _, _, why in trials if why],
        "rate_hz": scenario.rate_hz,
        "delays": delays,
        "agent_work_ms_p50_p99_max": work_ms,
        "via": via,
        "console_link_ms": [1e3 * console_delay_s, 1e3 * console_jitter_s],
        "discovery_range": env_range,
    }


def estop_latency_s(runner, rows) -> tuple[float, bool, str]:
    """Reset, held 1 s, re-arm, start, and 1.2 s in, E-STOP:
    (seconds from the call to the first zero effort in `rows(t)` — (arrival time, position,
    effort) of the robot's joint states since t, kept meanwhile — NaN if none within 0.3 s;
    whether every effort after it stayed zero; why no E-STOP was sent, or "").

    The second after Reset is the operator's: the previous E-STOP's zero torque left the
    simulated robot falling and rolling (it has no brakes: the README's "what the robot must do
    itself"; its wheels reach 30 rad/s), and a Start at once asked the law to brake that — a
    wheel or the yaw at its effort limit for 50 ms, the guard's stop, in 4 of 20 restarts. Held
    by the controlled stop for 1 s it is at rest (< 0.25 rad/s)."""
    runner.reset()
    time.sleep(1.0)
    runner.rearm()  # after a console loss (a loaded machine can starve the console's beat)
    runner.start()
    try:
        runner.wait_for(lambda s: s.running and s.sim_t_s > 1.0, timeout=20)
    except TimeoutError:
        return float("nan"), False, f"not restarted: {runner.snapshot().error or 'no reason'}"
    time.sleep(0.2)
    sent = time.monotonic()
    runner.estop()
    time.sleep(0.3)
    seen = [(t, effort) for t, _, effort in rows(sent)]
    zero = [t for t, effort in seen if not np.any(effort)]
    if not zero:
        return float("nan"), False, ""
    return zero[0] - sent, all(not np.any(effort) for t, effort in seen if t >= zero[0]), ""


def outage_run(outage_s: float = 0.3, delay_s: float = 0.002, jitter_s: float = 0.001) -> dict:
    """The demo wall pass onboard over the proxy; the link paused for `outage_s` at the
    path's middle. The loop on the robot side notices (no console message for 100 ms), stops in
    its controlled stop and holds; after the outage the console re-arms and starts, and the
    path resumes where it stopped. Figures: the brush-tip error [m] before, during the stop and
    after; the time from the outage to the stop; the path's completion."""
    path = plan_path_file(str(REPO / "app" / "scenarios" / "demo-wall-pass.json"))
    scenario = load_scenario("paper").with_path(path)
    start = path.sketch  # the simulated robot starts where the path does, at rest
    robot_scenario = Path(tempfile.mkdtemp()) / "wall-pass-start.toml"
    robot_scenario.write_text(
        (REPO / "app" / "scenarios" / "paper.toml").read_text()
        + f"\n[initial]\nbase_pose = {start.start_pose.tolist()}\nq1 = {start.start_q1.tolist()}\n"
    )
    port = free_port()
    robot = ductbot("robot", "--sim", "--listen", f"tcp/127.0.0.1:{port}", "--scenario",
                    str(robot_scenario), "--duration", str(scenario.duration_s + 90))  # fmt: skip
    proxy = DelayProxy(f"127.0.0.1:{port}", delay_s=delay_s, jitter_s=jitter_s)
    runner = make_runner(scenario, "process", history_s=scenario.duration_s + 30.0,
                         link=LinkSpec(connect=(proxy.endpoint,)))  # fmt: skip
    try:
        runner.run_path(path)
        runner.start()
        runner.wait_for(lambda s: s.sim_t_s >= 2.0, timeout=30)
        t_start = runner.snapshot().sim_t_s - 2.0  # the robot's clock when the path began
        middle = t_start + path.duration_s / 2
        runner.wait_for(lambda s: s.sim_t_s >= middle, timeout=path.duration_s + 30)
        outage_at = runner.snapshot().sim_t_s
        proxy.pause(outage_s)
        time.sleep(outage_s + 0.3)
        lost = dict(runner.onboard).get("console_lost")
        stopped = runner.snapshot()
        runner.rearm()
        runner.start()
        resumed_at = runner.wait_for(lambda s: s.running, timeout=10).sim_t_s
        runner.wait_for(lambda s: s.sim_t_s >= resumed_at + path.duration_s / 2 + 1.5,
                        timeout=path.duration_s + 30)  # fmt: skip
        history = runner.history()
    finally:
        runner.close()
        proxy.close()
        stop(robot)
    t, brush = history["t"], history["brush_error"]
    before = (t >= t_start + 1.0) & (t < outage_at)
    during = (t >= outage_at) & (t < resumed_at)
    after = t >= resumed_at
    return {
        "outage_s": outage_s,
        "console_lost": lost,
        "stopped": bool(stopped.stopped),
        "brush_error_max_m": {
            "before": float(brush[before].max()) if before.any() else None,
            "stopped": float(brush[during].max()) if during.any() else None,
            "after": float(brush[after].max()) if after.any() else None,
        },
        "held_s": float(resumed_at - outage_at),
        "after_max_at_s": float(t[after][np.argmax(brush[after])] - resumed_at)
        if after.any()
        else None,
        "path_s": float(path.duration_s),
        "resumed_at_path_s": float(resumed_at - t_start),
    }


def measure_placement(quick: bool) -> list[Figure]:
    """The issue's placement figures (full: both scenarios, four delays and both placements,
    the agent, the outage; quick: onboard on the paper scenario at 50 ± 20 ms, the agent)."""
    seconds = 7.0 if quick else 20.0  # > the 5 s transient
    figures = []
    scenarios = ("paper",) if quick else ("paper", "paper-coulomb")
    for name in scenarios:
        delays = (DELAYS_S[3],) if quick else DELAYS_S
        table = placement_table(name, seconds, delays=delays, controls=("onboard",))
        if not quick:
            table["console"] = [placement_run(name, "console", d, j, seconds) for d, j in delays]
        figures += placement_figures(table)
    figures += agent_rows(quick, seconds)
    if quick:
        return figures
    outage = outage_run()
    errors = outage["brush_error_max_m"]
    figures.append(Figure(
        f"300 ms outage mid wall pass, onboard: stopped ({outage['stopped']}), held "
        f"{outage['held_s']:.2f} s until re-armed; brush-tip error max before / stopped / after "
        f"{errors['before']:.2g} / {errors['stopped']:.2g} / {errors['after']:.2g} m",
        float(errors["after"]), "m", errors["before"],
    ))  # fmt: skip
    return figures


AGENT_GOAL = "≤ 1.3× in-process with the same command delay"


def agent_rows(quick: bool, seconds: float) -> list[Figure]:
    """Through the agent to the stock robot over its Zenoh and over DDS (quick: paper-coulomb-
    agent at 1 kHz; full: and at 500 Hz, paper, paper-coulomb): the worst joint's RMS against
    the in-process run with the delay measured (goal ≤ 1.3×) and undelayed (≤ 2×), and the
    E-STOP to zero effort at the drives (worst of 3)."""
    from bridge.dds_link import DdsUnavailable, load_rclpy

    vias = ["zenoh", "dds"]
    try:
        load_rclpy()
    except DdsUnavailable as error:
        vias = ["zenoh"]
        print(f"bench: the agent over DDS not measured: {error}", file=sys.stderr)
    cells = [("paper-coulomb-agent", None)]  # gains for the agent's delay (the scenario's note)
    if not quick:
        cells += [("paper-coulomb-agent", 500.0), ("paper-coulomb", None), ("paper", None)]
    figures = []
    for via in vias:
        for name, rate_hz in cells:
            agent = agent_figures(_at_rate(name, rate_hz) if rate_hz else name, seconds, via=via)
            figures += _agent_cell_figures(name, agent)
        figures.append(_estop_figure(agent))
    return figures


def _agent_cell_figures(name: str, agent: dict) -> list[Figure]:
    what = (
        f"{name} onboard through the agent to the stock robot over {agent['via']} "
        f"({agent['rate_hz']:g} Hz; delays measured, periods: {agent['delays']}): RMS error"
    )
    if not np.all(np.isfinite(agent["rms"])):  # a failed trial says so, never a NaN figure
        return [with_goal(Figure(
            f"{what} — the trial FAILED: {agent['error'] or 'no history came back'}",
            float("nan"), "rad"), False, AGENT_GOAL)]  # fmt: skip
    j, ratio = _worst(agent["rms"], agent["in_process_delayed"])
    k, undelayed = _worst(agent["rms"], agent["in_process"])
    return [
        with_goal(Figure(
            f"{what} of {Q1_JOINT_NAMES[j]} (baseline: in-process, each torque "
            f"{agent['delay_periods']} periods late)", float(agent["rms"][j]), "rad",
            float(agent["in_process_delayed"][j]), ratio), ratio <= 1.3, AGENT_GOAL),
        with_goal(Figure(
            f"{what} of {Q1_JOINT_NAMES[k]} (baseline: in-process, undelayed)",
            float(agent["rms"][k]), "rad", float(agent["in_process"][k]), undelayed),
            undelayed <= 2.0, "≤ 2× the undelayed in-process run"),
    ]  # fmt: skip


def _estop_figure(agent: dict) -> Figure:
    """The worst E-STOP latency of the trials sent; one the loop was not restarted for (a stop
    on the restart, `estop_latency_s`) is counted apart — it says nothing of the E-STOP."""
    latencies = np.asarray(agent["estop_latency_s"], dtype=float)
    landed = np.isfinite(latencies)
    latency_ms = 1e3 * float(np.max(latencies[landed])) if landed.any() else float("nan")
    period_ms = 1e3 / agent["rate_hz"]
    missed = "" if landed.all() else f"; did NOT land in {int((~landed).sum())} trials"
    not_tried = agent.get("estop_not_tried", [])
    if not_tried:
        missed += f"; {len(not_tried)} not sent ({not_tried[0]})"
    # seen in the stock robot's joint states: the effort a cycle applies is reported with the
    # next state, a period later, one more hop away — both counted in, so the goal gets them
    return with_goal(
        Figure(f"E-STOP through the agent over {agent['via']} → zero effort reported by the "
               f"drives (worst of {len(latencies)}; loopback: 3 hops of ≈ 0.3 ms){missed}",
               latency_ms, "ms"),
        bool(landed.all()) and latency_ms <= 3 * 0.5 + 3 * period_ms,
        "lands every time, ≤ one-way delay + 2 periods (+ the report's period and hop)",
    )  # fmt: skip


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=12.0)
    parser.add_argument("--scenario", default="paper")
    parser.add_argument("--part", choices=("table", "agent", "outage"), default="table")
    parser.add_argument("--via", choices=("zenoh", "dds"), default="zenoh",
                        help="--part agent: the agent's link to the stock robot")  # fmt: skip
    parser.add_argument(
        "--runs",
        type=int,
        default=1,
        help="--part agent: runs (median and spread of the worst joint)",
    )
    parser.add_argument(
        "--console-delay-ms",
        type=float,
        default=0.0,
        help="--part agent: the console's link to the agent, one way [ms]",
    )
    parser.add_argument("--console-jitter-ms", type=float, default=0.0,
                        help="--part agent: ± that delay [ms]")  # fmt: skip
    args = parser.parse_args(argv)
    if args.part == "table":
        table = placement_table(args.scenario, args.seconds)
        for figure in placement_figures(table):
            print(
                f"{figure.value:.3e} rad  {figure.ratio:7.3f}×  {figure.name}  {figure.goal or ''}"
            )
    elif args.part == "agent":
        worst = []
        for run in range(args.runs):
            result = agent_figures(args.scenario, args.seconds, via=args.via, baselines=run == 0,
                                   console_delay_s=args.console_delay_ms / 1e3,
                                   console_jitter_s=args.console_jitter_ms / 1e3)  # fmt: skip
            if run == 0:
                base = result
            worst.append(float(np.max(result["rms"])))
            print(json.dumps({k: np.asarray(v).tolist() for k, v in result.items()}))
        done = [w for w in worst if np.isfinite(w)]  # a run stopped (saturation) has none
        spread = f"{max(done) / min(done):.2f}" if done else "-"
        print(f"worst-joint RMS over {args.runs} runs via {args.via} ({args.runs - len(done)} "
              f"stopped): median {np.median(done) if done else float('nan'):.3g} rad, max/min "
              f"{spread}; in-process "
              f"{np.max(base['in_process']):.3g}, with {base['delay_periods']} periods' delay "
              f"{np.max(base['in_process_delayed']):.3g}")  # fmt: skip
    else:
        print(json.dumps(outage_run(), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
