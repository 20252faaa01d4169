"""`ductbot tune`: gains from many simulated runs over robots the controller will meet, with
optuna; on one machine (K worker processes) or many (one shared optuna storage).

**Plant variants** (`draw_variants`): a Monte Carlo set drawn from the scenario with a seed —
payload at the brush 0–1.5 kg and a step to another 0–1.5 kg mid-run, friction ×0.5–2, d(t)
×0–2 with each term's phase drawn anew, the control rate one of 500, 750, 1000, 1500, 2000 Hz,
measurement noise σ_q ≤ 1e-4 rad and σ_q̇ ≤ 2e-3 rad/s. Held-out variants are drawn with another
seed (`HELD_OUT_SEED_OFFSET`) and never used in tuning.

**The cost of one variant** (`variant_cost`), against the gains the scenario has (its
*baseline*, run once per variant): the worst joint's tracking RMS after the transient over the
baseline's, plus `TORQUE_WEIGHT` × the amount by which the mean torque RMS ratio exceeds 1, plus
`SATURATION_WEIGHT` × the share of periods with a saturated joint beyond the baseline's (more
torque or saturation than the baseline is paid for; less is free). A run that diverges costs
`DIVERGED_COST`. The baseline costs exactly 1 on every variant. A trial's cost (`trial_cost`)
is the mean of its variants' and of its worst quarter's (CVaR 75 %), halved: gains that are
much better on most plants and worse on a few lose to gains that hold on all.

**A trial** (`objective`): the gains from the sampler (log-uniform within `GAIN_RANGES`), first
through the stability check at every variant's rate — a refused set is pruned and counted
(`refused` in the trial's user attributes) before any run; then the variants in a shuffled
order, a few at a time (`VariantRunner.chunk`: two per compiled thread), each cost reported as
a step (`trial.report(cost, step=variant)`), so optuna's `WilcoxonPruner` (made for "a mean
over problem instances") prunes a trial as soon as it is significantly worse than the best on
the variants it has seen.

**Batched evaluation** (`VariantRunner`, `app.headless.batch.ScenarioBatch`): the variants' plants,
compiled laws, sampled references and noise are built once per worker; a chunk of variants then
runs in one compiled call, parallel over Numba's threads (`run_variants`), each run through the
same `run_periods` kernel as `ductbot headless`, kept as the sums the cost needs. A scenario
without compiled forms runs its variants one `simulate` after another.

**Parameters and samplers**: the gains, log-scaled within `GAIN_RANGES`, each joint's own
(`--space per-joint`, 35; `--space scaled`: α, δ, μ, K1 and a factor on each of the baseline's
per-joint vectors, 7). CMA-ES (the default) starts from the baseline with step `CMA_SIGMA0`;
TPE (`--sampler tpe`) starts from 20 random trials. On the paper scenario (200 trials × 16
variants, 2026-12-18) CMA-ES lowered the held-out worst-joint RMS 1.4–1.65× where TPE found
nothing better than the baseline (it samples the whole 35-dimensional box; the baseline is a
hand-tuned point in it), and the scaled space nothing with either: the worst joint is θ3 and
its gains must move alone. `ductbot bench` measures both samplers on one study.

**Scale-out**: optuna has no master — every worker runs `study.optimize` against one storage.
`--storage` defaults to an SQLite file in the output directory (one machine); `--workers K`
starts K processes on it; `--storage postgresql://…` (or a journal file on a shared disk,
`journal:///path`) lets `ductbot tune` started on N machines join one `--study`. With one worker
and `--seed` a study is reproducible (the sampler and the variants are seeded; each worker k
seeds its sampler with seed + k).

Output in DIR: `gains.toml` (a `[controller.gains]` table: `ductbot headless --gains`, `ductbot
serve --gains`), `history.png` and `importances.png`, `held_out.json` and `held_out.md` (tuned
vs the scenario's gains on held-out variants, and the stability check of the tuned gains at
500–2000 Hz).

"""

from __future__ import annotations

import dataclasses
import json
import math
import multiprocessing as mp
import os
import signal
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from app.formats.gains import load_gains_file
from app.formats.paths import plan_path_file
from app.formats.scenario import Scenario, UncertaintyChange
from app.processes import die_with_parent, lowest_priority
from controller.gains import Gains

RATES_HZ = (500.0, 750.0, 1000.0, 1500.0, 2000.0)
HELD_OUT_SEED_OFFSET = 1_000_003
TORQUE_WEIGHT = 2.0
SATURATION_WEIGHT = 5.0
DIVERGED_COST = 1e3
# CMA-ES's first step from the baseline, in optuna's search space scaled to [0, 1] per gain:
# 0.1 of K1's log range is ×1.8. On the paper scenario (400 trials, 2026-12-18) 0.1 lowered the
# held-out worst-joint RMS 1.65×, 0.05 1.41× in 200 trials; 0.2 found nothing better than the
# baseline in 400 (35 gains moved that far at once break some variant every time)
CMA_SIGMA0 = 0.1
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


class TuneError(ValueError):
    """A tuning request that cannot be run (names the option)."""


# ------------------------------------------------------------------------------ variants
@dataclass(frozen=True)
class Variant:
    """One plant the gains must hold on (module docstring)."""

    index: int
    payload_kg: float
    payload_step_kg: float  # the payload after the step at mid-run
    friction_scale: float
    disturbance_scale: float
    disturbance_phase_rad: tuple[float, ...]  # one per sinusoid term and joint, flattened
    rate_hz: float
    noise_q_rad: float
    noise_dq_radps: float
    seed: int

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def draw_variants(n: int, seed: int) -> list[Variant]:
    """n plant variants from `seed` (the same n and seed give the same variants)."""
    rng = np.random.default_rng(seed)
    variants = []
    for index in range(n):
        variants.append(Variant(
            index=index,
            payload_kg=float(rng.uniform(0.0, 1.5)),
            payload_step_kg=float(rng.uniform(0.0, 1.5)),
            friction_scale=float(np.exp(rng.uniform(np.log(0.5), np.log(2.0)))),
            disturbance_scale=float(rng.uniform(0.0, 2.0)),
            disturbance_phase_rad=tuple(float(p) for p in rng.uniform(0, 2 * np.pi, 10 * 5)),
            rate_hz=float(rng.choice(RATES_HZ)),
            noise_q_rad=float(rng.uniform(0.0, 1e-4)),
            noise_dq_radps=float(rng.uniform(0.0, 2e-3)),
            seed=int(rng.integers(0, 2**31 - 1)),
        ))  # fmt: skip
    return variants


def _scaled_friction(scenario: Scenario, scale: float):
    from bridge.friction import CoulombViscousFriction, PaperFriction

    friction = scenario.friction
    if isinstance(friction, CoulombViscousFriction):
        return dataclasses.replace(friction, coulomb_Nm=friction.coulomb_Nm * scale,
                                   viscous_Nms=friction.viscous_Nms * scale)  # fmt: skip
    if scenario.friction_kind == "paper":
        from robot_description import DuctRobot

        paper = PaperFriction.from_robot(DuctRobot.load())
        return dataclasses.replace(paper, masses_kg=tuple(m * scale for m in paper.masses_kg))
    if isinstance(friction, PaperFriction):
        return dataclasses.replace(friction, masses_kg=tuple(m * scale for m in friction.masses_kg))
    return friction  # none: nothing to scale


def _varied_disturbance(scenario: Scenario, scale: float, phases) -> tuple:
    """(model, kind): the scenario's d(t) with amplitudes × scale and each term's phase drawn
    anew (the paper's d(t) as its five sinusoids)."""
    from bridge.disturbance import (
        NoDisturbance,
        PaperDisturbance,
        SinusoidDisturbance,
        StepDisturbance,
    )

    d = scenario.disturbance
    if isinstance(d, PaperDisturbance):
        amplitude = np.diag([3.0, 2.0, 0.8, 0.7, 4.0])  # one term per joint
        omega = np.diag([1.0, 1.0, 1.0, 3.0, 4.0])
        d = SinusoidDisturbance(amplitude, omega + (omega == 0), np.zeros((5, 5)))
    if isinstance(d, SinusoidDisturbance):
        rows = d.amplitude_Nm.shape[0]
        phase = np.asarray(phases[: rows * 5]).reshape(rows, 5)
        if rows * 5 > len(phases):
            raise TuneError(f"scenario's d(t) has {rows} terms; at most 10 are varied")
        return SinusoidDisturbance(d.amplitude_Nm * scale, d.omega_radps, phase), "sinusoid"
    if isinstance(d, StepDisturbance):
        return StepDisturbance(d.times_s, d.values_Nm * scale), "step"
    if isinstance(d, NoDisturbance) or scenario.disturbance_kind == "none":
        return d, scenario.disturbance_kind
    raise TuneError(f"cannot vary a {type(d).__name__} disturbance (use sinusoid or step terms)")


def variant_scenario(base: Scenario, variant: Variant, gains: Gains | None = None) -> Scenario:
    """The scenario as this variant's plant, with `gains` (default: the scenario's)."""
    disturbance, kind = _varied_disturbance(base, variant.disturbance_scale,
                                            variant.disturbance_phase_rad)  # fmt: skip
    return dataclasses.replace(
        base,
        gains=gains if gains is not None else base.gains,
        rate_hz=variant.rate_hz,
        seed=variant.seed,
        payload_kg=variant.payload_kg,
        changes=(UncertaintyChange(base.duration_s / 2, variant.payload_step_kg, base.mass_scale),),
        friction=_scaled_friction(base, variant.friction_scale),
        # "paper" would rebuild the unscaled friction from the robot (Scenario.friction_model)
        friction_kind=f"{base.friction_kind} ×{variant.friction_scale:.2f}",
        disturbance=disturbance,
        disturbance_kind=kind,
        noise=(variant.noise_q_rad, variant.noise_dq_radps),
    )


# ---------------------------------------------------------------------------------- cost
@dataclass(frozen=True)
class VariantRun:
    """What a variant's run gives the cost: RMS per joint after the transient [rad], torque
    RMS per joint [N·m], share of periods with a saturated joint, whether it diverged."""

    rms_rad: tuple[float, ...]
    tau_rms_Nm: tuple[float, ...]
    saturated_fraction: float
    diverged: bool

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def run_variant(base: Scenario, variant: Variant, gains: Gains | None = None) -> VariantRun:
    """One variant's closed loop (compiled); UnstableGains if the check refuses the gains."""
    from app.headless.outputs import rms_per_joint
    from app.headless.simulate import simulate

    scenario = variant_scenario(base, variant, gains)
    run = simulate(scenario)
    after = run.t >= scenario.transient_s
    e, tau = run.signals["e"][after], run.signals["tau"][after]
    if run.diverged or not len(e):
        return VariantRun((math.inf,) * 5, (math.inf,) * 5, 1.0, True)
    return VariantRun(
        tuple(rms_per_joint(e)),
        tuple(rms_per_joint(tau)),
        float(np.mean(np.any(run.saturated, axis=1))),
        False,
    )


def variant_cost(run: VariantRun, baseline: VariantRun) -> float:
    """The cost of one variant's run against the baseline's (module docstring)."""
    if run.diverged or not all(math.isfinite(x) for x in run.rms_rad):
        return DIVERGED_COST
    rms = np.asarray(run.rms_rad) / np.maximum(np.asarray(baseline.rms_rad), 1e-12)
    tau = np.asarray(run.tau_rms_Nm) / np.maximum(np.asarray(baseline.tau_rms_Nm), 1e-12)
    more_saturated = max(0.0, run.saturated_fraction - baseline.saturated_fraction)
    return float(np.max(rms) + TORQUE_WEIGHT * max(0.0, float(np.mean(tau)) - 1.0)
                 + SATURATION_WEIGHT * more_saturated)  # fmt: skip


# ------------------------------------------------------------------------------- gains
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


def gains_toml(gains: Gains, comment: str = "") -> str:
    """A `[controller.gains]` table, as a scenario file has it (`app.formats.scenario`)."""
    lines = [f"# {line}" for line in comment.splitlines()] + ["[controller.gains]"]
    for name, value in gains.to_dict().items():
        if isinstance(value, list):
            value = "[" + ", ".join(f"{v:.6g}" for v in value) + "]"
        else:
            value = f"{value:.6g}"
        lines.append(f"{name} = {value}")
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------------------------- study
@dataclass(frozen=True)
class TuneSetup:
    """What every worker of one study needs (picklable: workers are spawned processes)."""

    scenario_name: str  # a packaged name or a TOML file
    path_file: str | None
    layout_file: str | None
    variants: int
    seed: int
    duration_s: float | None  # override of the scenario's (a path: its own)
    gains_file: str | None = None  # the baseline's gains (default: the scenario's)
    space: str = "per-joint"  # SPACES

    def scenario(self) -> Scenario:
        from app.formats.scenario import load_scenario

        scenario = load_scenario(self.scenario_name)
        if self.gains_file:
            scenario = dataclasses.replace(scenario, gains=load_gains_file(self.gains_file))
        if self.path_file:
            scenario = scenario.with_path(plan_path_file(self.path_file, self.layout_file))
        if self.duration_s is not None:
            scenario = dataclasses.replace(scenario, duration_s=self.duration_s,
                                           transient_s=min(scenario.transient_s,
                                                           self.duration_s / 4))  # fmt: skip
        return scenario


class VariantRunner:
    """The variants' closed loops with any gains: all in one compiled call over both cores
    (`app.headless.batch.ScenarioBatch`: built once, then ≈ 2 s a trial of 16 × 20 s here), or — a
    scenario without compiled forms (`BatchUnsupported`) — one `run_variant` after another."""

    def __init__(self, base: Scenario, variants: list[Variant]):
        from app.headless.batch import BatchUnsupported, ScenarioBatch

        self.base, self.variants = base, variants
        try:
            self.batch = ScenarioBatch([variant_scenario(base, v) for v in variants])
        except BatchUnsupported:
            self.batch = None

    def runs(self, gains: Gains | None = None, which=None) -> list[VariantRun]:
        """The runs of the variants `which` (default: all) with `gains` (default: the
        scenario's), in `which`'s order."""
        which = list(range(len(self.variants))) if which is None else list(which)
        gains = gains if gains is not None else self.base.gains
        if self.batch is None:
            return [run_variant(self.base, self.variants[i], gains) for i in which]
        result = self.batch.run(gains, which)
        return [
            VariantRun(tuple(map(float, result.rms_rad[r])),
                       tuple(map(float, result.tau_rms_Nm[r])),
                       float(result.saturated_fraction[r]), bool(result.diverged[r]))
            for r in range(len(which))
        ]  # fmt: skip

    @property
    def chunk(self) -> int:
        """Variants per compiled call between two pruning checks: two per thread (a lane of
        each gets one long and one short run, on average)."""
        import numba

        return 2 * numba.get_num_threads() if self.batch is not None else 1


def trial_cost(costs) -> float:
    """A trial's cost from its variants' (`variant_cost`): their mean plus the mean of the
    worst quarter (CVaR at 75 %), so gains that do well on most robots and badly on a few
    lose to gains that hold on all."""
    costs = np.sort(np.asarray(costs, dtype=float))
    worst = costs[-max(1, len(costs) // 4) :]
    return float(np.mean(costs) + np.mean(worst)) / 2.0


def make_objective(setup: TuneSetup, baselines: list[VariantRun], seed: int, worker: int = 0):
    """optuna's objective for this study (module docstring)."""
    import optuna

    from app.loop.assembly import GainsChecker
    from controller.exceptions import ControllerError
    from controller.stability import require_stable

    scenario = setup.scenario()
    variants = draw_variants(setup.variants, setup.seed)
    runner = VariantRunner(scenario, variants)
    checkers = [GainsChecker(dataclasses.replace(scenario, rate_hz=rate))
                for rate in sorted({v.rate_hz for v in variants})]  # fmt: skip
    order_rng = np.random.default_rng(seed)

    def objective(trial) -> float:
        trial.set_user_attr("worker", f"{os.uname().nodename}:{os.getpid()}:{worker}")
        try:
            gains = suggest_gains(trial, setup.space, scenario.gains)
            for checker in checkers:  # the stability check at every variant's rate, first
                require_stable(checker.check(gains, scenario.controller))
        except ControllerError as error:
            trial.set_user_attr("refused", str(error)[:300])
            raise optuna.TrialPruned(f"refused: {error}") from None
        costs, order = [], order_rng.permutation(len(variants))
        for start in range(0, len(order), runner.chunk):
            which = order[start : start + runner.chunk]
            for i, run in zip(which, runner.runs(gains, which), strict=True):
                cost = variant_cost(run, baselines[i])
                costs.append(cost)
                trial.report(cost, step=int(i))
            if len(costs) < len(order) and trial.should_prune():
                trial.set_user_attr("pruned_after", len(costs))
                raise optuna.TrialPruned()
        return trial_cost(costs)

    return objective


def open_study(storage: str, study_name: str, *, seed: int | None, sampler: str = "cmaes",
               start: Gains | None = None, space: str = "per-joint"):  # fmt: skip
    """The study (created, or joined if it exists). start: the baseline's gains, CMA-ES's
    mean to start from (TPE gets them as the study's first trial: `main`)."""
    import warnings

    import optuna

    # WilcoxonPruner and the samplers' options are marked experimental: said once, in the docs
    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)
    # optuna 4.9 marks CmaEsSampler's x0 and sigma0 for removal in 6.0 (pinned below it in
    # pyproject.toml): the start from the baseline is what makes CMA-ES useful here
    warnings.filterwarnings("ignore", category=FutureWarning, module="optuna")

    if sampler == "tpe":
        chosen = optuna.samplers.TPESampler(seed=seed, multivariate=True, n_startup_trials=20)
    elif sampler == "cmaes":
        x0 = (params_from_gains(start, space, start)
              if start is not None and _inside(start) else None)  # fmt: skip
        chosen = optuna.samplers.CmaEsSampler(
            x0=x0, sigma0=CMA_SIGMA0 if x0 else None, seed=seed, n_startup_trials=0 if x0 else 5
        )
    elif sampler == "random":
        chosen = optuna.samplers.RandomSampler(seed=seed)
    else:
        raise TuneError(f"--sampler must be tpe, cmaes or random, got {sampler!r}")
    return optuna.create_study(
        study_name=study_name,
        storage=_storage(storage),
        direction="minimize",
        sampler=chosen,
        pruner=(
            optuna.pruners.NopPruner()
            if sampler == "cmaes"
            else optuna.pruners.WilcoxonPruner(p_threshold=0.1, n_startup_steps=2)
        ),
        load_if_exists=True,
    )


def _inside(gains: Gains) -> bool:
    """Whether every gain lies within GAIN_RANGES (a start point the sampler can take)."""
    return all(
        np.all((low <= np.atleast_1d(getattr(gains, name)))
               & (np.atleast_1d(getattr(gains, name)) <= high))
        for name, (low, high) in GAIN_RANGES.items()
    )  # fmt: skip


def _storage(url: str):
    """An optuna storage: a database URL, or journal:///path (a journal file, shared disk)."""
    if url.startswith("journal://"):
        from optuna.storages import JournalStorage
        from optuna.storages.journal import JournalFileBackend, JournalFileOpenLock

        path = url[len("journal://") :]
        return JournalStorage(JournalFileBackend(path, lock_obj=JournalFileOpenLock(path)))
    return url


def worker_main(setup: TuneSetup, storage: str, study_name: str, trials: int, worker: int,
                sampler: str, baselines_json: str, total_trials: int,
                threads: int = 1) -> None:  # fmt: skip
    """One worker: `trials` trials of the study (stops early when the study has
    `total_trials` finished trials, from any worker on any machine), its variants on `threads`
    of Numba's threads (K workers on a machine share its cores)."""
    import sys

    parent_pid = os.getppid()  # before anything slow: `ductbot tune` may end meanwhile
    import numba
    import optuna
    from optuna.study import MaxTrialsCallback
    from optuna.trial import TrialState

    lowest_priority()  # a tuning worker yields to a control loop on the same machine
    die_with_parent(parent_pid)
    numba.set_num_threads(max(1, min(threads, numba.config.NUMBA_NUM_THREADS)))
    # a failed trial's log carries a traceback: the worker says the error in one line instead
    optuna.logging.set_verbosity(optuna.logging.ERROR)
    baselines = [VariantRun(**d) for d in json.loads(baselines_json)]
    study = open_study(storage, study_name, seed=setup.seed + worker, sampler=sampler,
                       space=setup.space,
                       start=setup.scenario().gains)  # fmt: skip
    try:
        study.optimize(
            make_objective(setup, baselines, seed=setup.seed + 7919 * (worker + 1),
                           worker=worker),
            n_trials=trials,
            callbacks=[MaxTrialsCallback(total_trials,
                                         states=(TrialState.COMPLETE, TrialState.PRUNED))],
        )  # fmt: skip
    except Exception as error:  # a trial that failed (not refused, not pruned): say it, stop
        print(f"ductbot tune: worker {worker} stopped: {type(error).__name__}: {error}",
              file=sys.stderr, flush=True)  # fmt: skip
        sys.exit(1)


# ------------------------------------------------------------------------------- outputs
def held_out(setup: TuneSetup, tuned: Gains) -> dict:
    """Tuned vs the scenario's gains on variants drawn with another seed (never tuned on), and
    the tuned gains' stability check at every rate 500–2000 Hz."""
    from app.headless.simulate import preflight
    from controller.exceptions import ControllerError

    scenario = setup.scenario()
    variants = draw_variants(setup.variants, setup.seed + HELD_OUT_SEED_OFFSET)
    runner = VariantRunner(scenario, variants)
    rows = []
    for variant, current, ours in zip(variants, runner.runs(), runner.runs(tuned), strict=True):
        rows.append({
            "variant": variant.to_dict(),
            "current_worst_rms_rad": max(current.rms_rad),
            "tuned_worst_rms_rad": max(ours.rms_rad),
            "current_tau_rms_Nm": float(np.mean(current.tau_rms_Nm)),
            "tuned_tau_rms_Nm": float(np.mean(ours.tau_rms_Nm)),
            "current_diverged": current.diverged,
            "tuned_diverged": ours.diverged,
        })  # fmt: skip
    refused = {}
    for rate in RATES_HZ:
        try:
            preflight(dataclasses.replace(scenario, gains=tuned, rate_hz=rate))
        except ControllerError as error:
            refused[f"{rate:g}"] = str(error)[:300]
    # over the variants both sets finished; a divergence is counted, not averaged
    both = [r for r in rows if not (r["current_diverged"] or r["tuned_diverged"])]

    def mean(key):
        return float(np.mean([r[key] for r in both])) if both else float("nan")

    ratios = [r["current_worst_rms_rad"] / max(r["tuned_worst_rms_rad"], 1e-15) for r in both]
    return {
        "variants": len(rows),
        "seed": setup.seed + HELD_OUT_SEED_OFFSET,
        "diverged": {
            "current": sum(r["current_diverged"] for r in rows),
            "tuned": sum(r["tuned_diverged"] for r in rows),
        },
        "mean_worst_rms_rad": {
            "current": mean("current_worst_rms_rad"),
            "tuned": mean("tuned_worst_rms_rad"),
        },
        # the median over variants of current ÷ tuned worst-joint RMS
        "improvement": float(np.median(ratios)) if ratios else float("nan"),
        "improvement_min": float(np.min(ratios)) if ratios else float("nan"),
        "mean_tau_rms_Nm": {
            "current": mean("current_tau_rms_Nm"),
            "tuned": mean("tuned_tau_rms_Nm"),
        },
        "refused_rates_hz": refused,
        "rows": rows,
    }


def held_out_markdown(result: dict) -> str:
    lines = [
        f"Held-out variants: {result['variants']} (seed {result['seed']}, never tuned on)",
        "",
        "| variant | rate [Hz] | worst-joint RMS, current [rad] | tuned [rad] | ratio | "
        "torque RMS, current [N·m] | tuned [N·m] |",
        "|---|---|---|---|---|---|---|",
    ]
    for row in result["rows"]:
        v = row["variant"]
        current = "diverged" if row["current_diverged"] else f"{row['current_worst_rms_rad']:.3e}"
        tuned = "diverged" if row["tuned_diverged"] else f"{row['tuned_worst_rms_rad']:.3e}"
        ratio = "–"
        if not (row["current_diverged"] or row["tuned_diverged"]):
            ratio = f"{row['current_worst_rms_rad'] / max(row['tuned_worst_rms_rad'], 1e-15):.2f}"
        lines.append(
            f"| {v['index']} | {v['rate_hz']:g} | {current} | {tuned} | {ratio} | "
            f"{row['current_tau_rms_Nm']:.2f} | {row['tuned_tau_rms_Nm']:.2f} |"
        )
    refused = result["refused_rates_hz"]
    rms, tau = result["mean_worst_rms_rad"], result["mean_tau_rms_Nm"]
    check = "passes at every rate" if not refused else f"REFUSED at {sorted(refused)} Hz"
    diverged = result["diverged"]
    lines += [
        "",
        f"Worst-joint RMS, current ÷ tuned: median {result['improvement']:.2f}×, least "
        f"{result['improvement_min']:.2f}× (mean {rms['current']:.3e} → {rms['tuned']:.3e} rad "
        f"where both finished); diverged: current {diverged['current']}, tuned "
        f"{diverged['tuned']} of {result['variants']}; mean torque RMS {tau['current']:.2f} → "
        f"{tau['tuned']:.2f} N·m; stability check of the tuned gains at 500–2000 Hz: {check}",
    ]
    return "\n".join(lines) + "\n"


def write_study_figures(study, out: Path) -> list[str]:
    """history.png and importances.png (optuna's matplotlib plots); the files written."""
    import warnings

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from optuna.visualization import matplotlib as plots

    written = []
    for name, draw in (("history.png", plots.plot_optimization_history),
                       ("importances.png", plots.plot_param_importances)):  # fmt: skip
        try:
            with warnings.catch_warnings():  # optuna marks its matplotlib plots experimental
                warnings.simplefilter("ignore")
                axes = draw(study)
            figure = axes.figure
            figure.set_size_inches(9, 5 if name == "history.png" else 7)
            figure.tight_layout()
            figure.savefig(out / name, dpi=110)
            plt.close(figure)
            written.append(name)
        except (ValueError, RuntimeError) as error:  # too few complete trials for importances
            print(f"ductbot tune: {name} not drawn: {error}")
    return written


# ---------------------------------------------------------------------------- command
def _check(name: str, value, low, high, *, integer: bool = False):
    ok = isinstance(value, int) if integer else (isinstance(value, int | float)
                                                 and math.isfinite(value))  # fmt: skip
    if not ok or not (low <= value <= high):
        kind = "an integer" if integer else "a number"
        raise TuneError(f"{name} must be {kind} in [{low:g}, {high:g}], got {value!r}")
    return value


def main(args) -> int:
    """`ductbot tune` (args from app.cli)."""
    import sys

    import optuna

    from app.formats.paths import PathFileError
    from app.formats.scenario import ScenarioError
    from controller.exceptions import ControllerError

    try:
        trials = _check("--trials", args.trials, 1, 100_000, integer=True)
        variants = _check("--variants", args.variants, 1, 1000, integer=True)
        workers = _check("--workers", args.workers, 1, 64, integer=True)
        seed = _check("--seed", args.seed, 0, 2**31 - 1, integer=True)
        cores = len(os.sched_getaffinity(0))
        threads = getattr(args, "threads", None)
        threads = max(1, cores // workers) if threads is None else threads
        _check("--threads", threads, 1, 1024, integer=True)
        if args.duration is not None:
            _check("--duration", args.duration, 0.5, 3600.0)
        out = Path(args.out)
        setup = TuneSetup(
            args.scenario,
            args.path,
            args.layout,
            variants,
            seed,
            args.duration,
            getattr(args, "gains", None),
            getattr(args, "space", "per-joint"),
        )
        if setup.space not in SPACES:
            raise TuneError(f"--space must be one of {', '.join(SPACES)}, got {setup.space!r}")
        scenario = setup.scenario()
        if setup.space == "scaled":
            for name in VECTOR_GAINS:
                scale_range(name, scenario.gains)
        out.mkdir(parents=True, exist_ok=True)
        storage = args.storage or f"sqlite:///{(out / 'study.db').resolve()}"
        study_name = args.study or f"ductbot-{scenario.name}"
        study = open_study(storage, study_name, seed=seed, sampler=args.sampler, space=setup.space,
                           start=scenario.gains)  # fmt: skip
    except (TuneError, ScenarioError, PathFileError, ControllerError, OSError) as error:
        print(f"ductbot tune: {error}", file=sys.stderr)
        return 2
    except Exception as error:  # optuna's storage refusals (a bad URL, a locked database)
        print(f"ductbot tune: --storage {args.storage}: {error}", file=sys.stderr)
        return 2
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    started = time.monotonic()
    baselines_json = study.user_attrs.get("baselines")
    if baselines_json is None or study.user_attrs.get("setup") != _setup_key(setup):
        print(f"ductbot tune: the baseline (the scenario's gains) on {variants} variants…",
              flush=True)  # fmt: skip
        runs = VariantRunner(scenario, draw_variants(variants, seed)).runs()
        baselines_json = json.dumps([b.to_dict() for b in runs])
        study.set_user_attr("baselines", baselines_json)
        study.set_user_attr("setup", _setup_key(setup))
        study.set_user_attr("current_gains", scenario.gains.to_dict())
        if _inside(scenario.gains) and not study.trials:  # the first trial: the gains to beat
            study.enqueue_trial(params_from_gains(scenario.gains, setup.space, scenario.gains),
                                user_attrs={"baseline": True})  # fmt: skip
    done_before = _finished(study)
    total = done_before + trials
    print(f"ductbot tune: study {study_name!r} on {storage} — {trials} trials × {variants} "
          f"variants of {scenario.duration_s:g} s, {workers} worker(s) × {threads} thread(s)",
          flush=True)  # fmt: skip
    context = mp.get_context("spawn")
    per_worker = math.ceil(trials / workers)
    processes = [context.Process(
        target=worker_main, name=f"ductbot-tune-{k}", daemon=True,
        args=(setup, storage, study_name, per_worker, k, args.sampler, baselines_json, total,
              threads),
    ) for k in range(workers)]  # fmt: skip
    for process in processes:
        process.start()
    signal.signal(signal.SIGTERM, _interrupted)  # terminated (Stop tuning): as Ctrl-C
    try:
        while any(p.is_alive() for p in processes):
            for p in processes:
                p.join(timeout=5.0 / len(processes))
            _progress(study, done_before, trials, started)
    except KeyboardInterrupt:
        for p in processes:
            p.terminate()
        print("\nductbot tune: stopped; the study keeps what it finished", file=sys.stderr)
    _progress(study, done_before, trials, started)
    print()
    failed = [p.name for p in processes if p.exitcode not in (0, None) and p.exitcode > 0]
    written = _write_outputs(study, setup, scenario, out, time.monotonic() - started)
    if failed:
        print(f"ductbot tune: {len(failed)} of {workers} worker(s) stopped on an error (above); "
              "the outputs are of the trials that finished", file=sys.stderr)  # fmt: skip
        return 1
    return written


def _interrupted(signum, frame) -> None:
    raise KeyboardInterrupt


def _setup_key(setup: TuneSetup) -> str:
    return json.dumps(dataclasses.asdict(setup), sort_keys=True)


def _finished(study) -> int:
    from optuna.trial import TrialState

    return len(study.get_trials(deepcopy=False, states=(TrialState.COMPLETE, TrialState.PRUNED)))


def _progress(study, done_before: int, trials: int, started: float) -> None:
    done = _finished(study) - done_before
    elapsed = time.monotonic() - started
    try:
        best = f"{study.best_value:.3f}"
    except ValueError:
        best = "–"
    left = elapsed / done * (trials - done) if done else float("nan")
    import sys

    line = (f"ductbot tune: {done}/{trials} trials, best cost {best}, {elapsed:.0f} s, "
            f"≈ {left:.0f} s left")  # fmt: skip
    if sys.stdout.isatty():
        print(f"\r{line}   ", end="", flush=True)
    elif done != getattr(_progress, "last_done", None):  # a log: a line when it changes
        _progress.last_done = done
        print(line, flush=True)


def _write_outputs(study, setup: TuneSetup, scenario: Scenario, out: Path, wall_s: float) -> int:
    import sys

    from optuna.trial import TrialState

    complete = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    pruned = study.get_trials(deepcopy=False, states=(TrialState.PRUNED,))
    refused = [t for t in pruned if "refused" in t.user_attrs]
    if not complete:
        print("ductbot tune: no trial completed (all refused or pruned): nothing to write",
              file=sys.stderr)  # fmt: skip
        return 1
    best = study.best_trial
    tuned = gains_from_params(best.params, scenario.gains)
    (out / "gains.toml").write_text(gains_toml(tuned, (
        f"ductbot tune: study {study.study_name}, trial {best.number}, cost {best.value:.4f}\n"
        f"(the scenario's own gains cost 1.0 on the same {setup.variants} variants)\n"
        "ductbot headless --gains FILE / ductbot serve --gains FILE")))  # fmt: skip
    figures = write_study_figures(study, out)
    result = held_out(setup, tuned)
    (out / "held_out.json").write_text(json.dumps(result, indent=2) + "\n")
    (out / "held_out.md").write_text(held_out_markdown(result))
    finished = [t for t in complete + pruned if t.datetime_start and t.datetime_complete]
    span_s = 0.0
    if finished:
        first = min(t.datetime_start for t in finished)
        span_s = (max(t.datetime_complete for t in finished) - first).total_seconds()
    summary = {
        "study": study.study_name,
        # while the workers ran (their start-up not counted): the scale-out figure
        "trials_per_min": 60.0 * len(finished) / span_s if span_s > 0 else float("nan"),
        "trials_complete": len(complete),
        "trials_pruned": len(pruned) - len(refused),
        "trials_refused": len(refused),
        "best_cost": best.value,
        "best_trial": best.number,
        "wall_s": wall_s,
        "tuned_gains": tuned.to_dict(),
        "current_gains": scenario.gains.to_dict(),
        "held_out_improvement": result["improvement"],
        "held_out_diverged": result["diverged"],
        "figures": figures,
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(f"ductbot tune: {len(complete)} complete, {summary['trials_pruned']} pruned, "
          f"{len(refused)} refused by the stability check, in {wall_s:.0f} s; best cost "
          f"{best.value:.3f}; on held-out variants the worst joint's RMS is "
          f"{result['improvement']:.2f}× lower (median; tuned diverged on "
          f"{result['diverged']['tuned']}, current on {result['diverged']['current']} of "
          f"{result['variants']}); wrote {out / 'gains.toml'}")  # fmt: skip
    return 0
