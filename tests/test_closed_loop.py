"""The closed loop on the paper scenario: bounded, beats the baseline, and the stability check
refuses what would really go wrong. Full-length figures come from `ductbot headless --compare`
(README); these runs are shorter."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from app.formats.scenario import load_scenario
from app.headless.outputs import metrics
from app.headless.simulate import preflight, simulate
from bridge.disturbance import NoDisturbance
from bridge.friction import NoFriction
from controller.exceptions import UnstableGains

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def paper():
    return dataclasses.replace(load_scenario("paper"), duration_s=10.0)


@pytest.fixture(scope="module")
def arc_and_baseline(paper):
    return (
        metrics(simulate(paper)),
        metrics(simulate(paper.with_overrides(controller="baseline"))),
    )


def test_arc_stays_bounded_on_the_paper_scenario(arc_and_baseline):
    arc, _ = arc_and_baseline
    assert arc["diverged"] is False
    assert arc["saturated_fraction"] < 0.01
    assert arc["weight_norm_max"] < 200.0  # ‖Ŵ‖ bounded (eq. 18's leakage)
    assert max(arc["rms_error_after_transient"]) < 0.01  # rad


def test_arc_beats_the_baseline_on_every_joint(arc_and_baseline):
    arc, baseline = arc_and_baseline
    ratio = np.array(arc["rms_error_after_transient"]) / baseline["rms_error_after_transient"]
    assert np.all(ratio < 0.3), ratio  # --compare reports ≤ 0.2 over the full 20 s


def test_result_does_not_depend_on_the_plant_integrator(paper):
    short = dataclasses.replace(paper, duration_s=7.0)
    two = np.array(metrics(simulate(short))["rms_error_after_transient"])
    four = np.array(
        metrics(simulate(short.with_overrides(plant_substeps=4)))["rms_error_after_transient"]
    )
    np.testing.assert_allclose(four, two, rtol=0.10)


@pytest.mark.parametrize("rate_hz", [500.0, 1000.0, 2000.0])
def test_the_check_accepts_the_paper_scenario_from_500_hz(paper, rate_hz):
    assert preflight(paper.with_overrides(rate_hz=rate_hz)).stable


def test_the_check_refuses_the_paper_scenario_at_250_hz(paper):
    # Marginal: ρ = 1.0002 — an 11 Hz mode of the network's integral action on the wheels.
    with pytest.raises(UnstableGains, match="UNSTABLE at 250 Hz"):
        preflight(paper.with_overrides(rate_hz=250.0))


def test_what_the_check_refuses_really_misbehaves(paper):
    """The printed (explicit) law at 1 kHz: refused, and run anyway it chatters into the effort
    limit even with no friction and no disturbance; the gain-limited law runs clean."""
    clean = dataclasses.replace(
        paper,
        duration_s=3.0,
        transient_s=1.0,
        friction_kind="none",
        friction=NoFriction(),
        disturbance=NoDisturbance(),
        disturbance_kind="none",
        controller="baseline",
    )
    explicit = dataclasses.replace(clean, discretisation="explicit")
    with pytest.raises(UnstableGains):
        preflight(explicit)
    chattering = metrics(simulate(explicit, enforce_stability=False))
    fine = metrics(simulate(clean))
    assert chattering["saturated_fraction"] > 0.01
    assert fine["saturated_fraction"] == 0.0
    joint3 = 4  # the light joint whose per-period gain is ≈ 3 at 1 kHz
    assert (
        chattering["rms_error_after_transient"][joint3]
        > 20 * fine["rms_error_after_transient"][joint3]
    )
