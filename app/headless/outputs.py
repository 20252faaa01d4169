"""What a headless run writes: metrics.json, log.mcap (`app.loop.recording`) and the paper's
figures (`app.headless.figures`), and along a path the coverage pictures and the snapshots.

The numbers come first: metrics.json and the log are written before any picture, and each
picture on its own, so that a picture that fails (matplotlib refusing a diverged run's axes, a
full disk) loses nothing else; it is named in metrics.json's `outputs_failed`. Every file is
written under a temporary name and renamed: none is ever half written.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from app.headless.figures import one_line, write_figures
from app.headless.simulate import SIGNALS5, Run
from app.loop.recording import McapRecorder
from robot_description import Q1_JOINT_NAMES, DuctRobot
from robot_description.camera import CAMERAS, CameraRenderer, encode_jpeg
from robot_description.coverage import CoverageGrid
from robot_description.duct import Surface

# matplotlib (≈ 1.5 s) is imported inside write_coverage, where it draws: the console reads this
# module's metrics and snapshots without drawing a coverage picture


def rms_per_joint(x: np.ndarray) -> list[float]:
    """The RMS of each column of x (n, 5) (nan where n = 0)."""
    return np.sqrt(np.mean(x**2, axis=0)).tolist() if len(x) else [float("nan")] * x.shape[1]


def metrics(run: Run) -> dict:
    """metrics.json for one run (errors in rad, per joint in q1 order)."""
    s = run.scenario
    e = run.signals["e"]
    after = e[run.t >= s.transient_s]
    duration = float(run.t[-1] + 1.0 / s.rate_hz) if len(run.t) else 0.0
    return {
        "controller": s.controller,
        "scenario": s.name,
        "disturbance": s.disturbance_kind,
        "friction": s.friction_kind,
        "rate_hz": s.rate_hz,
        "plant_substeps": s.plant_substeps,
        # only where there is one: a run without a delay writes today's keys
        **(
            {
                "plant_command_delay_periods": s.command_delay_periods,
                "delay_predicted": s.predict_delay,
            }
            if s.command_delay_periods
            else {}
        ),
        "duration_s": duration,
        "transient_s": s.transient_s,
        "joints": list(Q1_JOINT_NAMES),
        "rms_error": rms_per_joint(e),
        "max_error": np.max(np.abs(e), axis=0).tolist(),
        "rms_error_after_transient": rms_per_joint(after),
        "max_error_after_transient": (
            np.max(np.abs(after), axis=0).tolist() if len(after) else [float("nan")] * 5
        ),
        "max_abs_torque": np.max(np.abs(run.signals["tau"]), axis=0).tolist(),
        **_brush_metrics(run),
        "saturated_fraction": float(np.mean(np.any(run.saturated, axis=1))),
        "weight_norm_final": float(run.weight_norm[-1]),
        "weight_norm_max": float(np.max(run.weight_norm)),
        "diverged": run.diverged,
        "divergence_reason": run.divergence_reason,
        "stability_spectral_radius": run.stability.spectral_radius,
        "gains": s.gains.to_dict(),
        "discretisation": s.discretisation,
        "wall_s": run.wall_s,
        "real_time_factor": duration / run.wall_s if run.wall_s > 0 else float("nan"),
        "engine": run.extra.get("engine", ""),
        **({"link": run.extra["link"]} if "link" in run.extra else {}),
    }


def _brush_metrics(run: Run) -> dict:
    """Brush-tip Cartesian error ‖p_desired − p_actual‖ [m] after the transient."""
    if run.brush_desired is None or not len(run.t):
        return {"brush_rms_error_m": float("nan"), "brush_max_error_m": float("nan")}
    error = np.linalg.norm(run.brush_desired - run.brush_actual, axis=1)
    after = error[run.t >= run.scenario.transient_s]
    if not len(after):
        return {"brush_rms_error_m": float("nan"), "brush_max_error_m": float("nan")}
    return {
        "brush_rms_error_m": float(np.sqrt(np.mean(after**2))),
        "brush_max_error_m": float(np.max(after)),
    }


def _replace_from_temporary(path: Path, write) -> None:
    """`write(tmp)` then rename tmp over `path` (the temporary removed if writing fails)."""
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_json(path: Path, data: dict) -> None:
    """`data` as indented JSON in `path`, whole or not at all."""
    text = json.dumps(data, indent=2) + "\n"
    _replace_from_temporary(path, lambda tmp: tmp.write_text(text))


def write_log(run: Run, path: Path) -> int:
    count = 0

    def write(tmp: Path) -> None:
        nonlocal count
        metadata = {
            "scenario": run.scenario.name,
            "controller": run.scenario.controller,
            "disturbance": run.scenario.disturbance_kind,
        }
        with McapRecorder(tmp, metadata=metadata) as rec:
            for k in range(len(run.t)):
                record = {"t": float(run.t[k]), "q": run.q[k], "dq": run.dq[k]}
                for name in SIGNALS5:
                    record[name] = run.signals[name][k]
                record["weight_norm"] = float(run.weight_norm[k])
                record["saturated"] = run.saturated[k].tolist()
                rec.write(record)
            count = rec.count

    _replace_from_temporary(path, write)
    return count


COVERAGE_RATE_HZ = 100.0  # brush positions taken for coverage (≤ 3 mm apart at 0.3 m/s)


def coverage_of(run: Run, duct):
    """The `CoverageGrid` of what the run's brush cleaned in `duct`
    (`robot_description.coverage`), from its actual brush positions at ≈ COVERAGE_RATE_HZ."""
    grid = CoverageGrid(duct)
    if run.brush_actual is not None and len(run.brush_actual):
        every = max(1, round(run.scenario.rate_hz / COVERAGE_RATE_HZ))
        positions = run.brush_actual[::every]
        grid.add(positions[np.all(np.isfinite(positions), axis=1)])
    return grid


def write_coverage(grid, out_dir: Path, *, failed: dict[str, str] | None = None) -> dict:
    """metrics.json's `coverage` and one PNG per surface (cleaned light, dusty dark; s along
    the duct to the right), each on its own: one that fails is named in `failed` (if given;
    else its error is raised) and left out of `images`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    images = []
    for surface in Surface:
        name = f"coverage_{surface.name.lower()}.png"
        try:
            image = grid.image(surface)
            _replace_from_temporary(
                out_dir / name,
                lambda tmp, image=image: plt.imsave(
                    tmp, image, cmap="gray", vmin=0, vmax=255, format="png"
                ),
            )
        except Exception as error:  # a picture: recorded, and the next one drawn
            if failed is None:
                raise
            failed[name] = one_line(error)
            continue
        images.append(name)
    return {"cell_m": grid.cell_m, "surfaces": grid.fractions(), "images": images,
            "brush_samples": grid.samples, "touching_samples": grid.touching_samples}  # fmt: skip


SNAPSHOT_STATIONS = 3  # before/after camera pictures along a path (its start, middle, end)


def write_snapshots(run: Run, duct, grid, out_dir: Path) -> list[dict]:
    """Before/after pictures for the report (NADCA asks for inspections before and after
    cleaning, with photos): the brush camera at SNAPSHOT_STATIONS moments of the run where the
    brush touched a surface (else evenly over the run) (`snapshot_pictures`)."""
    if run.brush_actual is None or not len(run.t):
        return []
    touching = np.flatnonzero(_touching(grid, run.brush_actual))
    moments = touching if len(touching) >= SNAPSHOT_STATIONS else np.arange(len(run.t))
    picks = moments[np.linspace(0, len(moments) - 1, SNAPSHOT_STATIONS).round().astype(int)]
    return snapshot_pictures(
        duct, grid, [(float(run.t[i]), np.asarray(run.q[i], dtype=float)) for i in picks], out_dir
    )


def snapshot_pictures(duct, grid, moments, out_dir: Path) -> list[dict]:
    """The brush camera at each moment (t [s], q (6,) = x, y, θ, θ1, θ2, θ3), rendered with the
    duct all dusty ("before") and with what `grid` holds as cleaned ("after"):
    `snapshot_<k>_before|after.jpg` in out_dir, and their entries for metrics.json."""
    robot = DuctRobot.load()
    renderers = {"before": CameraRenderer(duct, CoverageGrid(duct)),
                 "after": CameraRenderer(duct, grid)}  # fmt: skip
    frame, intrinsics = CAMERAS["brush"]
    shots = []
    for k, (t_s, q) in enumerate(moments):
        T = robot.frame_pose(q, frame)
        entry = {"t_s": float(t_s), "station_m": float(duct.station_of(q[:3]))}
        for name, renderer in renderers.items():
            file = f"snapshot_{k}_{name}.jpg"
            jpeg = encode_jpeg(renderer.render(T, intrinsics), quality=85)
            _replace_from_temporary(out_dir / file, lambda tmp, jpeg=jpeg: tmp.write_bytes(jpeg))
            entry[name] = file
        shots.append(entry)
    return shots


def _touching(grid, positions: np.ndarray) -> np.ndarray:
    """Whether the brush at each position (n, 3) touches a surface."""
    near = np.zeros(len(positions), dtype=bool)
    for _, (_, _, distance) in grid.surface_coordinates(positions).items():
        near |= np.abs(distance) <= grid.reach_m
    return near


def write_outputs(run: Run, out_dir: Path, *, companion: Run | None = None, duct=None) -> dict:
    """metrics.json and log.mcap, then the pictures — in a `duct` the coverage and the
    snapshots, then the figures — each on its own; returns the metrics.

    metrics.json is written first (the numbers of the run are never lost to a picture) and
    again at the end with the files written. An output that fails is named, with why, in
    metrics.json's `outputs_failed` ({file or "snapshots": "Error: …"}; empty when all were
    written) and the others are still written. OSError if metrics.json itself cannot be
    written (out_dir not writable: nothing else would be either)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    result = metrics(run)
    if companion is not None:
        result["companion"] = {
            k: metrics(companion)[k]
            for k in (
                "disturbance",
                "rms_error_after_transient",
                "max_error_after_transient",
                "diverged",
            )
        }
    failed: dict[str, str] = {}
    result["outputs_failed"] = failed
    result["figures"] = []
    write_json(out_dir / "metrics.json", result)
    try:
        write_log(run, out_dir / "log.mcap")
    except Exception as error:  # an output: recorded, and the pictures still drawn
        failed["log.mcap"] = one_line(error)
    if duct is not None:
        grid = None
        try:
            grid = coverage_of(run, duct)
            result["coverage"] = write_coverage(grid, out_dir, failed=failed)
        except Exception as error:
            failed["coverage"] = one_line(error)
        if grid is not None:
            try:
                result["snapshots"] = write_snapshots(run, duct, grid, out_dir)
            except Exception as error:
                failed["snapshots"] = one_line(error)
    result["figures"] = write_figures(run, out_dir, companion=companion, failed=failed)
    write_json(out_dir / "metrics.json", result)
    return result
