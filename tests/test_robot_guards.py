"""The robot side's watches, alone: the saturation watch (`bridge.saturation`), the stamp clock
(`bridge.stamp_clock`) and the link's delay estimate (`bridge.delay_estimate`), as
`bridge.zenoh_robot.RobotNode` feeds them each period (the whole node with real processes:
tests/test_zenoh.py, test_faults.py)."""

from __future__ import annotations

import dataclasses
import time
from types import SimpleNamespace

import numpy as np
import pytest

from bridge.delay_estimate import DelayEstimate
from bridge.robot_journal import RobotJournal
from bridge.robot_telemetry import LinkCounters
from bridge.saturation import SATURATION_LIMIT_S, SATURATION_WINDOW, SaturationWatch
from bridge.stamp_clock import StampClock
from robot_description import Q1_JOINT_NAMES, DuctRobot

LIMITS = np.array([20.0, 20.0, 30.0, 30.0, 10.0])
DT_S = 1e-3


def _watch() -> SaturationWatch:
    return SaturationWatch(LIMITS, DT_S, Q1_JOINT_NAMES)


def test_a_torque_held_at_one_limit_stops_after_the_limit_time_naming_the_joint():
    watch = _watch()
    tau = np.array([0.0, 0.0, 0.0, 0.0, 10.0])  # arm_joint3 at its limit, one sign
    periods = round(SATURATION_LIMIT_S / DT_S)
    reasons = [watch.check(tau, chatter_stops=False) for _ in range(periods + 2)]
    first = next(i for i, why in enumerate(reasons) if why)
    assert periods - 1 <= first <= periods + 1, first
    assert Q1_JOINT_NAMES[4] in reasons[first] and "50 ms" in reasons[first]
    assert watch.check(np.zeros(5), chatter_stops=False) is None  # and it starts afresh


def test_saturation_that_alternates_briefly_is_left_to_the_law():
    watch = _watch()
    for i in range(5 * SATURATION_WINDOW):  # 20 ms at +limit, 20 ms at −limit, 60 ms free
        phase = (i // 20) % 5
        tau = np.zeros(5)
        tau[2] = (30.0, -30.0, 0.0, 0.0, 0.0)[phase]
        assert watch.check(tau, chatter_stops=True) is None, i  # 40 % at a limit, never 50 ms


def test_chatter_at_the_limits_most_periods_stops_only_the_onboard_loop():
    flips = [np.array([0, 0, s * 30.0, 0, 0]) for s in (1, -1)]
    console = _watch()
    assert all(console.check(flips[i % 2], chatter_stops=False) is None
               for i in range(3 * SATURATION_WINDOW))  # fmt: skip
    onboard = _watch()
    reasons = [onboard.check(flips[i % 2], chatter_stops=True) for i in range(SATURATION_WINDOW)]
    stops = [i for i, why in enumerate(reasons) if why]
    assert stops == [SATURATION_WINDOW // 2], stops  # once more than half the window, once
    assert "the torque at a limit in 50 % of the last 200 periods" in reasons[stops[0]]


def _state(t_s: float, dq1=None):
    return SimpleNamespace(t_s=t_s, base_pose=np.zeros(3), q1=np.zeros(5),
                           dq1=np.zeros(5) if dq1 is None else dq1)  # fmt: skip


@pytest.mark.parametrize("late", [0, 1, 3])
def test_the_delay_is_read_from_the_effort_the_robot_reports(late):
    nominal = DuctRobot.load()
    delay = DelayEstimate(nominal, DT_S, paced=True)
    assert delay.periods == 2 and delay.measured is None  # paced: the pipelined answer's
    rng = np.random.default_rng(1)
    sent = []
    for k in range(40):  # as the node does: the state (and its effort) first, then the torque
        effort = sent[-1 - late] if len(sent) > late else None  # applied `late` periods late
        delay.measure(_state(k * DT_S), effort)
        tau = rng.normal(size=5)
        delay.sent(tau)
        sent.append(tau)
    assert delay.measured == late and delay.periods == late
    assert delay.counts() == {late: 40 - late - 1}
    assert delay.predicted(_state(0.04), late + 20) is None  # more than were sent: none
    if late:
        pose, q1, dq1 = delay.predicted(_state(0.04), late)
        assert np.all(np.isfinite(q1)) and np.all(np.isfinite(dq1)) and pose.shape == (3,)


def test_no_effort_reported_means_no_delay_measured():
    delay = DelayEstimate(DuctRobot.load(), DT_S, paced=False)
    for k in range(10):
        delay.sent(np.ones(5) * k)
        delay.measure(_state(k * DT_S), None)
    assert delay.measured is None and delay.periods == 0 and delay.counts() == {}


def test_a_robot_that_reports_no_effort_gets_the_residual_of_the_torque_sent():
    """A JointState without effort (many robots' joint_state_broadcaster exports none) decodes
    with `effort_reported` False, and the paced residual is taken under the torque sent the
    period before the last — so a robot moving exactly as the nominal model says under it has
    none — not under zeros, which made it the whole torque's effect."""
    from bridge.wire import decode_joint_state, encode_joint_state

    names = Q1_JOINT_NAMES
    sample = decode_joint_state(
        encode_joint_state(7, names, np.zeros(5), np.zeros(5), np.zeros(0)), names
    )
    assert not sample.effort_reported and not sample.effort.any()
    assert decode_joint_state(
        encode_joint_state(7, names, np.zeros(5), np.zeros(5), np.ones(5)), names
    ).effort_reported
    nominal = DuctRobot.load()
    tau = np.array([1.0, -1.0, 2.0, 5.0, 1.0])
    q = np.zeros(6)
    dq1_next = DT_S * nominal.forward_dynamics(q, np.zeros(5), tau)  # from rest, under tau
    delay = DelayEstimate(nominal, DT_S, paced=True)
    delay.sent(tau)
    delay.sent(np.zeros(5))  # the newest, not yet acting
    delay.measure(_state(0.0), None)
    delay.measure(_state(DT_S, dq1_next), None)
    np.testing.assert_allclose(delay.residual_dq1, 0.0, atol=1e-12)
    assert delay.measured is None  # nothing to read a delay from
    under_zeros = DelayEstimate(nominal, DT_S, paced=True)
    under_zeros.measure(_state(0.0), np.zeros(5))
    under_zeros.measure(_state(DT_S, dq1_next), np.zeros(5))
    assert np.abs(under_zeros.residual_dq1).max() > 1e-3  # what zeros made of it


def _stamp_clock(paced: bool = True):
    counters, journal = LinkCounters(), RobotJournal(None)
    return StampClock(DT_S, paced=paced, counters=counters, journal=journal), counters, journal


def _journalled(journal) -> list[str]:
    return [line["what"] for line in journal.lines if line["kind"] == "clock"]


@dataclasses.dataclass(frozen=True)
class _Stamped:
    t_s: float


def _arrive(clock, t_s: float):
    clock.tick()
    return clock.loop_state(_Stamped(t_s)).t_s


def test_the_loop_time_follows_the_robots_stamps_across_a_pause_shorter_than_a_gap():
    clock, counters, journal = _stamp_clock()
    assert _arrive(clock, 5.0) == 0.0  # the loop's time starts at zero, whatever the stamps
    assert _arrive(clock, 5.001) == pytest.approx(0.001)
    time.sleep(0.08)  # the robot paused 80 ms (a gap only after 100 ms), its stamps with it
    assert _arrive(clock, 5.081) == pytest.approx(0.081)
    assert counters.clock_jumps == counters.clock_backwards == 0, _journalled(journal)


def test_a_robot_clock_stepped_ahead_or_back_moves_the_loop_time_by_one_period_at_most():
    clock, counters, journal = _stamp_clock()
    _arrive(clock, 1.0)
    ahead = _arrive(clock, 11.0)  # the robot's wall clock stepped 10 s ahead
    assert counters.clock_jumps == 1 and 0.0 <= ahead <= DT_S
    back = _arrive(clock, 10.0)  # and 1 s back
    assert counters.clock_backwards == 1 and ahead <= back <= ahead + DT_S
    assert _journalled(journal) == ["jumped ahead"]  # "clock" lines: at most one a second


def test_not_paced_the_states_own_time_is_the_loops():
    clock, counters, _ = _stamp_clock(paced=False)
    assert _arrive(clock, 3.25) == 3.25 and counters.clock_jumps == 0
