"""Path files: an operator's sketched cleaning path as versioned JSON (README "File formats").

Reading and writing only; the format is `controller.planning.PathFile` (`ductbot schema path`),
read by `Sketch.from_dict`.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from controller.planning import PlanningError, Sketch
from robot_description.schema import FileContentError, json_document, read_bytes


class PathFileError(ValueError):
    """A path file that cannot be read; the message names the file and the field."""


def load_path_file(path: str | os.PathLike[str]) -> Sketch:
    """The sketch of a path file; PathFileError "path file FILE: …" naming the field, or why
    the file is no path file (unreadable, larger than 16 MB, not UTF-8 JSON, a key twice)."""
    path = Path(path)
    try:
        raw = read_bytes(path)
    except OSError as error:
        raise PathFileError(f"path file {path}: cannot be read ({error.strerror})") from None
    except FileContentError as error:
        raise PathFileError(f"path file {path}: {error}") from None
    return sketch_from_bytes(raw, source=str(path))


def sketch_from_bytes(raw: bytes, *, source: str = "(bytes)") -> Sketch:
    """The sketch a path file's bytes hold (`load_path_file` without the reading); every
    refusal is a one-line PathFileError "path file SOURCE: field: why"."""
    try:
        return Sketch.from_dict(json_document(raw))
    except FileContentError as error:
        raise PathFileError(f"path file {source}: {error}") from None
    except PlanningError as error:
        raise PathFileError(f"path file {source}: {error}") from None


def save_path_file(sketch: Sketch, path: str | os.PathLike[str]) -> Path:
    """Write atomically (a temporary file renamed over the target): never half a file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(sketch.to_dict(), indent=2) + "\n", encoding="utf-8")
    os.replace(tmp, path)
    return path
