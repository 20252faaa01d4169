"""The robot side's journal: what happened at the robot boundary, as JSON lines (one object a
line: `t` ISO time, `mono_s` the node's clock, `kind`, and the kind's fields).

Kinds: `start`, `mode` (the guard's mode changed, with why), `driver` (who drives onboard),
`refused` (commands refused, by reason), `rearm`, `estop`, `estop_reset`, `robot_gap` (the
robot's states paused) and `robot_back` (they resumed, after how long), `flood` (a key's traffic
beyond its expected rate, by sender), `overrun` (periods the robot side could not keep),
`clock` (the robot's stamps went backwards or jumped), `way_out` (each step of the end), `exit`.

Floods cannot flood the journal: a kind that repeats (refused, flood, overrun, clock) writes at
most one line a second, carrying how many it stands for (`count`). Writes are line-buffered, so
a `kill -9` loses at most the line being written. Thread-safe.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import threading
import time
from pathlib import Path

RATE_LIMITED = ("refused", "flood", "overrun", "clock")


class RobotJournal:
    """JSON lines at `path` (parents created); `path` None: kept in memory only (`lines`)."""

    def __init__(self, path: str | os.PathLike | None, *, clock=time.monotonic):
        self.path = None if path is None else Path(path)
        self._clock = clock
        self._lock = threading.Lock()
        self._file = None
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.path, "a", buffering=1, encoding="utf-8")
        self.lines: list[dict] = []  # the newest 200, for the figures and tests
        self._last_written: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}

    def write(self, kind: str, **fields) -> None:
        """One line (rate-limited kinds: at most one a second, with `count`)."""
        now = self._clock()
        with self._lock:
            if kind in RATE_LIMITED:
                count = self._suppressed.get(kind, 0) + int(fields.pop("count", 1))
                if now - self._last_written.get(kind, -1e9) < 1.0:
                    self._suppressed[kind] = count
                    return
                self._suppressed[kind] = 0
                self._last_written[kind] = now
                fields["count"] = count
            line = {
                "t": _dt.datetime.now(_dt.UTC).isoformat(timespec="milliseconds"),
                "mono_s": round(now, 6),
                "kind": kind,
                **fields,
            }
            self.lines.append(line)
            del self.lines[:-200]
            if self._file is not None:
                try:
                    self._file.write(json.dumps(line, default=str) + "\n")
                except (OSError, ValueError):  # a full disk never stops the robot side
                    pass

    def close(self) -> None:
        with self._lock:
            if self._file is not None:
                self._file.close()
                self._file = None


def default_journal_path(role: str) -> Path:
    """runs/robot/<role>-<UTC date and time>-<pid>.jsonl under the working directory."""
    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%SZ")
    return Path("runs") / "robot" / f"{role}-{stamp}-{os.getpid()}.jsonl"
