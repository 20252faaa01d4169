"""`ductbot bench`: performance figures, each measured against a bare baseline in the same run.

Timing on a shared machine is noisy, so every timed figure is the median of several repeats and is
reported with a baseline measured in the same process a moment earlier; compare the ratios.

Figures so far (issue #2; issue #7 adds the closed loop, the live loop, the link and the browser):
- the cost of one reduced-dynamics call (M̄, C̄, Ḡ) and one forward-dynamics call, against the bare
  Pinocchio algorithms they wrap;
- the cost of one plant step at 1 kHz for 1, 2 and 4 RK4 sub-steps, against a bare Pinocchio RK4
  step (crba + nle + Cholesky, no friction, disturbance or checks), and its real-time factor;
- the integration error of a stiff closed loop for 1, 2 and 4 sub-steps against 64.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import json
import math
import os
import platform
import statistics
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np
import pinocchio as pin
from scipy.linalg.lapack import dposv

from bridge.disturbance import PaperDisturbance
from bridge.friction import PaperFriction
from bridge.interface import RobotState
from bridge.sim_accuracy import substep_errors
from bridge.sim_plant import SimulatedPlant
from robot_description import Q1_JOINT_NAMES, DuctRobot


@dataclass
class Figure:
    name: str
    value: float
    unit: str
    baseline: float | None = None
    ratio: float | None = None
    goal: str | None = None
    met: bool | None = None


def time_per_call_us(fn: Callable[[], object], calls: int, repeats: int = 5) -> float:
    """Median over `repeats` of the mean time of `calls` calls [µs]."""
    fn()  # warm up
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(calls):
            fn()
        samples.append((time.perf_counter() - start) / calls * 1e6)
    return statistics.median(samples)


def bare_rk4_step(robot: DuctRobot, substeps: int, dt_s: float) -> Callable[[], None]:
    """A bare Pinocchio RK4 plant step: the same state and equations, nothing else."""
    model, data, S_v = robot.model, robot.data, robot.S_v
    r, R = robot.wheel_radius_m, robot.wheel_separation_m
    q_pin = pin.neutral(model)
    root = model.joints[model.getJointId("root_joint")].idx_q
    arm_q = [
        model.joints[model.getJointId(n)].idx_q for n in ("arm_joint1", "arm_joint2", "arm_joint3")
    ]
    tau = np.array([0.5, -0.3, 0.2, 1.0, 0.4])
    x = np.array([0.1, -0.2, 0.3, 0, 0, 0.2, 0.5, -0.3, 1.0, 2.0, 1.0, 0.0, 3.0])
    h = dt_s / substeps
    lower = np.tril_indices(model.nv, -1)

    def f(x):
        q_pin[root : root + 4] = (x[0], x[1], np.cos(x[2]), np.sin(x[2]))
        q_pin[arm_q] = x[5:8]
        dq1 = x[8:13]
        M = pin.crba(model, data, q_pin)
        M[lower] = M.T[lower]
        nle = pin.nonLinearEffects(model, data, q_pin, S_v @ dq1)
        ddq1 = dposv(S_v.T @ M @ S_v, tau - S_v.T @ nle)[1]
        v = r / 2 * (dq1[0] + dq1[1])
        return np.concatenate(
            [(v * np.cos(x[2]), v * np.sin(x[2]), r / R * (dq1[1] - dq1[0])), dq1, ddq1]
        )

    def step():
        y = x
        for _ in range(substeps):
            k1 = f(y)
            k2 = f(y + h / 2 * k1)
            k3 = f(y + h / 2 * k2)
            k4 = f(y + h * k3)
            y = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)

    return step


def measure(quick: bool) -> list[Figure]:
    calls = 2000 if quick else 20000
    robot = DuctRobot.load()
    q = np.array([0.3, 0.2, 0.5, 0.1, 0.4, -0.3])
    dq1 = np.array([1.0, 2.0, 0.5, -0.3, 0.7])
    q_pin = robot.pin_configuration(q).copy()
    v = robot.S_v @ dq1
    model, data = robot.model, robot.data
    figures = []

    bare = time_per_call_us(
        lambda: (
            pin.crba(model, data, q_pin),
            pin.computeCoriolisMatrix(model, data, q_pin, v),
            pin.computeGeneralizedGravity(model, data, q_pin),
        ),
        calls,
    )
    value = time_per_call_us(lambda: robot.reduced_dynamics(q, dq1), calls)
    figures.append(Figure("reduced_dynamics call (M̄, C̄, Ḡ)", value, "µs", bare, value / bare))

    bare = time_per_call_us(
        lambda: (pin.crba(model, data, q_pin), pin.nonLinearEffects(model, data, q_pin, v)), calls
    )
    tau = np.ones(5)
    value = time_per_call_us(lambda: robot.forward_dynamics(q, dq1, tau), calls)
    figures.append(Figure("forward_dynamics call (q̈1)", value, "µs", bare, value / bare))

    dt_s = 1e-3
    start = RobotState(0.0, [0.1, -0.2, 0.3], [0, 0, 0.2, 0.5, -0.3], [1, 2, 1, 0, 3])
    for substeps in (1, 2, 4):
        plant = SimulatedPlant(
            friction=PaperFriction.from_robot(robot),
            disturbance=PaperDisturbance(),
            substeps=substeps,
            initial_state=start,
        )
        plant.send_torque([0.5, -0.3, 0.2, 1.0, 0.4])
        step_calls = max(200, calls // (10 * substeps))
        bare = time_per_call_us(bare_rk4_step(DuctRobot.load(), substeps, dt_s), step_calls)
        value = time_per_call_us(lambda plant=plant: plant.step(dt_s), step_calls)
        figures.append(
            Figure(
                f"plant step, 1 kHz, {substeps} RK4 sub-step(s)", value, "µs", bare, value / bare
            )
        )
        figures.append(
            Figure(f"plant real-time factor, {substeps} sub-step(s)", dt_s * 1e6 / value, "×")
        )

    for substeps, error in substep_errors((1, 2, 4), seconds=0.5 if quick else 1.0).items():
        figures.append(
            Figure(f"stiff-loop state error, {substeps} sub-step(s) vs 64", error, "rad")
        )
    return figures


def _goal(figure: Figure, met: bool, goal: str) -> Figure:
    figure.goal, figure.met = goal, bool(met)
    return figure


def measure_headless(quick: bool) -> list[Figure]:
    """1. The paper scenario at 1 kHz on one core: real-time factor (the compiled loop, and the
    Python loop as its baseline); one closed-loop step (controller + plant) against a bare
    Pinocchio RK4 plant step timed in this process, and against the compiled plant period alone.
    The compiled code is warmed up first (its one-off compile, cached on disk, is a figure)."""
    from app.scenario import load_scenario
    from app.simulate import simulate

    scenario = load_scenario("paper")
    seconds = 5.0 if quick else 20.0
    scenario = dataclasses.replace(scenario, duration_s=seconds)
    started = time.perf_counter()
    simulate(dataclasses.replace(scenario, duration_s=0.01))  # compile (or load the cache)
    warm_up_s = time.perf_counter() - started
    bare_us = time_per_call_us(
        bare_rk4_step(DuctRobot.load(), scenario.plant_substeps, 1e-3), 500 if quick else 2000
    )
    run = simulate(scenario)
    python_run = simulate(dataclasses.replace(scenario, duration_s=seconds / 5), engine="python")
    step_us = run.wall_s / len(run.t) * 1e6
    python_step_us = python_run.wall_s / len(python_run.t) * 1e6
    factor = seconds / run.wall_s
    plant_us = compiled_plant_period_us(scenario, 500 if quick else 2000)
    return [
        Figure("compiled code: first load in this process (compile or disk cache)", warm_up_s, "s"),
        _goal(
            Figure(
                f"headless paper scenario, {seconds:g} s at 1 kHz (compiled loop; baseline: "
                "the Python loop)",
                factor,
                "× real time",
                1e6 / python_step_us / 1e3,
                factor / (1e3 / python_step_us),
            ),
            factor >= 50,
            "≥ 50×",
        ),
        _goal(
            Figure(
                "closed-loop step (controller + plant)", step_us, "µs", bare_us, step_us / bare_us
            ),
            step_us / bare_us <= 2,
            "≤ 2× bare RK4 step",
        ),
        Figure(
            "closed-loop step vs the compiled plant period alone",
            step_us,
            "µs",
            plant_us,
            step_us / plant_us,
        ),
    ]


def compiled_plant_period_us(scenario, calls: int) -> float:
    """The compiled plant period (`bridge.plant_compiled.rk4_period`) from Python [µs]."""
    from app.assembly import build_plant

    plant = build_plant(scenario)
    plant.send_torque(np.array([0.5, -0.3, 0.2, 1.0, 0.4]))
    state = plant.true_state()

    def period():
        plant.step(1e-3)
        if plant.t_s > 1.0:
            plant.reset(state)

    return time_per_call_us(period, calls)


def measure_live(quick: bool, soak_s: float) -> list[Figure]:
    """2, 4, 5. The console's loop with two Chromium clients, plots in the browser, memory."""
    from app.bench_live import idle_loop, live_loop

    seconds = 8.0 if quick else 60.0
    idle = idle_loop(min(seconds, 10.0))
    live = live_loop(seconds, clients=2, soak_s=soak_s)
    if "error" in live:
        return [Figure(f"live loop: {live['error']}", float("nan"), "")]
    p99_goal = max(0.3, 1.5 * idle["p99_ms"])
    figures = [
        Figure(
            f"live loop p50 period error ({seconds:g} s, 2 Chromium)",
            live["p50_ms"],
            "ms",
            idle["p50_ms"],
            live["p50_ms"] / max(idle["p50_ms"], 1e-9),
        ),
        _goal(
            Figure(
                "live loop p99 period error",
                live["p99_ms"],
                "ms",
                idle["p99_ms"],
                live["p99_ms"] / max(idle["p99_ms"], 1e-9),
            ),
            live["p99_ms"] <= p99_goal,
            f"≤ {p99_goal:.2f} ms",
        ),
        _goal(
            Figure(
                "live loop missed periods (baseline: the idle loop alone)",
                100 * live["missed_fraction"],
                "%",
                100 * idle["missed_fraction"],
            ),
            live["missed_fraction"] <= 0.001,
            "≤ 0.1 %",
        ),
        Figure(
            "idle 1 kHz loop beside it, same priority ("
            + live["idle_beside"]["priority"]
            + ") and load: missed periods",
            100 * live["idle_beside"]["missed_fraction"],
            "%",
        ),
        Figure(
            "idle loop beside it: p99 period error",
            live["idle_beside"]["p99_ms"],
            "ms",
        ),
        _goal(
            Figure("console GUI-side CPU share", 100 * live["gui_cpu_share"], "% of a core"),
            live["gui_cpu_share"] <= 0.5,
            "≤ 50 %",
        ),
        _goal(
            Figure(
                "plot updates applied in the browser (slowest plot, 3D view on; baseline: "
                "sent by the console)",
                live["plot_updates_per_s"],
                "Hz",
                live["plot_updates_sent_per_s"],
                live["plot_updates_per_s"] / max(live["plot_updates_sent_per_s"], 1e-9),
            ),
            live["plot_updates_per_s"] >= 20,
            "≥ 20 Hz",
        ),
    ]
    plots_only = live_loop(8.0 if quick else 20.0, clients=1, view_3d=False)
    if "error" not in plots_only:
        figures.append(
            _goal(
                Figure(
                    "plot updates applied in the browser (slowest plot, 3D view off)",
                    plots_only["plot_updates_per_s"],
                    "Hz",
                    plots_only["plot_updates_sent_per_s"],
                    plots_only["plot_updates_per_s"]
                    / max(plots_only["plot_updates_sent_per_s"], 1e-9),
                ),
                plots_only["plot_updates_per_s"] >= 20,
                "≥ 20 Hz",
            )
        )
    if soak_s > 0:
        growth = live["rss_after_mb"] - live["rss_before_mb"]
        figures.append(
            _goal(
                Figure(
                    f"console RSS growth over a {soak_s:g} s soak",
                    growth,
                    "MB",
                    live["rss_before_mb"],
                ),
                growth <= 10 * soak_s / 600,
                f"≤ {10 * soak_s / 600:.1f} MB",
            )
        )
    return figures


def measure_link(quick: bool) -> list[Figure]:
    """3. State → command round trip over Zenoh with `ductbot robot --sim`, against a bare
    zenoh-python echo between two processes with the same configuration (alternating rounds)."""
    from app.link_bench import compare

    result = compare(seconds=2.0 if quick else 5.0, rounds=2 if quick else 3)
    ours, echo = result["ductbot"], result["bare_echo"]
    return [
        _goal(
            Figure(
                "link round trip, median",
                ours["median_ms"],
                "ms",
                echo["median_ms"],
                result["ratio"]["median_ms"],
            ),
            result["ratio"]["median_ms"] <= 1.5,
            "≤ 1.5× bare echo",
        ),
        _goal(
            Figure(
                "link round trip, p99",
                ours["p99_ms"],
                "ms",
                echo["p99_ms"],
                result["ratio"]["p99_ms"],
            ),
            result["ratio"]["p99_ms"] <= 1.5,
            "≤ 1.5× bare echo",
        ),
        *closed_loop_figures(quick),
    ]


def closed_loop_figures(quick: bool) -> list[Figure]:
    """The paper scenario closed over Zenoh in real time against in-process (issue #6's goal
    ≤ 1.2×), at the simulated robot's default answer wait and at 0.9 of a period."""
    from app.link_bench import closed_loop_over_wire

    figures = []
    for answer_wait in (0.6,) if quick else (0.6, 0.9):
        result = closed_loop_over_wire(6.0 if quick else 20.0, answer_wait)
        j = int(np.argmax(result["ratio"]))  # the joint the link hurts most
        worst = result["ratio"][j]
        figures.append(
            _goal(
                Figure(
                    f"paper scenario over Zenoh in real time, answer wait {answer_wait:g} "
                    f"period: RMS error of {Q1_JOINT_NAMES[j]} (baseline: in-process; robot: "
                    f"{result['robot'].get('zero_torque_periods', '?')} zero-torque periods of "
                    f"{result['robot'].get('states_published', '?')})",
                    result["rms_remote"][j],
                    "rad",
                    result["rms_local"][j],
                    worst,
                ),
                worst <= 1.2 and not result["diverged"],
                "≤ 1.2× in-process",
            )
        )
    return figures


def measure_start_up(quick: bool, browser_reason: str | None) -> list[Figure]:
    """Time to controls (console) and to state on the wire (robot), cold and warm, and the
    engine swap (`app.bench_start`). With Chromium the console's figure is to Start moving the
    robot in a page; without, to the console's own ready line."""
    from app.assembly import compile_ahead
    from app.bench_start import console_start, engine_swap, robot_start
    from app.scenario import load_scenario

    compile_ahead(load_scenario("paper"), "ductbot bench")  # "warm" is this machine's cache
    figures = []
    playwright = browser = None
    if browser_reason is None:
        from playwright.sync_api import sync_playwright

        from app.bench_live import LAUNCH_ARGS, chromium_path

        playwright = sync_playwright().start()
        browser = playwright.chromium.launch(executable_path=chromium_path(), args=LAUNCH_ARGS)
    try:
        for cold, goal_s in ((True, 15.0), (False, 5.0)):
            cache = "cold (empty) compile cache" if cold else "warm compile cache"
            result = console_start(
                cold, browser=browser, wait_swap_s=0 if quick or not cold else 300
            )
            if "error" in result:
                figures.append(Figure(f"console start, {cache}: {result['error']}", math.nan, ""))
                continue
            figures.append(Figure(f"console start, {cache}: port open", result["port_s"], "s"))
            ready = Figure(
                f"console start, {cache}: ready line (loop running, panels built)",
                result["ready_s"],
                "s",
            )
            if "controls_s" in result:
                figures.append(ready)
                figures.append(
                    Figure(
                        f"console start, {cache}: the page's first status text",
                        result["page_status_s"],
                        "s",
                    )
                )
                controls = Figure(
                    f"time to controls, {cache} (command → Start clicked in Chromium moved the "
                    "robot)",
                    result["controls_s"],
                    "s",
                )
                figures.append(_goal(controls, controls.value <= goal_s, f"≤ {goal_s:g} s"))
            else:
                ready.name = f"time to controls, {cache} (the console's ready line; no Chromium)"
                figures.append(_goal(ready, ready.value <= goal_s, f"≤ {goal_s:g} s"))
            if result.get("swap_s") is not None:
                figures.append(
                    Figure(
                        f"console start, {cache}: on the compiled engine (background compile)",
                        result["swap_s"],
                        "s",
                    )
                )
    finally:
        if browser is not None:
            browser.close()
            playwright.stop()
    for cold, goal_s in ((True, 15.0), (False, 5.0)):
        cache = "cold (empty) compile cache" if cold else "warm compile cache"
        result = robot_start(cold)
        if "error" in result:
            figures.append(Figure(f"robot --sim start, {cache}: {result['error']}", math.nan, ""))
            continue
        state = Figure(
            f"robot --sim, {cache}: command → first state on the wire", result["state_s"], "s"
        )
        figures.append(_goal(state, state.value <= goal_s, f"≤ {goal_s:g} s"))
    swap = engine_swap()
    if "error" in swap:
        figures.append(Figure(f"engine swap: {swap['error']}", math.nan, ""))
        return figures
    diff = Figure(
        "engine swap in the running console loop: largest τ change it makes (compiled vs "
        "Python law, same state)",
        swap["tau_engine_diff_Nm"],
        "N·m",
    )
    figures += [
        _goal(diff, diff.value <= 1e-9, "≤ 1e-9 N·m"),
        Figure(
            "engine swap: torque step of that period (the trajectory's own)",
            swap["tau_step_Nm"],
            "N·m",
        ),
        Figure(
            "engine swap: loading the cached compiled code in the loop process", swap["load_s"], "s"
        ),
        Figure("engine swap: the swap itself, between two periods", swap["swap_ms"], "ms"),
        Figure(
            "engine swap: missed periods, start to 1 s after the swap (baseline: as long after)",
            swap["missed_to_swap"],
            "periods",
            swap["missed_after"],
        ),
    ]
    return figures


def machine() -> dict[str, object]:
    return {
        "node": platform.node(),
        "machine": platform.machine(),
        "python": platform.python_version(),
        "cpus": os.cpu_count(),
        "pinocchio": pin.__version__,
    }


def format_table(figures: list[Figure]) -> str:
    def fmt(x):
        return "" if x is None else f"{x:.4g}"

    rows = [("figure", "value", "unit", "baseline", "ratio", "goal", "met")]
    rows += [
        (
            f.name,
            fmt(f.value),
            f.unit,
            fmt(f.baseline),
            fmt(f.ratio),
            f.goal or "",
            "" if f.met is None else ("yes" if f.met else "NO"),
        )
        for f in figures
    ]
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
    return "\n".join(
        "  ".join(cell.ljust(w) for cell, w in zip(row, widths, strict=True)).rstrip()
        for row in rows
    )


def run_bench(*, quick: bool, json_path: str | None, soak_s: float = 0.0) -> int:
    from app.bench_live import browser_unavailable_reason

    started = time.perf_counter()
    browser_reason = browser_unavailable_reason()
    skipped = []
    figures = measure(quick)
    figures += measure_headless(quick)
    figures += measure_link(quick)
    figures += measure_start_up(quick, browser_reason)
    if browser_reason is None:
        figures += measure_live(quick, soak_s)
    else:
        skipped.append(
            {
                "figures": "live loop with Chromium clients, plots in the browser, GUI CPU "
                "share, RSS soak; time to controls by a click in Chromium",
                "reason": browser_reason,
            }
        )
    print(format_table(figures))
    for skip in skipped:
        print(f"\nskipped: {skip['figures']} — {skip['reason']}")
    print(f"\n({'quick' if quick else 'full'} bench, {time.perf_counter() - started:.1f} s)")
    if json_path:
        report = {
            "figures": [asdict(f) for f in figures],
            "skipped": skipped,
            "machine": machine(),
            "date": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        }
        with open(json_path, "w") as handle:
            json.dump(report, handle, indent=2)
        print(f"wrote {json_path}")
    return 0
