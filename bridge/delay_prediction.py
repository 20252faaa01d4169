"""The in-process plant with a command delay, seen by the loop as the agent sees a robot behind
its link: the law runs on the state predicted for when its torque acts (`ahead`, called by
`app.loop.period.ControlLoop.tick`), over the delay measured from the effort the plant reports
(`bridge.delay_estimate.DelayEstimate`, the agent's own, `controller.prediction`). So the
in-process run with a delay is the agent's honest baseline: the same law, the same prediction,
the same delay, and nothing of a link's jitter.

The plant's reported effort is the torque that acted over the last period (a ROS 2 joint
state's effort); the prediction uses the nominal model (no payload, no friction), as the
agent's does. Everything else is the plant's (`__getattr__`).
"""

from __future__ import annotations

import numpy as np

from bridge.delay_estimate import DelayEstimate
from bridge.interface import RobotState


class PredictedPlant:
    """`plant` a `bridge.sim_plant.SimulatedPlant` with a command delay, `nominal` the law's
    DuctRobot, `dt_s` the control period [s]."""

    def __init__(self, plant, nominal, dt_s: float):
        self.plant, self.nominal, self.dt_s = plant, nominal, dt_s
        self.delay = DelayEstimate(nominal, dt_s, paced=False)

    def __getattr__(self, name):
        return getattr(self.plant, name)

    def reset(self, state: RobotState | None = None) -> None:
        self.plant.reset(state)
        self.delay = DelayEstimate(self.nominal, self.dt_s, paced=False)

    def read_state(self) -> RobotState:
        """The state measured, and with it the effort that acted over the last period (it
        measures the delay and the last period's velocity residual)."""
        state = self.plant.read_state()
        self.delay.measure(state, self.plant.applied_torque_Nm)
        return state

    def ahead(self, state: RobotState) -> RobotState | None:
        """`state` carried forward over the delay measured, at its time (None until measured,
        or if the prediction is not finite)."""
        return self.delay.ahead(state, self.delay.measured or 0)

    def send_torque(self, tau_cmd_Nm) -> None:
        self.plant.send_torque(tau_cmd_Nm)  # refuses a bad torque first: never counted as sent
        self.delay.sent(np.array(tau_cmd_Nm, dtype=float))


def predicting(plant, scenario, nominal):
    """The plant as the loop sees it: through `PredictedPlant` when the scenario has a command
    delay and predicts over it ([controller] predict_delay, the default), else the plant."""
    if scenario.command_delay_periods and scenario.predict_delay:
        return PredictedPlant(plant, nominal, 1.0 / scenario.rate_hz)
    return plant
