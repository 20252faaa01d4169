"""The console's audit log: who took or released control, what each page did (gain changes,
path runs, Start, Stop, E-STOP, refusals), and link losses — with time and page — as JSON lines
in `runs/audit/console-<date>.jsonl` (one file a console session, appended as it happens, so a
crash keeps what came before), and, while a recording runs, on its `/ductbot/audit` channel
(`app.loop.recording.McapRecorder.write_event`).

A line: {"time": ISO 8601 with zone, "unix_s": …, "event": …, "client": "page N", …}.
"""

from __future__ import annotations

import datetime as _dt
import json
import threading
import time
from pathlib import Path


class AuditLog:
    def __init__(self, directory: str | Path, *, record=None) -> None:
        """record: (line) → None — also into the recording while one runs (the runner's
        `record_event`)."""
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
        self.path = directory / f"console-{stamp}.jsonl"
        suffix = 1
        while self.path.exists():
            suffix += 1
            self.path = directory / f"console-{stamp}-{suffix}.jsonl"
        self._file = open(self.path, "a", buffering=1, encoding="utf-8")
        self._lock = threading.Lock()
        self._record = record
        self.lines = 0

    def __call__(self, event: str, **fields) -> None:
        now = time.time()
        line = {
            "time": _dt.datetime.fromtimestamp(now).astimezone().isoformat(timespec="milliseconds"),
            "unix_s": round(now, 3),
            "event": event,
            **fields,
        }
        text = json.dumps(line, default=str)
        with self._lock:
            if self._file.closed:
                return
            self._file.write(text + "\n")
            self.lines += 1
        if self._record is not None:
            try:
                self._record(text)
            except Exception:  # a recording that is closing must not lose the file's line
                pass

    def close(self) -> None:
        with self._lock:
            self._file.close()
