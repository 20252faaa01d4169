"""Tuning figures (`ductbot tune`, `app.tune`): trials a minute with one worker process and with
two on one study (the same settings and seed, one after the other in one run); in the full
bench also the issue's size — 200 trials × 16 variants × 20 s on both cores — and TPE against
CMA-ES: the best cost each reaches in the same number of trials.

    python -m app.bench.tune [--part workers|size|samplers]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from app.bench.figure import Figure, format_table, with_goal


def _tune(out: Path, *args: str) -> tuple[float, dict]:
    """Wall seconds and summary.json of one `ductbot tune` run."""
    script = Path(sys.executable).with_name("ductbot")
    command = [str(script)] if script.exists() else [sys.executable, "-m", "app.cli"]
    started = time.monotonic()
    done = subprocess.run([*command, "tune", "--out", str(out), *args], capture_output=True,
                          text=True)  # fmt: skip
    wall = time.monotonic() - started
    if done.returncode != 0:
        raise RuntimeError(f"ductbot tune failed: {done.stderr[-500:]}")
    return wall, json.loads((out / "summary.json").read_text())


def workers_figures(quick: bool) -> list[Figure]:
    """Trials a minute: one worker against two on one study (goal ≥ 1.8×)."""
    trials, variants, seconds = (16, 4, 4) if quick else (60, 8, 10)
    common = ("--scenario", "paper-coulomb", "--trials", str(trials), "--variants",
              str(variants), "--duration", str(seconds), "--seed", "3")  # fmt: skip
    rates = {}
    with tempfile.TemporaryDirectory() as tmp:
        for workers in (1, 2):
            _, summary = _tune(Path(tmp) / f"w{workers}", *common, "--workers", str(workers))
            rates[workers] = summary["trials_per_min"]  # while the workers ran
    ratio = rates[2] / rates[1]
    return [with_goal(
        Figure(f"tune: trials a minute, 2 workers on one study ({trials} trials × {variants} "
               f"variants × {seconds} s; baseline: 1 worker)", rates[2], "trials/min",
               rates[1], ratio),
        ratio >= 1.8, "≥ 1.8× one worker",
    )]  # fmt: skip


def size_figures() -> list[Figure]:
    """The issue's size on this machine: 200 trials × 16 variants × 20 s, two workers."""
    with tempfile.TemporaryDirectory() as tmp:
        wall, summary = _tune(Path(tmp) / "size", "--scenario", "paper", "--trials", "200",
                              "--variants", "16", "--workers", "2", "--seed", "0")  # fmt: skip
    return [
        with_goal(Figure("tune: 200 trials × 16 variants × 20 s, 2 workers (the whole command)",
                         wall / 60.0, "min"), wall <= 600.0, "≤ 10 min"),
        with_goal(Figure("tune: held-out worst-joint RMS, sim-tuned ÷ tuned (16 held-out "
                         "variants)", summary["held_out_improvement"], "×"),
                  summary["held_out_improvement"] >= 2.0, "≥ 2×"),
    ]  # fmt: skip


def sampler_figures() -> list[Figure]:
    """TPE against CMA-ES: the best cost after the same trials (lower is better)."""
    best = {}
    with tempfile.TemporaryDirectory() as tmp:
        for sampler in ("tpe", "cmaes"):
            _, summary = _tune(Path(tmp) / sampler, "--scenario", "paper-coulomb", "--trials",
                               "80", "--variants", "8", "--duration", "8", "--workers", "2",
                               "--seed", "1", "--sampler", sampler)  # fmt: skip
            best[sampler] = summary["best_cost"]
    return [Figure("tune: best cost after 80 trials, TPE (baseline: CMA-ES, same settings)",
                   best["tpe"], "cost", best["cmaes"], best["tpe"] / best["cmaes"])]  # fmt: skip


def measure_tune(quick: bool) -> list[Figure]:
    figures = workers_figures(quick)
    if not quick:
        figures += sampler_figures() + size_figures()
    return figures


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--part", choices=("workers", "size", "samplers"), default=None)
    args = parser.parse_args()
    parts = {"workers": lambda: workers_figures(False), "size": size_figures,
             "samplers": sampler_figures}  # fmt: skip
    figures = parts[args.part]() if args.part else measure_tune(quick=False)
    print(format_table(figures))
    return 0


if __name__ == "__main__":
    sys.exit(main())
