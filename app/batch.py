"""The headless closed loop run whole in compiled code: `app.headless.simulate`'s fast path.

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

from bridge.plant_compiled import rk4_period
from controller.law_compiled import law_step
from robot_description.numba_cache import configure as configure_numba_cache

configure_numba_cache()  # before any njit(cache=True): see robot_description.numba_cache
STATUS_OK, STATUS_BOUND, STATUS_NONFINITE, STATUS_SINGULAR = 0, 1, 2, 3


@njit(cache=True)
def run_periods(
    law, gains, plant_model, friction_kind, friction_params, sines, step_times, step_values,
    half_r, r_over_R, substeps, dt_s, t_s, q1d, dq1d, ddq1d, noise_q, noise_dq,
    x, W_hat, integral_x2, k_start, k_stop, bound_rad,
    out_q, out_dq, out_signals, out_weight_norm, out_saturated,
):  # fmt: skip
    """Periods k_start … k_stop − 1 of the closed loop from the plant state x (13,) and the
    controller state (W_hat, integral_x2). Rows k of the out_ arrays: q (6), dq (6), signals
    (10, ·, 5) in `app.headless.SIGNALS5` order, ‖Ŵ‖, saturated.

    Returns (k, status, joint, x, W_hat, integral_x2): k the first period not completed
    (k_stop when all were), status STATUS_*, joint the one past the bound.
    """
    q = np.empty(6)
    for k in range(k_start, k_stop):
        q1 = x[3:8] + noise_q[k]
        dq1 = x[8:13] + noise_dq[k]
        q[0:3] = x[0:3]
        q[3:6] = q1[2:5]
        (tau_cmd, _, saturated, e, _, x2, f_hat, d_hat, _, W_hat, integral_x2, norm) = (
            law_step(law, gains, q, q1, dq1, q1d[k], dq1d[k], ddq1d[k], W_hat, integral_x2, True)
        )  # fmt: skip
        forward = half_r * (dq1[0] + dq1[1])
        out_q[k] = q
        out_dq[k, 0] = forward * np.cos(q[2])
        out_dq[k, 1] = forward * np.sin(q[2])
        out_dq[k, 2] = r_over_R * (dq1[1] - dq1[0])
        out_dq[k, 3:6] = dq1[2:5]
        out_signals[0, k] = q1
        out_signals[1, k] = dq1
        out_signals[2, k] = q1d[k]
        out_signals[3, k] = dq1d[k]
        out_signals[4, k] = ddq1d[k]
        out_signals[5, k] = e
        out_signals[6, k] = x2
        out_signals[7, k] = tau_cmd
        out_signals[8, k] = f_hat
        out_signals[9, k] = d_hat
        out_weight_norm[k] = norm
        out_saturated[k] = saturated
        for j in range(5):
            if not np.abs(e[j]) <= bound_rad:
                joint = 0
                for i in range(5):  # the largest |e|, as np.argmax finds it (nan first)
                    if np.isnan(e[i]):
                        joint = i
                        break
                    if np.abs(e[i]) > np.abs(e[joint]):
                        joint = i
                return k, STATUS_BOUND, joint, x, W_hat, integral_x2
        for j in range(5):
            if not np.isfinite(tau_cmd[j]):
                return k, STATUS_NONFINITE, j, x, W_hat, integral_x2
        try:
            x_next = rk4_period(
                plant_model, x, tau_cmd, t_s[k], dt_s, substeps, friction_kind, friction_params,
                sines, step_times, step_values, half_r, r_over_R,
            )  # fmt: skip
        except Exception:  # Numba raises the ValueError of a singular M̄ as an Exception
            return k, STATUS_SINGULAR, 0, x, W_hat, integral_x2
        if not np.all(np.isfinite(x_next)):
            return k, STATUS_NONFINITE, 0, x, W_hat, integral_x2
        x = x_next
    return k_stop, STATUS_OK, 0, x, W_hat, integral_x2
