"""`ductbot tune` (`app.tune`): the plant variants, the cost, the gains file, and real
studies — one worker reproducible from its seed, two worker processes on one journal study."""

from __future__ import annotations

import dataclasses
import json
import subprocess

import numpy as np
import pytest

from app.formats.gains import gains_toml, load_gains_file
from app.formats.scenario import ScenarioError, load_scenario
from app.tune.space import GAIN_RANGES, gains_from_params, params_from_gains, scale_range
from app.tune.study import trial_cost
from app.tune.variants import (
    DIVERGED_COST,
    RATES_HZ,
    VariantRun,
    draw_variants,
    run_variant,
    variant_cost,
    variant_scenario,
)
from controller.gains import PRESETS, SIM_TUNED
from tests.ductbot_cli import REPO, ductbot_command


def test_variants_are_drawn_from_their_seed_within_their_ranges():
    a, b, other = draw_variants(40, 7), draw_variants(40, 7), draw_variants(40, 8)
    assert a == b and a != other
    for v in a:
        assert 0 <= v.payload_kg <= 1.5 and 0 <= v.payload_step_kg <= 1.5
        assert 0.5 <= v.friction_scale <= 2.0 and 0 <= v.disturbance_scale <= 2.0
        assert v.rate_hz in RATES_HZ and 0 <= v.noise_q_rad <= 1e-4
    assert len({v.rate_hz for v in a}) >= 4  # every rate comes up


def test_a_variant_is_another_plant():
    """Payload and its mid-run step, friction, d(t) (amplitude and phases), rate and noise all
    reach the scenario the run uses — and change what the run gives."""
    base = load_scenario("paper-coulomb")
    variant = draw_variants(1, 3)[0]
    s = variant_scenario(base, variant)
    assert s.rate_hz == variant.rate_hz and s.payload_kg == variant.payload_kg
    assert s.changes[0].payload_kg == variant.payload_step_kg
    assert s.changes[0].time_s == pytest.approx(base.duration_s / 2)
    np.testing.assert_allclose(s.friction.coulomb_Nm, base.friction.coulomb_Nm *
                               variant.friction_scale)  # fmt: skip
    assert s.noise == (variant.noise_q_rad, variant.noise_dq_radps)
    t = np.linspace(0, 5, 50)
    d_base = np.array([base.disturbance.at(x) for x in t])
    d_var = np.array([s.disturbance.at(x) for x in t])
    peak = np.max(np.abs(d_var), axis=0) / np.max(np.abs(d_base), axis=0)
    assert np.all(
        np.abs(peak - variant.disturbance_scale) < 0.25 * variant.disturbance_scale + 0.05
    )
    short = dataclasses.replace(base, duration_s=3.0, transient_s=1.0)
    nominal = dataclasses.replace(variant, payload_kg=0.0, payload_step_kg=0.0,
                                  friction_scale=1.0, disturbance_scale=1.0, noise_q_rad=0.0,
                                  noise_dq_radps=0.0, rate_hz=1000.0)  # fmt: skip
    plain, varied = run_variant(short, nominal), run_variant(short, variant)
    assert plain.rms_rad != varied.rms_rad


def test_the_cost_is_one_for_the_baseline_and_pays_for_torque_and_divergence():
    base = VariantRun((1e-3,) * 5, (2.0,) * 5, 0.0, False)
    assert variant_cost(base, base) == pytest.approx(1.0)
    better = VariantRun((5e-4,) * 5, (2.0,) * 5, 0.0, False)
    assert variant_cost(better, base) == pytest.approx(0.5)
    costly = VariantRun((5e-4,) * 5, (4.0,) * 5, 0.0, False)  # half the error, twice the torque
    assert variant_cost(costly, base) > 1.0
    worst_joint = VariantRun((5e-4, 5e-4, 5e-4, 5e-4, 3e-3), (2.0,) * 5, 0.0, False)
    assert variant_cost(worst_joint, base) == pytest.approx(3.0)  # the worst joint counts
    assert variant_cost(VariantRun((np.inf,) * 5, (np.inf,) * 5, 1.0, True), base) == DIVERGED_COST
    saturating = VariantRun((1e-3,) * 5, (2.0,) * 5, 0.3, False)  # a plant past the effort limit
    assert variant_cost(saturating, saturating) == pytest.approx(1.0)  # the baseline costs 1
    more = VariantRun((1e-3,) * 5, (2.0,) * 5, 0.5, False)
    assert variant_cost(more, saturating) == pytest.approx(1.0 + 5.0 * 0.2)
    assert trial_cost([1.0] * 16) == pytest.approx(1.0)
    # most variants twice as good, a quarter twice as bad: worse than the baseline
    assert trial_cost([0.5] * 12 + [2.0] * 4) > 1.0 > float(np.mean([0.5] * 12 + [2.0] * 4))


def test_gains_round_trip_through_params_and_the_gains_file(tmp_path):
    for gains in PRESETS.values():
        assert gains_from_params(params_from_gains(gains)) == gains
    # "scaled": one factor on each of the baseline's per-joint gains, inside GAIN_RANGES
    params = params_from_gains(SIM_TUNED, "scaled", SIM_TUNED)
    assert params["K_d_scale"] == 1.0 and "K_d_0" not in params
    assert gains_from_params(params, SIM_TUNED) == SIM_TUNED
    doubled = gains_from_params(dict(params, K_d_scale=2.0), SIM_TUNED)
    np.testing.assert_allclose(doubled.K_d, 2 * np.asarray(SIM_TUNED.K_d))
    for name in ("Lambda", "P", "K_d"):
        low, high = scale_range(name, SIM_TUNED)
        assert low < 1.0 < high
        vector = np.asarray(getattr(SIM_TUNED, name))
        assert np.max(vector * high) == pytest.approx(GAIN_RANGES[name][1])
    for name, (low, high) in GAIN_RANGES.items():  # the presets lie inside the search ranges
        values = np.atleast_1d(getattr(SIM_TUNED, name))
        assert np.all((low <= values) & (values <= high)), name
    import viser

    from app.console.gains_panel import add_gain_sliders

    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:  # every tuned gain can be shown on the console's sliders as it is
        sliders = add_gain_sliders(server.gui, SIM_TUNED)
        for name, (low, high) in GAIN_RANGES.items():
            for slider in np.atleast_1d(getattr(sliders, name)):
                assert slider.min <= low and high <= slider.max, (name, slider.min, slider.max)
    finally:
        server.stop()
    file = tmp_path / "gains.toml"
    file.write_text(gains_toml(SIM_TUNED, "a comment"))
    assert load_gains_file(file) == SIM_TUNED


@pytest.mark.parametrize(
    ("content", "says"),
    [
        (b"\xff\xfe not text", "not a TOML file"),
        (b"alpha = 3", "no [controller.gains] table"),
        (b"[controller.gains]\nLambda = [1, 2]", "controller.gains.Lambda"),
        (b"[controller.gains]\nalpha = -1", "controller.gains.alpha"),
        (b"[controller.gains]\nalfa = 1", "alfa"),
    ],
)
def test_a_bad_gains_file_is_refused_by_name(tmp_path, content, says):
    file = tmp_path / "gains.toml"
    file.write_bytes(content)
    with pytest.raises(ScenarioError, match=says.replace("[", r"\[").replace("]", r"\]")):
        load_gains_file(file)


def _tune(out, *args):
    return subprocess.run(
        [*ductbot_command(), "tune", "--scenario", "paper-coulomb", "--duration", "2",
         "--variants", "3", "--out", str(out), *args],
        capture_output=True, text=True, cwd=REPO, timeout=600,
    )  # fmt: skip


def test_a_seeded_study_is_reproducible_and_its_gains_run_headless(tmp_path):
    first = _tune(tmp_path / "a", "--trials", "3", "--workers", "1", "--seed", "11")
    assert first.returncode == 0, first.stderr[-3000:]
    out = tmp_path / "a"
    for name in ("gains.toml", "history.png", "held_out.md", "held_out.json", "summary.json"):
        assert (out / name).is_file(), name
    summary = json.loads((out / "summary.json").read_text())
    assert summary["trials_complete"] + summary["trials_pruned"] + summary["trials_refused"] == 3
    held = json.loads((out / "held_out.json").read_text())
    assert held["variants"] == 3 and held["seed"] != 11
    again = _tune(tmp_path / "b", "--trials", "3", "--workers", "1", "--seed", "11")
    assert again.returncode == 0, again.stderr[-3000:]
    assert (tmp_path / "b" / "gains.toml").read_text() == (out / "gains.toml").read_text()
    run = subprocess.run(
        [*ductbot_command(), "headless", "--scenario", "paper-coulomb", "--gains",
         str(out / "gains.toml"), "--out", str(tmp_path / "run"), "--quiet", "--no-overlay"],
        capture_output=True, text=True, cwd=REPO, timeout=600,
    )  # fmt: skip
    assert run.returncode in (0, 1), run.stderr[-2000:]
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics["gains"] == load_gains_file(out / "gains.toml").to_dict()


def test_two_workers_share_one_journal_study(tmp_path):
    """…with CMA-ES (its `cmaes` package missing, every trial failed: the study then held the
    baseline alone)."""
    import optuna

    journal = tmp_path / "study.journal"
    done = _tune(tmp_path / "out", "--trials", "4", "--workers", "2", "--seed", "5",
                 "--storage", f"journal://{journal}", "--study", "shared",
                 "--sampler", "cmaes")  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    from app.tune.study import _storage

    study = optuna.load_study(study_name="shared", storage=_storage(f"journal://{journal}"))
    finished = [t for t in study.trials if t.state.is_finished()]
    assert len(finished) >= 4
    assert len({t.user_attrs.get("worker") for t in finished}) == 2  # both processes tuned
    assert not [t for t in study.trials if t.state == optuna.trial.TrialState.FAIL]


@pytest.mark.parametrize(
    ("args", "says"),
    [
        (["--trials", "0"], "--trials must be an integer in [1, 100000]"),
        (["--workers", "99"], "--workers must be an integer in [1, 64]"),
        (["--threads", "0"], "--threads must be an integer in [1, 1024]"),
        (["--duration", "nan"], "--duration must be a number"),
        (["--storage", "nosuch://x"], "--storage"),
        (["--scenario", "missing.toml"], "missing.toml"),
    ],
)
def test_tune_refuses_bad_options_by_name(tmp_path, args, says):
    done = _tune(tmp_path / "out", *args)
    assert done.returncode == 2, done.stderr
    assert says in done.stderr and "Traceback" not in done.stderr
