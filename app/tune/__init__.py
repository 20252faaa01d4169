"""`ductbot tune`: gains tuned with optuna over a Monte Carlo set of plant variants.

- `command`: the variants, the search space, the study and its workers, held-out evaluation,
  the figures, and the command.
"""
