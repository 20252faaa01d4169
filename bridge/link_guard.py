"""What the robot side of the wire applies each period, whatever the console does: the guard in
front of a robot's drives (`bridge.zenoh_robot.RobotNode`: the simulated robot and the agent).

Stop categories as IEC 60204-1 (9.2.2) names them: **category 0** — power removed at once (the
E-STOP: zero torque); **category 1** — a controlled stop with power, then power removed (here:
the controlled stop, then parking, then zero torque); **category 2** — a controlled stop with
power left on (the operator's Stop: held until re-armed).

Modes, and the torque each applies:

    waiting    no controller yet, re-armed, or the onboard loop idle: the controlled stop
               holds (never a loss)
    commanded  a valid command this period (sequence, deadline: RobotNode): that command
    holding    commanded before, no valid command now: the controlled stop holds; after
               `link_timeout_s` (100 ms) without one → lost
    stopped    the operator's Stop (category 2): the controlled stop, until re-armed
    lost       the controller is gone (no valid command for 100 ms, its liveliness token went
               away, the onboard loop's console lost), or the robot's own states paused (a gap:
               the stop restarts from the first state after it): the controlled stop; after
               `hold_timeout_s` (10 s), what `on_release` says — "hold" (default: the
               stop goes on until an operator acts) or "park"
    parking    the arm moves at a bounded brush speed to the park pose (`plan_park`), held
               there until at rest, then → released (category 1's end)
    released   zero torque at the park pose: a real robot's brakes or its rest hold it
    estopped   the operator's E-STOP (category 0): zero torque at once; latched — only
               `reset_estop` (a console in control pressing Reset, `--reset-estop`) leaves it

Commands are refused (counted by the node) in every mode but waiting, commanded and holding:
only a re-arm — the operator's decision — lets the controller command again; a re-arm never
clears an E-STOP. The controlled stop is `controller.safe_stop.ControlledStop` with the nominal
model (wheels brake, the arm holds where it was when the stop began). Not thread-safe: the
node's loop owns it.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from controller.exceptions import ControllerError
from controller.safe_stop import PARK_POSE_RAD, ControlledStop, plan_park

LINK_TIMEOUT_S = 0.1
HOLD_TIMEOUT_S = 10.0
MODES = (
    "waiting", "commanded", "holding", "stopped", "lost", "parking", "released", "estopped",
)  # fmt: skip
ACCEPTS_COMMANDS = ("waiting", "commanded", "holding")
ON_RELEASE = ("hold", "park")
PARK_SETTLE_S = 0.3  # held at the park pose at least this long, and at rest, before zero torque


class LinkGuard:
    """The mode machine of the module docstring. Times are the caller's clock [s].
    `inside(p_world) -> bool`: where the brush may go (a `DuctScene.contains`; None: anywhere)
    — a parking motion that leaves it is refused and the stop holds instead."""

    def __init__(
        self,
        stop: ControlledStop,
        *,
        link_timeout_s: float = LINK_TIMEOUT_S,
        hold_timeout_s: float = HOLD_TIMEOUT_S,
        on_release: str = "hold",
        park_pose_rad=PARK_POSE_RAD,
        inside=None,
    ):
        if on_release not in ON_RELEASE:
            raise ValueError(f"on_release must be one of {list(ON_RELEASE)}, got {on_release!r}")
        self.stop = stop
        self.link_timeout_s = float(link_timeout_s)
        self.hold_timeout_s = float(hold_timeout_s)
        self.on_release = on_release
        self.park_pose_rad = np.asarray(park_pose_rad, dtype=float)
        self.inside = inside
        self.mode = "waiting"
        self.reason = "no controller yet"
        self._hold = None  # HoldState while the controlled stop holds
        self._park = None  # ParkPlan while parking
        self._parked_s = None  # when the park plan ended
        self._release_after_park = True
        self._last_command_s = 0.0
        self._lost_s = 0.0
        self.events: list[tuple[str, str]] = []  # (mode, reason) entered, for the journal

    @property
    def accepts_commands(self) -> bool:
        return self.mode in ACCEPTS_COMMANDS

    def _enter(self, mode: str, reason: str) -> None:
        if mode != self.mode:
            self.events.append((mode, reason))
        self.mode, self.reason = mode, reason

    def _holding(self, state, now_s: float) -> np.ndarray:
        if self._hold is None:
            self._hold = self.stop.start(state, now_s)
        tau, self._hold = self.stop.torque(self._hold, state)
        return tau

    # ------------------------------------------------------------------ events
    def estop(self, now_s: float) -> None:
        self._hold, self._park = None, None
        if self.mode != "estopped":
            self._enter("estopped", "E-STOP (category 0): zero torque; Reset to clear it")

    def reset_estop(self, now_s: float) -> bool:
        """The deliberate reset of an E-STOP (IEC 60204-1: it permits a restart, it does not
        restart): waiting, the controlled stop holding from the next state. False if the guard
        was not e-stopped."""
        if self.mode != "estopped":
            return False
        self._hold = None
        self._enter("waiting", "E-STOP reset: holding; Start to drive")
        return True

    def operator_stop(self, now_s: float) -> None:
        if self.mode not in ("estopped", "released", "parking", "lost"):
            self._enter("stopped", "Stop (category 2): held with power")

    def controller_gone(self, why: str, now_s: float) -> None:
        if self.mode in ("commanded", "holding"):
            self._lose(why, now_s)

    def lose(self, why: str, now_s: float) -> None:
        """The controller is gone, whatever the mode (the onboard loop's console): lost, unless
        e-stopped, parking or released already."""
        if self.mode not in ("estopped", "released", "lost", "parking"):
            self._hold = self._hold if self.mode in ("holding", "stopped") else None
            self._lose(why, now_s)

    def robot_gap(self, why: str, now_s: float) -> None:
        """The robot's own states stopped (a stalled controller manager, a bridge hiccup): lost,
        and the stop restarts from the first state after the gap (never a frozen torque)."""
        self._hold = None
        if self.mode == "parking":
            self._park = None
        if self.mode not in ("estopped", "released"):
            self._lose(why, now_s)

    def rearm(self, now_s: float) -> bool:
        """The operator's go-ahead: hold where the robot is until the next valid command.
        Never clears an E-STOP (`reset_estop` does); False if refused for that."""
        if self.mode == "estopped":
            return False
        if not self.accepts_commands:
            self._hold, self._park = None, None
            self._enter("waiting", "re-armed")
        return True

    def loop_idle(self) -> None:
        """The onboard loop on this robot side is idle (reset, paused, or stopped on an error:
        it sends no torque, by the operator's choice — there is no link to lose): from
        commanded or holding, waiting — the controlled stop holds, never becoming a loss, and
        the loop's next torque is taken (Start after Reset needs no re-arm). A loss, a Stop,
        an E-STOP, parking stay as they are; the console's own loss still comes
        (`app.robot.onboard`)."""
        if self.mode in ("commanded", "holding"):
            self._enter("waiting", "the onboard loop is idle")

    def park(self, why: str, now_s: float, *, release: bool = True) -> None:
        """Begin parking now (the way out, an operator's release): the plan starts from the
        next state. Nothing while e-stopped or released."""
        if self.mode in ("estopped", "released", "parking"):
            return
        self._park, self._parked_s, self._release_after_park = None, None, release
        self._enter("parking", why)

    def release(self, why: str, now_s: float) -> None:
        """Zero torque from now (the way out's last step); an E-STOP stays an E-STOP."""
        if self.mode != "estopped":
            self._hold, self._park = None, None
            self._enter("released", why)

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
            and self.on_release == "park"
            and now_s - self._lost_s >= self.hold_timeout_s
        ):  # (the plan starts from the state then, its PD damping what motion is left)
            self.park(f"lost for {self.hold_timeout_s:g} s: parking, then zero torque", now_s)
        if self.mode == "parking":
            return self._parking(state, now_s)
        return self._holding(state, now_s)

    def _parking(self, state, now_s: float) -> np.ndarray:
        """The parking motion's period: the hold's target moves along the plan; at its end and
        at rest, zero torque (released) — or, if the plan was refused, the hold stays."""
        if self._park is None:
            try:
                self._park = plan_park(
                    self.stop.nominal, state.base_pose, state.q1[2:], now_s,
                    goal_rad=self.park_pose_rad, inside=self.inside,
                )  # fmt: skip
            except ControllerError as error:
                self._enter("lost", f"{error} — holding where it is instead")
                self._lost_s = float("inf")  # never retried by the time-out
                return self._holding(state, now_s)
            self._hold = self.stop.start(state, now_s)
        target = self._park.target(now_s)
        hold = dataclasses.replace(self._hold, theta_hold_rad=target)
        tau, self._hold = self.stop.torque(hold, state)
        if self._park.done(now_s):
            if self._parked_s is None:
                self._parked_s = now_s
            at_pose = np.max(np.abs(state.q1[2:] - self._park.goal_rad)) < 0.05
            if (
                self._release_after_park
                and now_s - self._parked_s >= PARK_SETTLE_S
                and (self.stop.settled(state.dq1) or now_s - self._parked_s >= 2.0)
                and at_pose
            ):
                self._park = None
                self._enter("released", "parked: zero torque (category 1)")
                return np.zeros(5)
        return tau

    @property
    def parked(self) -> bool:
        """Released at the park pose (or e-stopped): nothing more to do on the way out."""
        return self.mode in ("released", "estopped")
