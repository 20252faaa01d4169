"""The headless closed loop run whole in compiled code: `app.simulate.simulate`'s fast path.

The loop `simulate` runs through `ControlLoop.tick` and `SimulatedPlant.step` — read the state,
sample the reference, step the law, send the torque, integrate the period — goes here into one
Numba function over the whole run (`run_periods`), built from the compiled law
(`controller.law_compiled`), the compiled plant period (`bridge.plant_compiled`) and the compiled
dynamics (`robot_description.compiled`). The reference is sampled for all periods beforehand
(`controller.reference.sample_many`), measurement noise drawn beforehand from the plant's own
generator in the order the plant draws it, payload changes applied between segments. It records
the same rows and stops on the same conditions (divergence bound, non-finite state, singular
mass matrix) with the same messages. The Python loop stays the reference: tests compare the two
runs' signals (to ≈ 1e-9 rad), and `simulate(..., engine="python")` runs it.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from bridge.plant_compiled import rk4_period_into
from controller.law_compiled import (
    OUT_D_HAT,
    OUT_E,
    OUT_F_HAT,
    OUT_INTEGRAL,
    OUT_TAU_CMD,
    OUT_X2,
    law_step_into,
)
from robot_description.numba_cache import configure as configure_numba_cache

configure_numba_cache()  # before any njit(cache=True): see robot_description.numba_cache
STATUS_OK, STATUS_BOUND, STATUS_NONFINITE, STATUS_SINGULAR = 0, 1, 2, 3


@njit(cache=True)
def run_periods(
    law, gains, plant_model, friction_kind, friction_params, joint_stops, sines, step_times,
    step_values, half_r, r_over_R, substeps, dt_s, t_s, q1d, dq1d, ddq1d, noise_q, noise_dq,
    x, W_hat, integral_x2, k_start, k_stop, bound_rad,
    out_q, out_dq, out_signals, out_weight_norm, out_saturated,
):  # fmt: skip
    """Periods k_start … k_stop − 1 of the closed loop from the plant state x (13,) and the
    controller state (W_hat, integral_x2). Rows k of the out_ arrays: q (6), dq (6), signals
    (10, ·, 5) in `app.simulate.SIGNALS5` order, ‖Ŵ‖, saturated.

    Returns (k, status, joint, x, W_hat, integral_x2): k the first period not completed
    (k_stop when all were), status STATUS_*, joint the one past the bound.
    """
    x, x_next = x.copy(), np.empty(13)  # the state, and the next one (swapped each period)
    q, q1, dq1 = np.empty(6), np.empty(5), np.empty(5)
    out = np.empty((9, 5))  # law_step_into's rows
    saturated = np.empty(5, dtype=np.bool_)
    W_a, W_b = W_hat.copy(), np.empty_like(W_hat)  # this period's Ŵ and Ŵ⁺, swapped each period
    integral = integral_x2.copy()
    for k in range(k_start, k_stop):
        for j in range(5):
            q1[j] = x[3 + j] + noise_q[k, j]
            dq1[j] = x[8 + j] + noise_dq[k, j]
        q[0], q[1], q[2] = x[0], x[1], x[2]
        q[3], q[4], q[5] = q1[2], q1[3], q1[4]
        norm = law_step_into(
            law, gains, q, q1, dq1, q1d[k], dq1d[k], ddq1d[k], W_a, integral, True, out,
            saturated, W_b,
        )  # fmt: skip
        W_a, W_b = W_b, W_a
        for j in range(5):
            integral[j] = out[OUT_INTEGRAL, j]
        forward = half_r * (dq1[0] + dq1[1])
        for j in range(6):
            out_q[k, j] = q[j]
        out_dq[k, 0] = forward * np.cos(q[2])
        out_dq[k, 1] = forward * np.sin(q[2])
        out_dq[k, 2] = r_over_R * (dq1[1] - dq1[0])
        for j in range(5):
            if j >= 2:
                out_dq[k, 1 + j] = dq1[j]
            out_signals[0, k, j] = q1[j]
            out_signals[1, k, j] = dq1[j]
            out_signals[2, k, j] = q1d[k, j]
            out_signals[3, k, j] = dq1d[k, j]
            out_signals[4, k, j] = ddq1d[k, j]
            out_signals[5, k, j] = out[OUT_E, j]
            out_signals[6, k, j] = out[OUT_X2, j]
            out_signals[7, k, j] = out[OUT_TAU_CMD, j]
            out_signals[8, k, j] = out[OUT_F_HAT, j]
            out_signals[9, k, j] = out[OUT_D_HAT, j]
            out_saturated[k, j] = saturated[j]
        out_weight_norm[k] = norm
        e = out[OUT_E]
        for j in range(5):
            if not np.abs(e[j]) <= bound_rad:
                joint = 0
                for i in range(5):  # the largest |e|, as np.argmax finds it (nan first)
                    if np.isnan(e[i]):
                        joint = i
                        break
                    if np.abs(e[i]) > np.abs(e[joint]):
                        joint = i
                return k, STATUS_BOUND, joint, x, W_a, integral
        for j in range(5):
            if not np.isfinite(out[OUT_TAU_CMD, j]):
                return k, STATUS_NONFINITE, j, x, W_a, integral
        try:
            rk4_period_into(
                plant_model, x, out[OUT_TAU_CMD], t_s[k], dt_s, substeps, friction_kind,
                friction_params, joint_stops, sines, step_times, step_values, half_r, r_over_R,
                x_next,
            )  # fmt: skip
        except Exception:  # Numba raises the ValueError of a singular M̄ as an Exception
            return k, STATUS_SINGULAR, 0, x, W_a, integral
        for j in range(13):
            if not np.isfinite(x_next[j]):
                return k, STATUS_NONFINITE, 0, x, W_a, integral
        x, x_next = x_next, x
    return k_stop, STATUS_OK, 0, x, W_a, integral
