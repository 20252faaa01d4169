"""A fixed-rate clock for control loops: deadlines start + k/f, period errors, missed periods.

Used by the console's loop (`app.loop.runner`) and the Zenoh robot node (`bridge.zenoh_robot`).
"""

from __future__ import annotations

import collections
import time
from dataclasses import dataclass

import numpy as np

PERIOD_WINDOW = 20_000  # periods kept for the timing statistics


@dataclass(frozen=True)
class Timing:
    """Loop timing over the last `PERIOD_WINDOW` periods."""

    mean_rate_hz: float
    p50_period_error_ms: float
    p99_period_error_ms: float
    missed_periods: int
    periods: int  # periods counted (running or not)
    ticks: int  # control periods actually run
    sim_t_s: float
    wall_t_s: float

    @property
    def missed_fraction(self) -> float:
        return self.missed_periods / max(1, self.periods + self.missed_periods)


class FixedRateClock:
    """Fixed-rate deadlines and their statistics.

    `spin_s`: sleep until this long before the deadline, then spin (time.sleep overshoots by
    0.1–0.6 ms on this kind of machine; spinning the last stretch holds the deadline at the cost of
    that stretch of CPU). 0 = sleep only.
    """

    def __init__(self, period_s: float, spin_s: float = 0.0):
        self.period_s = period_s
        self.spin_s = spin_s
        self.deadline = time.perf_counter()
        self.errors = collections.deque(maxlen=PERIOD_WINDOW)
        self.wakes = collections.deque(maxlen=PERIOD_WINDOW)
        self.new_errors: list[float] = []  # since `take_new()`: what a process runner ships
        self.new_wakes: list[float] = []
        self.missed = 0
        self.periods = 0
        self.started = time.perf_counter()

    def wait(self, idle=None) -> None:
        """Wait for the next deadline. `idle(timeout_s)`, if given, is called instead of
        sleeping and may return early (to handle a command at once); it is called again until
        the deadline."""
        period = self.period_s
        self.deadline += period
        now = time.perf_counter()
        while now < self.deadline - self.spin_s:
            remaining = self.deadline - self.spin_s - now
            if idle is None:
                time.sleep(remaining)
            else:
                idle(remaining)
            now = time.perf_counter()
        while now < self.deadline:
            now = time.perf_counter()
        late = now - self.deadline
        if late > period:  # whole periods missed: skip them, do not catch up
            skipped = int(late // period)
            self.missed += skipped
            self.deadline += skipped * period
            late -= skipped * period
        self.errors.append(late)
        self.wakes.append(now)
        self.new_errors.append(late)
        self.new_wakes.append(now)
        self.periods += 1

    def take_new(self) -> tuple[list[float], list[float]]:
        """The period errors and wake times recorded since the last call."""
        errors, wakes = self.new_errors, self.new_wakes
        self.new_errors, self.new_wakes = [], []
        return errors, wakes

    def add(self, errors, wakes, missed: int, periods: int) -> None:
        """Take another clock's records (the loop process's, in the console's process)."""
        self.errors.extend(errors)
        self.wakes.extend(wakes)
        self.missed, self.periods = missed, periods

    def timing(self, ticks: int, sim_t_s: float) -> Timing:
        errors, wakes = np.array(self.errors), np.array(self.wakes)
        rate = (len(wakes) - 1) / (wakes[-1] - wakes[0]) if len(wakes) > 1 else 0.0
        p50, p99 = np.percentile(errors, [50, 99]) * 1e3 if len(errors) else (0.0, 0.0)
        return Timing(
            float(rate),
            float(p50),
            float(p99),
            self.missed,
            self.periods,
            ticks,
            sim_t_s,
            time.perf_counter() - self.started,
        )
