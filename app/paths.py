"""Path files: an operator's sketched cleaning path as versioned JSON (README "File formats").

Reading and writing only; the format is `controller.planning.PathFile` (`ductbot schema path`),
read by `Sketch.from_dict`.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from controller.planning import PlanningError, Sketch


class PathFileError(ValueError):
    """A path file that cannot be read; the message names the file and the field."""


def load_path_file(path: str | os.PathLike[str]) -> Sketch:
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as error:
        raise PathFileError(f"path file {path}: cannot be read ({error.strerror})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as error:
        raise PathFileError(
            f"path file {path}: not JSON (line {error.lineno}, column {error.colno}: {error.msg})"
        ) from None
    try:
        return Sketch.from_dict(data)
    except PlanningError as error:
        raise PathFileError(f"path file {path}: {error}") from None


def save_path_file(sketch: Sketch, path: str | os.PathLike[str]) -> Path:
    """Write atomically (a temporary file renamed over the target): never half a file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(sketch.to_dict(), indent=2) + "\n", encoding="utf-8")
    os.replace(tmp, path)
    return path
