"""A benchmark figure, its goal, and the table `ductbot bench` prints."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass


@dataclass
class Figure:
    name: str
    value: float
    unit: str
    baseline: float | None = None
    ratio: float | None = None
    goal: str | None = None
    met: bool | None = None


def time_per_call_us(fn: Callable[[], object], calls: int, repeats: int = 5) -> float:
    """Median over `repeats` of the mean time of `calls` calls [µs]."""
    fn()  # warm up
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(calls):
            fn()
        samples.append((time.perf_counter() - start) / calls * 1e6)
    return statistics.median(samples)


def with_goal(figure: Figure, met: bool, goal: str) -> Figure:
    figure.goal, figure.met = goal, bool(met)
    return figure


def format_table(figures: list[Figure]) -> str:
    def fmt(x):
        return "" if x is None else f"{x:.4g}"

    rows = [("figure", "value", "unit", "baseline", "ratio", "goal", "met")]
    rows += [
        (
            f.name,
            fmt(f.value),
            f.unit,
            fmt(f.baseline),
            fmt(f.ratio),
            f.goal or "",
            "" if f.met is None else ("yes" if f.met else "NO"),
        )
        for f in figures
    ]
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
    return "\n".join(
        "  ".join(cell.ljust(w) for cell, w in zip(row, widths, strict=True)).rstrip()
        for row in rows
    )
