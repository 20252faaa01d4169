"""What a headless run feeds its loop, drawn for all periods beforehand: the sampled reference
and the measurement noise (`app.headless.simulate`'s compiled path and `app.headless.batch`'s
variants: the same numbers the Python loop draws period by period)."""

from __future__ import annotations

import numpy as np

from app.formats.scenario import Scenario
from controller.reference import hold_before_limits, sample_many
from robot_description import DuctRobot


def sampled_reference(scenario: Scenario, nominal: DuctRobot, t: np.ndarray) -> tuple:
    """(q1d, q̇1d, q̈1d), each (n, 5) C-contiguous, at the times t (n,): the reference held back
    before the joint limits, as `ControlLoop.tick` samples it period by period."""
    limits = nominal.limits
    *sampled, _ = hold_before_limits(*sample_many(scenario.reference, t),
                                     limits.lower_rad, limits.upper_rad)  # fmt: skip
    return tuple(np.ascontiguousarray(a) for a in sampled)


def measurement_noise(sigma: tuple[float, float], seed: int, n: int) -> tuple:
    """(noise on q1, noise on q̇1), each (n, 5), as the plant seeded with `seed` draws them
    period by period: the Python loop reads the state twice a period (the tick's read, then the
    one `step` returns, unused), q's noise before q̇'s each time."""
    sigma_q, sigma_dq = sigma
    noise_q, noise_dq = np.zeros((n, 5)), np.zeros((n, 5))
    rng = np.random.default_rng(seed)
    if sigma_q > 0 and sigma_dq > 0:
        z = rng.standard_normal((n, 2, 2, 5))
        noise_q, noise_dq = sigma_q * z[:, 0, 0], sigma_dq * z[:, 0, 1]
    elif sigma_q > 0:
        noise_q = sigma_q * rng.standard_normal((n, 2, 5))[:, 0]
    elif sigma_dq > 0:
        noise_dq = sigma_dq * rng.standard_normal((n, 2, 5))[:, 0]
    return np.ascontiguousarray(noise_q), np.ascontiguousarray(noise_dq)
