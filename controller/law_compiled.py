"""The control law of `controller.law` compiled with Numba: the same equations (6)–(18), the same
departures and discretisations, as one function of explicit state for loops that need speed.

`controller.law.AdaptiveRobustController.step` is the reference and stays what the code reads
first; `CompiledLaw` packs a controller's constant parts (network centres, widths, input scaling,
nominal model) into arrays once, and `law_step` computes one period from them. The tests hold the
two to each other (τ to ≈ 1e-12 along closed-loop runs, both discretisations, with and without
network and robust term). Networks with a compiled form: `RBFNetwork` and `NetworkStack`s of them
(the paper's sigmoid network, kept only to show it cannot learn, is not compiled: `pack_law`
returns None and callers keep to Python).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from controller.gains import Gains
from controller.rbf import NetworkStack, RBFNetwork
from robot_description.compiled import (
    CompiledModel,
    UnsupportedModel,
    cholesky_factor,
    compiled_model,
    reduced_terms,
)
from robot_description.numba_cache import configure as configure_numba_cache

configure_numba_cache()  # before any njit(cache=True): see robot_description.numba_cache
INPUTS_REFERENCE, INPUTS_PAPER = 0, 1


class CompiledLaw(NamedTuple):
    """A controller's constants as arrays. k centres of an m-dimensional input.

    centres (k, m) scaled; inv_width_sq (k,) 1/b²; offset, inv_scale (k, m) each centre's
    network's input scaling; inputs INPUTS_REFERENCE / INPUTS_PAPER; flags use_network,
    use_robust, gain_limited; dt_s; step_gain_limit; effort_Nm (5,); wheel radius and separation;
    model: the nominal model (`robot_description.compiled`).
    """

    centres: np.ndarray
    inv_width_sq: np.ndarray
    offset: np.ndarray
    inv_scale: np.ndarray
    inputs: int
    use_network: bool
    use_robust: bool
    gain_limited: bool
    dt_s: float
    step_gain_limit: float
    effort_Nm: np.ndarray
    wheel_radius_m: float
    wheel_separation_m: float
    model: CompiledModel


def pack_law(controller) -> CompiledLaw | None:
    """The `CompiledLaw` of an `AdaptiveRobustController`, or None if its network or nominal
    model has no compiled form."""
    try:
        model = compiled_model(controller.nominal)
    except UnsupportedModel:
        return None
    network = controller.network
    if controller.use_network:
        parts = NetworkStack.parts_of(network)
        if not all(type(part) is RBFNetwork for part in parts):
            return None
        centres = np.vstack([part.centres for part in parts])
        inv_width_sq = np.concatenate([1.0 / part.widths**2 for part in parts])
        offset = np.vstack([np.tile(part.offset, (part.n_hidden, 1)) for part in parts])
        inv_scale = np.vstack([np.tile(1.0 / part.scale, (part.n_hidden, 1)) for part in parts])
        inputs = INPUTS_REFERENCE if network.inputs == "reference" else INPUTS_PAPER
    else:
        centres = offset = inv_scale = np.zeros((0, 10))
        inv_width_sq = np.zeros(0)
        inputs = INPUTS_REFERENCE
    nominal = controller.nominal
    return CompiledLaw(
        np.ascontiguousarray(centres, dtype=float),
        inv_width_sq,
        np.ascontiguousarray(offset, dtype=float),
        np.ascontiguousarray(inv_scale, dtype=float),
        inputs,
        bool(controller.use_network),
        bool(controller.use_robust),
        controller.discretisation == "gain-limited",
        controller.dt_s,
        controller.step_gain_limit,
        np.asarray(controller.effort_limit_Nm, dtype=float),
        nominal.wheel_radius_m,
        nominal.wheel_separation_m,
        model,
    )


def pack_gains(gains: Gains) -> tuple:
    """(α, Λ (5,), P (5,), K_d (5,), δ, μ, K1) as `law_step` takes them."""
    return (
        float(gains.alpha),
        np.asarray(gains.Lambda, dtype=float),
        np.asarray(gains.P, dtype=float),
        np.asarray(gains.K_d, dtype=float),
        float(gains.delta),
        float(gains.mu),
        float(gains.K1),
    )


@njit(cache=True)
def features(law, u):
    """σ(u) (k,) of the stacked Gaussian RBF networks (`controller.rbf.RBFNetwork.features`)."""
    k, m = law.centres.shape
    sigma = np.empty(k)
    for j in range(k):
        d2 = 0.0
        for i in range(m):
            d = law.centres[j, i] - (u[i] - law.offset[j, i]) * law.inv_scale[j, i]
            d2 += d * d
        sigma[j] = np.exp(-d2 * law.inv_width_sq[j])
    return sigma


@njit(cache=True)
def _spd_inverse(A):
    """A⁻¹ of a symmetric positive definite (n, n) matrix by Cholesky, in loops. Raises
    ValueError if A is not SPD."""
    n = A.shape[0]
    L = cholesky_factor(A, np.zeros((n, n)))
    L_inv = np.zeros((n, n))  # forward substitution on the identity
    for c in range(n):
        for i in range(c, n):
            t = 1.0 if i == c else 0.0
            for k in range(c, i):
                t -= L[i, k] * L_inv[k, c]
            L_inv[i, c] = t / L[i, i]
    out = np.zeros((n, n))  # A⁻¹ = L⁻ᵀ L⁻¹
    for r in range(n):
        for c in range(r, n):
            t = 0.0
            for k in range(c, n):
                t += L_inv[k, r] * L_inv[k, c]
            out[r, c] = t
            out[c, r] = t
    return out


@njit(cache=True)
def largest_eigenvalue(A):
    """λ_max of a symmetric (n, n) matrix, to ≈ 1e-15 relative.

    Householder reflections reduce A (scaled to unit size) to a tridiagonal T with the same
    eigenvalues; then Newton's method on det(T − λI), evaluated with its derivative by the
    three-term recurrence, from Gershgorin's upper bound. det(T − λI) has only real roots, so
    Newton from above the largest one decreases monotonically to it: quadratically at a simple
    root, halving the gap at a double one. ≈ 5× faster here than cyclic Jacobi at n = 5.
    """
    n = A.shape[0]
    size = 0.0
    for r in range(n):
        for c in range(n):
            if not np.isfinite(A[r, c]):
                return np.nan
            size = max(size, np.abs(A[r, c]))
    if size == 0.0:
        return 0.0
    work = np.empty((n + 4, n))  # a (n rows), then d, e, v, p
    a, d, e, v, p = work[:n], work[n], work[n + 1], work[n + 2], work[n + 3]
    for r in range(n):
        for c in range(n):
            a[r, c] = A[r, c] / size
    for k in range(n - 2):  # zero column k below the subdiagonal: a ← H a H, H = I − 2vvᵀ/vᵀv
        x2 = 0.0
        for i in range(k + 2, n):
            x2 += a[i, k] * a[i, k]
        if x2 == 0.0:
            continue
        alpha = np.sqrt(x2 + a[k + 1, k] * a[k + 1, k])
        if a[k + 1, k] > 0.0:
            alpha = -alpha
        for i in range(n):
            v[i] = a[i, k] if i > k else 0.0
        v[k + 1] -= alpha
        vv = 0.0
        for i in range(k + 1, n):
            vv += v[i] * v[i]
        for i in range(k + 1, n):  # p = 2 a v / vᵀv
            t = 0.0
            for j in range(k + 1, n):
                t += a[i, j] * v[j]
            p[i] = 2.0 * t / vv
        K = 0.0
        for i in range(k + 1, n):
            K += v[i] * p[i]
        K /= vv
        for i in range(k + 1, n):  # q = p − K v, a ← a − v qᵀ − q vᵀ
            p[i] -= K * v[i]
        for i in range(k + 1, n):
            for j in range(k + 1, n):
                a[i, j] -= v[i] * p[j] + p[i] * v[j]
        a[k + 1, k] = a[k, k + 1] = alpha
        for i in range(k + 2, n):
            a[i, k] = a[k, i] = 0.0
    for i in range(n):
        d[i] = a[i, i]
        e[i] = a[i + 1, i] if i + 1 < n else 0.0
    lower, lam = d[0], d[0] + np.abs(e[0])
    for i in range(1, n):
        lower = max(lower, d[i])  # λ_max ≥ every diagonal entry
        lam = max(lam, d[i] + np.abs(e[i - 1]) + np.abs(e[i]))  # Gershgorin
    for _ in range(200):
        p0, p1, dp0, dp1 = 1.0, d[0] - lam, 0.0, -1.0
        for i in range(1, n):
            e2 = e[i - 1] * e[i - 1]
            p2 = (d[i] - lam) * p1 - e2 * p0
            dp2 = (d[i] - lam) * dp1 - p1 - e2 * dp0
            p0, p1, dp0, dp1 = p1, p2, dp1, dp2
        if p1 == 0.0 or dp1 == 0.0:
            break
        step = p1 / dp1
        new = lam - step
        if not new < lam:  # no progress left in floating point
            break
        if new <= lower:
            lam = lower
            break
        lam = new
        if step <= 1e-16 * np.abs(lam):
            break
    return lam * size


@njit(cache=True)
def _largest_gain(M_inv, scale, K_v, dt_s):
    k = np.sqrt(scale * K_v)
    G = np.empty((5, 5))
    for r in range(5):
        for c in range(5):
            G[r, c] = k[r] * M_inv[r, c] * k[c]
    return dt_s * largest_eigenvalue(G)


@njit(cache=True)
def gain_limited_scaling(M_bar, K_v, K_e, dt_s, step_gain_limit):
    """`controller.law.gain_limited_scaling`: (scale, horizon [s], m), each (5,)."""
    M_inv = _spd_inverse(M_bar)
    m = 1.0 / np.diag(M_inv)
    explicit_gain = dt_s * K_v / m
    scale = np.minimum(1.0, step_gain_limit / explicit_gain)
    fast = explicit_gain > 0.5 * step_gain_limit
    have_gain = False
    gain = 0.0
    if fast.any():
        for _ in range(3):
            if not have_gain:
                gain = _largest_gain(M_inv, scale, K_v, dt_s)
                have_gain = True
            factor = min(1.0, step_gain_limit / gain)
            if factor != 1.0:
                for j in range(5):
                    if fast[j]:
                        scale[j] *= factor
                have_gain = False
    if not have_gain:
        gain = _largest_gain(M_inv, scale, K_v, dt_s)
    scale *= min(1.0, step_gain_limit / gain)
    D = m * (1.0 / scale - 1.0)
    horizon = 2.0 * D / (K_v + np.sqrt(K_v**2 + 2.0 * K_e * D))
    return scale, horizon, m


@njit(cache=True)
def law_step(law, gains, q, q1, dq1, q1d, dq1d, ddq1d, W_hat, integral_x2, adapt):
    """One period of `AdaptiveRobustController.step` (see `controller.law` for the equations).

    q (6,), q1, dq1 (5,) measured; q1d, dq1d, ddq1d (5,) the reference sample; W_hat (k, 5),
    integral_x2 (5,) the controller state; gains from `pack_gains`; adapt False freezes both.
    Returns (τ_cmd, τ, saturated, e, ė, x2, f̂, d̂, τ̄, Ŵ⁺, ∫x2⁺, ‖Ŵ⁺‖).
    """
    alpha, Lambda, P, K_d, delta, mu, K1 = gains
    dt_s = law.dt_s
    e = q1d - q1
    de = dq1d - dq1
    x2 = de + alpha * e
    M_bar, model_term = reduced_terms(law.model, q, dq1, dq1d, ddq1d)
    norm_x2 = np.sqrt(np.sum(x2 * x2))

    k = law.centres.shape[0]
    f_hat = np.zeros(5)
    W_next = W_hat
    sigma_sq = 0.0
    if law.use_network:
        if law.inputs == INPUTS_REFERENCE:
            u = np.concatenate((q1d, dq1d))
        else:
            r, R = law.wheel_radius_m, law.wheel_separation_m
            forward = r / 2.0 * (dq1[0] + dq1[1])
            base = np.array(
                (forward * np.cos(q[2]), forward * np.sin(q[2]), r / R * (dq1[1] - dq1[0]))
            )
            u = np.concatenate((q, base, dq1[2:], q1d, dq1d))
        sigma = features(law, u)
        sigma_sq = np.sum(sigma * sigma)
        if adapt:
            rate = mu * norm_x2
            W_next = np.empty((k, 5))
            if rate * dt_s < 1e-12:
                for j in range(k):
                    for i in range(5):
                        W_next[j, i] = W_hat[j, i] + dt_s * K1 * (sigma[j] * x2[i])
            else:
                decay = np.exp(-rate * dt_s)
                gain = (1.0 - decay) / rate * K1
                for j in range(k):
                    for i in range(5):
                        W_next[j, i] = decay * W_hat[j, i] + gain * (sigma[j] * x2[i])
        W_used = W_next if law.gain_limited else W_hat
        for j in range(k):
            for i in range(5):
                f_hat[i] += W_used[j, i] * sigma[j]
    if law.use_robust:
        robust = K_d / (norm_x2 + delta)
    else:
        robust = np.zeros(5)
    if law.gain_limited:
        K_v = Lambda + robust
        if law.use_network and adapt:
            K_v = K_v + dt_s * K1 * sigma_sq
        scale, horizon, m = gain_limited_scaling(
            M_bar, K_v, 1.0 + alpha * K_v, dt_s, law.step_gain_limit
        )
    else:
        scale, horizon, m = np.ones(5), np.zeros(5), np.ones(5)
    # τ̄ of eq. (15) at each joint's predicted error (`controller.law.auxiliary_torque`)
    K_v = Lambda + robust
    K_e = 1.0 + alpha * K_v
    rhs = K_e * (e + horizon * de) + K_v * de + P * integral_x2 + f_hat
    tau_bar = scale * rhs
    y = tau_bar / m
    de_p = de - horizon * y
    e_p = e + horizon * de - 0.5 * horizon**2 * y
    d_hat = robust * (de_p + alpha * e_p)
    tau = model_term + tau_bar  # eq. (8), B̄ = I
    limit = law.effort_Nm
    tau_cmd = np.minimum(np.maximum(tau, -limit), limit)
    saturated = np.abs(tau) > limit
    integral = integral_x2
    if adapt:
        integral = integral_x2.copy()
        for i in range(5):
            if not saturated[i]:
                integral[i] += dt_s * x2[i]
    weight_norm = np.sqrt(np.sum(W_next * W_next))
    return tau_cmd, tau, saturated, e, de, x2, f_hat, d_hat, tau_bar, W_next, integral, weight_norm
