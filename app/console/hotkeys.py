"""Keyboard shortcuts: viser's command hotkeys (`server.gui.add_command(label, hotkey=...)`, viser
≥ 1.1; experimental there). A hotkey is a trigger per key press — no key-up, no held state — so a
jog key moves a short step: the Teleop folder's hold handler once, then its release watchdog stops
the reference 100 ms later, smoothly (`app.console.teleop_panel`); a key held down repeats at the
keyboard's rate and keeps it moving. The commands are also in viser's command palette (Ctrl/Cmd-K)
with what they do."""

from __future__ import annotations

import viser

RUN_KEYS = (  # (command, key, what it does)
    ("E-STOP", "space", "Zero torque now, latched until Reset"),
    ("Start", "enter", "Start, or resume after a Stop"),
    ("Pause", "P", "Pause the loop"),
    ("Stop", "S", "Controlled stop: wheels brake, the arm holds against gravity"),
)
JOG_KEYS = (  # (Teleop button, key)
    ("Forward", "arrowup"),
    ("Back", "arrowdown"),
    ("Turn left", "arrowleft"),
    ("Turn right", "arrowright"),
    ("Brush up", "I"),
    ("Brush down", "K"),
    ("Brush left", "J"),
    ("Brush right", "L"),
    ("Brush out", "O"),
    ("Brush in", "U"),
)
KEY_NAMES = {"space": "Space", "enter": "Enter", "arrowup": "↑", "arrowdown": "↓",
             "arrowleft": "←", "arrowright": "→"}  # fmt: skip


def keys_text() -> str:
    """One line for the Run folder: which key does what."""
    run = " · ".join(f"**{KEY_NAMES.get(k, k)}** {name}" for name, k, _ in RUN_KEYS)
    jog = "".join(KEY_NAMES.get(k, k) for _, k in JOG_KEYS[:4])
    brush = "/".join(k for _, k in JOG_KEYS[4:])
    return f"Keys: {run} · **{jog}** drive · **{brush}** brush up/down/left/right/out/in"


class Hotkeys:
    """Every page's keyboard shortcuts (registered on the shared GUI: pages that connect later
    get them too)."""

    def __init__(self, server: viser.ViserServer, runner, teleop, gate) -> None:
        """gate: the `ControlGate` — E-STOP (Space) and Stop (S) on every page, the other keys
        for the page in control."""
        actions = {
            "E-STOP": runner.estop,
            "Start": runner.start,
            "Pause": runner.pause,
            "Stop": runner.stop,
        }
        self.commands = {}
        self.presses = 0
        for name, key, what in RUN_KEYS:
            handle = server.gui.add_command(name, hotkey=key, description=what)
            press = lambda _, act=actions[name]: self._press(act)  # noqa: E731
            if name in ("E-STOP", "Stop"):  # every page, always
                handle.on_trigger(gate.always(f"{name} (key)", press))
            else:
                handle.on_trigger(gate.guard(f"{name} (key)", press))
                gate.driving(handle)
            self.commands[name] = handle
        for name, key in JOG_KEYS:
            handle = server.gui.add_command(
                f"Jog: {name}", hotkey=key, description="a short step (hold the key to keep on)"
            )
            jog = lambda _, n=name: self._press(lambda: teleop.jog_step(n))  # noqa: E731
            handle.on_trigger(gate.guard(f"Jog {name} (key)", jog))
            gate.driving(handle)
            self.commands[name] = handle

    def _press(self, action) -> None:
        self.presses += 1
        action()
