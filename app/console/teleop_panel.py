"""The console's Teleop folder: hold-to-move buttons (viser `on_hold`, 20 Hz) for the platform
and the brush. The loop stops the reference 200 ms after the last hold event (its deadman); this
panel sends an explicit stop 100 ms after the last event and when a browser disconnects.
"""

from __future__ import annotations

import time

import numpy as np
import viser

from controller.exceptions import ControllerError

RELEASE_S = 0.1  # no hold event for this long: the button was released

JOG_PLATFORM = {  # (forward, turn) as shares of the speed sliders
    "Forward": (1.0, 0.0),
    "Back": (-1.0, 0.0),
    "Turn left": (0.0, 1.0),
    "Turn right": (0.0, -1.0),
}
JOG_BRUSH = {  # in the platform frame; in/out along the arm's horizontal direction
    "Brush up": (0.0, 0.0, 1.0),
    "Brush down": (0.0, 0.0, -1.0),
    "Brush left": (0.0, 1.0, 0.0),
    "Brush right": (0.0, -1.0, 0.0),
    "Brush out": "out",
    "Brush in": "in",
}


class TeleopPanel:
    """Hold-to-move buttons for the platform and the brush (see the module docstring)."""

    def __init__(self, server: viser.ViserServer, console) -> None:
        self.console, self.runner = console, console.runner
        self.last_hold = 0.0
        self.holding = False
        self.holds = 0
        gui = server.gui
        with gui.add_folder("Teleop", expand_by_default=False):
            self.speed = gui.add_slider(
                "Drive speed (m/s)", min=0.02, max=0.5, step=0.01, initial_value=0.1
            )
            self.turn = gui.add_slider(
                "Turn rate (rad/s)", min=0.1, max=2.0, step=0.05, initial_value=0.5
            )
            self.brush_speed = gui.add_slider(
                "Brush speed (m/s)", min=0.01, max=0.2, step=0.01, initial_value=0.05
            )
            self.buttons = {}
            for name in (*JOG_PLATFORM, *JOG_BRUSH):
                button = gui.add_button(name, hint="hold to move; release to stop")
                button.on_hold(callback_hz=20.0)(
                    console.gate.guard(f"Teleop {name}", lambda _, n=name: self._held(n), log=False)
                )
                self.buttons[name] = button
        console.gate.driving(*self.buttons.values(), self.speed, self.turn, self.brush_speed)
        server.on_client_disconnect(lambda _: self.stop())

    def _held(self, name: str) -> None:
        if self.console.reference.value != "teleop":
            self.console.select_reference("teleop")
        forward = turn = 0.0
        brush = np.zeros(3)
        if name in JOG_PLATFORM:
            f, t = JOG_PLATFORM[name]
            forward, turn = f * self.speed.value, t * self.turn.value
        else:
            direction = JOG_BRUSH[name]
            if isinstance(direction, str):
                yaw = float(self.runner.snapshot().state.q1[2])
                sign = 1.0 if direction == "out" else -1.0
                direction = (sign * np.cos(yaw), sign * np.sin(yaw), 0.0)
            brush = np.asarray(direction) * self.brush_speed.value
        try:
            self.runner.jog(forward, turn, brush)
        except (ValueError, ControllerError):
            return
        self.last_hold, self.holding = time.monotonic(), True
        self.holds += 1

    def jog_step(self, name: str) -> None:
        """One jog event (a hotkey press, `app.console.hotkeys`): the watchdog stops it."""
        self._held(name)

    def watchdog(self) -> None:
        """Called by the console's display loop: a release is no hold event for RELEASE_S."""
        if self.holding and time.monotonic() - self.last_hold > RELEASE_S:
            self.stop()

    def stop(self) -> None:
        self.holding = False
        self.runner.jog_stop()
