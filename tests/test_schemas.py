"""The file formats' schemas (robot_description/schema.py): every packaged file validates against
the JSON Schema its model publishes, `ductbot schema` prints it, and refusals name the field's
path, what is allowed there and the value received."""

from __future__ import annotations

import json
import subprocess
import tomllib
from pathlib import Path

import jsonschema
import pytest
from ductbot_cli import ductbot_command  # tests/ductbot_cli.py

from app.formats.scenario import ScenarioError, ScenarioFile, parse_scenario
from controller.planning import PathFile, PathSettings, PlanningError, Sketch
from robot_description.duct import DuctLayout, DuctLayoutError, LayoutFile

REPO = Path(__file__).resolve().parents[1]
SCENARIOS = sorted((REPO / "app/scenarios").glob("*.toml"))
PATH_FILES = sorted((REPO / "app/scenarios").glob("*.json"))
LAYOUTS = sorted((REPO / "robot_description/layouts").glob("*.json"))
DEMO_PATH = REPO / "app/scenarios/demo-wall-pass.json"


def test_there_are_packaged_files_of_each_format():
    assert SCENARIOS and PATH_FILES and LAYOUTS


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.name)
def test_packaged_scenarios_validate_against_the_json_schema(path):
    jsonschema.validate(tomllib.loads(path.read_text()), ScenarioFile.model_json_schema())


@pytest.mark.parametrize("path", PATH_FILES, ids=lambda p: p.name)
def test_packaged_path_files_validate_against_the_json_schema(path):
    jsonschema.validate(json.loads(path.read_text()), PathFile.model_json_schema())


@pytest.mark.parametrize("path", LAYOUTS, ids=lambda p: p.name)
def test_packaged_layouts_validate_against_the_json_schema(path):
    jsonschema.validate(json.loads(path.read_text()), LayoutFile.model_json_schema())


def test_the_json_schema_refuses_what_the_model_refuses():
    data = json.loads(DEMO_PATH.read_text())
    data["settings"]["platform_speed_mps"] = 3
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(data, PathFile.model_json_schema())
    with pytest.raises(PlanningError):
        Sketch.from_dict(data)


def test_ductbot_schema_path_prints_a_schema_the_demo_path_validates_against():
    result = subprocess.run(
        [*ductbot_command(), "schema", "path"], capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 0, result.stderr
    schema = json.loads(result.stdout)
    assert schema == PathFile.model_json_schema()
    assert result.stdout.startswith('{\n  "$defs"')  # indent 2
    jsonschema.validate(json.loads(DEMO_PATH.read_text()), schema)


def test_ductbot_schema_refuses_an_unknown_format_with_exit_code_2():
    result = subprocess.run(
        [*ductbot_command(), "schema", "recipe"], capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 2
    assert "invalid choice: 'recipe'" in result.stderr


# --------------------------------------------------------------------------- one refusal style
@pytest.mark.parametrize(
    ("toml", "message"),
    [
        ("rate_hz = 5.0", "rate_hz: must be in [10, 100000] Hz, got 5.0"),
        ("seed = 1.5", "seed: must be an integer in [0, 4294967295], got 1.5"),
        ("[noise]\nq_rad = true", "noise.q_rad: must be a number in [0, 1] rad, got True"),
        (
            "[friction]\nkind = 'dry'",
            "friction.kind: must be one of 'paper', 'none' or 'coulomb-viscous', got 'dry'",
        ),
        ("[reference]\nkind = 'sinusoids'", "reference.amplitude_rad: missing"),
        (
            "[[uncertainty.changes]]\nmass_scale = 0.0",
            "uncertainty.changes[0].mass_scale: must be in (0, 10], got 0.0",
        ),
        ("[network]\nwidth = 2.0", "network.width: unknown key 'width' (allowed keys: n_hidden,"),
        ("controller = 'arc'", "controller: must be a table, got 'arc'"),
    ],
)
def test_scenario_refusals_name_the_path_the_range_and_the_value(toml, message):
    with pytest.raises(ScenarioError) as caught:
        parse_scenario(tomllib.loads(toml), name="bad")
    assert str(caught.value).startswith(message), caught.value


def demo_path_with(change) -> dict:
    data = json.loads(DEMO_PATH.read_text())
    change(data)
    return data


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (
            lambda d: d["settings"].update(platform_speed_mps=3),
            "settings.platform_speed_mps: must be in (0, 1] m/s, got 3",
        ),
        (
            lambda d: d["settings"].update(elbow="left"),
            "settings.elbow: must be one of 'up' or 'down', got 'left'",
        ),
        (
            lambda d: d["brush_targets"][2].__setitem__(1, "0.2"),
            "brush_targets[2][1]: must be a number in [-1e+06, 1e+06], got '0.2'",
        ),
        (lambda d: d["start"].pop("pose"), "start.pose: missing"),
        (lambda d: d.update(name=""), "name: must be a string of 1 to 100 characters, got ''"),
        (
            lambda d: d["start"].update(heading=0.0),
            "start.heading: unknown key 'heading' (allowed keys: pose, q1)",
        ),
    ],
)
def test_path_file_refusals_name_the_path_the_range_and_the_value(change, message):
    with pytest.raises(PlanningError) as caught:
        Sketch.from_dict(demo_path_with(change))
    assert str(caught.value) == message


def test_path_settings_built_in_code_are_refused_the_same_way():
    with pytest.raises(PlanningError) as caught:
        PathSettings(velocity_margin=1.5)
    assert str(caught.value) == "settings.velocity_margin: must be in (0, 1], got 1.5"
    assert caught.value.field == "settings.velocity_margin"


def default_layout_with(change) -> dict:
    data = json.loads((REPO / "robot_description/layouts/default.json").read_text())
    change(data)
    return data


@pytest.mark.parametrize(
    ("change", "message", "field_path"),
    [
        (
            lambda d: d.update(height_m=0.05),
            "height_m: must be in [0.1, 5] m, got 0.05",
            "height_m",
        ),
        (
            lambda d: d["segments"][2].update(length_m=-2),
            "segments[2].length_m: must be in (0, 1000] m, got -2",
            "segments[2].length_m",
        ),
        (
            lambda d: d["segments"][1].update(turn="up"),
            "segments[1].turn: must be one of 'left' or 'right', got 'up'",
            "segments[1].turn",
        ),
        (
            lambda d: d["segments"][0].update(type="bend"),
            "segments[0].type: must be one of 'straight' or 'elbow', got 'bend'",
            "segments[0].type",
        ),
        (  # the check after the schema, against this layout's width: same style
            lambda d: d["segments"][1].update(radius_m=0.2),
            "segments[1].radius_m: must be in [0.25, 100] m, got 0.2",
            "segments[1].radius_m",
        ),
        (
            lambda d: d["segments"][1].update(colour="grey"),
            "segments[1].colour: unknown key 'colour' (allowed keys: type, turn, radius_m)",
            "segments[1].colour",
        ),
    ],
)
def test_layout_refusals_name_the_path_the_range_and_the_value(change, message, field_path):
    with pytest.raises(DuctLayoutError) as caught:
        DuctLayout.from_dict(default_layout_with(change))
    assert str(caught.value) == message
    assert caught.value.field_path == field_path
