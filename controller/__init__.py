"""Pure control math and reference generation: no threads, no sockets, explicit state in and out.

- `law`: the paper's adaptive robust controller with its RBF network (eq. 6–18) and the
  baseline; `law_compiled`: the same law compiled (Numba); `rbf`: the network; `gains`: the
  frozen, validated gains; `stability`: the discrete-time check a gain change meets first;
- `reference`: the paper's reference q_1d and the references built on it; `planning`: sketched
  paths and wall passes into a reference; `teleop`: hold-to-move;
- `safe_stop`: the controlled stop and parking; `prediction`: the state predicted over a delay;
- `exceptions`: `ControllerError`.
"""
