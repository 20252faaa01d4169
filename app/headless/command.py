"""`ductbot headless`: the control loop with no browser — metrics, figures and a log out.

The same `ControlLoop`, controller, plant and reference code as the console, stepped as fast as
the machine allows at a fixed control period (sim time, not wall time): `app.headless.simulate`
runs it, `app.headless.outputs` writes what it recorded, `app.headless.compare` runs the comparison
table.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from app.formats.gains import load_gains_file
from app.formats.paths import PathFileError, load_duct, plan_path_file
from app.formats.scenario import Scenario, ScenarioError, load_scenario
from app.headless.compare import run_compare, variant_of, with_disturbance_toggled
from app.headless.outputs import rms_per_joint, write_outputs
from app.headless.simulate import compile_headless_ahead, preflight, simulate
from app.link_options import link_spec
from app.loop.assembly import compile_ahead
from app.loop.history import HISTORY_RATE_HZ
from app.loop.onboard_protocol import REFUSED
from app.loop.onboard_runner import OnboardRunner
from bridge.interface import LinkLostError
from bridge.wire import WireError
from bridge.zenoh_client import ms_text
from bridge.zenoh_session import ZenohConfigError
from controller.exceptions import ControllerError
from robot_description import Q1_JOINT_NAMES, DuctRobot


def main(args) -> int:
    """Entry point of `ductbot headless` (args from app.cli)."""
    try:
        scenario, duct = _scenario_of(args)
        if args.compare:
            variants = {
                f"{c}-{d}": variant_of(scenario, c, d)
                for c in ("arc", "baseline")
                for d in ("on", "off")
            }
        else:
            variants = {"run": scenario}
        for variant in variants.values():
            preflight(variant)
    except (ScenarioError, ControllerError, PathFileError) as error:
        print(f"ductbot headless: {error}", file=sys.stderr)
        return 2

    out = Path(args.out) if args.out else Path("runs") / scenario.name
    unwritable = _unwritable(out)
    if unwritable:
        print(f"ductbot headless: --out {out}: {unwritable}", file=sys.stderr)
        return 2
    progress = not args.quiet
    remote = getattr(args, "robot", "sim") == "zenoh"
    engine = getattr(args, "engine", "compiled")
    if engine == "compiled" and not remote:  # a first compile is waited for, and says so
        compile_headless_ahead(
            scenario, "ductbot headless", hint="; --engine python runs without it"
        )
    if args.compare:
        return run_compare(scenario, variants, out)

    if remote and getattr(args, "control", "onboard") == "onboard":
        return _run_onboard(scenario, args, out)
    if remote:
        return _run_remote(scenario, args, out, progress)
    return _run_in_process(scenario, args, out, progress, engine, duct)


def _scenario_of(args) -> tuple[Scenario, object]:
    """(the scenario the options ask for, the duct it runs in or None): the scenario file or
    packaged name, a gains file's gains over its own (`ductbot tune`'s gains.toml), a --path
    planned in the --layout's duct (whose coverage the run then records), then --controller,
    --disturbance, --rate and --substeps."""
    duct = None
    scenario = load_scenario(args.scenario)
    if getattr(args, "gains", None):
        scenario = dataclasses.replace(scenario, gains=load_gains_file(args.gains))
    if getattr(args, "path", None):
        scenario = scenario.with_path(plan_path_file(args.path, getattr(args, "layout", None)))
        duct = load_duct(getattr(args, "layout", None))
    scenario = scenario.with_overrides(
        controller=args.controller,
        disturbance=args.disturbance,
        rate_hz=args.rate,
        plant_substeps=args.substeps,
        command_delay_periods=getattr(args, "command_delay", None),
        predict_delay=getattr(args, "predict_delay", None),
    )
    return scenario, duct


def _run_in_process(scenario: Scenario, args, out: Path, progress: bool, engine: str,
                    duct) -> int:  # fmt: skip
    """The scenario's loop on the simulated plant in this process, and its companion run
    with d(t) toggled (the figures' overlay) unless --no-overlay; the outputs, and a summary."""
    run = simulate(scenario, progress=progress, engine=engine)
    companion = (
        None
        if args.no_overlay
        else simulate(with_disturbance_toggled(scenario), progress=progress, engine=engine)
    )
    try:
        result = write_outputs(run, out, companion=companion, duct=duct)
    except OSError as error:
        print(f"ductbot headless: cannot write {out}/metrics.json: {error}", file=sys.stderr)
        return 1
    rms = np.array(result["rms_error_after_transient"])
    print(
        f"{scenario.name}: {scenario.controller}, d(t) {scenario.disturbance_kind}, "
        f"{scenario.rate_hz:g} Hz, {result['duration_s']:g} s in {result['wall_s']:.1f} s "
        f"(×{result['real_time_factor']:.1f} real time, {run.extra['engine']} loop)"
    )
    print(
        f"RMS error after {scenario.transient_s:g} s [rad]: "
        + ", ".join(f"{n} {v:.2e}" for n, v in zip(Q1_JOINT_NAMES, rms, strict=True))
    )
    print(
        f"brush tip error after {scenario.transient_s:g} s: RMS "
        f"{1e3 * result['brush_rms_error_m']:.2f} mm, "
        f"max {1e3 * result['brush_max_error_m']:.2f} mm"
    )
    if run.diverged:
        print(f"DIVERGED: {run.divergence_reason}")
    log = "" if "log.mcap" in result["outputs_failed"] else ", log.mcap"
    print(f"wrote {out}/metrics.json{log} and {len(result['figures'])} figures")
    incomplete = _say_outputs_failed(result, out)
    return 1 if run.diverged or incomplete else 0


def _unwritable(out: Path) -> str:
    """Why the output directory cannot be written ("" if it can), asked before the run: an
    existing file, or a parent where no directory can be made."""
    if out.exists():
        return "" if out.is_dir() and os.access(out, os.W_OK) else "not a writable directory"
    parent = out.parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        return f"cannot be made: {parent} is not a writable directory"
    return ""


def _say_outputs_failed(result: dict, out: Path) -> bool:
    """One line on stderr naming the outputs that were not written and why (metrics.json's
    `outputs_failed`); whether there were any (the run then exits 1: incomplete outputs)."""
    failed = result.get("outputs_failed") or {}
    if failed:
        what = "; ".join(f"{name} ({why})" for name, why in failed.items())
        print(
            f"ductbot headless: not written in {out}: {what}; the other outputs are there",
            file=sys.stderr,
        )
    return bool(failed)


def _run_onboard(scenario: Scenario, args, out: Path) -> int:
    """`--robot zenoh --control onboard`: the loop runs on the robot side (`app.robot.onboard`);
    this side sends the scenario's controller and gains, starts, waits for its duration on the
    robot's clock, and writes metrics.json from the status's 100 Hz history (the errors and
    torques per joint; no figures or MCAP log: the 1 kHz signals stay on the robot side). The
    reference: a `--path` goes over (sampled, `app.robot.onboard`); otherwise the robot side's
    scenario's (`ductbot robot --scenario …`)."""
    try:
        runner = OnboardRunner(
            scenario, link_spec(args), history_s=scenario.duration_s + 5.0, wait=False
        )
        runner.wait_started(timeout_s=30.0)
    except (WireError, ZenohConfigError, RuntimeError) as error:
        print(f"ductbot headless: {error}", file=sys.stderr)
        return 2
    try:
        if _estopped_untouched(runner, args):
            return 1
        snapshot, history, onboard, link = _onboard_run(runner, scenario)
    finally:
        runner.close()
    return _write_onboard_metrics(scenario, out, snapshot, history, onboard, link)


def _estopped_untouched(runner: OnboardRunner, args) -> bool:
    """Whether the robot side is e-stopped and nothing may start (said on stderr): an E-STOP
    is reset only deliberately (--reset-estop, or Reset in the console in control)."""
    robot_mode = (runner.snapshot().link or {}).get("robot", {}).get("mode")
    if robot_mode == "estopped" and not getattr(args, "reset_estop", False):
        print(
            "ductbot headless: the robot side is e-stopped — nothing started. An E-STOP is "
            "reset only deliberately: Reset in the console in control, or --reset-estop",
            file=sys.stderr,
        )
        return True
    return False


def _onboard_run(runner: OnboardRunner, scenario: Scenario) -> tuple:
    """The scenario's run on the robot side: (the last snapshot, the status's history, the
    onboard loop's figures, the link's) once it ran its duration on the robot's clock, was
    e-stopped or stopped on an error (a refusal, shown, does not end it)."""
    runner.rearm()  # running is the operator's go-ahead (after an earlier console's loss;
    # on an e-stopped robot it takes control but leaves the E-STOP, which only a Reset
    # clears: with --reset-estop, the next line, the deliberate reset)
    runner.reset()
    runner.set_controller(scenario.controller)
    runner.set_gains(scenario.gains)
    if hasattr(scenario.reference, "sketch"):  # --path: the plan goes over, sampled
        runner.run_path(scenario.reference)
    runner.start()
    snapshot = runner.wait_for(
        lambda s: (
            s.sim_t_s >= scenario.duration_s
            or s.estopped
            or (s.error and not s.error.startswith(REFUSED))
        ),
        timeout=scenario.duration_s * 3 + 30.0,
    )
    runner.stop()
    time.sleep(0.2)
    history, onboard = runner.history(), dict(runner.onboard)
    link = runner.snapshot().link
    return snapshot, history, onboard, link


def _write_onboard_metrics(scenario: Scenario, out: Path, snapshot, history: dict,
                           onboard: dict, link: dict) -> int:  # fmt: skip
    """metrics.json of an onboard run, from its 100 Hz history (RMS error after the
    transient, max error and torque RMS per joint), and a summary; exit 1 if it stopped on an
    error or an E-STOP."""
    error = "" if snapshot.error.startswith(REFUSED) else snapshot.error  # a refusal is shown
    if not len(history["t"]):
        print(f"ductbot headless: the robot side ran nothing: {snapshot.error}", file=sys.stderr)
        return 1
    rms = rms_per_joint(history["e"][history["t"] >= scenario.transient_s])
    result = {
        "scenario": scenario.name,
        "control": "onboard",
        "duration_s": float(history["t"][-1]),
        "rms_error_after_transient": rms,
        "max_abs_error": np.abs(history["e"]).max(axis=0).tolist(),
        "tau_rms_Nm": rms_per_joint(history["tau"]),
        "history_rate_hz": HISTORY_RATE_HZ,
        "error": error,
        "link": {"robot": link["robot"], "onboard": onboard},
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / "metrics.json").write_text(json.dumps(result, indent=2) + "\n")
    print(
        f"{scenario.name} onboard: {result['duration_s']:.1f} s on the robot side; RMS error "
        f"after {scenario.transient_s:g} s [rad]: " + ", ".join(f"{v:.2e}" for v in rms)
    )
    print(f"wrote {out}/metrics.json")
    if error:
        print(f"STOPPED: {error}")
    return 1 if error or snapshot.estopped else 0


def _run_remote(scenario: Scenario, args, out: Path, progress: bool) -> int:
    """`--robot zenoh`: the scenario's loop against a robot serving the wire."""
    compile_ahead(scenario, "ductbot headless")  # before the link: no stall in the first period
    spec = link_spec(args)
    try:
        session, robot = spec.open(DuctRobot.load(), timeout_s=10.0)
    except (WireError, ZenohConfigError, LinkLostError) as error:
        print(f"ductbot headless: {error}", file=sys.stderr)
        return 2
    with session:
        run = simulate(scenario, progress=progress, remote=robot)
        figures = robot.link_figures()
        run.extra["link"] = {"robot": figures.pop("robot"), "controller": figures}
        robot.close()
    try:
        result = write_outputs(run, out)
    except OSError as error:
        print(f"ductbot headless: cannot write {out}/metrics.json: {error}", file=sys.stderr)
        return 1
    link = result.get("link", {}).get("robot", {})
    print(
        f"{scenario.name} over Zenoh ({spec.profile}): {result['duration_s']:g} s; RMS error after "
        f"{scenario.transient_s:g} s [rad]: "
        + ", ".join(f"{v:.2e}" for v in result["rms_error_after_transient"])
        + f"; round trip p50 {ms_text(link.get('rtt_ms_p50'))} ms, "
        f"p99 {ms_text(link.get('rtt_ms_p99'))} ms"
    )
    if run.diverged:
        print(f"STOPPED: {run.divergence_reason}")
    incomplete = _say_outputs_failed(result, out)
    return 1 if run.diverged or incomplete else 0
