"""The robot side's one way out: SIGINT, SIGTERM, `--duration` or an exception end the same way —
the controlled stop, parking, zero torque, then exit — within `WAY_OUT_S`, each step printed and
journalled.

Used by `bridge.zenoh_robot.RobotNode.run`. The steps run the node's own periods
(`RobotNode.step_period`), so an E-STOP meanwhile still lands (zero at once), the control key is
still read and the states still go out. A robot in this process (`robot --sim`: the plant ends
with it) only says so; zero torque is the last step in every case, repeated until the robot
reports it (a paced robot) or for a second.
"""

from __future__ import annotations

import sys
import time

import numpy as np

from bridge.zenoh_session import POLL_S

WAY_OUT_S = 30.0  # the way out's whole bound: the stop, parking (≈ 10 s), zero torque
WAY_OUT_STOP_S = 1.5  # of which the controlled stop at most (it ends once the arm is at rest)
# a paced robot's states gone this long: it ended (or its link did) — nothing left to stop or
# park, only the zero to send (the agent used to park for the whole WAY_OUT_S against a stock
# robot that had ended first)
GONE_S = 0.5


def way_out(node, why: str) -> None:
    """Take `node` (a `RobotNode`) out (module docstring): the controlled stop (at most
    WAY_OUT_STOP_S, until the arm is at rest), then parking (`LinkGuard.park`), then zero
    torque — within WAY_OUT_S in all."""
    node.exiting = why
    started = time.monotonic()
    deadline = started + WAY_OUT_S
    guard = node.guard

    def say(step: str) -> None:
        print(f"ductbot robot: way out ({why}): {step}", file=sys.stderr, flush=True)
        node.journal.write("way_out", why=why, step=step,
                           after_s=round(time.monotonic() - started, 3))  # fmt: skip

    if node.onboard is not None and node.onboard.active:
        node.onboard.halt(f"the robot side is ending: {why}")
    if not node.engaged:
        say("the simulated robot never moved (brakes on since it started)")
    elif not node.paced:
        say("the simulated plant ends with this process: nothing to park")
    elif guard.mode not in ("estopped", "released"):
        say("1/3 the controlled stop (category 1)")
        guard.lose(f"way out: {why}", node.now_s())
        there = _run_until(node, lambda s: s is not None and guard.stop.settled(s.dq1),
                           min(deadline, started + WAY_OUT_STOP_S))  # fmt: skip
        if there:
            say("2/3 parking at ≤ 0.05 m/s brush speed")
            guard.park(f"way out: {why}: parking", node.now_s())
            there = _run_until(node, lambda s: guard.parked, deadline)
        if not there:
            say(f"the robot's states are gone (≥ {GONE_S:g} s): nothing to park")
        elif not guard.parked:
            say(f"parking did not end within the bound ({guard.mode}: {guard.reason})")
    say("3/3 zero torque")
    guard.release(f"way out: {why}: zero torque", node.now_s())
    _zero_until_reported(node, min(deadline + 1.0, time.monotonic() + 1.0))
    say(f"done in {time.monotonic() - started:.2f} s")
    node.journal.write("exit", why=why)


def _run_until(node, done, deadline: float) -> bool:
    """The node's periods until done(state) or the deadline; False if the robot's states have
    been gone for GONE_S (a paced robot that ended: nothing to wait for)."""
    while time.monotonic() < deadline:
        try:
            node.step_period()
        except Exception as error:
            node.counters.last_error = f"way out: {error}"[:200]
            break
        if done(_last_state(node.robot)):
            return True
        since = node.gap.since_s
        if node.paced and since is not None and node.now_s() - since >= GONE_S:
            return False
    return True


def _last_state(robot):
    """The newest state the robot reported (None if none)."""
    try:
        return robot.true_state()
    except Exception:
        return None


def _zero_until_reported(node, deadline: float) -> None:
    """Zero effort, repeated until the robot reports it (or the deadline)."""
    robot = node.robot
    while True:
        node.controls.send_zero()
        if node.engaged and not node.paced:
            robot.step(node.dt_s)
        if not node.paced or time.monotonic() >= deadline:
            return
        try:
            robot.read_state()
        except Exception:
            time.sleep(POLL_S)
        effort = getattr(robot, "reported_effort_Nm", None)
        if effort is not None and not np.any(effort):
            return
