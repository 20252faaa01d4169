"""What the console's loop keeps between periods for the plots and the status: a 100 Hz
history of the latest seconds (`LoopHistory`) and the brush tip's error since the reference last
changed (`BrushErrorStats`)."""

from __future__ import annotations

import collections
import math

import numpy as np

HISTORY_RATE_HZ = 100.0  # plot samples per second kept in the history


class BrushErrorStats:
    """‖p_desired − p_actual‖ of the brush tip [m]: RMS and max since the reference last
    changed, counted from its first second on (the blend into a new reference)."""

    def __init__(self):
        self.reset(0.0)

    def reset(self, t0_s: float) -> None:
        self._t0_s, self._sq_sum, self._count, self.max_m = t0_s, 0.0, 0, 0.0

    def add(self, t_s: float, error_m: float) -> None:
        if t_s - self._t0_s >= 1.0:
            self._sq_sum += error_m * error_m
            self._count += 1
            self.max_m = max(self.max_m, error_m)

    @property
    def rms_m(self) -> float:
        return math.sqrt(self._sq_sum / self._count) if self._count else 0.0


class LoopHistory:
    """Rows (t_s, e (5,), τ (5,) [N·m], platform xy (2,) [m], desired xy (2,) [m], ‖Ŵ‖,
    brush error [m]) at `HISTORY_RATE_HZ`, the latest `history_s` seconds. `count` is every row
    ever appended (a runner in another process sends only the new ones)."""

    def __init__(self, rate_hz: float, history_s: float):
        self._rows = collections.deque(maxlen=int(history_s * HISTORY_RATE_HZ))
        self.every = max(1, round(rate_hz / HISTORY_RATE_HZ))  # control periods per row
        self.count = 0

    def due(self, ticks: int) -> bool:
        return ticks % self.every == 0

    def append(self, t_s, output, xy, xy_desired, brush_error_m: float) -> None:
        self._rows.append(
            (
                t_s,
                output.e.copy(),
                output.tau_cmd_Nm.copy(),
                xy.copy(),
                xy_desired.copy(),
                output.weight_norm,
                brush_error_m,
            )
        )
        self.count += 1

    def clear(self) -> None:
        self._rows.clear()

    def rows_after(self, count: int) -> list:
        """The rows appended since `count` rows had been (as many as are still kept)."""
        new = min(self.count - count, len(self._rows))
        return list(self._rows)[len(self._rows) - new :] if new > 0 else []

    def latest_brush_error_m(self) -> float:
        return self._rows[-1][6] if self._rows else 0.0

    def __len__(self) -> int:
        return len(self._rows)

    def __iter__(self):
        return iter(self._rows)


def history_arrays(rows) -> dict[str, np.ndarray]:
    """`LoopHistory` rows as arrays by name (t, e, tau, xy, xy_desired, weight_norm,
    brush_error)."""
    if not rows:
        return {
            "t": np.zeros(0),
            "e": np.zeros((0, 5)),
            "tau": np.zeros((0, 5)),
            "xy": np.zeros((0, 2)),
            "xy_desired": np.zeros((0, 2)),
            "weight_norm": np.zeros(0),
            "brush_error": np.zeros(0),
        }
    t, e, tau, xy, xyd, wn, brush = zip(*rows, strict=True)
    return {
        "t": np.array(t),
        "e": np.array(e),
        "tau": np.array(tau),
        "xy": np.array(xy),
        "xy_desired": np.array(xyd),
        "weight_norm": np.array(wn),
        "brush_error": np.array(brush),
    }
