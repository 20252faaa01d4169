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

The rooms: `variants` (the plant variants and their cost), `space` (gains ↔ a trial's
parameters), `study` (setup, batched runs, objective, storage, workers), `held_out` (the tuned
gains on variants never tuned on, the figures), `command` (`ductbot tune`); the gains file it
writes and reads is `app.formats.gains`.
"""
