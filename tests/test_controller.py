"""The control law, eq. (6)–(18), against hand-computed values; gains validation; the network."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from controller.exceptions import InvalidGain, InvalidReference
from controller.gains import PAPER_EXP, PAPER_SIM, SIM_TUNED, Gains, preset
from controller.law import (
    AdaptiveRobustController,
    ControllerState,
    adapt_weights,
    auxiliary_torque,
    gain_limited_scaling,
    robust_gain,
    tracking_errors,
)
from controller.rbf import PaperSigmoidNetwork, RBFNetwork
from controller.reference import PaperReference, ReferenceSample, SinusoidReference
from robot_description import DuctRobot


@pytest.fixture(scope="module")
def robot() -> DuctRobot:
    return DuctRobot.load()


def simple_gains(**changes) -> Gains:
    base = Gains(
        alpha=2.0,
        Lambda=[1, 2, 3, 4, 5],
        P=[0.5] * 5,
        K_d=[1, 1, 1, 1, 2],
        delta=0.5,
        mu=3.0,
        K1=10.0,
    )
    return base.replace(**changes)


def test_paper_presets_carry_the_papers_numbers():
    assert PAPER_SIM.alpha == 13 and PAPER_SIM.mu == 12
    np.testing.assert_array_equal(PAPER_SIM.Lambda, [1.5, 1.95, 3.18, 15, 27])
    np.testing.assert_array_equal(PAPER_SIM.P, [2.6132, 3.6721, 7.5628, 15.7323, 30.12])
    np.testing.assert_array_equal(PAPER_SIM.K_d, [5, 6.5, 10.7, 17, 30])  # from Sec. 5.2
    assert PAPER_EXP.alpha == 18.76 and PAPER_EXP.mu == 15
    np.testing.assert_array_equal(PAPER_EXP.Lambda, [2.79, 1.95, 3.56, 16.78, 29.23])
    np.testing.assert_array_equal(PAPER_EXP.P, [2.851, 3.676, 8.785, 15.49, 30.25])
    assert preset("paper-sim") is PAPER_SIM


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"alpha": 0.0}, r"alpha must be in \(0, 10000\]"),
        ({"alpha": float("nan")}, "alpha"),
        ({"Lambda": [1, 2, 3, 4]}, r"Lambda must be a number or 5 numbers"),
        ({"Lambda": [1, 2, 0, 4, 5]}, r"Lambda must be diagonal with every entry > 0"),
        ({"P": [1, 2, -3, 4, 5]}, "P must be diagonal"),
        ({"K_d": [1, 2, -3, 4, 5]}, r"K_d must be diagonal with every entry ≥ 0"),
        ({"K_d": [1, 2, np.inf, 4, 5]}, "K_d must be finite"),
        ({"delta": -1.0}, "delta"),
        ({"mu": 0.0}, "mu"),
        ({"K1": "fast"}, "K1 must be a number"),
    ],
)
def test_bad_gains_are_refused_naming_the_field(changes, message):
    with pytest.raises(InvalidGain, match=message):
        simple_gains(**changes)


def test_gains_are_frozen_and_compare_by_value():
    g = simple_gains()
    with pytest.raises(AttributeError):
        g.alpha = 3.0
    with pytest.raises(ValueError):
        g.Lambda[0] = 9.0  # the arrays are read-only too
    assert g == simple_gains() and g != simple_gains(alpha=3.0)
    with pytest.raises(InvalidGain, match="unknown gains preset"):
        preset("fast")


def test_tracking_errors_eq_6_7():
    ref = ReferenceSample(np.array([1.0, 2, 3, 4, 5]), np.array([0.5] * 5), np.zeros(5))
    e, de, x2 = tracking_errors(ref, np.array([0.5, 2, 3, 4, 6]), np.zeros(5), alpha=2.0)
    np.testing.assert_array_equal(e, [0.5, 0, 0, 0, -1])
    np.testing.assert_array_equal(de, [0.5] * 5)
    np.testing.assert_array_equal(x2, [1.5, 0.5, 0.5, 0.5, -1.5])


def test_robust_term_eq_16_with_boundary_layer():
    x2 = np.array([3.0, 0, 0, 4.0, 0])  # ‖x2‖ = 5
    gain = robust_gain(x2, np.array([1, 1, 1, 1, 2.0]), delta=0.5)
    np.testing.assert_allclose(gain * x2, np.array([3.0, 0, 0, 4.0, 0]) / 5.5)
    assert np.all(np.isfinite(robust_gain(np.zeros(5), np.ones(5), 0.5)))  # no 0/0 at x2 = 0


def test_explicit_auxiliary_torque_is_eq_15():
    g = simple_gains()
    e = np.array([0.1, -0.2, 0.3, 0.0, 0.05])
    de = np.array([0.0, 0.1, -0.1, 0.2, 0.0])
    f_hat = np.array([1.0, 0, 0, 0, -1])
    z = np.array([0.01, 0.02, 0.0, 0.0, -0.03])
    robust = robust_gain(de + g.alpha * e, g.K_d, g.delta)
    tau_bar, d_hat = auxiliary_torque(
        g, e, de, f_hat, z, robust, np.ones(5), np.zeros(5), np.ones(5)
    )
    x2 = de + g.alpha * e
    expected_d = g.K_d * x2 / (np.linalg.norm(x2) + g.delta)
    np.testing.assert_allclose(d_hat, expected_d, rtol=1e-12)
    np.testing.assert_allclose(
        tau_bar, e + g.Lambda * x2 + f_hat + g.P * z + expected_d, rtol=1e-12
    )


def test_gain_limited_auxiliary_torque_is_eq_15_at_the_predicted_error(robot):
    """Each joint's τ̄ equals eq. (15) at its error predicted τ_j ahead under m_j ë = −τ̄."""
    g = SIM_TUNED
    M_bar = robot.mass_matrix(np.array([0, 0, 0.3, 0.2, 0.5, -0.4]))
    e = np.array([0.01, -0.02, 0.005, 0.003, -0.01])
    de = np.array([0.1, 0.05, -0.1, 0.02, 0.3])
    f_hat, z = np.array([0.2, 0, 0, 0, 3.0]), np.array([0.0, 0.001, 0, 0, -0.002])
    robust = robust_gain(de + g.alpha * e, g.K_d, g.delta)
    K_v = g.Lambda + robust
    scale, horizon, m = gain_limited_scaling(M_bar, K_v, 1 + g.alpha * K_v, 1e-3, 1.9)
    assert horizon[4] > 0 and scale[4] < 1  # the light joint 3 needs a horizon at 1 kHz
    tau_bar, d_hat = auxiliary_torque(g, e, de, f_hat, z, robust, scale, horizon, m)
    acc = -tau_bar / m  # each joint's nominal error acceleration under this τ̄
    e_p = e + horizon * de + 0.5 * horizon**2 * acc
    de_p = de + horizon * acc
    x2_p = de_p + g.alpha * e_p
    np.testing.assert_allclose(
        tau_bar, e_p + g.Lambda * x2_p + f_hat + g.P * z + robust * x2_p, rtol=1e-10
    )
    np.testing.assert_allclose(d_hat, robust * x2_p, rtol=1e-10)
    # At 20 kHz every joint is within the per-period gain limit: the printed law, unchanged.
    scale, horizon, _ = gain_limited_scaling(M_bar, K_v, 1 + g.alpha * K_v, 5e-5, 1.9)
    np.testing.assert_array_equal(scale, np.ones(5))
    np.testing.assert_array_equal(horizon, np.zeros(5))


def test_weight_update_is_the_exact_solution_of_eq_18():
    rng = np.random.default_rng(0)
    W0 = rng.normal(size=(6, 5))
    sigma, x2 = rng.uniform(0, 1, 6), rng.normal(size=5)
    K1, mu, h = 7.0, 4.0, 0.01

    def rhs(_t, w):
        W = w.reshape(6, 5)
        return (K1 * np.outer(sigma, x2) - mu * np.linalg.norm(x2) * W).ravel()

    exact = solve_ivp(rhs, (0, h), W0.ravel(), rtol=1e-12, atol=1e-14).y[:, -1].reshape(6, 5)
    np.testing.assert_allclose(adapt_weights(W0, sigma, x2, K1, mu, h), exact, atol=1e-10)
    # x2 = 0: no learning, no leakage.
    np.testing.assert_array_equal(adapt_weights(W0, sigma, np.zeros(5), K1, mu, h), W0)


def test_weight_update_never_overshoots_the_leakage():
    """Forward Euler of eq. (18) flips the sign of Ŵ once μ‖x2‖h > 2; the exact update decays."""
    W0 = np.ones((3, 5))
    x2 = np.full(5, 100.0)  # μ‖x2‖h = 12 · 223.6 · 1e-3 ≈ 2.7
    W = adapt_weights(W0, np.zeros(3), x2, K1=1.0, mu=12.0, dt_s=1e-3)
    assert np.all((W > 0) & (W < W0))
    euler = W0 - 1e-3 * 12.0 * np.linalg.norm(x2) * W0
    assert np.all(euler < 0)


def test_rbf_features_are_gaussians_of_the_scaled_input():
    net = RBFNetwork(
        centres=np.zeros((2, 10)), widths=[1.0, 2.0], offset=np.ones(10), scale=np.full(10, 2.0)
    )
    u = np.ones(10) + 2.0 * np.eye(10)[0]  # scaled: unit distance from the centres
    np.testing.assert_allclose(net.features(u), [np.exp(-1.0), np.exp(-0.25)])


def test_rbf_centres_follow_the_reference_and_every_point_is_covered():
    ref = PaperReference()
    net = RBFNetwork.along_reference(ref, 2 * np.pi, n_hidden=32)
    assert net.centres.shape == (32, 10)
    energies = []
    for t in np.linspace(0, 2 * np.pi, 200):
        s = ref.sample(t)
        energies.append(np.sum(net.features(np.concatenate([s.q1d, s.dq1d])) ** 2))
    assert min(energies) > 0.5  # nowhere on the path is the network blind


def test_paper_sigmoid_network_has_one_feature():
    sigma = PaperSigmoidNetwork(n_hidden=96).features(np.linspace(-1, 1, 22))
    assert sigma.shape == (96,) and np.all(sigma == sigma[0])
    assert np.linalg.matrix_rank(np.outer(sigma, np.ones(5))) == 1


def test_paper_reference_and_its_derivatives():
    ref = PaperReference()
    h = 1e-6
    for t in (0.0, 0.7, 2.0):
        s = ref.sample(t)
        np.testing.assert_allclose(
            s.q1d, [2 * np.cos(t), 2 * np.sin(t), np.cos(2 * t), np.sin(2 * t), -np.cos(2 * t)]
        )
        np.testing.assert_allclose(
            s.dq1d, (ref.sample(t + h).q1d - ref.sample(t - h).q1d) / (2 * h), atol=1e-8
        )
        np.testing.assert_allclose(
            s.ddq1d, (ref.sample(t + h).dq1d - ref.sample(t - h).dq1d) / (2 * h), atol=1e-8
        )


def test_sinusoid_reference_and_its_validation():
    ref = SinusoidReference(
        amplitude_rad=[0.1, 0, 0, 0.2, 0], omega_radps=[1, 1, 1, 2, 1], offset_rad=[0, 0, 0.5, 0, 0]
    )
    s = ref.sample(0.3)
    np.testing.assert_allclose(s.q1d, [0.1 * np.sin(0.3), 0, 0.5, 0.2 * np.sin(0.6), 0])
    np.testing.assert_allclose(s.ddq1d, [-0.1 * np.sin(0.3), 0, 0, -0.8 * np.sin(0.6), 0])
    with pytest.raises(InvalidReference, match="omega_radps must have 1 rows"):
        SinusoidReference(amplitude_rad=[0.1] * 5, omega_radps=[[1] * 5, [2] * 5])


def test_controller_step_hand_computed_at_rest(robot):
    """At rest on the reference's start with zero weights, the command is the computed torque
    of eq. (8): M̄ q̈1d + Ḡ (C̄ q̇1d = 0 at rest) plus τ̄ from the velocity error only."""
    ref = PaperReference().sample(0.0)
    controller = AdaptiveRobustController(
        RBFNetwork.along_reference(PaperReference(), 6.3),
        robot,
        rate_hz=1000,
        discretisation="explicit",
    )
    g = PAPER_SIM

    class AtRest:
        q1 = ref.q1d
        dq1 = np.zeros(5)
        q = np.concatenate([[0, 0, 0], ref.q1d[2:]])

    state, out = controller.step(controller.initial_state(), g, AtRest, ref)
    M_bar, _, G_bar = robot.reduced_dynamics(AtRest.q, np.zeros(5))
    x2 = ref.dq1d  # e = 0
    tau_bar = g.Lambda * x2 + g.K_d * x2 / (np.linalg.norm(x2) + g.delta)
    np.testing.assert_allclose(
        out.tau_unsaturated_Nm, M_bar @ ref.ddq1d + G_bar + tau_bar, rtol=1e-10
    )
    np.testing.assert_array_equal(out.f_hat_Nm, np.zeros(5))
    np.testing.assert_allclose(state.integral_x2, 1e-3 * x2)
    assert state.W_hat.shape == (controller.n_hidden, 5) and np.abs(state.W_hat).max() > 0


def test_saturation_is_reported_and_freezes_the_integral(robot):
    controller = AdaptiveRobustController(
        None, robot, rate_hz=1000, use_network=False, use_robust=False, discretisation="explicit"
    )
    ref = ReferenceSample(np.array([0, 0, 0, 2.0, 0]), np.zeros(5), np.zeros(5))

    class FarAway:
        q1 = np.zeros(5)
        dq1 = np.zeros(5)
        q = np.zeros(6)

    gains = PAPER_SIM.replace(Lambda=[1.5, 1.95, 3.18, 150, 27])
    state, out = controller.step(ControllerState.initial(0), gains, FarAway, ref)
    assert out.saturated.tolist() == [False, False, False, True, False]
    assert abs(out.tau_cmd_Nm[3]) == robot.limits.effort_Nm[3] < abs(out.tau_unsaturated_Nm[3])
    assert state.integral_x2[3] == 0.0  # anti-windup on the saturated joint


def test_controller_refuses_bad_options(robot):
    with pytest.raises(InvalidGain, match="rate_hz"):
        AdaptiveRobustController(None, robot, rate_hz=0, use_network=False)
    with pytest.raises(InvalidGain, match="discretisation"):
        AdaptiveRobustController(
            None, robot, rate_hz=1000, use_network=False, discretisation="magic"
        )
    with pytest.raises(InvalidGain, match="needs a network"):
        AdaptiveRobustController(None, robot, rate_hz=1000)
