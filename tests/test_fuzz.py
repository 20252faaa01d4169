"""Bad input, everywhere (issue 19): the three file parsers and the wire decoders fuzzed with
hypothesis, and the command line fed bad files and bad numbers.

The property, for a scenario TOML (`app.formats.scenario.scenario_from_bytes`), a path JSON
(`app.formats.paths.sketch_from_bytes`) and a layout JSON
(`robot_description.duct.layout_from_bytes`): whatever the bytes, the parser returns a valid object
(one that survives its own round trip) or raises the project's own error (ScenarioError,
PathFileError, DuctLayoutError) whose message is one printable line naming the field
(`settings.platform_speed_mps: …`) or saying why the file is no such file (`not a JSON file: …`).
Never another exception: a KeyError, a RecursionError or an OverflowError reaches the operator as a
traceback.

The inputs: any bytes, and mutated copies of the packaged files (app/scenarios/paper.toml,
app/scenarios/demo-wall-pass.json, robot_description/layouts/default.json): values replaced by
values of any type (huge, tiny, nan, inf, 1e309, integers of 5000 digits, strings with newlines
and lone surrogates, nested lists), keys dropped, duplicated or made up, bytes flipped. Seeded
(derandomize): the same examples on every run. DUCTBOT_FUZZ_EXAMPLES sets how many per test
(default 500); e.g. DUCTBOT_FUZZ_EXAMPLES=20000 for a long hunt.
"""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, currently_in_test_context, event, given, settings
from hypothesis import strategies as st

from app.formats.paths import PathFileError, load_path_file, sketch_from_bytes
from app.formats.scenario import Scenario, ScenarioError, ScenarioFile, scenario_from_bytes
from controller.planning import PathFile, Sketch
from robot_description.duct import DuctLayout, DuctLayoutError, LayoutFile, layout_from_bytes
from robot_description.schema import MAX_FILE_BYTES
from tests.ductbot_cli import REPO, ductbot_command

PAPER_TOML = (REPO / "app/scenarios/paper.toml").read_text(encoding="utf-8")
DEMO_PATH = REPO / "app/scenarios/demo-wall-pass.json"
DEFAULT_LAYOUT = REPO / "robot_description/layouts/default.json"

EXAMPLES = int(os.environ.get("DUCTBOT_FUZZ_EXAMPLES", "500"))
FUZZ = settings(
    max_examples=EXAMPLES,
    derandomize=True,  # seeded: the same examples on every run, in CI and here
    database=None,  # nothing written under .hypothesis/
    deadline=None,  # a layout's self-overlap check takes longer on a slow machine
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)


# ------------------------------------------------------------------------------ the property
_KEY = r"(?:[A-Za-z_]\w*|'(?:[^'\\]|\\.)*'|\"(?:[^\"\\]|\\.)*\")(?:\[\d+\])*"
FIELD_PATH = re.compile(rf"{_KEY}(?:\.{_KEY})*(?:: | and segments\[\d+\] )")
"""A refusal that names a field: `segments[2].radius_m: …`, `'odd key'.x: …`, or the layout's
overlap `segments[0] and segments[2] come within …`."""
WHOLE_FILE = (
    "not a TOML file",
    "not a JSON file",
    "larger than 16 MB",
    "the key ",  # … appears twice in one object
    "(file): ",  # a path file that is not an object
    "a layout must be ",  # a layout that is not an object
)


def outcome(what: str) -> None:
    """Counted per test by `pytest --hypothesis-show-statistics` (how many examples a parser
    accepted, refused at a field, refused whole)."""
    if currently_in_test_context():
        event(what)


def assert_refusal(error: Exception, prefix: str) -> None:
    """One printable line: the file (`prefix`), then a field's path or why the whole file is
    refused."""
    message = str(error)
    assert message.isprintable(), repr(message)  # no newline, no lone surrogate, no control
    assert message.startswith(prefix), message
    rest = message[len(prefix) :]
    assert rest.startswith(WHOLE_FILE) or FIELD_PATH.match(rest), message
    outcome("refused: the whole file" if rest.startswith(WHOLE_FILE) else "refused: a field")


def parse_scenario_bytes(raw: bytes) -> Scenario:
    return scenario_from_bytes(raw, name="fuzz", source="fuzz.toml")


def parse_path_bytes(raw: bytes) -> Sketch:
    return sketch_from_bytes(raw, source="fuzz.json")


def parse_layout_bytes(raw: bytes) -> DuctLayout:
    return layout_from_bytes(raw, source="fuzz.json")


def check_scenario(raw: bytes) -> Scenario | None:
    try:
        scenario = parse_scenario_bytes(raw)
    except ScenarioError as error:
        assert_refusal(error, "fuzz.toml: ")
        return None
    assert isinstance(scenario, Scenario)
    assert 0 < scenario.duration_s <= 3600 and 0 <= scenario.transient_s < scenario.duration_s
    assert math.isfinite(scenario.rate_hz) and 1 <= scenario.plant_substeps <= 64
    outcome("accepted")
    return scenario


def check_path(raw: bytes) -> Sketch | None:
    try:
        sketch = parse_path_bytes(raw)
    except PathFileError as error:
        assert_refusal(error, "path file fuzz.json: ")
        return None
    again = Sketch.from_dict(json.loads(json.dumps(sketch.to_dict())))
    assert again.to_dict() == sketch.to_dict()
    outcome("accepted")
    return sketch


def check_layout(raw: bytes) -> DuctLayout | None:
    try:
        layout = parse_layout_bytes(raw)
    except DuctLayoutError as error:
        assert_refusal(error, "fuzz.json: ")
        return None
    assert DuctLayout.from_dict(layout.to_dict()) == layout
    outcome("accepted")
    return layout


# ------------------------------------------------------------------------------ the values
def _schema_keys(model) -> list[str]:
    """Every key a format knows (its JSON Schema's property names, nested ones too): made-up
    keys that a parser recognises reach deeper than random ones."""
    keys: set[str] = set()

    def walk(node):
        if isinstance(node, dict):
            keys.update(node.get("properties", {}))
            for value in node.values():
                walk(value)
        elif isinstance(node, list):
            for value in node:
                walk(value)

    walk(model.model_json_schema())
    return sorted(keys)


SCENARIO_KEYS = _schema_keys(ScenarioFile)
PATH_KEYS = _schema_keys(PathFile)
LAYOUT_KEYS = _schema_keys(LayoutFile)

EDGE_NUMBERS = [0, -0.0, 1, -1, 5e-324, 1e-300, 1e-9, 0.5, 2.0, 1e6, 1e6 + 1, 1e300, -1e308,
                1.7976931348623157e308, 2**31, 2**63, 2**64, -(2**63) - 1, 10**30, 10**400,
                math.nan, math.inf, -math.inf]  # fmt: skip
numbers = st.one_of(
    st.sampled_from(EDGE_NUMBERS),
    st.integers(min_value=-1000, max_value=10_000),
    st.floats(min_value=-10, max_value=10),  # near the ranges: sometimes valid
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(),
)
strings = st.one_of(
    st.sampled_from(["", "paper", "arc", "baseline", "sinusoids", "steps", "none", "straight",
                     "elbow", "left", "up", "ductbot-path", "..", "a/b", "\n", "\ud800",
                     "x" * 200, "sim-tuned", "coulomb-viscous"]),
    st.text(max_size=20),
)  # fmt: skip
scalars = st.one_of(numbers, strings, st.booleans(), st.none())
vectors = st.one_of(
    st.lists(numbers, min_size=5, max_size=5),  # q1, gains: the shapes a parser accepts
    st.lists(st.lists(numbers, min_size=5, max_size=5), min_size=1, max_size=3),
    st.lists(st.floats(-1, 1), min_size=2, max_size=3),  # points
)


keys_made_up = st.text(max_size=8)


def values(keys: list[str]):
    """Any value: scalars, vectors, and lists and objects of them, nested."""
    return st.one_of(
        scalars,
        vectors,
        st.recursive(
            scalars,
            lambda inner: st.one_of(
                st.lists(inner, max_size=4),
                st.dictionaries(st.one_of(st.sampled_from(keys), keys_made_up), inner, max_size=4),
            ),
            max_leaves=12,
        ),
    )


class Raw(str):
    """Text written into a JSON document as it is: a number beyond float64, 5000 digits,
    nesting 5000 deep."""


class Pairs(list):
    """A JSON object written from these (key, value) pairs: a key may appear twice."""


RAW_JSON = [Raw(t) for t in ("1e309", "-1e309", "1e-400", "1" * 5000, "[" * 5000 + "]" * 5000,
                             "NaN", "Infinity", "-Infinity", "1.0e+", "0x10", "'single'",
                             '"\\ud800"', "{" * 3000)]  # fmt: skip


def json_text(value) -> str:
    if isinstance(value, Raw):
        return str(value)
    if isinstance(value, Pairs):
        return "{" + ", ".join(f"{json.dumps(k)}: {json_text(v)}" for k, v in value) + "}"
    if isinstance(value, dict):
        return json_text(Pairs(value.items()))
    if isinstance(value, list):
        return "[" + ", ".join(json_text(v) for v in value) + "]"
    return json.dumps(value)  # nan and inf as NaN, Infinity: json's own extension


def json_bytes(value) -> bytes:
    return json_text(value).encode("utf-8", "surrogatepass")  # a lone surrogate: not UTF-8


# ------------------------------------------------------------------------------ the mutations
def _places(value, where=()):
    """Every (container path, key or index) of a JSON tree."""
    if isinstance(value, dict):
        for key, item in value.items():
            yield where, key
            yield from _places(item, (*where, key))
    elif isinstance(value, list):
        for index, item in enumerate(value):
            yield where, index
            yield from _places(item, (*where, index))


def _at(tree, where):
    for step in where:
        tree = tree[step]
    return tree


@st.composite
def mutated_json(draw, original: dict, keys: list[str]):
    """A copy of `original` with 1 to 4 mutations, as bytes."""
    tree = json.loads(json.dumps(original))
    any_value = values(keys)
    for _ in range(draw(st.integers(1, 4))):
        places = list(_places(tree)) if isinstance(tree, dict | list) else []
        operation = draw(st.sampled_from(["replace", "replace", "raw", "drop", "add", "duplicate",
                                          "wrap", "whole"]))  # fmt: skip
        if operation == "whole" or not places:
            tree = draw(st.one_of(any_value, st.sampled_from(RAW_JSON)))
            break
        where, key = draw(st.sampled_from(places))
        container = _at(tree, where)
        if operation == "replace":
            container[key] = draw(any_value)
        elif operation == "raw":
            container[key] = draw(st.sampled_from(RAW_JSON))
        elif operation == "wrap":
            container[key] = [container[key]]
        elif operation == "drop":
            del container[key]
        elif operation == "add" and isinstance(container, dict):
            container[draw(st.sampled_from(keys))] = draw(any_value)
        elif operation == "add":
            container.insert(key, draw(any_value))
        elif operation == "duplicate" and isinstance(container, dict):
            pairs = Pairs(container.items())
            pairs.insert(draw(st.integers(0, len(pairs))), (key, draw(any_value)))
            if where:
                _at(tree, where[:-1])[where[-1]] = pairs
            else:
                return json_bytes(pairs)
            break  # a Pairs is no dict to mutate further
    return json_bytes(tree)


def toml_text(value) -> str:
    """A value as a TOML literal (inline tables, arrays)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float) and math.isnan(value):
        return "nan"
    if isinstance(value, float) and math.isinf(value):
        return "inf" if value > 0 else "-inf"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)  # JSON's escapes are TOML's
    if value is None:
        return '""'  # TOML has no null
    if isinstance(value, list):
        return "[" + ", ".join(toml_text(v) for v in value) + "]"
    return "{" + ", ".join(f"{json.dumps(k, ensure_ascii=False)} = {toml_text(v)}"
                           for k, v in value.items()) + "}"  # fmt: skip


RAW_TOML = ["nan", "+inf", "-inf", "1e309", "-1e-400", "1" * 5000, "0x7fffffffffffffff",
            "1979-05-27T07:32:00Z", "07:32:00", "1979-05-27", "'literal'", '"""a\nb"""',
            "[]", "{}", "[[1, 2], [3]]", "{ kind = 'paper' }", "[" * 3000 + "]" * 3000,
            "{a = " * 2000 + "1" + "}" * 2000, '"\\ud800"', "1_000", "+0.0"]  # fmt: skip
TABLES = ["controller", "controller.gains", "network", "reference", "disturbance", "friction",
          "initial", "uncertainty", "noise", "[uncertainty.changes]", "x",
          "reference.kind"]  # fmt: skip
_ASSIGNMENT = re.compile(r"^(\s*)([A-Za-z0-9_]+)(\s*=\s*)(.*)$")


@st.composite
def mutated_toml(draw):
    """A copy of paper.toml with 1 to 4 line mutations, as bytes."""
    lines = PAPER_TOML.splitlines()
    literal = st.one_of(values(SCENARIO_KEYS).map(toml_text), st.sampled_from(RAW_TOML))
    for _ in range(draw(st.integers(1, 4))):
        index = draw(st.integers(0, len(lines)))
        operation = draw(st.sampled_from(["replace", "replace", "drop", "duplicate", "add",
                                          "table", "garble"]))  # fmt: skip
        line = lines[index] if index < len(lines) else ""
        assignment = _ASSIGNMENT.match(line)
        if operation == "replace" and assignment:
            lines[index] = f"{assignment[1]}{assignment[2]}{assignment[3]}{draw(literal)}"
        elif operation == "drop" and index < len(lines):
            del lines[index]
        elif operation == "duplicate" and index < len(lines):
            lines.insert(index, line)
        elif operation == "table":
            lines.insert(index, f"[{draw(st.sampled_from(TABLES))}]")
        elif operation == "garble":
            lines.insert(index, draw(st.text(max_size=30)))
        else:
            key = draw(
                st.one_of(
                    st.sampled_from(SCENARIO_KEYS), st.from_regex(r"[a-z_]{1,8}", fullmatch=True)
                )
            )
            lines.insert(index, f"{key} = {draw(literal)}")
    return ("\n".join(lines) + "\n").encode("utf-8", "surrogatepass")


@st.composite
def flipped_bytes(draw, original: bytes):
    """The file's bytes with a few bytes replaced, inserted or cut."""
    raw = bytearray(original)
    for _ in range(draw(st.integers(1, 6))):
        index = draw(st.integers(0, len(raw)))
        operation = draw(st.sampled_from(["set", "insert", "cut"]))
        if operation == "insert" or index == len(raw):
            raw[index:index] = draw(st.binary(min_size=1, max_size=4))
        elif operation == "set":
            raw[index] = draw(st.integers(0, 255))
        else:
            del raw[index : index + draw(st.integers(1, 40))]
    return bytes(raw)


# ------------------------------------------------------------------------------ scenario TOML
def test_the_packaged_files_are_accepted():
    """The examples' originals parse: the mutations start from valid files."""
    assert check_scenario(PAPER_TOML.encode()) is not None
    assert check_path(DEMO_PATH.read_bytes()) is not None
    assert check_layout(DEFAULT_LAYOUT.read_bytes()) is not None


@FUZZ
@given(st.one_of(st.binary(max_size=300), flipped_bytes(PAPER_TOML.encode())))
def test_scenario_parser_on_any_bytes(raw):
    check_scenario(raw)


@FUZZ
@given(mutated_toml())
def test_scenario_parser_on_mutated_paper_toml(raw):
    check_scenario(raw)


# ------------------------------------------------------------------------------ path JSON
DEMO_DATA = json.loads(DEMO_PATH.read_text())


@FUZZ
@given(st.one_of(st.binary(max_size=300), flipped_bytes(DEMO_PATH.read_bytes())))
def test_path_parser_on_any_bytes(raw):
    check_path(raw)


@FUZZ
@given(mutated_json(DEMO_DATA, PATH_KEYS))
def test_path_parser_on_mutated_demo_path(raw):
    check_path(raw)


# ------------------------------------------------------------------------------ layout JSON
LAYOUT_DATA = json.loads(DEFAULT_LAYOUT.read_text())


@FUZZ
@given(st.one_of(st.binary(max_size=300), flipped_bytes(DEFAULT_LAYOUT.read_bytes())))
def test_layout_parser_on_any_bytes(raw):
    check_layout(raw)


@FUZZ
@given(mutated_json(LAYOUT_DATA, LAYOUT_KEYS))
def test_layout_parser_on_mutated_default_layout(raw):
    check_layout(raw)


# ------------------------------------------------------------------------------ what fuzzing found
FOUND = {  # what fuzzing and trying found: each raised something else, or ran, before issue 19
    "scenario not UTF-8": (parse_scenario_bytes, b"duration_s = 1\n\xff\xfe",
                           "fuzz.toml: not a TOML file: not UTF-8 text (byte 0xff at offset 15)"),
    "scenario start 1e308 away": (parse_scenario_bytes,
                                  b"[initial]\nbase_pose = [0.0, -1e308, 0.0]\n",
                                  "initial.base_pose[1]: must be in [-1e+06, 1e+06], got -1e+308"),
    "scenario name a path": (parse_scenario_bytes, b'name = "../../elsewhere"\n',
                             "name: must be a name of printable characters, without '/'"),
    "scenario 5000 digits": (parse_scenario_bytes, b"seed = " + b"9" * 5000,
                             "not a TOML file ductbot reads: an integer of more than 4300 digits"),
    "scenario nested 3000 deep": (parse_scenario_bytes, b"a = " + b"[" * 3000 + b"]" * 3000,
                                  "not a TOML file ductbot reads: nested too deeply"),
    "path key twice": (parse_path_bytes, b'{"format": "ductbot-path", "format": "x"}',
                       "the key 'format' appears twice in one object"),
    "path start 1e308 away": (parse_path_bytes,
                              json.dumps({**DEMO_DATA, "start": {"pose": [-0.3, -1e308, 0]}}),
                              "start.pose[1]: must be in [-1e+06, 1e+06], got -1e+308"),
    "path name two lines": (parse_path_bytes, json.dumps({**DEMO_DATA, "name": "a\nb"}),
                            "name: must be a name"),
    "path key two lines": (parse_path_bytes, json.dumps({**DEMO_DATA, "a\nb": 1}),
                           "'a\\nb': unknown key 'a\\nb' (allowed keys: format,"),
    "layout nested 5000 deep": (parse_layout_bytes, b"[" * 5000,
                                "not a JSON file ductbot reads: nested too deeply"),
    "layout integer of 400 digits": (parse_layout_bytes,
                                     json.dumps({**LAYOUT_DATA, "width_m": 10**400}),
                                     "width_m: must be in [0.1, 5] m, got 1000"),
    "layout heading 1e20": (parse_layout_bytes,
                            json.dumps({**LAYOUT_DATA, "start_heading_rad": 1e20}),
                            "start_heading_rad: must be in [-1e+06, 1e+06] rad, got 1e+20"),
}  # fmt: skip


@pytest.mark.parametrize("case", FOUND)
def test_what_fuzzing_found_is_refused_naming_it(case):
    """Before issue 19 these raised UnicodeDecodeError, RecursionError, ValueError or
    OverflowError (a traceback), ran a start 1e308 m away until the figures failed, would have
    written outside runs/, or printed a refusal of two lines."""
    parse, raw, says = FOUND[case]
    errors = (ScenarioError, PathFileError, DuctLayoutError)
    with pytest.raises(errors) as caught:
        parse(raw.encode() if isinstance(raw, str) else raw)
    assert says in str(caught.value)
    assert_refusal(caught.value, str(caught.value).split(": ", 1)[0] + ": ")


def test_a_file_larger_than_16_mb_is_refused_before_it_is_read(tmp_path):
    big = tmp_path / "big.json"
    with open(big, "wb") as stream:  # sparse: no 16 MB written
        stream.truncate(MAX_FILE_BYTES + 1)
    with pytest.raises(PathFileError, match="larger than 16 MB"):
        load_path_file(big)


# ------------------------------------------------------------------------------ the command line
def _bad_files(tmp: Path) -> dict[str, tuple[list[str], str]]:
    """Arguments of `ductbot headless` and what stderr must name."""
    far = dict(DEMO_DATA, start={"pose": [-0.3, -1e308, 0.0], "q1": DEMO_DATA["start"]["q1"]})
    outside = dict(DEMO_DATA, start={"pose": [-0.3, -5.0, 0.0], "q1": DEMO_DATA["start"]["q1"]})
    files = {
        "far.json": json.dumps(far),
        "outside.json": json.dumps(outside),
        "twice.json": '{"format": "ductbot-path", "format": "ductbot-path"}',
        "layout.json": json.dumps({**LAYOUT_DATA, "width_m": math.inf}),
    }
    for name, text in files.items():
        (tmp / name).write_text(text)
    (tmp / "binary.toml").write_bytes(b"duration_s = 1\n\xff\xfe")
    return {
        "start 1e308 away": (["--path", str(tmp / "far.json")], "start.pose[1]: must be in"),
        "start outside the duct": (["--path", str(tmp / "outside.json")],
                                   "start.pose: must put the platform's footprint on the duct's "
                                   "floor (which spans x [-0.500, 3.350] m"),
        "a key twice": (["--path", str(tmp / "twice.json")], "the key 'format' appears twice"),
        "layout width inf": (["--path", str(DEMO_PATH), "--layout", str(tmp / "layout.json")],
                             "width_m: must be in [0.1, 5] m, got inf"),
        "scenario not UTF-8": (["--scenario", str(tmp / "binary.toml")],
                               "binary.toml: not a TOML file: not UTF-8 text"),
        "--rate nan": (["--rate", "nan"], "--rate must be in [10, 100000] Hz, got nan"),
        "--rate 1e309": (["--rate", "1e309"], "--rate must be in [10, 100000] Hz, got inf"),
        "--substeps 0": (["--substeps", "0"], "--substeps must be an integer in [1, 64], got 0"),
        "--connect port 70000": (["--robot", "zenoh", "--connect", "tcp/127.0.0.1:70000"],
                                 "the port must be an integer in [0, 65535], got '70000'"),
    }  # fmt: skip


def test_headless_refuses_bad_files_and_numbers_with_exit_2_naming_them(tmp_path):
    """As an operator meets them: exit 2, one line on stderr naming the field or the option
    and its range, no traceback, nothing written."""
    for case, (args, says) in _bad_files(tmp_path).items():
        out = tmp_path / "out"
        result = subprocess.run(
            [*ductbot_command(), "headless", *args, "--out", str(out), "--quiet", "--no-overlay"],
            capture_output=True, text=True, cwd=REPO, timeout=120,
        )  # fmt: skip
        assert result.returncode == 2, (case, result.stderr[-2000:])
        assert says in result.stderr, (case, result.stderr)
        assert "Traceback" not in result.stderr, (case, result.stderr)
        assert len(result.stderr.strip().splitlines()) == 1, (case, result.stderr)
        assert not out.exists(), case


# ------------------------------------------------------------------------------ the wire
def _wire_payloads():
    """A valid payload of every message the robot side and the console read off Zenoh."""
    from bridge.wire import (
        encode_command,
        encode_compressed_image,
        encode_control,
        encode_joint_state,
        encode_odometry,
        rmw_attachment,
    )
    from robot_description import Q1_JOINT_NAMES

    return {
        "joint_state": encode_joint_state(
            12_345, list(Q1_JOINT_NAMES), [0.1] * 5, [0.0] * 5, [1.0] * 5
        ),
        "odometry": encode_odometry(12_345, [1.0, 2.0, 0.3], [0.1, 0.0]),
        "command": encode_command([1.0, -2.0, 3.0, 0.5, 0.0], 7, 12_345, 20_000_000),
        "control": encode_control("estop", 3, 12_345),
        "image": encode_compressed_image(12_345, "front_camera", b"\xff\xd8\xff\xe0" + b"x" * 40),
        "attachment": rmw_attachment(5, 12_345, bytes(range(16))),
        "loop_command": json.dumps(
            {"sender": "console", "seq": 1, "status_seq": 0, "op": "jog", "args": [0.1, 0, 0, 0, 0]}
        ).encode(),
    }


WIRE = _wire_payloads()


def _decode(kind: str, raw: bytes):
    from app.loop.onboard_protocol import decode_command as decode_loop_command
    from bridge.wire import (
        decode_command,
        decode_compressed_image,
        decode_control,
        decode_effort,
        decode_joint_state,
        decode_odometry,
        parse_rmw_attachment,
    )
    from robot_description import Q1_JOINT_NAMES

    return {
        "joint_state": lambda: decode_joint_state(raw, Q1_JOINT_NAMES),
        "odometry": lambda: decode_odometry(raw),
        "command": lambda: decode_command(raw, np.full(5, 50.0)),
        "effort": lambda: decode_effort(raw),
        "control": lambda: decode_control(raw),
        "image": lambda: decode_compressed_image(raw),
        "attachment": lambda: parse_rmw_attachment(raw),
        "loop_command": lambda: decode_loop_command(raw),
    }[kind]()


def test_the_wire_originals_decode():
    for kind, raw in WIRE.items():
        assert _decode(kind, raw) is not None, kind
    assert _decode("effort", WIRE["command"]) is not None


@st.composite
def wire_case(draw):
    kind = draw(st.sampled_from([*WIRE, "effort"]))
    original = WIRE["command" if kind == "effort" else kind]
    raw = draw(st.one_of(st.binary(max_size=200), flipped_bytes(original),
                         st.just(original[: draw(st.integers(0, len(original)))])))  # fmt: skip
    return kind, raw


@FUZZ
@given(wire_case())
def test_every_wire_decoder_refuses_garbage_in_its_own_words(case):
    """Any bytes on a key the robot side or the console reads: a sample, or the decoder's own
    error (WireError, the loop's CommandError) in one line naming the message type or field —
    never another exception, never a non-finite number let through."""
    from app.loop.onboard_protocol import CommandError
    from bridge.wire import WireError

    kind, raw = case
    try:
        sample = _decode(kind, raw)
    except (WireError, CommandError) as error:
        message = str(error)
        assert message and "\n" not in message, message
        outcome("refused")
        return
    outcome("decoded")
    for name in ("position", "velocity", "effort", "tau_Nm", "pose", "twist"):
        value = getattr(sample, name, None)
        if value is not None:
            assert np.all(np.isfinite(np.asarray(value, dtype=float))), (kind, name, value)


# ------------------------------------------------------------------------------ the command line
def _outside(low: float, high: float, *, integer: bool = False):
    """Text of a number outside [low, high] (or no number at all) as an operator types it."""
    numbers = st.one_of(
        st.floats(max_value=low, exclude_max=True, allow_nan=False),
        st.floats(min_value=high, exclude_min=True, allow_nan=False),
    )
    if integer:
        numbers = st.one_of(st.integers(max_value=int(low) - 1),
                            st.integers(min_value=int(high) + 1))  # fmt: skip
    words = st.sampled_from(["nan", "inf", "-inf", "1e309", "", "abc", "0x10", "1,5"])
    return st.one_of(numbers.map(str), words)


CLI_NUMBERS = {  # (sub-command, option): its range as the command declares it
    ("headless", "--rate"): (10.0, 100_000.0, False),
    ("headless", "--substeps"): (1, 64, True),
    ("tune", "--trials"): (1, 100_000, True),
    ("tune", "--variants"): (1, 1000, True),
    ("tune", "--workers"): (1, 64, True),
    ("tune", "--threads"): (1, 1024, True),
    ("tune", "--duration"): (0.5, 3600.0, False),
    ("tune", "--seed"): (0, 2**31 - 1, True),
}


@st.composite
def bad_cli_number(draw):
    (command, option), (low, high, integer) = draw(st.sampled_from(sorted(CLI_NUMBERS.items())))
    return command, option, draw(_outside(low, high, integer=integer))


@settings(FUZZ, max_examples=max(50, EXAMPLES // 5))
@given(bad_cli_number())
def test_the_command_line_refuses_any_bad_number_by_its_option(tmp_path_factory, case):
    """`ductbot headless` and `ductbot tune` with a number outside its option's range (or not
    a number): exit 2 before anything runs, the option named, no traceback (in-process:
    `app.cli.main`)."""
    import contextlib
    import io

    from app.cli import main

    command, option, text = case
    out = tmp_path_factory.mktemp("cli") / "out"
    argv = [command, "--scenario", "paper", option + "=" + text, "--out", str(out)]
    if command == "headless":
        argv.append("--quiet")
    stderr = io.StringIO()
    with contextlib.redirect_stderr(stderr), contextlib.redirect_stdout(io.StringIO()):
        try:
            code = main(argv)
        except SystemExit as exit_:  # argparse: not a number at all
            code = exit_.code
    said = stderr.getvalue()
    assert code == 2, (case, said)
    assert option in said and "Traceback" not in said, (case, said)
    assert not out.exists(), case
