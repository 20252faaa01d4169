"""How accurate is the plant's integration? A stiff closed loop run at several RK4 sub-step
counts and compared with a many-sub-step reference.

The loop: a stiff PD law at 1 kHz with a zero-order hold (closed-loop rates of several hundred
s⁻¹ on the light arm, the regime of the paper's gains), smoothed Coulomb + viscous friction and the
paper's d(t). Used by `ductbot bench` (figures) and the tests (4th-order convergence).
"""

from __future__ import annotations

import numpy as np

from bridge.disturbance import PaperDisturbance
from bridge.friction import CoulombViscousFriction
from bridge.interface import RobotState
from bridge.sim_plant import SimulatedPlant

Q1_TARGET_RAD = np.array([1.0, -1.0, 0.5, 0.4, -0.6])
KP = np.array([40.0, 40.0, 60.0, 300.0, 200.0])  # N·m/rad
KD = np.array([2.0, 2.0, 3.0, 20.0, 15.0])  # N·m·s/rad; KD/M̄ ≈ 500 s⁻¹ on joints 2 and 3
TAU_MAX_NM = 19.0


def stiff_pd(state: RobotState) -> np.ndarray:
    """τ (5,) [N·m] = KP (q1* − q1) − KD q̇1, clipped to ±19 N·m (inside every effort limit)."""
    return np.clip(KP * (Q1_TARGET_RAD - state.q1) - KD * state.dq1, -TAU_MAX_NM, TAU_MAX_NM)


def stiff_loop_final_state(substeps: int, *, seconds: float = 1.0, dt_s: float = 1e-3):
    """(q1, q̇1) stacked (10,) after `seconds` of the stiff loop with `substeps` RK4 steps."""
    plant = SimulatedPlant(
        friction=CoulombViscousFriction(), disturbance=PaperDisturbance(), substeps=substeps
    )
    for _ in range(round(seconds / dt_s)):
        plant.send_torque(stiff_pd(plant.read_state()))
        plant.step(dt_s)
    state = plant.true_state()
    return np.concatenate([state.q1, state.dq1])


def substep_errors(
    substeps: tuple[int, ...], *, reference_substeps: int = 64, seconds: float = 1.0
) -> dict[int, float]:
    """Max |state − reference| [rad or rad/s] after `seconds`, for each sub-step count."""
    reference = stiff_loop_final_state(reference_substeps, seconds=seconds)
    return {
        n: float(np.abs(stiff_loop_final_state(n, seconds=seconds) - reference).max())
        for n in substeps
    }
