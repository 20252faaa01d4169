"""`ductbot robot --sim`: the simulated plant as its own process, serving the Zenoh wire.

The same `SimulatedPlant` as in-process, built from the same scenario options (friction,
disturbance, payload, initial state); `bridge.zenoh_robot.RobotNode` does the serving and the
link safety. Runs until Ctrl-C / SIGTERM (or --duration).
"""

from __future__ import annotations

import math
import signal
import sys
import threading


def main(args) -> int:
    from app.assembly import build_plant, warm_up_compiled
    from app.compiled_code import LOOP, is_cached
    from app.scenario import ScenarioError, load_scenario
    from bridge.wire import Wire, WireError
    from bridge.zenoh_robot import RobotNode
    from bridge.zenoh_session import DEFAULT_ENDPOINT, ZenohConfigError, make_config, open_session
    from robot_description import Q1_JOINT_NAMES

    if not args.sim:
        print(
            "ductbot robot: only --sim is built in; a real robot serves the wire itself "
            "(README 'The Zenoh wire')",
            file=sys.stderr,
        )
        return 2
    answer_wait = getattr(args, "answer_wait", 0.6)
    if not (math.isfinite(answer_wait) and 0.0 < answer_wait <= 0.95):
        print(
            f"ductbot robot: --answer-wait must be in (0, 0.95], got {answer_wait}", file=sys.stderr
        )
        return 2
    try:
        scenario = load_scenario(args.scenario)
        wire = Wire(args.profile, args.namespace, args.domain)
        config = make_config(
            listen=args.listen or ([] if args.connect else [DEFAULT_ENDPOINT]),
            connect=args.connect or [],
            config_file=args.zenoh_config,
        )
    except (ScenarioError, WireError, ZenohConfigError) as error:
        print(f"ductbot robot: {error}", file=sys.stderr)
        return 2
    background = None
    if is_cached(LOOP):
        warm_up_compiled(scenario)  # from the disk cache: no stall in the first period
        plant = build_plant(scenario)
    else:  # a first run on this machine: serve at once on Python, compiled when it is ready
        plant = build_plant(scenario, engine="pinocchio")
        background = _swap_when_compiled(scenario, plant)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        session = open_session(config)
    except ZenohConfigError as error:
        print(f"ductbot robot: {error}", file=sys.stderr)
        return 2
    with session:
        node = RobotNode(
            plant,
            session,
            wire,
            joint_names=Q1_JOINT_NAMES,
            rate_hz=scenario.rate_hz,
            lockstep=args.lockstep,
            answer_wait=answer_wait,
        )
        print(
            f"ductbot robot: simulated robot ({scenario.name}) serving {wire.profile} keys "
            f"{wire.joint_states()} / {wire.commands()} at {scenario.rate_hz:g} Hz"
            + (" (lockstep)" if args.lockstep else "")
            + (f"; plant on Python, {background.status()}" if background else ""),
            flush=True,
        )
        try:
            node.run(stop, duration_s=args.duration)
        except KeyboardInterrupt:
            pass
        finally:
            node.close()
            if background is not None:
                background.close()
    return 0


def _swap_when_compiled(scenario, plant):
    """Start a `BackgroundCompile`; a thread swaps the plant to the compiled period when it is
    ready (at the start of a period: `SimulatedPlant.use_engine`) and says so."""
    from app.assembly import background_compile

    background = background_compile(scenario)

    def swap():
        while not background.ready.wait(0.5):
            if background.phase == "failed":
                print(f"ductbot robot: {background.status()}", file=sys.stderr, flush=True)
                return
        plant.use_engine("compiled")
        print(f"ductbot robot: plant on the compiled engine ({background.status()})", flush=True)

    threading.Thread(target=swap, name="ductbot-engine-swap", daemon=True).start()
    return background
