"""What the robot side of the wire applies each period, whatever the console does: the guard in
front of a robot's drives (`bridge.zenoh_robot.RobotNode`: the simulated robot and the agent).

Modes, and the torque each applies:

    waiting    no controller yet, or re-armed: the controlled stop holds (never a loss)
    commanded  a valid command this period (sequence, deadline: RobotNode): that command
    holding    commanded before, no valid command now: the controlled stop holds; after
               `link_timeout_s` (100 ms) without one → lost
    stopped    the operator's Stop (stop category 1): the controlled stop, until re-armed
    lost       the controller is gone (no valid command for 100 ms, or its liveliness token
               went away): the controlled stop; after `hold_timeout_s` (10 s) and once every
               joint is at rest → released
    released   zero torque: a real robot's brakes take over (until re-armed)
    estopped   the operator's E-STOP (stop category 0): zero torque at once, until re-armed

Commands are refused (counted by the node) in stopped, lost, released and estopped: only a
re-arm — the operator's decision — lets the controller command again. The controlled stop is
`controller.safe_stop.ControlledStop` with the nominal model (wheels brake, the arm holds where it
was when the stop began). Not thread-safe: the node's loop owns it.
"""

from __future__ import annotations

import numpy as np

from controller.safe_stop import ControlledStop

LINK_TIMEOUT_S = 0.1
HOLD_TIMEOUT_S = 10.0
MODES = ("waiting", "commanded", "holding", "stopped", "lost", "released", "estopped")
ACCEPTS_COMMANDS = ("waiting", "commanded", "holding")


class LinkGuard:
    """The mode machine of the module docstring. Times are the caller's clock [s]."""

    def __init__(
        self,
        stop: ControlledStop,
        *,
        link_timeout_s: float = LINK_TIMEOUT_S,
        hold_timeout_s: float = HOLD_TIMEOUT_S,
    ):
        self.stop = stop
        self.link_timeout_s = float(link_timeout_s)
        self.hold_timeout_s = float(hold_timeout_s)
        self.mode = "waiting"
        self.reason = "no controller yet"
        self._hold = None  # HoldState while the controlled stop holds
        self._last_command_s = 0.0
        self._lost_s = 0.0

    @property
    def accepts_commands(self) -> bool:
        return self.mode in ACCEPTS_COMMANDS

    def _enter(self, mode: str, reason: str) -> None:
        self.mode, self.reason = mode, reason

    def _holding(self, state, now_s: float) -> np.ndarray:
        if self._hold is None:
            self._hold = self.stop.start(state, now_s)
        tau, self._hold = self.stop.torque(self._hold, state)
        return tau

    # ------------------------------------------------------------------ events
    def estop(self, now_s: float) -> None:
        self._hold = None
        self._enter("estopped", "E-STOP")

    def operator_stop(self, now_s: float) -> None:
        if self.mode not in ("estopped", "released"):
            self._enter("stopped", "Stop")

    def controller_gone(self, why: str, now_s: float) -> None:
        if self.mode in ("commanded", "holding"):
            self._lose(why, now_s)

    def lose(self, why: str, now_s: float) -> None:
        """The controller is gone, whatever the mode (the onboard loop's console): lost, unless
        e-stopped or released already."""
        if self.mode not in ("estopped", "released", "lost"):
            self._hold = self._hold if self.mode in ("holding", "stopped") else None
            self._lose(why, now_s)

    def rearm(self, now_s: float) -> None:
        """The operator's go-ahead: hold where the robot is until the next valid command."""
        if not self.accepts_commands:
            self._hold = None
            self._enter("waiting", "re-armed")

    def _lose(self, why: str, now_s: float) -> None:
        self._lost_s = now_s
        self._enter("lost", why)

    # ------------------------------------------------------------------ period
    def torque(self, now_s: float, state, command_Nm: np.ndarray | None) -> np.ndarray:
        """τ (5,) [N·m] to apply this period at `state` (RobotState), given the valid command
        for it (None if there is none, or it was refused)."""
        mode = self.mode
        if mode in ("estopped", "released"):
            return np.zeros(5)
        if command_Nm is not None and mode in ACCEPTS_COMMANDS:
            self._hold = None
            self._last_command_s = now_s
            self._enter("commanded", "")
            return command_Nm
        if mode == "commanded":
            self._enter("holding", "no valid command")
        elif mode == "holding" and now_s - self._last_command_s > self.link_timeout_s:
            gap_ms = (now_s - self._last_command_s) * 1e3
            self._lose(f"no valid command for {gap_ms:.0f} ms", now_s)
        if (
            self.mode == "lost"
            and now_s - self._lost_s >= self.hold_timeout_s
            and self.stop.settled(state.dq1)
        ):
            self._hold = None
            self._enter("released", f"lost for {self.hold_timeout_s:g} s: zero torque")
            return np.zeros(5)
        return self._holding(state, now_s)
