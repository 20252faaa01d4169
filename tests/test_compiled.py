"""The compiled dynamics and plant period against Pinocchio and the Python plant."""

import numpy as np
import pytest

from app.formats.scenario import load_scenario
from app.loop.assembly import build_plant
from bridge.disturbance import (
    PaperDisturbance,
    SinusoidDisturbance,
    StepDisturbance,
    SumDisturbance,
)
from bridge.friction import CoulombViscousFriction
from bridge.plant_compiled import compiled_disturbance, disturbance_at
from bridge.sim_plant import SimulatedPlant
from robot_description import DuctRobot
from robot_description.compiled import compiled_model, forward_dynamics, reduced_terms


@pytest.mark.parametrize("payload_kg, mass_scale", [(0.0, 1.0), (1.5, 1.3)])
def test_reduced_dynamics_match_pinocchio(payload_kg, mass_scale):
    robot = DuctRobot.load(payload_kg=payload_kg, mass_scale=mass_scale)
    model = compiled_model(robot)
    rng = np.random.default_rng(3)
    for _ in range(100):
        q, dq1 = rng.uniform(-3, 3, 6), rng.uniform(-4, 4, 5)
        dq1_ref, ddq1_ref, tau = rng.uniform(-4, 4, 5), rng.uniform(-9, 9, 5), rng.uniform(-9, 9, 5)
        M_bar, C_bar, G_bar = robot.reduced_dynamics(q, dq1)
        M_c, term = reduced_terms(model, q, dq1, dq1_ref, ddq1_ref)
        np.testing.assert_allclose(M_c, M_bar, rtol=0, atol=1e-12)
        # C̄ q̇r with Pinocchio's Coriolis factorisation, not only C̄ q̇1 = the bias
        np.testing.assert_allclose(
            term, M_bar @ ddq1_ref + C_bar @ dq1_ref + G_bar, rtol=0, atol=1e-11
        )
        ddq1 = np.empty(5)
        forward_dynamics(model, q[0], q[1], np.cos(q[2]), np.sin(q[2]), q[3:6], dq1, tau, ddq1)
        expected = robot.forward_dynamics(q, dq1, tau)
        np.testing.assert_allclose(ddq1, expected, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("payload_kg, mass_scale", [(0.0, 1.0), (1.5, 1.3)])
def test_the_compiled_prediction_is_the_pinocchio_one(payload_kg, mass_scale):
    """The agent's prediction over the delay and its velocity residual (`Predictor`, compiled)
    give the numbers `predict_state` and `velocity_residual` give through Pinocchio."""
    from controller.prediction import Predictor, predict_state, velocity_residual

    nominal = DuctRobot.load(payload_kg=payload_kg, mass_scale=mass_scale)
    predictor = Predictor(nominal)
    assert predictor._model is not None  # compiled, not the fallback
    rng = np.random.default_rng(5)
    for _ in range(50):
        pose, q1, dq1 = rng.uniform(-2, 2, 3), rng.uniform(-1.5, 1.5, 5), rng.uniform(-3, 3, 5)
        torques, residual = rng.uniform(-20, 20, (rng.integers(1, 6), 5)), rng.normal(0, 0.01, 5)
        got = predictor.state(pose, q1, dq1, torques, 1e-3, residual)
        expected = predict_state(nominal, pose, q1, dq1, torques, 1e-3, residual)
        for a, b in zip(got, expected, strict=True):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-10)
        periods = int(rng.integers(1, 4))
        dq1_now = dq1 + rng.normal(0, 0.05, 5)
        np.testing.assert_allclose(
            predictor.residual(pose, q1, dq1, dq1_now, torques[0], 2e-3, periods),
            velocity_residual(nominal, pose, q1, dq1, dq1_now, torques[0], 2e-3, periods),
            rtol=0, atol=1e-10,
        )  # fmt: skip
    nominal.set_inertial_uncertainty(payload_kg=payload_kg + 1.0, mass_scale=1.0)
    np.testing.assert_allclose(  # a changed model is followed
        predictor.state(pose, q1, dq1, torques, 1e-3)[2],
        predict_state(nominal, pose, q1, dq1, torques, 1e-3)[2], rtol=0, atol=1e-10,
    )  # fmt: skip


def test_the_prediction_compiles_once_not_in_a_period():
    """Built, the Predictor has compiled what a loop's periods call: a RobotState's read-only
    arrays and a ring's rows meet the same compiled code (a second type was a second compile,
    16 s, in the agent's first measured period — with an empty cache, as on CI)."""
    from bridge.interface import RobotState
    from controller.prediction import Predictor, _predict_kernel, _residual_kernel

    predictor = Predictor(DuctRobot.load())
    signatures = len(_predict_kernel.signatures), len(_residual_kernel.signatures)
    state = RobotState(0.0, np.zeros(3), np.full(5, 0.1), np.zeros(5))
    assert not state.q1.flags.writeable
    ring = np.zeros((16, 5))
    predictor.state(state.base_pose, state.q1, state.dq1, ring[np.arange(3)], 1e-3, np.zeros(5))
    predictor.state(state.base_pose, state.q1, state.dq1, ring[:2], 1e-3)
    predictor.residual(state.base_pose, state.q1, state.dq1, state.dq1, ring[0], 1e-3, 2)
    assert (len(_predict_kernel.signatures), len(_residual_kernel.signatures)) == signatures
    assert signatures == (1, 1)


def test_payload_change_reaches_the_compiled_plant():
    plant = build_plant(load_scenario("paper"))
    assert plant.uses_compiled_engine
    plant.step(1e-3)
    model_before = plant._compiled_model()
    plant.robot.set_inertial_uncertainty(payload_kg=2.0, mass_scale=1.0)  # as headless does
    assert plant._compiled_model() is not model_before
    assert plant._compiled_model().mass.sum() == pytest.approx(plant.robot.total_mass_kg())


def test_disturbances_compile_to_the_same_values():
    models = [
        PaperDisturbance(),
        SinusoidDisturbance([[1, 2, 3, 4, 5], [0.5] * 5], [[1, 2, 3, 4, 5], [7] * 5]),
        StepDisturbance([1.0, 2.0], [[1, 0, 0, 0, 0], [0, 0, 0, 0, 2]]),
    ]
    models.append(SumDisturbance(tuple(models)))
    for model in models:
        arrays = compiled_disturbance(model)
        for t in (0.0, 0.3, 1.0, 1.5, 2.0, 7.7):
            np.testing.assert_allclose(disturbance_at(*arrays, t), model.at(t), atol=1e-14)


@pytest.mark.parametrize("friction", ["paper", "coulomb"])
def test_compiled_period_matches_the_python_period(friction):
    scenario = load_scenario("paper")
    compiled = build_plant(scenario)
    if friction == "coulomb":
        compiled.friction = CoulombViscousFriction()
    python = SimulatedPlant(
        DuctRobot.load(),
        friction=compiled.friction,
        disturbance=compiled.disturbance,
        substeps=compiled.substeps,
        initial_state=compiled.true_state(),
        engine="pinocchio",
    )
    assert compiled.uses_compiled_engine and not python.uses_compiled_engine
    rng = np.random.default_rng(0)
    for _ in range(50):
        tau = rng.uniform(-2, 2, 5)
        compiled.send_torque(tau)
        python.send_torque(tau)
        a, b = compiled.step(1e-3), python.step(1e-3)
    # 50 open-loop periods: rounding only (the open loop amplifies it, slowly)
    np.testing.assert_allclose(a.q1, b.q1, atol=1e-12)
    np.testing.assert_allclose(a.dq1, b.dq1, atol=1e-10)
    np.testing.assert_allclose(a.base_pose, b.base_pose, atol=1e-12)


@pytest.mark.parametrize("discretisation", ["gain-limited", "explicit"])
@pytest.mark.parametrize("use_network, use_robust", [(True, True), (False, False), (True, False)])
def test_compiled_law_matches_the_python_law(discretisation, use_network, use_robust):
    from app.loop.assembly import build_controller
    from controller.law import AdaptiveRobustController

    scenario = load_scenario("paper")
    nominal = DuctRobot.load()
    network = build_controller(scenario, nominal).network
    options = dict(
        rate_hz=scenario.rate_hz,
        use_network=use_network,
        use_robust=use_robust,
        discretisation=discretisation,
    )
    compiled = AdaptiveRobustController(network, nominal, **options)
    python = AdaptiveRobustController(network, nominal, engine="python", **options)
    assert (compiled.engine, python.engine) == ("compiled", "python")
    plant = build_plant(scenario)
    state_c, state_p = compiled.initial_state(), python.initial_state()
    for k in range(600):  # along a closed-loop run driven by the Python law
        measured, ref = plant.read_state(), scenario.reference.sample(k * 1e-3)
        state_c, out_c = compiled.step(state_c, scenario.gains, measured, ref)
        state_p, out_p = python.step(state_p, scenario.gains, measured, ref)
        np.testing.assert_allclose(out_c.tau_unsaturated_Nm, out_p.tau_unsaturated_Nm, atol=1e-10)
        np.testing.assert_allclose(out_c.d_hat_Nm, out_p.d_hat_Nm, atol=1e-10)
        np.testing.assert_array_equal(out_c.saturated, out_p.saturated)
        plant.send_torque(out_p.tau_cmd_Nm)
        plant.step(1e-3)
    np.testing.assert_allclose(state_c.W_hat, state_p.W_hat, atol=1e-10)
    np.testing.assert_allclose(state_c.integral_x2, state_p.integral_x2, atol=1e-12)
    assert out_c.weight_norm == pytest.approx(out_p.weight_norm, abs=1e-10)


def test_compiled_law_refuses_non_finite_state_like_the_python_law():
    from app.loop.assembly import build_controller
    from bridge.interface import RobotState

    scenario = load_scenario("paper")
    controller = build_controller(scenario, DuctRobot.load())
    assert controller.engine == "compiled"
    bad = RobotState(0.0, np.zeros(3), np.array([0, 0, np.nan, 0, 0.0]), np.zeros(5))
    with pytest.raises(ValueError, match="finite"):
        controller.step(
            controller.initial_state(), scenario.gains, bad, scenario.reference.sample(0.0)
        )


@pytest.mark.parametrize("name", ["paper", "paper-coulomb"])
def test_compiled_headless_run_matches_the_python_loop(name):
    from app.headless.outputs import metrics
    from app.headless.simulate import simulate

    scenario = load_scenario(name)
    scenario = scenario.__class__(**{**scenario.__dict__, "duration_s": 3.0})
    compiled, python = simulate(scenario), simulate(scenario, engine="python")
    assert (compiled.extra["engine"], python.extra["engine"]) == ("compiled", "python")
    assert len(compiled.t) == len(python.t) == 3000
    for signal in ("e", "q1", "tau", "f_hat"):
        np.testing.assert_allclose(
            compiled.signals[signal], python.signals[signal], atol=1e-6, err_msg=signal
        )
    np.testing.assert_allclose(compiled.q, python.q, atol=1e-9)
    np.testing.assert_allclose(
        metrics(compiled)["rms_error_after_transient"],
        metrics(python)["rms_error_after_transient"],
        rtol=1e-6,
    )


def test_compiled_headless_run_stops_at_the_divergence_bound_like_the_python_loop():
    from app.headless.simulate import simulate

    scenario = load_scenario("paper")
    scenario = scenario.__class__(
        **{**scenario.__dict__, "duration_s": 2.0, "divergence_bound_rad": 1e-3}
    )
    compiled = simulate(scenario, enforce_stability=False)
    python = simulate(scenario, enforce_stability=False, engine="python")
    assert compiled.diverged and python.diverged
    assert compiled.divergence_reason == python.divergence_reason
    assert len(compiled.t) == len(python.t)


def test_compiled_headless_run_draws_the_plants_measurement_noise():
    import dataclasses

    from app.headless.simulate import simulate

    scenario = dataclasses.replace(load_scenario("paper-coulomb"), duration_s=1.0)
    for noise in ((1e-4, 1e-3), (1e-4, 0.0), (0.0, 1e-3)):
        noisy = dataclasses.replace(scenario, noise=noise)
        compiled, python = simulate(noisy), simulate(noisy, engine="python")
        np.testing.assert_allclose(compiled.signals["q1"], python.signals["q1"], atol=1e-12)
        np.testing.assert_allclose(compiled.signals["dq1"], python.signals["dq1"], atol=1e-10)


def test_a_batch_of_runs_gives_what_each_run_gives_alone():
    """`app.headless.batch.ScenarioBatch` (one compiled call, parallel over lanes): the same RMS,
    torque RMS and saturation as `simulate` of each scenario — other rates, payloads, two payload
    steps (one inside a chunk, one at 0), noise, friction; a run that diverges stops as
    simulate's does; a subset and one lane give the same rows."""
    import dataclasses

    from app.formats.scenario import UncertaintyChange
    from app.headless.batch import ScenarioBatch
    from app.headless.outputs import rms_per_joint
    from app.headless.simulate import simulate

    base = dataclasses.replace(load_scenario("paper-coulomb"), duration_s=1.6, transient_s=0.4)
    scenarios = [
        base,
        dataclasses.replace(
            base,
            rate_hz=500.0,
            payload_kg=1.2,
            noise=(1e-4, 1e-3),
            seed=5,
            changes=(UncertaintyChange(0.7371, 0.3, 1.1), UncertaintyChange(1.3, 1.5, 1.0)),
        ),
        dataclasses.replace(base, rate_hz=2000.0, changes=(UncertaintyChange(0.0, 0.8, 1.0),)),
        dataclasses.replace(
            load_scenario("paper"), duration_s=1.0, transient_s=0.2, divergence_bound_rad=1e-3
        ),
    ]
    with pytest.raises(Exception, match="differ"):
        ScenarioBatch(scenarios)  # paper and paper-coulomb: other friction models
    batch = ScenarioBatch(scenarios[:3])
    result = batch.run(base.gains)
    assert not result.diverged.any()
    for row, scenario in enumerate(scenarios[:3]):
        run = simulate(scenario)
        after = run.t >= scenario.transient_s
        np.testing.assert_allclose(result.rms_rad[row], rms_per_joint(run.signals["e"][after]),
                                   rtol=1e-9)  # fmt: skip
        np.testing.assert_allclose(result.tau_rms_Nm[row],
                                   rms_per_joint(run.signals["tau"][after]), rtol=1e-9)  # fmt: skip
        assert result.saturated_fraction[row] == pytest.approx(np.mean(run.saturated.any(axis=1)))
        assert result.periods[row] == len(run.t)
    again = batch.run(base.gains, [2, 0], threads=1)  # each run starts afresh
    np.testing.assert_array_equal(again.rms_rad, result.rms_rad[[2, 0]])
    other = batch.run(dataclasses.replace(base.gains, K1=base.gains.K1 * 3))
    assert not np.allclose(other.rms_rad, result.rms_rad)

    diverging = ScenarioBatch([scenarios[3]]).run(scenarios[3].gains)
    alone = simulate(scenarios[3], enforce_stability=False)
    assert alone.diverged and diverging.diverged[0] and np.isinf(diverging.rms_rad[0]).all()
    assert diverging.periods[0] == len(alone.t) - 1  # the period that stopped it: not counted


def test_largest_eigenvalue_matches_lapack_on_hard_matrices():
    """Householder + Newton from Gershgorin's bound (controller.law_compiled): simple, double
    and nearly double top eigenvalues, diagonal and negative definite matrices, tiny and huge
    scales, to ≈ 1e-14 relative of LAPACK's dsyevd; a NaN gives NaN."""
    from controller.law_compiled import largest_eigenvalue

    rng = np.random.default_rng(7)
    cases = [np.diag([1.0, 2, 3, 4, 5]), np.eye(5), -3 * np.eye(5), np.zeros((5, 5))]
    for _ in range(300):
        B = rng.normal(size=(5, 5))
        cases += [B @ B.T, (B + B.T) * 10.0 ** rng.integers(-8, 8)]
        Q, _ = np.linalg.qr(rng.normal(size=(5, 5)))
        lam = rng.uniform(0.1, 10, 5)
        lam[1] = lam[0] = lam.max()
        cases.append(Q @ np.diag(lam) @ Q.T)
        lam[1] = lam[0] * (1 + 1e-9)
        cases.append(Q @ np.diag(lam) @ Q.T)
    for A in cases:
        expected = np.linalg.eigvalsh(A)[-1]
        assert abs(largest_eigenvalue(A) - expected) <= 1e-14 * max(np.abs(A).max(), 1e-300)
    assert np.isnan(largest_eigenvalue(np.full((5, 5), np.nan)))


def test_the_numba_cache_is_keyed_by_the_compiled_sources(tmp_path):
    """A change to any compiled module moves the cache (Numba alone would keep a caller's
    stale inlined copy of a changed callee); NUMBA_CACHE_DIR is honoured, and a child process
    that inherits ductbot's choice keeps it."""
    from robot_description import numba_cache

    digest = numba_cache.sources_digest()
    assert len(digest) == 12
    home = numba_cache.cache_dir({"XDG_CACHE_HOME": str(tmp_path)})
    assert home == tmp_path / "ductbot" / f"numba-{digest}"
    user = numba_cache.cache_dir({"NUMBA_CACHE_DIR": str(tmp_path / "mine")})
    assert user == tmp_path / "mine" / f"ductbot-{digest}"
    assert numba_cache.cache_dir({"NUMBA_CACHE_DIR": str(user)}) == user
    assert numba_cache.cache_dir({"NUMBA_CACHE_DIR": str(home)}) == home
    assert numba_cache.configure() == numba_cache.cache_dir()  # what this process uses

    import numba.core.config

    assert numba.core.config.CACHE_DIR == str(numba_cache.configure())
