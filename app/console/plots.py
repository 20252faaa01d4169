"""The console's Plots folder: tracking error and torque per joint, the platform's x and y
against the desired ones, the brush tip error and ‖Ŵ‖ — from the loop's 100 Hz history, at most
PLOT_POINTS per series (every plot update re-sends whole series: browser-testing.md).

How many of the 10 Hz updates (`app.console.console.PLOT_HZ`) a page applies depends on the 3D
view. viser's client applies a message batch that holds scene updates inside its render loop, so
plot updates wait for a 3D frame, and a frame of this scene takes 0.15–1 s in software WebGL
(SwiftShader, headless Chromium; a bare viser page with four plots applies 19/s, and no Chromium
flag, viewport or pixel ratio changes it with the scene on). What helped: no shadow or
environment maps (`app.console.scene`), the panel docked beside the 3D view (a smaller canvas:
1.7 → 3.4 updates applied per second) and the Controller folder's 3D view switch, which hides
the scene and stops updating it (16–17 updates/s in a 1000 × 720 window, 20.6 in 500 × 360; ≈ 24
in `ductbot bench`'s page). Counted with an in-page counter (each chart's `setData` wrapped, a 5
ms poll: `app.bench.live`).

The blank-plot guard (below, in `update`) reproduced in CI about one page load in 30 whenever a
chart was created with an automatic x scale — also when explicit ranges followed for a few
seconds after the page connected: once broken, a chart stayed broken. A browser test loads the
page three times and checks that every plot advances with an x scale covering its data.
"""

from __future__ import annotations

import time

import numpy as np
import viser
import viser.uplot

from app.console.gains_panel import SHORT_NAMES

JOINT_COLOURS = ("#d62728", "#1f77b4", "#2ca02c", "#ff7f0e", "#9467bd")
# explicit x ranges re-sent at 1 Hz, reaching 1.1 s ahead: each re-send rebuilds the five charts
# in the page (at 2 Hz ≈ 15 % of a core of the page's renderer, measured)
X_RANGE_HZ, X_LOOKAHEAD_S = 1.0, 1.1
PLOT_POINTS = 100  # per series (why 100 and 10 Hz: `app.console.console.PLOT_HZ`)


class PlotsPanel:
    """The Plots folder: a window slider and five uPlot charts."""

    def __init__(self, server: viser.ViserServer):
        self.server = server
        self.updates_sent = 0  # plot updates sent since start (the bench's baseline)
        self._next_x_range = 0.0  # when the x ranges are re-sent
        gui = server.gui
        with gui.add_folder("Plots"):
            self.window_s = gui.add_slider(
                "Window (s)", min=2.0, max=10.0, step=1.0, initial_value=10.0
            )
            self.plots = self._build(gui)

    def _build(self, gui) -> dict:
        empty = np.zeros(1)
        plots = {}
        scales = {"x": {"time": False, "auto": False, "range": (0.0, 1.0)}, "y": {"auto": True}}
        for key, title in (("e", "tracking error e (rad)"), ("tau", "torque τ (N·m)")):
            series = (
                viser.uplot.Series(label="t (s)"),
                *(
                    viser.uplot.Series(label=SHORT_NAMES[j], stroke=JOINT_COLOURS[j], width=1.5)
                    for j in range(5)
                ),
            )
            plots[key] = gui.add_uplot(
                (empty, *(empty for _ in range(5))), series, title=title, scales=scales, aspect=1.6
            )
        plots["xy"] = gui.add_uplot(
            (empty, empty, empty, empty, empty),
            (
                viser.uplot.Series(label="t (s)"),
                viser.uplot.Series(label="x", stroke="#1f77b4", width=1.5),
                viser.uplot.Series(label="x desired", stroke="#1f77b4", width=1, dash=(4, 4)),
                viser.uplot.Series(label="y", stroke="#d62728", width=1.5),
                viser.uplot.Series(label="y desired", stroke="#d62728", width=1, dash=(4, 4)),
            ),
            title="platform position (m): actual and desired",
            scales=scales,
            aspect=1.6,
        )
        for key, label, colour, title in (
            ("brush", "‖p − p_d‖ (mm)", "#e6781e", "brush tip error (mm)"),
            ("w", "‖Ŵ‖", "#9467bd", "network weight norm ‖Ŵ‖"),
        ):
            plots[key] = gui.add_uplot(
                (empty, empty),
                (
                    viser.uplot.Series(label="t (s)"),
                    viser.uplot.Series(label=label, stroke=colour, width=1.5),
                ),
                title=title,
                scales=scales,
                aspect=2.0,
            )
        return plots

    def update(self, history: dict) -> None:
        """Send the window's history to every plot (and, at X_RANGE_HZ, their x ranges)."""
        h = history
        if len(h["t"]) < 2:
            return
        keep = np.flatnonzero(h["t"] >= h["t"][-1] - self.window_s.value)
        keep = keep[:: max(1, len(keep) // PLOT_POINTS)]
        t = h["t"][keep]
        self.updates_sent += 1
        now = time.monotonic()
        rescale = now >= self._next_x_range  # explicit x ranges at X_RANGE_HZ (see below)
        with self.server.atomic():
            for key in ("e", "tau"):
                plot = self.plots[key]
                plot.data = (t, *(h[key][keep, j] for j in range(5)))
            xy, xyd = h["xy"][keep], h["xy_desired"][keep]
            self.plots["xy"].data = (t, xy[:, 0], xyd[:, 0], xy[:, 1], xyd[:, 1])
            self.plots["w"].data = (t, h["weight_norm"][keep])
            self.plots["brush"].data = (t, 1e3 * h["brush_error"][keep])
            if rescale:
                # Blank-plot guard: viser can leave a chart whose scale was automatic with a
                # broken x scale when it streams during a page load. Every chart carries an
                # explicit x range instead, re-sent at X_RANGE_HZ (each one rebuilds the chart
                # in the client: too costly at the plots' rate) and reaching X_LOOKAHEAD_S
                # past the newest sample, so the data stays inside it until the next one.
                x = {
                    "time": False,
                    "auto": False,
                    "range": (float(t[0]), float(t[-1]) + X_LOOKAHEAD_S),
                }
                for plot in self.plots.values():
                    plot.scales = {"x": x, "y": {"auto": True}}
                self._next_x_range = now + 1.0 / X_RANGE_HZ
