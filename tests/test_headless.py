"""`ductbot headless`: scenarios, the run's outputs (metrics, MCAP, figures), determinism."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from app.formats.scenario import ScenarioError, load_scenario, parse_scenario
from app.headless.outputs import metrics, write_outputs
from app.headless.simulate import simulate
from app.loop.recording import TOPIC
from bridge.disturbance import StepDisturbance
from controller.gains import PAPER_SIM
from tests.ductbot_cli import ductbot_command

REPO = Path(__file__).resolve().parents[1]

SHORT = """
name = "short"
duration_s = 1.0
transient_s = 0.5
[controller]
kind = "arc"
[noise]
q_rad = 1e-4
dq_radps = 1e-3
"""


def test_paper_scenario_is_the_papers_section_5_1():
    s = load_scenario("paper")
    assert (s.duration_s, s.rate_hz, s.transient_s) == (20.0, 1000.0, 5.0)
    assert s.friction_kind == "paper" and s.disturbance_kind == "paper"
    np.testing.assert_array_equal(s.gains.Lambda, PAPER_SIM.Lambda)
    assert s.gains.alpha == PAPER_SIM.alpha
    assert s.initial_q1 is None  # at rest at q1d(0): the paper gives no initial state


def test_an_empty_scenario_is_the_paper_scenario():
    """README: every key is optional and the defaults are the paper scenario."""
    empty, paper = parse_scenario({}, name="paper"), load_scenario("paper")
    for field in (
        "duration_s",
        "rate_hz",
        "transient_s",
        "seed",
        "plant_substeps",
        "controller",
        "gains",
        "discretisation",
        "network",
        "disturbance_kind",
        "friction_kind",
        "payload_kg",
        "mass_scale",
        "noise",
        "divergence_bound_rad",
    ):
        assert getattr(empty, field) == getattr(paper, field), field


@pytest.mark.parametrize(
    ("toml", "field"),
    [
        ("durration_s = 3.0", "durration_s: unknown key"),
        ('duration_s = "long"', "duration_s: must be a number"),
        ("duration_s = -1.0", r"duration_s: must be in \(0, 3600\]"),
        ("[controller]\nkind = 'pid'", "controller.kind: must be one of"),
        ("[controller]\ngains = 'fast'", "controller.gains: unknown gains preset"),
        ("[controller.gains]\nLambda = [1, 2, 3]", r"controller.gains.Lambda: must be 5 numbers"),
        (
            "[controller.gains]\nLambda = [1, 2, 0, 4, 5]",
            "controller.gains.Lambda: must be diagonal with every entry > 0",
        ),
        ("[controller.gains]\nP = [1, 2, 3, 4, -5]", "controller.gains.P: must be diagonal"),
        ("[controller.gains]\ngamma = 1.0", "controller.gains.gamma: unknown key"),
        (
            "[reference]\nkind = 'sinusoids'\namplitude_rad = [0.1, 0, 0, 0, 0]\n"
            "omega_radps = [1, 1, 1]",
            "reference.omega_radps: must be",
        ),
        (
            "[disturbance]\nkind = 'steps'\ntimes_s = [1.0]\nvalues_Nm = [[1, 2]]",
            "disturbance.values_Nm: must be",
        ),
        (
            "[friction]\nkind = 'coulomb-viscous'\ncoulomb_Nm = [1, 1, 1, 1, -1]",
            "friction.coulomb_Nm: must be ≥ 0",
        ),
        ("[initial]\nq1 = [0, 0, 0]", "initial.q1: must be 5 numbers"),
        ("[uncertainty]\npayload_kg = 50", r"uncertainty.payload_kg: must be in \[0, 20\]"),
        ("[[uncertainty.changes]]\ntime_s = 99.0", r"uncertainty.changes\[0\].time_s"),
        ("transient_s = 30.0", "transient_s: must be < duration_s"),
        ("[network]\nn_hidden = 0", r"network.n_hidden: must be an integer in \[1, 5000\]"),
    ],
)
def test_bad_scenarios_name_the_field(toml, field):
    import tomllib

    with pytest.raises(ScenarioError, match=field):
        parse_scenario(tomllib.loads(toml), name="bad")


def test_scenario_options_are_built():
    import tomllib

    s = parse_scenario(
        tomllib.loads("""
        [disturbance]
        kind = "steps"
        times_s = [1.0, 2.0]
        values_Nm = [[1, 0, 0, 0, 0], [0, 0, 0, 0, 2]]
        [uncertainty]
        payload_kg = 0.2
        [[uncertainty.changes]]
        time_s = 3.0
        payload_kg = 0.5
        [controller.gains]
        preset = "paper-exp"
        K1 = 123.0
    """),
        name="x",
    )
    assert isinstance(s.disturbance, StepDisturbance)
    np.testing.assert_array_equal(s.disturbance.at(2.5), [1, 0, 0, 0, 2])
    assert s.changes[0].payload_kg == 0.5 and s.changes[0].mass_scale == 1.0
    assert s.gains.K1 == 123.0 and s.gains.alpha == 18.76


def test_cli_bad_scenario_exits_2_and_writes_nothing(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[controller.gains]\nLambda = [1, 2, 0, 4, 5]\n")
    out = tmp_path / "out"
    result = subprocess.run(
        [*ductbot_command(), "headless", "--scenario", str(bad), "--out", str(out)],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=120,
    )
    assert result.returncode == 2
    assert "controller.gains.Lambda: must be diagonal" in result.stderr
    assert not out.exists()


@pytest.fixture(scope="module")
def short_scenario(tmp_path_factory):
    path = tmp_path_factory.mktemp("scenario") / "short.toml"
    path.write_text(SHORT)
    return load_scenario(str(path))


def test_a_run_writes_metrics_log_and_figures(short_scenario, tmp_path):
    run = simulate(short_scenario)
    companion = simulate(short_scenario.with_overrides(disturbance="off"))
    result = write_outputs(run, tmp_path, companion=companion)
    written = json.loads((tmp_path / "metrics.json").read_text())
    assert written == json.loads(json.dumps(result))
    for key in (
        "controller",
        "scenario",
        "rate_hz",
        "duration_s",
        "joints",
        "rms_error",
        "max_error",
        "rms_error_after_transient",
        "max_error_after_transient",
        "max_abs_torque",
        "saturated_fraction",
        "weight_norm_final",
        "diverged",
        "wall_s",
        "real_time_factor",
    ):
        assert key in written, key
    assert written["joints"][4] == "arm_joint3" and written["duration_s"] == pytest.approx(1.0)
    assert written["diverged"] is False and written["companion"]["disturbance"] == "none"
    for name in (
        "fig7_wheel_tracking.png",
        "fig8_wheel_errors.png",
        "fig9_pose_tracking.png",
        "fig10_errors.png",
        "torques.png",
    ):
        assert (tmp_path / name).stat().st_size > 10_000, name

    with open(tmp_path / "log.mcap", "rb") as handle:
        reader = make_reader(handle)
        summary = reader.get_summary()
        assert [c.topic for c in summary.channels.values()] == [TOPIC]
        messages = [json.loads(m.data) for _, _, m in reader.iter_messages()]
    assert len(messages) == len(run.t) == 1000
    last = messages[-1]
    assert last["t"] == pytest.approx(run.t[-1])
    np.testing.assert_allclose(last["e"], run.signals["e"][-1])
    np.testing.assert_allclose(last["tau"], run.signals["tau"][-1])
    assert len(last["q"]) == 6 and last["weight_norm"] == pytest.approx(run.weight_norm[-1])


def test_same_seed_same_run(short_scenario):
    a, b = simulate(short_scenario), simulate(short_scenario)
    np.testing.assert_array_equal(a.signals["tau"], b.signals["tau"])
    other = simulate(short_scenario.__class__(**{**short_scenario.__dict__, "seed": 1}))
    assert np.abs(other.signals["tau"] - a.signals["tau"]).max() > 1e-6


def test_divergence_is_reported_not_raised(short_scenario):
    import dataclasses

    tiny = dataclasses.replace(short_scenario, divergence_bound_rad=1e-4)
    run = simulate(tiny)
    result = metrics(run)
    assert result["diverged"] is True and "tracking error" in result["divergence_reason"]
    assert len(run.t) < 1000


def test_a_figure_that_fails_loses_no_other_output(short_scenario, tmp_path, monkeypatch):
    """A picture that cannot be drawn (as matplotlib's "arange: cannot compute length" for a
    run whose axes span 1e308) is named in metrics.json's outputs_failed; metrics.json, the
    log and the other figures are all written, and no half-written file is left."""
    import app.headless.figures

    def fails(plt, run, runs, poses):
        raise ValueError("arange: cannot compute length\n(a second line)")

    monkeypatch.setitem(app.headless.figures.FIGURES, "fig9_pose_tracking.png", fails)
    result = write_outputs(simulate(short_scenario), tmp_path)
    written = json.loads((tmp_path / "metrics.json").read_text())
    assert written == json.loads(json.dumps(result))
    assert written["outputs_failed"] == {
        "fig9_pose_tracking.png": "ValueError: arange: cannot compute length"
    }
    assert written["figures"] == [
        "fig7_wheel_tracking.png", "fig8_wheel_errors.png", "fig10_errors.png", "torques.png"
    ]  # fmt: skip
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        ["metrics.json", "log.mcap", *written["figures"]]
    )


def test_headless_says_which_output_failed_and_exits_1(short_scenario, tmp_path, monkeypatch,
                                                       capsys):  # fmt: skip
    """One line on stderr naming the output and why; exit 1, as for a run whose outputs are
    incomplete (README: 0 completed, 1 a run failed, 2 bad input)."""
    import app.headless.figures
    from app.cli import build_parser
    from app.headless.command import main

    def fails(plt, run, runs, poses):
        raise OverflowError("cannot convert float infinity to integer")

    monkeypatch.setitem(app.headless.figures.FIGURES, "torques.png", fails)
    toml = tmp_path / "short.toml"
    toml.write_text(SHORT)
    out = tmp_path / "out"
    args = build_parser().parse_args(["headless", "--scenario", str(toml), "--out", str(out),
                                      "--quiet", "--no-overlay", "--engine", "python"])  # fmt: skip
    assert main(args) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        f"ductbot headless: not written in {out}: torques.png (OverflowError: cannot convert "
        "float infinity to integer); the other outputs are there"
    ]
    assert (out / "metrics.json").is_file() and (out / "fig10_errors.png").is_file()
