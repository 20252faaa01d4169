"""The onboard loop's status to the consoles (`app.robot.onboard.OnboardLoop`): every
STATUS_PERIOD_S (50 Hz) the latest `Snapshot`, the history rows since the last status, the loop's
timing and the robot side's own figures (`app.loop.onboard_protocol`: what a console's
`app.loop.onboard_runner.OnboardRunner` reads back); and which statuses a command may still
answer (one sent < STALE_STATUS_S ago).
"""

from __future__ import annotations

import collections
import json
import time
from collections.abc import Callable

import numpy as np

from app.loop.core import LoopCore
from app.loop.onboard_protocol import (
    STALE_STATUS_S,
    STATUS_PERIOD_S,
    CommandError,
    snapshot_to_dict,
)

TIMING_EVERY = 25  # the period errors' percentiles once in this many statuses (2 Hz): on the
# loop's thread they cost ≈ 0.15 ms, which at 50 Hz made the period after a status late


class OnboardStatus:
    """The status publisher of an onboard loop, and the period timing it reports: `seq`, the
    newest status sent (0: none yet), the monotonic times of the last 2 × STALE_STATUS_S of them,
    the history rows already sent, and the errors of the last 2000 periods [s] (how late each
    came against the loop's dt)."""

    def __init__(self, session, status_key: str):
        self._pub = session.declare_publisher(status_key)
        self.seq = 0
        self._times = collections.OrderedDict()  # status_seq → monotonic s
        self._next_s = 0.0
        self._rows_sent = 0
        self._ticks = 0  # running periods
        self._period_errors = collections.deque(maxlen=2000)
        self._percentiles = None  # (p50, p99) of the period errors [ms], every TIMING_EVERY
        self._last_period_s = None
        self._started_s = time.monotonic()
        self.recording = None  # the robot side's record (`RecordedRobot.recording`), if any

    def check_fresh(self, command: dict) -> None:
        """Every command but a heartbeat answers a status < 1 s old (a new console's heartbeats
        come before it has one); once a status was sent, status_seq 0 is no exemption."""
        op, status_seq = command["op"], command["status_seq"]
        if op == "heartbeat" or (status_seq == 0 and self.seq == 0 and op != "rearm"):
            return
        sent_at = self._times.get(status_seq)
        if sent_at is None or time.monotonic() - sent_at > STALE_STATUS_S:
            raise CommandError(
                f"{op}: answers status {status_seq}, not one of the last {STALE_STATUS_S:g} s: "
                "stale, dropped"
            )

    def time_period(self, dt_s: float) -> None:
        """A period begins: how late against the one before (dt_s after it)."""
        now = time.monotonic()
        if self._last_period_s is not None:
            self._period_errors.append(now - self._last_period_s - dt_s)
        self._last_period_s = now

    def period_done(self, core: LoopCore, onboard: Callable[[], dict]) -> None:
        """After the period's tick: counted if the loop ran; a status if one is due (onboard():
        the robot side's figures for it)."""
        if core.running:
            self._ticks += 1
        now = time.monotonic()
        if now >= self._next_s:
            self._publish(core, onboard())
            self._next_s = now + STATUS_PERIOD_S

    def _publish(self, core: LoopCore, onboard: dict) -> None:
        self.seq += 1
        self._times[self.seq] = time.monotonic()
        while len(self._times) > 2 * STALE_STATUS_S / STATUS_PERIOD_S:
            self._times.popitem(last=False)
        rows = core.history.rows_after(self._rows_sent)
        self._rows_sent = core.history.count
        wall = time.monotonic() - self._started_s
        if self.seq % TIMING_EVERY == 1 or self._percentiles is None:
            errors = np.abs(np.array(self._period_errors)) * 1e3 if self._period_errors else [0.0]
            self._percentiles = np.percentile(errors, [50, 99]).tolist()
        status = {
            "status_seq": self.seq,
            "snapshot": snapshot_to_dict(core.snapshot()),
            "rows": [
                [float(r[0]), *(np.asarray(v).tolist() for v in r[1:5]), *r[5:]] for r in rows
            ],
            "timing": {
                "mean_rate_hz": self._ticks / wall if wall > 0 else 0.0,
                "p50_period_error_ms": self._percentiles[0],
                "p99_period_error_ms": self._percentiles[1],
                "missed_periods": 0,
                "periods": len(self._period_errors),
                "ticks": self._ticks,
                "sim_t_s": core.sim_t_s,
                "wall_t_s": wall,
            },
            "onboard": onboard,
        }
        self._pub.put(json.dumps(status))
        if self.recording is not None and self.seq % 5 == 0:  # 10 Hz, without the plot rows
            self.recording.text("loop", json.dumps({**status, "rows": []}))
