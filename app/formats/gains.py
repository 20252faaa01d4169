"""Gains files: a `[controller.gains]` table in TOML — `ductbot tune`'s `gains.toml`, or any
scenario file's — for `--gains FILE` on `headless`, `serve` and `tune`."""

from __future__ import annotations

import tomllib
from pathlib import Path

from app.formats.scenario import ScenarioError, parse_scenario
from controller.gains import Gains


def load_gains_file(path: str | Path) -> Gains:
    """A gains file (`gains_toml`, or any scenario file's [controller.gains]; a table without
    a preset starts from "sim-tuned"); ScenarioError naming the field if it is not one."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_bytes().decode("utf-8"))
    except OSError as error:
        raise ScenarioError(f"--gains {path}: {error.strerror}") from None
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as error:
        raise ScenarioError(f"--gains {path}: not a TOML file: {error}") from None
    controller = data.get("controller")
    table = controller.get("gains") if isinstance(controller, dict) else None
    if not isinstance(table, dict | str):
        raise ScenarioError(f"--gains {path}: no [controller.gains] table")
    try:
        return parse_scenario({"controller": {"gains": table}}, name=path.stem).gains
    except ScenarioError as error:
        raise ScenarioError(f"--gains {path}: {error}") from None


def gains_toml(gains: Gains, comment: str = "") -> str:
    """A `[controller.gains]` table, as a scenario file has it (`app.formats.scenario`)."""
    lines = [f"# {line}" for line in comment.splitlines()] + ["[controller.gains]"]
    for name, value in gains.to_dict().items():
        if isinstance(value, list):
            value = "[" + ", ".join(f"{v:.6g}" for v in value) + "]"
        else:
            value = f"{value:.6g}"
        lines.append(f"{name} = {value}")
    return "\n".join(lines) + "\n"
