"""`run_bench`: every figure of `ductbot bench`, one table, and the JSON report."""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
import platform
import time
from dataclasses import asdict

import pinocchio as pin

from app.bench.camera import measure_camera
from app.bench.faults import measure_faults
from app.bench.figure import format_table
from app.bench.headless import measure_headless
from app.bench.link import measure_link
from app.bench.live import browser_unavailable_reason, measure_live
from app.bench.model import measure_model
from app.bench.placement import measure_placement
from app.bench.start import measure_start_up
from app.bench.tune import measure_tune


def machine() -> dict[str, object]:
    return {
        "node": platform.node(),
        "machine": platform.machine(),
        "python": platform.python_version(),
        "cpus": os.cpu_count(),
        "pinocchio": pin.__version__,
    }


def run_bench(*, quick: bool, json_path: str | None, soak_s: float = 0.0) -> int:
    started = time.perf_counter()
    browser_reason = browser_unavailable_reason()
    skipped = []
    parts: list[tuple[str, float]] = []  # (part, seconds): printed last

    def part(name: str, measure, *args) -> list:
        part_started = time.perf_counter()
        found = measure(*args)
        parts.append((name, time.perf_counter() - part_started))
        return found

    figures = part("model", measure_model, quick)
    figures += part("headless", measure_headless, quick)
    figures += part("link", measure_link, quick)
    figures += part("placement", measure_placement, quick)
    if not quick:  # the fault rows (minutes); tests/test_faults.py holds their invariants in CI
        figures += part("faults", measure_faults, quick)
    figures += part("camera", measure_camera, quick)
    figures += part("tune", measure_tune, quick)
    figures += part("start-up", measure_start_up, quick, browser_reason)
    if browser_reason is None:
        figures += part("live", measure_live, quick, soak_s)
    else:
        skipped.append(
            {
                "figures": "live loop with Chromium clients, plots in the browser, GUI CPU "
                "share, RSS soak; time to controls by a click in Chromium",
                "reason": browser_reason,
            }
        )
    # a trial that failed says so by name: out of the table (never a NaN figure), listed below
    failed = [{"figure": f.name, "goal": f.goal} for f in figures if not math.isfinite(f.value)]
    figures = [f for f in figures if math.isfinite(f.value)]
    print(format_table(figures))
    for fail in failed:
        print(f"\nFAILED: {fail['figure']}")
    for skip in skipped:
        print(f"\nskipped: {skip['figures']} — {skip['reason']}")
    took = ", ".join(f"{name} {seconds:.0f} s" for name, seconds in parts)
    print(f"\n({'quick' if quick else 'full'} bench, {time.perf_counter() - started:.1f} s: "
          f"{took})")  # fmt: skip
    if quick:
        print(
            "(quick leaves out the fault rows, the cold-cache starts, the second scenario, "
            "the console placement and loopback onboard: `ductbot bench` measures them)"
        )
    if json_path:
        report = {
            "figures": [asdict(f) for f in figures],
            "skipped": skipped,
            "failed": failed,
            "machine": machine(),
            "date": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        }
        with open(json_path, "w") as handle:
            json.dump(report, handle, indent=2)
        print(f"wrote {json_path}")
    return 0
