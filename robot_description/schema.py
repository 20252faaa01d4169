"""What the file formats share: strict pydantic models, one refusal style, their JSON Schema.

The scenario TOML (`app.formats.scenario.ScenarioFile`), the path JSON
(`controller.planning.PathFile`) and the duct layout JSON (`robot_description.duct.LayoutFile`) are
declared once each, as models on `FileModel`. `refusal` turns a pydantic `ValidationError` into the
field's path in the file and a reason that says what is allowed there (read from the JSON Schema
`ductbot schema`
prints, units from the key's suffix: `_m` m, `_mps` m/s, …) and the value received:

    width_m: must be in [0.1, 5] m, got 0.05
    segments[1].type: must be one of 'straight' or 'elbow', got 'bend'
    settings.platform_speed_mps: must be in (0, 1] m/s, got 3
    durration_s: unknown key 'durration_s' (allowed keys: name, duration_s, …)

Before any of that, `read_bytes`, `json_document` and `toml_document` turn a file into the data
a model validates, or refuse it in one line (`FileContentError`): larger than MAX_FILE_BYTES,
not UTF-8 text, not JSON or TOML, a key given twice, nested or with integers beyond what the
parsers take.

Imports nothing of ductbot.
"""

from __future__ import annotations

import functools
import json
import math
import os
import re
import sys
import tomllib
from typing import Annotated, Any, NamedTuple

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, ValidationError, WrapValidator
from pydantic_core import PydanticCustomError

_UNITS = {  # key suffix → unit, longest suffixes first
    "_radps2": "rad/s²",
    "_mps2": "m/s²",
    "_radps": "rad/s",
    "_mps": "m/s",
    "_Nms": "N·m·s/rad",
    "_Nm": "N·m",
    "_rad": "rad",
    "_hz": "Hz",
    "_kg": "kg",
    "_m": "m",
    "_s": "s",
}


MAX_FILE_BYTES = 16 * 2**20
"""The largest file ductbot reads [bytes]: a layout, a path or a scenario is a few kB; a larger
file is no such file (or /dev/zero), refused before it is read whole."""
COORDINATE_LIMIT = 1e6
"""The largest |x|, |y| [m] or angle [rad] a file may give: 1000 km or 160 000 turns, where a
float64 still resolves 1e-10. Beyond it a run loses the precision its errors are measured in (a
path starting at a wheel angle of 1e12 rad ran with the brush 0.3 m off), and at 1e308 the
planner's spline and the figures overflow."""


class FileContentError(ValueError):
    """A file's bytes that are no document of its format; the message says why in one line
    (the caller names the file)."""


def read_bytes(path: str | os.PathLike[str]) -> bytes:
    """A file's bytes, at most MAX_FILE_BYTES (read no further: a device or a growing file
    never fills memory). OSError if it cannot be read, FileContentError if it is larger."""
    with open(path, "rb") as stream:
        raw = stream.read(MAX_FILE_BYTES + 1)
    if len(raw) > MAX_FILE_BYTES:
        raise FileContentError(
            f"larger than {MAX_FILE_BYTES // 2**20} MB, the most ductbot reads from a file"
        )
    return raw


def _text(raw: bytes, kind: str) -> str:
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as error:
        byte = raw[error.start]
        raise FileContentError(
            f"not a {kind} file: not UTF-8 text (byte 0x{byte:02x} at offset {error.start})"
        ) from None


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    """json's object_pairs_hook: an object whose key appears twice is refused (Python's json
    would keep the last one silently; TOML refuses it too)."""
    data: dict[str, Any] = {}
    for key, value in pairs:
        if key in data:
            raise FileContentError(f"the key {_quoted(key)} appears twice in one object")
        data[key] = value
    return data


def json_document(raw: bytes) -> Any:
    """The JSON value of a file's bytes (UTF-8, RFC 8259, each key once per object); NaN,
    Infinity and numbers beyond float64 (1e309) are let through as float nan and inf, for the
    model to refuse at their field. FileContentError otherwise."""
    text = _text(raw, "JSON")
    try:
        return json.loads(text, object_pairs_hook=_unique_keys)
    except json.JSONDecodeError as error:
        raise FileContentError(
            f"not a JSON file: line {error.lineno}, column {error.colno}: {error.msg}"
        ) from None
    except RecursionError:
        raise FileContentError("not a JSON file ductbot reads: nested too deeply") from None
    except FileContentError:
        raise
    except ValueError as error:
        raise FileContentError(f"not a JSON file ductbot reads: {_parser_refusal(error)}") from None


def toml_document(raw: bytes) -> dict[str, Any]:
    """The TOML table of a file's bytes (UTF-8, TOML 1.0); nan and inf are let through for the
    model to refuse at their field. FileContentError otherwise."""
    text = _text(raw, "TOML")
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise FileContentError(f"not a TOML file: {error}") from None
    except RecursionError:
        raise FileContentError("not a TOML file ductbot reads: nested too deeply") from None
    except ValueError as error:
        raise FileContentError(f"not a TOML file ductbot reads: {_parser_refusal(error)}") from None


def _parser_refusal(error: ValueError) -> str:
    """A parser's ValueError in a file's words: Python converts no integer of more than
    `sys.get_int_max_str_digits()` digits (4300)."""
    if "integer string conversion" in str(error):
        return f"an integer of more than {sys.get_int_max_str_digits()} digits"
    return str(error).splitlines()[0] if str(error) else type(error).__name__


class FileModel(BaseModel):
    """A table (TOML) or object (JSON) of a ductbot file: unknown keys, a string or a boolean
    for a number, and non-finite numbers are refused."""

    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)


def numbers(count: int, *, limit: float | None = None) -> Any:
    """The type of exactly `count` numbers, e.g. (x, y) [m] or q1 (5,) [rad]; each within
    ±`limit` if given (`COORDINATE_LIMIT` for positions and angles)."""
    number = float if limit is None else Annotated[float, Field(ge=-limit, le=limit)]
    return Annotated[list[number], Field(min_length=count, max_length=count)]


def _a_name(value: str) -> str:
    if not value.isprintable() or "/" in value or "\\" in value or value in (".", ".."):
        raise refused(
            "must be a name of printable characters, without '/' or '\\' and not '.' or '..' "
            f"(runs/<name> is a directory), got {_shown(value)}"
        )
    return value


Name = Annotated[str, Field(min_length=1, max_length=100), AfterValidator(_a_name)]
"""A run's name (`name` of a scenario or a path file): runs/<name> is its default output
directory, and it is printed: a name with a '/' would write elsewhere, one with a newline or a
lone surrogate would break the line it is printed on."""


def refused(reason: str) -> PydanticCustomError:
    """The error a validator raises with a whole reason ("must be …, got …")."""
    return PydanticCustomError("refused", "{reason}", {"reason": reason})


def refused_whole(reason: str) -> WrapValidator:
    """Refuse any error inside a value at the value itself (a value of several shapes)."""

    def check(value: Any, handler: Any) -> Any:
        try:
            return handler(value)
        except ValidationError:
            raise refused(f"{reason}, got {_shown(value)}") from None

    return WrapValidator(check)


class Refusal(NamedTuple):
    """Why a file was refused: the field's `path` ("segments[1].radius_m", "" for the whole
    file) and the `reason` ("must be in [0.25, 100] m, got 0.2")."""

    path: str
    reason: str

    def __str__(self) -> str:
        return f"{self.path}: {self.reason}" if self.path else self.reason


def refusal(
    error: ValidationError, model: type[BaseModel], data: Any, *, mapping: str = "an object"
) -> Refusal:
    """The first error of `model.model_validate(data)`, named by its path in `data`; `mapping`
    is what the format calls a key–value collection ("a table" in TOML)."""
    details = error.errors()[0]
    kind, value = details["type"], details.get("input")
    schema = _json_schema(model)
    path, node, parent = _locate(details["loc"], data, schema)
    if kind in ("union_tag_invalid", "union_tag_not_found"):  # a table's `type` or `kind`
        tag = node["discriminator"]["propertyName"]
        path, value = f"{path}.{tag}".lstrip("."), details["ctx"].get("tag")
        tags = [_deref(member, schema)["properties"][tag] for member in node["oneOf"]]
        node = {"enum": [choice for t in tags for choice in t.get("enum", [t.get("const")])]}
        kind = "missing" if kind == "union_tag_not_found" else "literal_error"
    got = f", got {_shown(value)}"
    if kind == "missing":
        return Refusal(path, "missing")
    if kind == "extra_forbidden":
        allowed = ", ".join(parent.get("properties", {}))
        return Refusal(path, f"unknown key {_quoted(details['loc'][-1])} (allowed keys: {allowed})")
    if kind == "refused":
        return Refusal(path, details["msg"])
    if kind in ("model_type", "model_attributes_type", "dict_type"):
        return Refusal(path, f"must be {mapping}{got}")
    if "enum" in node or "const" in node:
        return Refusal(path, f"must be {_choices(node.get('enum', [node.get('const')]))}{got}")
    if node.get("type") in ("number", "integer"):
        return Refusal(path, _number_reason(node, value, _unit(path)))
    if node.get("type") == "array":
        items = node.get("items", {}).get("type")
        low, high = node.get("minItems"), node.get("maxItems")
        shape = f"{low} numbers" if low == high and items == "number" else "a list"
        return Refusal(path, f"must be {shape}{_count(low, high, 'items', low != high)}{got}")
    if node.get("type") == "string":
        count = _count(node.get("minLength"), node.get("maxLength"), "characters")
        return Refusal(path, f"must be a string{count}{got}")
    return Refusal(path, details["msg"][0].lower() + details["msg"][1:] + got)


def out_of_range(path: str, value: float, low: float, high: float) -> Refusal:
    """A value that a check after the schema finds outside [low, high] (e.g. an elbow's radius
    against the section's width), in the same words."""
    allowed = _range({"minimum": low, "maximum": high}, _unit(path))
    return Refusal(path, f"must be {allowed}, got {_shown(value)}")


def print_json_schema(model: type[BaseModel]) -> int:
    """Print the format's JSON Schema (indent 2) to stdout; the exit code 0."""
    print(json.dumps(model.model_json_schema(), indent=2))
    return 0


# ------------------------------------------------------------------------------ the walk
@functools.cache
def _json_schema(model: type[BaseModel]) -> dict:
    return model.model_json_schema()


def _locate(loc: tuple, data: Any, schema: dict) -> tuple[str, dict, dict]:
    """(path in the file, the field's JSON Schema, its parent object's) of an error's `loc`.
    pydantic's loc also names the union member it tried ("elbow"): no key of the file, so not
    printed; the walk goes on in that member."""
    node, parent, value, path = schema, {}, data, ""
    for key in loc:
        node = _deref(node, schema)
        if isinstance(key, int):
            parent, node, path = node, node.get("items", {}), f"{path}[{key}]"
            value = value[key] if isinstance(value, list) and 0 <= key < len(value) else None
        elif (isinstance(value, dict) and key in value) or key in node.get("properties", {}):
            parent, node = node, node.get("properties", {}).get(key, {})
            value = value.get(key) if isinstance(value, dict) else None
            path = f"{path}.{_key(key)}" if path else _key(key)
        elif key in (mapping := node.get("discriminator", {}).get("mapping", {})):
            node = {"$ref": mapping[key]}
        else:  # a member tagged with its model's name
            titled = [m for m in node.get("oneOf", []) if _deref(m, schema).get("title") == key]
            node = titled[0] if titled else node
    return path, _deref(node, schema), parent


def _deref(node: dict, schema: dict) -> dict:
    """Follow $ref (pydantic < 2.9 writes one beside a default as allOf [$ref]), and go from
    an optional value (X or null) to X."""
    while True:
        if "$ref" in node:
            node = schema["$defs"][node["$ref"].rsplit("/", 1)[-1]]
        elif len(node.get("allOf", [])) == 1:
            node = node["allOf"][0]
        elif len(options := node.get("anyOf", [])) == 2 and {"type": "null"} in options:
            node = next(option for option in options if option != {"type": "null"})
        else:
            return node


# ------------------------------------------------------------------------------ the words
def _number_reason(node: dict, value: Any, unit: str) -> str:
    allowed = _range(node, unit)
    what = "an integer" if node["type"] == "integer" else "a number"
    if what == "an integer" or isinstance(value, bool) or not isinstance(value, int | float):
        return f"must be {f'{what} {allowed}'.strip()}, got {_shown(value)}"
    if not allowed:
        return f"must be a finite number, got {_shown(value)}"
    finite = not isinstance(value, float) or math.isfinite(value)  # an int of 400 digits too
    return f"must be {allowed}, got {_shown(value)}" + ("" if finite else " (not finite)")


def _range(node: dict, unit: str) -> str:
    """'in [0.1, 5] m', 'in (0, 1]', '≥ 0 s' or '' from a JSON Schema's bounds."""
    low = node.get("minimum", node.get("exclusiveMinimum"))
    high = node.get("maximum", node.get("exclusiveMaximum"))
    opening = "(" if "exclusiveMinimum" in node else "["
    closing = ")" if "exclusiveMaximum" in node else "]"
    if low is not None and high is not None:
        text = f"in {opening}{_number(low)}, {_number(high)}{closing}"
    elif low is not None:
        text = f"{'>' if opening == '(' else '≥'} {_number(low)}"
    elif high is not None:
        text = f"{'<' if closing == ')' else '≤'} {_number(high)}"
    else:
        return ""
    return f"{text} {unit}".strip()


def _count(low: int | None, high: int | None, what: str, shown: bool = True) -> str:
    if not shown or (low is None and high is None):
        return ""
    if low is not None and high is not None:
        return f" of {low} to {high} {what}"
    return f" of at most {high} {what}" if high is not None else f" of at least {low} {what}"


def _choices(values: list) -> str:
    shown = [repr(value) for value in values]
    return shown[0] if len(shown) == 1 else f"one of {', '.join(shown[:-1])} or {shown[-1]}"


def _number(value: float) -> str:
    return str(value) if isinstance(value, int) else f"{value:g}"


def _shown(value: Any) -> str:
    try:
        text = repr(value)
    except (RecursionError, ValueError):  # lists in lists 900 deep; an int of 5000 digits
        return f"a {type(value).__name__} too large to show"
    if len(text) <= 60:
        return text
    return f"{text[:50]}… ({len(value)} items)" if isinstance(value, list | dict) else text[:60]


def _key(key: str) -> str:
    """A key as a part of a field's path: as it is if it is a name (`duration_s`), else quoted
    (a key the file made up may hold a dot, a newline or a lone surrogate: the message stays
    one printable line)."""
    return key if re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", key) else _quoted(key)


def _quoted(key: Any) -> str:
    """A key as Python quotes it (escapes for a newline, a lone surrogate), at most 40
    characters: "'a very long…'"."""
    quoted = repr(key)
    return quoted if len(quoted) <= 40 else f"{quoted[:38]}…{quoted[-1]}"


def _leaf(path: str) -> str:
    return re.sub(r"\[\d+\]", "", path).rsplit(".", 1)[-1]


def _unit(path: str) -> str:
    return next((unit for suffix, unit in _UNITS.items() if _leaf(path).endswith(suffix)), "")
