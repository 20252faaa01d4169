"""Faults with real processes, judged from outside as the robot feels them (`app.bench.faults`):
the stock robot's joint states — the effort in them is what its drives apply — watched by a
Zenoh peer of the test's own, beside the agent and a console. Invariants only: how fast is the
bench's (`python -m app.bench.faults`), never asserted here, so they hold on a loaded machine."""

from __future__ import annotations

import signal
import time

import numpy as np
import pytest

from app.bench.faults import (
    KEYS,
    Intruder,
    Setup,
    brush_displacement_m,
    effort_left_Nm,
    first_zero_effort_s,
    flood,
    freeze_robot,
    kill_console,
    platform_motion_m,
    signal_agent,
    states_between,
    zero_held,
)

pytestmark = pytest.mark.zenoh

RATE_HZ = 750.0  # the stock robot and the agent beside a console on two cores (test_agent.py)


def estop_problem(setup: Setup, since_s: float, what: str) -> str:
    """'' if zero effort reached the drives after `since_s` and stayed (1 s to see it), else
    what went wrong."""
    time.sleep(1.0)
    rows = list(setup.rows)
    after = [effort for t, _, effort in rows if t > since_s]
    if not after:
        return f"{what}: no robot state after the E-STOP"
    if not np.isfinite(first_zero_effort_s(rows, since_s)):
        return (
            f"{what}: the E-STOP did not reach the drives (no zero effort in "
            f"{len(after)} states; last {after[-1]} N·m; agent {setup.watcher.link or 'silent'})"
        )
    if not zero_held(rows, since_s):
        return f"{what}: the effort came back after zero: {after[-1]}"
    return ""


def test_after_the_robot_froze_150_ms_the_agent_holds_for_a_rearm_and_an_estop_lands():
    """(a) The stock robot frozen (SIGSTOP) 150 ms while the console drives onboard: right
    after the gap the agent does not command on as if nothing happened (it holds, waiting for
    a re-arm), and an E-STOP still reaches the drives."""
    with Setup(rate_hz=RATE_HZ, console=True) as setup:
        setup.wait_driving(2.0)
        freeze = freeze_robot(setup, 0.15)
        time.sleep(1.0)
        log = list(setup.watcher.link_log)
        modes = [f.get("mode") for t, f in log if t > freeze["resumed_s"]]
        problems = [estop_problem(setup, setup.watcher.estop(), "after a 150 ms freeze")]
        if not modes:
            last = f"{freeze['resumed_s'] - log[-1][0]:.2f} s before the resume" if log else "never"
            problems.append(
                f"no figures from the agent after the gap (last {last}; agent "
                f"{'alive' if setup.agent.alive else 'gone'})"
            )
        elif modes[0] == "commanded" or "commanded" in modes:
            problems.append(
                f"the agent commanded again after the gap without a re-arm: "
                f"{list(dict.fromkeys(modes))}"
            )
        assert not any(problems), "; ".join(p for p in problems if p)


def test_an_estop_sent_while_the_robot_is_frozen_lands_when_it_resumes():
    """(b) E-STOP while the stock robot is stopped (SIGSTOP 300 ms): zero effort is the first
    effort the robot reads when it resumes. Its states say so within the first few after the
    resume: the first reports the cycle before its first write, and states it had published
    just before it froze arrive in the same burst (their efforts a hair off the last one seen
    before the freeze: the hold's own motion) — and zero it stays."""
    with Setup(rate_hz=RATE_HZ) as setup:
        time.sleep(1.0)
        assert np.any(effort_left_Nm(setup.rows)), "the agent should hold the arm (non-zero)"
        freeze = freeze_robot(setup, 0.3, estop=True)
        time.sleep(1.0)
        rows = list(setup.rows)
        held = effort_left_Nm([r for r in rows if r[0] <= freeze["stopped_s"]])
        after = [effort for t, _, effort in rows if t > freeze["resumed_s"]]
        assert after, "no robot state after SIGCONT"
        first = next((i for i, effort in enumerate(after) if not np.any(effort)), None)
        assert first is not None, f"no zero effort after the resume: {after[:3]} … {after[-1]}"
        print(f"zero effort in state {first + 1} after the resume (held {held.round(2)})")
        assert first < 5, f"zero effort only in state {first + 1} after the resume: {after[:6]}"
        assert zero_held(rows, freeze["resumed_s"]), f"the effort came back: {after[-1]}"


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signalled_agent_parks_and_leaves_zero_torque(sig):
    """(c, d) The agent signalled while it holds the arm (no console: the way out alone; the
    bench's rows signal it while a console drives): it exits (0) within 40 s (the way out is
    bounded at 30 s), the drives are left with zero effort — not the last torque, which a
    stock controller applies forever — and it says the steps of its way out (parking, zero
    torque)."""
    with Setup(rate_hz=RATE_HZ) as setup:
        time.sleep(1.0)
        assert np.any(effort_left_Nm(setup.rows)), "the agent should hold the arm (non-zero)"
        exit_ = signal_agent(setup, sig, timeout_s=40.0)
        time.sleep(0.5)
        said = "\n".join(setup.agent.lines_since(exit_["sent_s"]))
        left = effort_left_Nm(setup.rows)
        problems = []
        if exit_["code"] is None:
            problems.append(f"the agent still runs 40 s after {sig.name}")
        elif exit_["code"] != 0:
            problems.append(f"exit {exit_['code']} after {sig.name}")
        if np.any(left):
            problems.append(f"torque left at the drives: {left.round(2).tolist()} N·m")
        for word, step in (("park", "parking"), ("zero", "zero torque")):
            if word not in said.lower():
                problems.append(f"no word of {step}")
        assert not problems, f"{sig.name}: {'; '.join(problems)}; the agent said: {said[-800:]!r}"


def test_a_killed_console_leaves_the_robot_stopped_where_it_was():
    """(e) The console killed (SIGKILL) mid-run: the loop on the agent stops the robot where it
    is — held, not fallen: the brush moves ≤ 60 mm, the platform ≤ 15 mm over the 2 s after
    — and says the console is lost."""
    with Setup(rate_hz=RATE_HZ, console=True) as setup:
        setup.wait_driving(3.0)
        killed = kill_console(setup)
        time.sleep(2.5)
        rows = list(setup.rows)
        brush = brush_displacement_m(rows, killed, 2.0)
        platform = platform_motion_m(rows, killed, 2.0)
        onboard = setup.watcher.status.get("onboard", {})
        print(f"console killed: brush {1e3 * brush:.2f} mm, platform {1e3 * platform:.2f} mm "
              f"over 2 s; {onboard.get('console_lost')!r}")  # fmt: skip
        problems = []
        if not onboard.get("console_lost"):
            problems.append(f"the loop did not say the console is lost: {onboard}")
        # held, not fallen (zero torque: > 130 mm in 200 ms). The goal, 5 mm, is the bench's
        # figure: 30–48 mm here — the hold decelerates the arm from the paper's reference
        # speeds (up to 2 rad/s), and d(t)'s 4 N·m on arm_joint3 sways it
        if not brush <= 0.060:
            problems.append(f"the brush moved {1e3 * brush:.1f} mm over 2 s")
        # braked and parked, not rolling: d(t)'s force sways the parked platform by a few mm
        # (8.7–12 mm peak to peak in the bench; its goal, 10 mm, is the bench's figure); a
        # platform that rolled on would travel ≥ 50 mm
        if not platform <= 0.015:
            problems.append(f"the platform moved {1e3 * platform:.1f} mm over 2 s")
        assert not problems, "; ".join(problems)


def test_a_flood_on_the_control_key_neither_starves_the_robot_nor_drowns_an_estop():
    """(f) 3 s of garbage on ductbot/control (random sizes up to 64 kB, some 3 MB, aimed at
    10 000 messages/s): the stock robot's states keep flowing (≥ 25 % of its rate), and an
    E-STOP right after the flood lands."""
    with Setup(rate_hz=RATE_HZ) as setup:
        time.sleep(0.5)
        report = flood(setup.agent_endpoint, KEYS["control"], seconds=3.0)
        sent = setup.watcher.estop()
        seen = states_between(setup.rows, report["started_s"], report["ended_s"])
        expected = (report["ended_s"] - report["started_s"]) * RATE_HZ
        print(f"flood {report['rate']:.0f} msg/s ({report['big']} of 3 MB); robot states "
              f"{seen} of {expected:.0f}")  # fmt: skip
        problems = [estop_problem(setup, sent, "after the flood")]
        # the states keep flowing (a robot side stalled by the flood would send none); how
        # many — the goal is 99 % — is the bench's figure: the flood's own process takes a
        # core of these two (53–87 % of the states here, the whole suite beside it)
        if seen < 0.25 * expected:
            problems.append(f"the robot's states during the flood: {seen} of {expected:.0f}")
        assert not any(problems), "; ".join(p for p in problems if p)


def test_a_second_console_cannot_take_over_but_its_stop_is_applied():
    """(g) While the console drives, a second one ("intruder01") jogs and starts every 10 ms
    for 2 s: the loop's driver stays the first console and the jog is never applied; a Stop
    from the second console is (a stop is always welcome)."""
    with Setup(rate_hz=RATE_HZ, console=True) as setup:
        driver = setup.wait_driving(2.0)
        assert driver, "the status names no driving console"
        intruder = Intruder(setup.agent_endpoint)
        try:
            started = time.monotonic()
            intruder.run(2.0)
            intruder.join()
            time.sleep(0.1)
            during = [s for t, s in setup.watcher.status_log if t > started]
            assert during, "no loop status while the second console jogged"
            problems = []
            drivers = {s.get("onboard", {}).get("driver") for s in during}
            if drivers != {driver}:
                problems.append(f"the driver changed: {drivers} (first: {driver})")
            kinds = {s.get("snapshot", {}).get("reference_kind") for s in during}
            if "teleop" in kinds:
                problems.append(f"the second console's jog was applied: {kinds}")
            snapshot = setup.watcher.status.get("snapshot", {})
            if snapshot.get("stopped") or not snapshot.get("running"):
                problems.append(
                    f"stopped before the second console's Stop: {snapshot.get('error')!r}"
                )
            stop_sent = time.monotonic()
            for _ in range(3):
                intruder.send("stop")
                time.sleep(0.02)

            def stopped():
                return setup.watcher.link.get("mode") == "stopped" or any(
                    t > stop_sent and s.get("snapshot", {}).get("stopped")
                    for t, s in list(setup.watcher.status_log)
                )

            deadline = time.monotonic() + 3.0
            while not stopped() and time.monotonic() < deadline:
                time.sleep(0.05)
            if not stopped():
                refused = setup.watcher.status.get("onboard", {}).get("last_refused")
                problems.append(f"the second console's Stop was not applied: refused {refused!r}")
            assert not problems, "; ".join(problems)
        finally:
            intruder.close()


def test_the_robots_clock_stepping_back_and_ahead_is_counted_and_an_estop_lands():
    """The robot's stamps step back 1 s, then ahead 10 s (a wall clock set): the agent counts
    both, holds on (its own clock runs the loop), and an E-STOP still lands."""
    from app.bench.faults import step_robot_clock

    with Setup(rate_hz=RATE_HZ) as setup:
        time.sleep(1.0)
        step_robot_clock(setup, -1.0)
        step_robot_clock(setup, 10.0)
        time.sleep(0.5)
        link = setup.watcher.link
        assert link.get("clock_backwards", 0) >= 1 and link.get("clock_jumps", 0) >= 1, link
        assert link.get("mode") in ("waiting", "holding", "lost"), link
        problem = estop_problem(setup, setup.watcher.estop(), "after the clock steps")
        assert not problem, problem
