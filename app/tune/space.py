"""The search space: the gains as a trial's parameters (log-scaled within GAIN_RANGES, per
joint or scaled) and back."""

from __future__ import annotations

import numpy as np

from app.tune.variants import TuneError
from controller.gains import Gains

# log-uniform ranges of each gain (per joint for the vectors): the presets lie inside, and
# they lie inside the console's sliders (`app.console.gains_panel`: the tuned gains show as
# they are, never clamped; a test holds the two together)
GAIN_RANGES = {
    "alpha": (2.0, 40.0),
    "delta": (0.5, 50.0),
    "mu": (0.1, 20.0),
    "K1": (10.0, 3000.0),
    "Lambda": (0.3, 60.0),
    "P": (0.3, 60.0),
    "K_d": (1.0, 300.0),
}
VECTOR_GAINS = ("Lambda", "P", "K_d")
# what a trial's parameters are: "scaled" — α, δ, μ, K1 and one factor on each of the baseline's
# per-joint Λ, P, K_d (7; the baseline's shape across the joints kept); "per-joint" — all 19
# numbers (35 parameters)
SPACES = ("scaled", "per-joint")


def scale_range(name: str, baseline: Gains) -> tuple[float, float]:
    """The factors on the baseline's per-joint `name` (Λ, P or K_d) that keep every joint
    inside GAIN_RANGES[name] (space "scaled")."""
    low, high = GAIN_RANGES[name]
    vector = np.asarray(getattr(baseline, name), dtype=float)
    lo, hi = float(np.max(low / vector)), float(np.min(high / vector))
    if not lo < hi:
        raise TuneError(
            f"--space scaled: the baseline's {name} {vector.tolist()} spans more than the tuned "
            f"range [{low:g}, {high:g}] allows when scaled as one; use --space per-joint"
        )
    return lo, hi


def gains_from_params(params: dict, baseline: Gains | None = None) -> Gains:
    """optuna's parameters → Gains (InvalidGain if refused): alpha, delta, mu, K1, and per
    vector gain either one value a joint (Lambda_0 … K_d_4, space "per-joint") or a factor on
    the baseline's (Lambda_scale, P_scale, K_d_scale, space "scaled")."""
    vectors = {}
    for k in VECTOR_GAINS:
        if f"{k}_scale" in params:
            if baseline is None:
                raise TuneError(f"{k}_scale needs the baseline's gains")
            vectors[k] = (np.asarray(getattr(baseline, k)) * params[f"{k}_scale"]).tolist()
        else:
            vectors[k] = [params[f"{k}_{j}"] for j in range(5)]
    return Gains(**{k: params[k] for k in ("alpha", "delta", "mu", "K1")}, **vectors)


def params_from_gains(gains: Gains, space: str = "per-joint", baseline: Gains | None = None):
    """The parameters of `gains` in `space` ("scaled": each vector gain must be a multiple of
    the baseline's; used for the baseline itself, factor 1)."""
    params = {k: float(getattr(gains, k)) for k in ("alpha", "delta", "mu", "K1")}
    for k in VECTOR_GAINS:
        vector = np.asarray(getattr(gains, k), dtype=float)
        if space == "scaled":
            factors = vector / np.asarray(getattr(baseline, k), dtype=float)
            if not np.allclose(factors, factors[0], rtol=1e-9):
                raise TuneError(f"{k} {vector.tolist()} is not a multiple of the baseline's")
            params[f"{k}_scale"] = float(factors[0])
        else:
            params.update({f"{k}_{j}": float(v) for j, v in enumerate(vector)})
    return params


def suggest_gains(trial, space: str = "per-joint", baseline: Gains | None = None) -> Gains:
    """The sampler's next gains in `space` (SPACES), log-uniform."""
    params = {}
    for name, (low, high) in GAIN_RANGES.items():
        if name not in VECTOR_GAINS:
            params[name] = trial.suggest_float(name, low, high, log=True)
        elif space == "scaled":
            lo, hi = scale_range(name, baseline)
            params[f"{name}_scale"] = trial.suggest_float(f"{name}_scale", lo, hi, log=True)
        else:
            for j in range(5):
                params[f"{name}_{j}"] = trial.suggest_float(f"{name}_{j}", low, high, log=True)
    return gains_from_params(params, baseline)
