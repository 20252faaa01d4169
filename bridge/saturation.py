"""The commanded torque driving the arm into its limits, watched on the robot side: one joint at
an effort limit with the same sign for SATURATION_LIMIT_S (a runaway), or at a limit in more
than half of the last SATURATION_WINDOW periods (chatter the onboard loop cannot hold) — then
`bridge.zenoh_robot.RobotNode` hands the robot to the controlled stop. Saturation that
alternates briefly (the paper's gains chatter through the agent at 1 kHz here, 13–65 ms at a
time, and track) is left to the law.

State only, no thread or socket.
"""

from __future__ import annotations

import collections

import numpy as np

SATURATION_LIMIT_S = 0.05  # a joint's torque at one limit this long: the controlled stop instead
SATURATION_WINDOW = 200  # … or at a limit in more than half of this many periods


class SaturationWatch:
    """`limits_Nm` (5,) the effort limits, `dt_s` the period [s], `names` the joints' (5,)."""

    def __init__(self, limits_Nm, dt_s: float, names):
        self.limits_Nm = np.asarray(limits_Nm, dtype=float)
        self.dt_s, self.names = dt_s, tuple(names)
        self._run_s = np.zeros(5)  # per joint: how long at a limit with one sign [s]
        self._sign = np.zeros(5)
        self._recent: collections.deque = collections.deque(maxlen=SATURATION_WINDOW)
        self._recent_at_limit = 0  # how many of `_recent` were at a limit

    def check(self, tau_Nm, *, chatter_stops: bool) -> str | None:
        """This period's commanded torque (5,) [N·m]: why the controlled stop must take over,
        or None. `chatter_stops`: whether chatter counts (the onboard loop's torque; a
        console's loop across the wire chatters on its own business)."""
        at_limit = np.abs(tau_Nm) >= 0.999 * self.limits_Nm
        sign = np.sign(tau_Nm) * at_limit
        same = at_limit & (sign == self._sign)
        self._run_s = np.where(same, self._run_s + self.dt_s, np.where(at_limit, self.dt_s, 0.0))
        self._sign = sign
        if len(self._recent) == self._recent.maxlen:
            self._recent_at_limit -= self._recent[0]
        hit = bool(at_limit.any())
        self._recent.append(hit)
        self._recent_at_limit += hit
        share = self._recent_at_limit / self._recent.maxlen
        runaway = self._run_s.max() > SATURATION_LIMIT_S
        if not runaway and (share <= 0.5 or not chatter_stops):
            return None
        j = int(np.argmax(self._run_s))
        why = (f"{self.names[j]}'s torque at its limit for {SATURATION_LIMIT_S * 1e3:.0f} ms"
               if runaway
               else f"the torque at a limit in {100 * share:.0f} % of the last "
                    f"{self._recent.maxlen} periods")  # fmt: skip
        self._run_s = np.zeros(5)
        self._recent.clear()
        self._recent_at_limit = 0
        return why
