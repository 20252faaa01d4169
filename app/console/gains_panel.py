"""The console's Gains folder: a preset, every gain as a slider, and the console's message line
(what the last change did: applied with ρ, or refused and why).

Every change goes through the runner's stability check (`app.loop.runner_api.RunnerApi.set_gains`)
before it reaches the loop; a refused one puts the sliders back to the gains in use.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

import viser

from controller.exceptions import ControllerError
from controller.gains import PRESETS, Gains

SHORT_NAMES = ("θL", "θR", "θ1", "θ2", "θ3")
PER_JOINT_RANGES = {  # field: (symbol, min, max, step)
    "Lambda": ("Λ", 0.1, 60.0, 0.01),
    "P": ("P", 0.1, 60.0, 0.01),
    "K_d": ("K_d", 0.0, 300.0, 0.5),
}


@dataclass
class GainSliders:
    """The slider handles of every gain, by field (per-joint ones as lists of 5)."""

    alpha: object
    mu: object
    delta: object
    K1: object
    Lambda: list
    P: list
    K_d: list

    def read(self) -> dict:
        return {
            "alpha": self.alpha.value,
            "mu": self.mu.value,
            "delta": self.delta.value,
            "K1": self.K1.value,
            "Lambda": [s.value for s in self.Lambda],
            "P": [s.value for s in self.P],
            "K_d": [s.value for s in self.K_d],
        }

    def write(self, gains: Gains) -> None:
        for name in ("alpha", "mu", "delta", "K1"):
            getattr(self, name).value = float(getattr(gains, name))
        for name in ("Lambda", "P", "K_d"):
            for slider, value in zip(getattr(self, name), getattr(gains, name), strict=True):
                slider.value = float(value)

    def all(self) -> list:
        return [self.alpha, self.mu, self.delta, self.K1, *self.Lambda, *self.P, *self.K_d]


def out_of_range(sliders: GainSliders, in_use: Gains) -> str:
    """Why a slider's new value is refused ("" if none is): not a finite number within the
    slider's own range (viser's number box beside a slider takes what is typed — "nan", "1e309"
    — and any client may send any value). Only sliders that differ from the gains in use are
    asked (a preset may lie outside a slider's range: the paper's K1 = 0.25). The message
    names the slider and its range."""
    g = in_use
    used = [g.alpha, g.mu, g.delta, g.K1, *g.Lambda, *g.P, *g.K_d]  # `GainSliders.all`'s order
    for slider, in_use_value in zip(sliders.all(), used, strict=True):
        value = slider.value
        if value == in_use_value:
            continue
        ok = isinstance(value, int | float) and math.isfinite(value)
        if not (ok and slider.min <= value <= slider.max):
            return (f"{slider.label} must be a number in [{slider.min:g}, {slider.max:g}], "
                    f"got {value!r}")  # fmt: skip
    return ""


def add_gain_sliders(gui, g: Gains) -> GainSliders:
    """One slider per gain (per-joint ones in a closed folder each), at `g`."""
    alpha = gui.add_slider("α (1/s)", min=1.0, max=40.0, step=0.01, initial_value=g.alpha)
    mu = gui.add_slider("μ", min=0.1, max=20.0, step=0.1, initial_value=g.mu)
    delta = gui.add_slider("δ (rad/s)", min=0.5, max=50.0, step=0.5, initial_value=g.delta)
    K1 = gui.add_slider("K1", min=1.0, max=3000.0, step=1.0, initial_value=g.K1)
    per_joint = {}
    for field, (symbol, lo, hi, step) in PER_JOINT_RANGES.items():
        with gui.add_folder(f"{symbol} per joint", expand_by_default=False):
            per_joint[field] = [
                gui.add_slider(
                    f"{symbol} {SHORT_NAMES[j]}",
                    min=lo,
                    max=hi,
                    step=step,
                    initial_value=float(getattr(g, field)[j]),
                )
                for j in range(5)
            ]
    return GainSliders(alpha, mu, delta, K1, per_joint["Lambda"], per_joint["P"], per_joint["K_d"])


class GainsPanel:
    """The Gains folder; `say` writes the console's message line."""

    def __init__(self, server: viser.ViserServer, runner, gains: Gains, gate):
        self.runner = runner
        self._lock = threading.Lock()  # slider writes made by the console itself
        self._writing = False
        gui = server.gui
        with gui.add_folder("Gains"):
            self.preset = gui.add_dropdown("Preset", tuple(PRESETS), initial_value="sim-tuned")
            self.apply_preset = gui.add_button("Apply preset")
            self.message = gui.add_markdown("")
            self.sliders = add_gain_sliders(gui, gains)
        self.apply_preset.on_click(
            gate.guard("Apply preset", lambda _: self.apply(PRESETS[self.preset.value]))
        )
        for slider in self.sliders.all():
            slider.on_update(gate.guard_value(slider, f"Gain {slider.label}",
                                              lambda _event: self._slider_moved()))  # fmt: skip
        gate.driving(self.preset, self.apply_preset, *self.sliders.all())

    def say(self, text: str) -> None:
        self.message.content = text

    def _slider_moved(self) -> None:
        if self._writing:
            return
        wrong = out_of_range(self.sliders, self.runner.snapshot().gains)
        if wrong:  # typed into a slider's box, or sent by a client of one's own
            self._refuse(f"**Refused:** {wrong}")
            return
        try:
            gains = self.runner.snapshot().gains.replace(**self.sliders.read())
        except ControllerError as error:
            self._refuse(f"**Refused:** {error}")
            return
        self.apply(gains)

    def apply(self, gains: Gains) -> bool:
        """Check and apply `gains`; the sliders show what the loop uses either way. Whether
        they were applied."""
        try:
            report = self.runner.set_gains(gains)
        except ControllerError as error:
            self._refuse(f"**Refused:** {error}")
            return False
        self._write(gains)
        self.say(f"applied · ρ = {report.spectral_radius:.4f}")
        return True

    def _refuse(self, text: str) -> None:
        self.say(text)
        self._write(self.runner.snapshot().gains)  # back to the gains in use

    def _write(self, gains: Gains) -> None:
        with self._lock:
            self._writing = True
            try:
                self.sliders.write(gains)
            finally:
                self._writing = False
