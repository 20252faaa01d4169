"""The console's Run folder — Start, Pause, Stop, Reset, E-STOP — and, with a robot over the
wire, its Link folder (Re-arm; where the loop runs)."""

from __future__ import annotations

import threading

import viser

from app.console.hotkeys import keys_text

PLACEMENTS = {"onboard": "on the robot (onboard)", "console": "in this console"}


class RunPanel:
    """Start / Pause / Stop (the controlled stop: the arm holds against gravity) / Reset /
    E-STOP (zero torque now, latched until Reset); Re-arm link; the loop's placement (a
    `PlacementSwitch` runner: the robot over Zenoh)."""

    def __init__(self, server: viser.ViserServer, runner, *, on_reset, say, gate):
        """gate: the `ControlGate` — Start, Pause, Reset and the Link folder for the page in
        control only; Stop and E-STOP for every page."""
        gui = server.gui
        with gui.add_folder("Run"):
            self.start = gui.add_button("Start", icon=viser.Icon.PLAYER_PLAY)
            self.pause = gui.add_button("Pause", icon=viser.Icon.PLAYER_PAUSE)
            self.stop = gui.add_button(
                "Stop",
                color="orange",
                icon=viser.Icon.PLAYER_STOP,
                hint="Stop (category 2): wheels brake, the arm held with power; Start resumes",
            )
            self.reset = gui.add_button("Reset", icon=viser.Icon.REFRESH)
            self.estop = gui.add_button(
                "E-STOP",
                color="red",
                icon=viser.Icon.HAND_STOP,
                hint="E-STOP (category 0): zero torque now; latched until Reset (key: Space)",
            )
            gui.add_markdown(keys_text())
        self.start.on_click(gate.guard("Start", lambda _: runner.start()))
        self.pause.on_click(gate.guard("Pause", lambda _: runner.pause()))
        self.stop.on_click(gate.always("Stop", lambda _: runner.stop()))  # every page
        self.estop.on_click(gate.always("E-STOP", lambda _: runner.estop()))  # every page
        self.reset.on_click(gate.guard("Reset", lambda _: on_reset()))
        gate.driving(self.start, self.pause, self.reset)
        self.rearm = self.placement = None
        if hasattr(runner, "switch"):
            with gui.add_folder("Link"):
                self.rearm = gui.add_button(
                    "Re-arm link", hint="after a lost link: command the robot again"
                )
                self.placement = gui.add_dropdown(
                    "Loop runs",
                    tuple(PLACEMENTS.values()),
                    initial_value=PLACEMENTS[runner.control],
                    hint="Onboard: the loop runs on the robot's computer; the link carries "
                    "commands and the status. In this console: the torque loop across the link "
                    "(fast links only). Switch while stopped or paused.",
                )
            self.rearm.on_click(gate.guard("Re-arm link", lambda _: runner.rearm()))
            self.placement.on_update(gate.guard_value(
                self.placement, "Loop runs", lambda _: self._switch(runner, say)))  # fmt: skip
            gate.driving(self.rearm, self.placement)

    def _switch(self, runner, say) -> None:
        """Move the loop (seconds: a new runner starts) in a thread of its own."""
        control = next(k for k, v in PLACEMENTS.items() if v == self.placement.value)
        if control == runner.control:
            return

        def switch():
            say(f"moving the loop {PLACEMENTS[control]}…")
            try:
                runner.switch(control)
            except Exception as error:
                self.placement.value = PLACEMENTS[runner.control]
                say(f"⚠ the loop stays {PLACEMENTS[runner.control]}: {error}")
                return
            say(f"the loop runs {PLACEMENTS[control]}")

        threading.Thread(target=switch, name="ductbot-placement", daemon=True).start()
