"""The control law of `controller.law` compiled with Numba: the same equations (6)–(18), the same
departures and discretisations, as one function of explicit state for loops that need speed.

`controller.law.AdaptiveRobustController.step` is the reference and stays what the code reads
first; `CompiledLaw` packs a controller's constant parts (network centres, widths, input scaling,
nominal model) into arrays once, and `law_step_into` computes one period from them into
preallocated rows (compiled without reference counting, allocating nothing: see
`robot_description.compiled`); `law_step` wraps it with fresh arrays for Python. The tests hold the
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
    compiled_model,
    factor_in_place,
    reduced_terms_into,
)
from robot_description.numba_cache import configure as configure_numba_cache

configure_numba_cache()  # before any njit(cache=True): see robot_description.numba_cache
INPUTS_REFERENCE, INPUTS_PAPER = 0, 1


class CompiledLaw(NamedTuple):
    """A controller's constants as arrays. k centres of an m-dimensional input.

    centres (k, m) scaled; inv_width_sq (k,) 1/b²; offset, inv_scale (k, m) each centre's
    network's input scaling; inputs INPUTS_REFERENCE / INPUTS_PAPER; flags use_network,
    use_robust, gain_limited; dt_s; step_gain_limit; effort_Nm (5,); wheel radius and separation;
    model: the nominal model (`robot_description.compiled`); work_…: scratch for `law_step_into`
    (not for concurrent use, like the model's).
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
    work_vec: np.ndarray  # (N_VEC, 5) scratch 5-vectors (the _V* rows)
    work_mat: np.ndarray  # (5, 5, 5) scratch matrices: M̄, M̄⁻¹, L, L⁻¹, G
    work_eig: np.ndarray  # (9, 5) `largest_eigenvalue_into`'s scratch
    work_sigma: np.ndarray  # (k,) the features σ
    work_u: np.ndarray  # (m,) the network input
    work_fast: np.ndarray  # (5,) bool: the joints of the coupled mode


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
        np.zeros((_N_VEC, 5)),
        np.zeros((5, 5, 5)),
        np.zeros((9, 5)),
        np.zeros(len(centres)),
        np.zeros(centres.shape[1]),
        np.zeros(5, dtype=np.bool_),
    )


def pack_gains(gains: Gains) -> tuple:
    """(α, Λ (5,), P (5,), K_d (5,), δ, μ, K1) as `law_step` takes them.

    The vectors are copied: a `Gains` built in this process holds read-only arrays, one that
    came through a pipe (pickled: the console's loop process) writable ones, and Numba compiles
    a separate `law_step` for each (≈ 12 s found in the loop process's start-up)."""
    return (
        float(gains.alpha),
        np.array(gains.Lambda, dtype=float),
        np.array(gains.P, dtype=float),
        np.array(gains.K_d, dtype=float),
        float(gains.delta),
        float(gains.mu),
        float(gains.K1),
    )


# rows of CompiledLaw.work_vec
_E, _DE, _X2, _F_HAT, _ROBUST, _K_V, _K_E, _SCALE, _HORIZON, _M, _TERM, _GAIN, _K = range(13)
_N_VEC = 13
# matrices of CompiledLaw.work_mat
_M_BAR, _M_INV, _L, _L_INV, _G = range(5)
# rows of law_step_into's out
OUT_TAU_CMD, OUT_TAU, OUT_E, OUT_DE, OUT_X2 = range(5)
OUT_F_HAT, OUT_D_HAT, OUT_TAU_BAR, OUT_INTEGRAL = range(5, 9)


@njit(cache=True, inline="always")
def features_into(law, u, sigma):
    """σ(u) (k,) of the stacked Gaussian RBF networks (`controller.rbf.RBFNetwork.features`)
    into sigma."""
    k, m = law.centres.shape
    for j in range(k):
        d2 = 0.0
        for i in range(m):
            d = law.centres[j, i] - (u[i] - law.offset[j, i]) * law.inv_scale[j, i]
            d2 += d * d
        sigma[j] = np.exp(-d2 * law.inv_width_sq[j])


@njit(cache=True, inline="always")
def _spd_inverse_into(A, L, L_inv, out):
    """A⁻¹ into out for a symmetric positive definite (n, n) A by Cholesky, in loops (L, L_inv
    scratch). Raises ValueError if A is not SPD."""
    n = A.shape[0]
    factor_in_place(A, L)
    for c in range(n):  # forward substitution on the identity
        for i in range(c, n):
            t = 1.0 if i == c else 0.0
            for k in range(c, i):
                t -= L[i, k] * L_inv[k, c]
            L_inv[i, c] = t / L[i, i]
    for r in range(n):  # A⁻¹ = L⁻ᵀ L⁻¹
        for c in range(r, n):
            t = 0.0
            for k in range(c, n):
                t += L_inv[k, r] * L_inv[k, c]
            out[r, c] = t
            out[c, r] = t


@njit(cache=True, inline="always")
def largest_eigenvalue_into(A, work):
    """λ_max of a symmetric (n, n) matrix, to ≈ 1e-15 relative; work (n + 4, n) scratch.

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
    a = work[:n]  # then d, e, v, p in the rows after it
    d, e, v, p = n, n + 1, n + 2, n + 3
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
            work[v, i] = a[i, k] if i > k else 0.0
        work[v, k + 1] -= alpha
        vv = 0.0
        for i in range(k + 1, n):
            vv += work[v, i] * work[v, i]
        for i in range(k + 1, n):  # p = 2 a v / vᵀv
            t = 0.0
            for j in range(k + 1, n):
                t += a[i, j] * work[v, j]
            work[p, i] = 2.0 * t / vv
        K = 0.0
        for i in range(k + 1, n):
            K += work[v, i] * work[p, i]
        K /= vv
        for i in range(k + 1, n):  # q = p − K v, a ← a − v qᵀ − q vᵀ
            work[p, i] -= K * work[v, i]
        for i in range(k + 1, n):
            for j in range(k + 1, n):
                a[i, j] -= work[v, i] * work[p, j] + work[p, i] * work[v, j]
        a[k + 1, k] = a[k, k + 1] = alpha
        for i in range(k + 2, n):
            a[i, k] = a[k, i] = 0.0
    for i in range(n):
        work[d, i] = a[i, i]
        work[e, i] = a[i + 1, i] if i + 1 < n else 0.0
    lower, lam = work[d, 0], work[d, 0] + np.abs(work[e, 0])
    for i in range(1, n):
        lower = max(lower, work[d, i])  # λ_max ≥ every diagonal entry
        lam = max(lam, work[d, i] + np.abs(work[e, i - 1]) + np.abs(work[e, i]))  # Gershgorin
    for _ in range(200):
        p0, p1, dp0, dp1 = 1.0, work[d, 0] - lam, 0.0, -1.0
        for i in range(1, n):
            e2 = work[e, i - 1] * work[e, i - 1]
            p2 = (work[d, i] - lam) * p1 - e2 * p0
            dp2 = (work[d, i] - lam) * dp1 - p1 - e2 * dp0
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
def largest_eigenvalue(A):
    """`largest_eigenvalue_into` with its own scratch."""
    n = A.shape[0]
    return largest_eigenvalue_into(A, np.empty((n + 4, n)))


@njit(cache=True, inline="always")
def _largest_gain(law, K_v, dt_s):
    """h λ_max((s K_v)^½ M̄⁻¹ (s K_v)^½) with s, M̄⁻¹ in the law's scratch."""
    vec, mat = law.work_vec, law.work_mat
    for r in range(5):
        vec[_K, r] = np.sqrt(vec[_SCALE, r] * K_v[r])
    for r in range(5):
        for c in range(5):
            mat[_G, r, c] = vec[_K, r] * mat[_M_INV, r, c] * vec[_K, c]
    return dt_s * largest_eigenvalue_into(mat[_G], law.work_eig)


@njit(cache=True, inline="always")
def gain_limited_scaling_into(law, K_v, K_e, dt_s, step_gain_limit):
    """`controller.law.gain_limited_scaling` of M̄ = work_mat[_M_BAR]: scale, horizon [s] and m
    into the work_vec rows _SCALE, _HORIZON, _M."""
    vec, mat, fast = law.work_vec, law.work_mat, law.work_fast
    _spd_inverse_into(mat[_M_BAR], mat[_L], mat[_L_INV], mat[_M_INV])
    any_fast = False
    for j in range(5):
        vec[_M, j] = 1.0 / mat[_M_INV, j, j]
        explicit_gain = dt_s * K_v[j] / vec[_M, j]
        vec[_SCALE, j] = min(1.0, step_gain_limit / explicit_gain)
        fast[j] = explicit_gain > 0.5 * step_gain_limit
        any_fast = any_fast or fast[j]
    have_gain = False
    gain = 0.0
    if any_fast:
        for _ in range(3):
            if not have_gain:
                gain = _largest_gain(law, K_v, dt_s)
                have_gain = True
            factor = min(1.0, step_gain_limit / gain)
            if factor != 1.0:
                for j in range(5):
                    if fast[j]:
                        vec[_SCALE, j] *= factor
                have_gain = False
    if not have_gain:
        gain = _largest_gain(law, K_v, dt_s)
    last = min(1.0, step_gain_limit / gain)
    for j in range(5):
        vec[_SCALE, j] *= last
        D = vec[_M, j] * (1.0 / vec[_SCALE, j] - 1.0)
        vec[_HORIZON, j] = 2.0 * D / (K_v[j] + np.sqrt(K_v[j] ** 2 + 2.0 * K_e[j] * D))


@njit(cache=True, _nrt=False)
def law_step_into(
    law, gains, q, q1, dq1, q1d, dq1d, ddq1d, W_hat, integral_x2, adapt, out, saturated, W_next
):  # fmt: skip
    """One period of `AdaptiveRobustController.step` (see `controller.law` for the equations)
    into out (9, 5) (rows OUT_*: τ_cmd, τ, e, ė, x2, f̂, d̂, τ̄, ∫x2⁺), saturated (5,) bool and
    W_next (k, 5) (Ŵ⁺, which may not be W_hat); returns ‖Ŵ⁺‖.

    q (6,), q1, dq1 (5,) measured; q1d, dq1d, ddq1d (5,) the reference sample; W_hat (k, 5),
    integral_x2 (5,) the controller state; gains from `pack_gains`; adapt False freezes both.
    Compiled without reference counting and allocates nothing (its scratch is the law's
    work_… arrays), as `robot_description.compiled.forward_dynamics`.
    """
    alpha, Lambda, P, K_d, delta, mu, K1 = gains
    dt_s = law.dt_s
    vec, mat, sigma, u = law.work_vec, law.work_mat, law.work_sigma, law.work_u
    norm_x2 = 0.0
    for j in range(5):
        vec[_E, j] = q1d[j] - q1[j]
        vec[_DE, j] = dq1d[j] - dq1[j]
        vec[_X2, j] = vec[_DE, j] + alpha * vec[_E, j]
        norm_x2 += vec[_X2, j] * vec[_X2, j]
    norm_x2 = np.sqrt(norm_x2)
    reduced_terms_into(law.model, q, dq1, dq1d, ddq1d, mat[_M_BAR], vec[_TERM])

    k = law.centres.shape[0]
    for j in range(5):
        vec[_F_HAT, j] = 0.0
    for r in range(W_hat.shape[0]):  # Ŵ⁺ = Ŵ unless adapting (a law without network: any shape)
        for j in range(W_hat.shape[1]):
            W_next[r, j] = W_hat[r, j]
    sigma_sq = 0.0
    if law.use_network:
        if law.inputs == INPUTS_REFERENCE:
            for j in range(5):
                u[j], u[5 + j] = q1d[j], dq1d[j]
        else:
            r_w, R_w = law.wheel_radius_m, law.wheel_separation_m
            forward = r_w / 2.0 * (dq1[0] + dq1[1])
            for j in range(6):
                u[j] = q[j]
            u[6] = forward * np.cos(q[2])
            u[7] = forward * np.sin(q[2])
            u[8] = r_w / R_w * (dq1[1] - dq1[0])
            for j in range(3):
                u[9 + j] = dq1[2 + j]
            for j in range(5):
                u[12 + j], u[17 + j] = q1d[j], dq1d[j]
        features_into(law, u, sigma)
        for r in range(k):
            sigma_sq += sigma[r] * sigma[r]
        if adapt:
            rate = mu * norm_x2
            if rate * dt_s < 1e-12:
                for r in range(k):
                    for j in range(5):
                        W_next[r, j] = W_hat[r, j] + dt_s * K1 * (sigma[r] * vec[_X2, j])
            else:
                decay = np.exp(-rate * dt_s)
                gain = (1.0 - decay) / rate * K1
                for r in range(k):
                    for j in range(5):
                        W_next[r, j] = decay * W_hat[r, j] + gain * (sigma[r] * vec[_X2, j])
        for r in range(k):  # f̂ = Ŵ⁺ᵀσ (gain-limited) or Ŵᵀσ
            for j in range(5):
                weight = W_next[r, j] if law.gain_limited else W_hat[r, j]
                vec[_F_HAT, j] += weight * sigma[r]
    for j in range(5):
        vec[_ROBUST, j] = K_d[j] / (norm_x2 + delta) if law.use_robust else 0.0
        vec[_K_V, j] = Lambda[j] + vec[_ROBUST, j]
    if law.gain_limited:
        for j in range(5):
            vec[_GAIN, j] = vec[_K_V, j]  # the velocity gain the scaling limits
            if law.use_network and adapt:
                vec[_GAIN, j] = vec[_GAIN, j] + dt_s * K1 * sigma_sq
            vec[_K_E, j] = 1.0 + alpha * vec[_GAIN, j]
        gain_limited_scaling_into(law, vec[_GAIN], vec[_K_E], dt_s, law.step_gain_limit)
    else:
        for j in range(5):
            vec[_SCALE, j], vec[_HORIZON, j], vec[_M, j] = 1.0, 0.0, 1.0
    # τ̄ of eq. (15) at each joint's predicted error (`controller.law.auxiliary_torque`)
    weight_norm = 0.0
    for j in range(5):
        e, de, K_v = vec[_E, j], vec[_DE, j], vec[_K_V, j]
        K_e = 1.0 + alpha * K_v
        horizon = vec[_HORIZON, j]
        rhs = K_e * (e + horizon * de) + K_v * de + P[j] * integral_x2[j] + vec[_F_HAT, j]
        tau_bar = vec[_SCALE, j] * rhs
        y = tau_bar / vec[_M, j]
        de_p = de - horizon * y
        e_p = e + horizon * de - 0.5 * horizon**2 * y
        tau = vec[_TERM, j] + tau_bar  # eq. (8), B̄ = I
        limit = law.effort_Nm[j]
        out[OUT_TAU_CMD, j] = min(max(tau, -limit), limit)
        out[OUT_TAU, j] = tau
        out[OUT_E, j], out[OUT_DE, j], out[OUT_X2, j] = e, de, vec[_X2, j]
        out[OUT_F_HAT, j] = vec[_F_HAT, j]
        out[OUT_D_HAT, j] = vec[_ROBUST, j] * (de_p + alpha * e_p)
        out[OUT_TAU_BAR, j] = tau_bar
        saturated[j] = np.abs(tau) > limit
        integral = integral_x2[j]
        if adapt and not saturated[j]:
            integral += dt_s * vec[_X2, j]
        out[OUT_INTEGRAL, j] = integral
    for r in range(W_next.shape[0]):
        for j in range(W_next.shape[1]):
            weight_norm += W_next[r, j] * W_next[r, j]
    return np.sqrt(weight_norm)


@njit(cache=True)
def law_step(law, gains, q, q1, dq1, q1d, dq1d, ddq1d, W_hat, integral_x2, adapt):
    """`law_step_into` as new arrays: (τ_cmd, τ, saturated, e, ė, x2, f̂, d̂, τ̄, Ŵ⁺, ∫x2⁺,
    ‖Ŵ⁺‖)."""
    out = np.empty((9, 5))
    saturated = np.empty(5, dtype=np.bool_)
    W_next = np.empty_like(W_hat)
    norm = law_step_into(
        law, gains, q, q1, dq1, q1d, dq1d, ddq1d, W_hat, integral_x2, adapt, out, saturated,
        W_next,
    )  # fmt: skip
    return (
        out[OUT_TAU_CMD].copy(), out[OUT_TAU].copy(), saturated, out[OUT_E].copy(),
        out[OUT_DE].copy(), out[OUT_X2].copy(), out[OUT_F_HAT].copy(), out[OUT_D_HAT].copy(),
        out[OUT_TAU_BAR].copy(), W_next, out[OUT_INTEGRAL].copy(), norm,
    )  # fmt: skip
