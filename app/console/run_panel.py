"""The console's Run folder — Start, Pause, Stop, Reset, E-STOP — and, with a robot over the
wire, its Link folder (Re-arm)."""

from __future__ import annotations

import viser


class RunPanel:
    """Start / Pause / Stop (the controlled stop: the arm holds against gravity) / Reset /
    E-STOP (zero torque now, latched until Reset); Re-arm link."""

    def __init__(self, server: viser.ViserServer, runner, *, on_reset, link: bool):
        gui = server.gui
        with gui.add_folder("Run"):
            self.start = gui.add_button("Start", icon=viser.Icon.PLAYER_PLAY)
            self.pause = gui.add_button("Pause", icon=viser.Icon.PLAYER_PAUSE)
            self.stop = gui.add_button(
                "Stop",
                color="orange",
                icon=viser.Icon.PLAYER_STOP,
                hint="Controlled stop: wheels brake, the arm holds against gravity; Start resumes",
            )
            self.reset = gui.add_button("Reset", icon=viser.Icon.REFRESH)
            self.estop = gui.add_button(
                "E-STOP",
                color="red",
                icon=viser.Icon.HAND_STOP,
                hint="Zero torque now; latched until Reset",
            )
        self.start.on_click(lambda _: runner.start())
        self.pause.on_click(lambda _: runner.pause())
        self.stop.on_click(lambda _: runner.stop())
        self.estop.on_click(lambda _: runner.estop())
        self.reset.on_click(lambda _: on_reset())
        self.rearm = None
        if link:
            with gui.add_folder("Link"):
                self.rearm = gui.add_button(
                    "Re-arm link", hint="after a lost link: command the robot again"
                )
            self.rearm.on_click(lambda _: runner.rearm())
