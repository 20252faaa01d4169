"""`ductbot serve`: the operator console.

The duct and the robot from its URDF, moved by the background control loop (`app.runner`);
Start / Pause / Reset / E-stop; controller, disturbance, payload, weights, recording; gain
sliders checked for sampled-data stability before they reach the loop; live plots; loop timing.

Threads: viser runs GUI callbacks in its thread pool; they only call the runner's thread-safe
commands (which swap an immutable object or set a flag) and set handle values. One display
thread refreshes the scene at 30 Hz, the plots at 20 Hz and the status at 4 Hz. The control loop
itself runs in its own process by default (`--loop thread` keeps it in this one).
"""

from __future__ import annotations

import logging
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import viser
import viser.uplot
from viser.extras import ViserUrdf

from app.runner import make_runner
from app.scenario import Scenario, ScenarioError, load_scenario
from app.sketch_ui import SketchPanel, TeleopPanel
from bridge.zenoh_client import ms_text as ms
from controller.exceptions import ControllerError
from controller.gains import PRESETS, Gains
from robot_description import Q1_JOINT_NAMES, DuctRobot
from robot_description.duct import DuctLayoutError, DuctScene, default_layout, load_layout

DUCT_COLOUR = (150, 160, 170)
JOINT_COLOURS = ("#d62728", "#1f77b4", "#2ca02c", "#ff7f0e", "#9467bd")
SHORT_NAMES = ("θL", "θR", "θ1", "θ2", "θ3")
SCENE_HZ, PLOT_HZ, STATUS_HZ, TRAIL_HZ = 30.0, 25.0, 4.0, 5.0
TRAIL_POINTS = 300
X_RANGE_HZ, X_LOOKAHEAD_S = 2.0, 0.6  # explicit x ranges re-sent at 2 Hz, 0.6 s ahead
PLOT_POINTS = 300  # per series: every plot update re-sends whole series (browser-testing.md)


def _wxyz_about_z(angle_rad: float) -> tuple[float, float, float, float]:
    return (float(np.cos(angle_rad / 2)), 0.0, 0.0, float(np.sin(angle_rad / 2)))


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


class Console:
    """The console on a running `viser.ViserServer`, driving a loop runner."""

    def __init__(
        self,
        server: viser.ViserServer,
        scenario: Scenario,
        duct: DuctScene,
        *,
        loop_mode: str = "process",
        record_dir: Path = Path("runs/recordings"),
        link=None,
        engine: str = "auto",
    ):
        """Builds the console in the order a page sees it: a status line at once (what the
        console is doing, never an empty page), the loop's process started, the scene built
        while it starts, then — once the loop runs — the panels. engine: `LoopCore`'s."""
        self.server, self.scenario, self.duct = server, scenario, duct
        started = time.monotonic()
        self.status = server.gui.add_markdown("**ductbot** — starting the console…")
        self.robot = DuctRobot.load()
        self.link = link  # app.runner.LinkSpec: the robot over Zenoh; None: simulated here
        self.runner = make_runner(scenario, loop_mode, link=link, engine=engine, wait=False)
        self._zenoh = self._console_token = None
        if link is not None:  # the console's own liveliness token (the loop declares its own)
            self._zenoh = link.session(listen=False)
            self._console_token = self._zenoh.liveliness().declare_token(
                link.wire().liveliness("console")
            )
        self.record_dir = record_dir
        self._gui_lock = threading.Lock()  # slider writes made by the console itself
        self._writing_sliders = False
        self._stop = threading.Event()
        self._trails = {k: [] for k in ("brush", "brush_desired", "base", "base_desired")}
        self._next_x_range = 0.0  # _update_plots: when the x ranges are re-sent
        self._engine_seen: str | None = None  # _update_status: the engine last reported
        self.plot_updates_sent = 0  # plot updates sent since start (the bench's baseline)
        self._build_scene()
        self.runner.wait_started(progress=lambda elapsed_s: self._starting(started, elapsed_s))
        self._build_gui()
        self.ready_s = time.monotonic() - started  # from the constructor to live controls
        self._display = threading.Thread(
            target=self._display_loop, name="ductbot-display", daemon=True
        )
        self._display.start()

    # -------------------------------------------------------------------------------- scene
    def _build_scene(self) -> None:
        scene = self.server.scene
        scene.set_up_direction("+z")
        self.server.initial_camera.position = (-0.75, -0.85, 0.85)
        self.server.initial_camera.look_at = (0.35, 0.0, 0.15)
        self.server.initial_camera.up = (0.0, 0.0, 1.0)
        # No shadow maps and no environment map: in software WebGL (SwiftShader) they made a
        # frame of this scene take 0.2–1 s, and the client applies GUI updates (the plots)
        # only with frames; measured: ≈ 0.6 → 4.5 frames/s. The hemisphere light does the rest.
        scene.configure_default_lights(enabled=True, cast_shadow=False)
        scene.configure_environment_map(None)
        scene.add_light_hemisphere("/light", intensity=1.2)
        walls = self.duct.wall_mesh()
        self.duct_handle = scene.add_mesh_simple(
            "/duct",
            np.asarray(walls.vertices, dtype=np.float32),
            np.asarray(walls.faces, dtype=np.uint32),
            color=DUCT_COLOUR,
            opacity=0.35,
            side="double",
            cast_shadow=False,
        )
        self.base_frame = scene.add_frame("/robot", show_axes=False)
        self.urdf_view = ViserUrdf(self.server, self.robot.urdf, root_node_name="/robot")
        self._joint_order = self.urdf_view.get_actuated_joint_names()
        self._trail_handles = {}

    def _update_scene(self, snapshot) -> None:
        state = snapshot.state
        pose = state.base_pose
        with self.server.atomic():
            self.base_frame.position = (float(pose[0]), float(pose[1]), 0.0)
            self.base_frame.wxyz = _wxyz_about_z(float(pose[2]))
            by_name = self.robot.urdf_configuration(state.q, state.wheel_angles)
            self.urdf_view.update_cfg(np.array([by_name[n] for n in self._joint_order]))
        if self.follow.value:
            for client in self.server.get_clients().values():
                client.camera.look_at = (float(pose[0]), float(pose[1]), 0.15)

    def _set_view_3d(self) -> None:
        """Show or hide the 3D scene (duct, robot, trails); the display loop stops updating it
        while hidden and brings it up to date when shown."""
        visible = bool(self.view_3d.value)
        with self.server.atomic():
            self.duct_handle.visible = visible
            self.base_frame.visible = visible
            for handle in self._trail_handles.values():
                handle.visible = visible

    def _update_trails(self, snapshot) -> None:
        points = {
            "brush": self.robot.brush_position(snapshot.state.q),
            "brush_desired": self.robot.brush_position(snapshot.q_desired),
            "base": np.array([*snapshot.state.base_pose[:2], 0.005]),
            "base_desired": np.array([*snapshot.q_desired[:2], 0.005]),
        }
        colours = {
            "brush": (230, 120, 20),
            "brush_desired": (40, 40, 40),
            "base": (20, 120, 230),
            "base_desired": (120, 120, 120),
        }
        for key, point in points.items():
            trail = self._trails[key]
            if trail and np.linalg.norm(trail[-1] - point) < 2e-3:
                continue
            trail.append(point)
            del trail[:-TRAIL_POINTS]
            if len(trail) < 2:
                continue
            segments = np.stack([np.array(trail[:-1]), np.array(trail[1:])], axis=1)
            self._trail_handles[key] = self.server.scene.add_line_segments(
                f"/trails/{key}", segments.astype(np.float32), colours[key], thickness=0.004
            )

    # ---------------------------------------------------------------------------------- gui
    def _build_gui(self) -> None:
        gui = self.server.gui
        # The panel docked beside the 3D view rather than floating over it: the view keeps the
        # whole scene visible, and its canvas is smaller, which in software WebGL doubled the
        # plot updates the page applies (1.7 → 3.4 per second measured with the 3D view on).
        main_panel = getattr(gui, "main_panel", None)  # viser ≥ 1.1
        if main_panel is not None:
            gui.configure_theme(control_width="large")
            main_panel.dock_right()
        else:
            gui.configure_theme(control_layout="fixed", control_width="large")
        with gui.add_folder("Run"):
            self.start_button = gui.add_button("Start", icon=viser.Icon.PLAYER_PLAY)
            self.pause_button = gui.add_button("Pause", icon=viser.Icon.PLAYER_PAUSE)
            self.reset_button = gui.add_button("Reset", icon=viser.Icon.REFRESH)
            self.estop_button = gui.add_button(
                "E-STOP",
                color="red",
                icon=viser.Icon.HAND_STOP,
                hint="Zero torque now; latched until Reset",
            )
        self.start_button.on_click(lambda _: self.runner.start())
        self.pause_button.on_click(lambda _: self.runner.pause())
        self.estop_button.on_click(lambda _: self.runner.estop())
        self.reset_button.on_click(lambda _: self.reset())
        if self.link is not None:
            with gui.add_folder("Link"):
                self.rearm_button = gui.add_button(
                    "Re-arm link", hint="after a lost link: command the robot again"
                )
            self.rearm_button.on_click(lambda _: self.runner.rearm())

        with gui.add_folder("Controller"):
            self.controller = gui.add_dropdown(
                "Controller", ("arc", "baseline"), initial_value=self.scenario.controller
            )
            self.reference = gui.add_dropdown(
                "Reference",
                ("paper", "path", "teleop"),
                initial_value="paper",
                hint="paper: the paper's trajectory from its start (resets); path: the sketched "
                "path (Sketch path folder); teleop: hold-to-move (Teleop folder)",
            )
            self.disturbance = gui.add_checkbox(
                "Disturbance d(t)", self.scenario.disturbance_kind != "none"
            )
            self.payload = gui.add_slider(
                "Payload at brush (kg)",
                min=0.0,
                max=2.0,
                step=0.05,
                initial_value=float(self.scenario.payload_kg),
            )
            self.reset_weights = gui.add_button("Reset network weights")
            self.record = gui.add_checkbox("Record (MCAP)", False)
            self.follow = gui.add_checkbox("Follow robot", False)
            self.view_3d = gui.add_checkbox(
                "3D view",
                True,
                hint="Off: the duct, robot and trails are hidden and not updated, for plots at "
                "full rate in a browser without a GPU (software WebGL renders this scene at a "
                "few frames per second, and the browser applies plot updates with frames).",
            )
        self.controller.on_update(lambda _: self._set_controller())
        self._showing_reference = False
        self.reference.on_update(lambda _: self._reference_selected())
        self.disturbance.on_update(lambda _: self.runner.set_disturbance(self.disturbance.value))
        self.payload.on_update(lambda _: self.runner.set_payload(self.payload.value))
        self.reset_weights.on_click(lambda _: self.runner.reset_weights())
        self.record.on_update(lambda _: self._set_recording())
        self.view_3d.on_update(lambda _: self._set_view_3d())

        self.gain_message = None
        self.sketch = SketchPanel(self.server, self)
        self.teleop = TeleopPanel(self.server, self)

        with gui.add_folder("Gains"):
            self.preset = gui.add_dropdown("Preset", tuple(PRESETS), initial_value="sim-tuned")
            self.apply_preset = gui.add_button("Apply preset")
            self.gain_message = gui.add_markdown("")
            self.sliders = self._build_gain_sliders(self.scenario.gains)
        self.apply_preset.on_click(lambda _: self._apply_gains(PRESETS[self.preset.value]))
        for slider in self.sliders.all():
            slider.on_update(lambda event: self._slider_moved(event))

        with gui.add_folder("Plots"):
            self.window_s = gui.add_slider(
                "Window (s)", min=2.0, max=10.0, step=1.0, initial_value=10.0
            )
            self.plots = self._build_plots()

    def _build_gain_sliders(self, g: Gains) -> GainSliders:
        gui = self.server.gui
        alpha = gui.add_slider("α (1/s)", min=1.0, max=40.0, step=0.01, initial_value=g.alpha)
        mu = gui.add_slider("μ", min=0.1, max=20.0, step=0.1, initial_value=g.mu)
        delta = gui.add_slider("δ (rad/s)", min=0.5, max=50.0, step=0.5, initial_value=g.delta)
        K1 = gui.add_slider("K1", min=1.0, max=3000.0, step=1.0, initial_value=g.K1)
        ranges = {
            "Lambda": ("Λ", 0.1, 60.0, 0.01),
            "P": ("P", 0.1, 60.0, 0.01),
            "K_d": ("K_d", 0.0, 300.0, 0.5),
        }
        per_joint = {}
        for field, (symbol, lo, hi, step) in ranges.items():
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
        return GainSliders(
            alpha, mu, delta, K1, per_joint["Lambda"], per_joint["P"], per_joint["K_d"]
        )

    def _build_plots(self) -> dict:
        gui = self.server.gui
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

    def _starting(self, started: float, _elapsed_s: float) -> None:
        self.status.content = (
            "**ductbot** — starting the control loop "
            f"({time.monotonic() - started:.1f} s); the controls appear when it runs"
        )

    # ----------------------------------------------------------------------------- actions
    def reset(self) -> None:
        """The Reset button: the robot back to the scenario's start on the paper reference,
        paused, e-stop cleared, weights zeroed, trails cleared."""
        self.runner.reset()
        self.show_reference("paper")
        for trail in self._trails.values():
            trail.clear()

    def _set_controller(self) -> None:
        try:
            self.runner.set_controller(self.controller.value)
            self._message("")
        except ControllerError as error:
            self._message(f"**Controller not changed:** {error}")

    def show_reference(self, kind: str) -> None:
        """Show `kind` in the Reference dropdown without acting on it."""
        self._showing_reference = True
        try:
            self.reference.value = kind
        finally:
            self._showing_reference = False

    def select_reference(self, kind: str) -> None:
        self.reference.value = kind  # on_update acts on it
        self._reference_selected()

    def _reference_selected(self) -> None:
        if self._showing_reference:
            return
        kind = self.reference.value
        current = self.runner.snapshot().reference_kind
        if kind == current:
            return
        if kind == "paper":
            self.reset()
            self._message("paper trajectory: the robot was reset to its start")
        elif kind == "teleop":
            self.runner.teleop()
            self._message("teleop: hold a button in the Teleop folder")
        elif not self.sketch.run_path():
            self.show_reference(current)
            self._message("path: sketch one first (Sketch path folder)")

    def _set_recording(self) -> None:
        if self.record.value:
            self.record_dir.mkdir(parents=True, exist_ok=True)
            path = self.record_dir / time.strftime("console-%Y%m%d-%H%M%S.mcap")
            self.runner.set_recording(path)
            self._message(f"recording to `{path}`")
        else:
            self.runner.set_recording(None)
            self._message("recording stopped")

    def _message(self, text: str) -> None:
        if self.gain_message is not None:
            self.gain_message.content = text

    def _slider_moved(self, _event) -> None:
        if self._writing_sliders:
            return
        try:
            gains = self.runner.snapshot().gains.replace(**self.sliders.read())
        except ControllerError as error:
            self._refuse(f"**Refused:** {error}")
            return
        self._apply_gains(gains)

    def _apply_gains(self, gains: Gains) -> None:
        try:
            report = self.runner.set_gains(gains)
        except ControllerError as error:
            self._refuse(f"**Refused:** {error}")
            return
        self._write_sliders(gains)
        self._message(f"applied · ρ = {report.spectral_radius:.4f}")

    def _refuse(self, text: str) -> None:
        self._message(text)
        self._write_sliders(self.runner.snapshot().gains)  # back to the gains in use

    def _write_sliders(self, gains: Gains) -> None:
        with self._gui_lock:
            self._writing_sliders = True
            try:
                self.sliders.write(gains)
            finally:
                self._writing_sliders = False

    # ----------------------------------------------------------------------------- display
    def _update_plots(self) -> None:
        h = self.runner.history()
        if len(h["t"]) < 2:
            return
        keep = np.flatnonzero(h["t"] >= h["t"][-1] - self.window_s.value)
        keep = keep[:: max(1, len(keep) // PLOT_POINTS)]
        t = h["t"][keep]
        self.plot_updates_sent += 1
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
                # in the client: too costly at the plots' 25 Hz) and reaching X_LOOKAHEAD_S
                # past the newest sample, so the data stays inside it until the next one.
                x = {
                    "time": False,
                    "auto": False,
                    "range": (float(t[0]), float(t[-1]) + X_LOOKAHEAD_S),
                }
                for plot in self.plots.values():
                    plot.scales = {"x": x, "y": {"auto": True}}
                self._next_x_range = now + 1.0 / X_RANGE_HZ

    def _update_status(self, snapshot) -> None:
        if snapshot.engine != self._engine_seen:  # tell the terminal too
            if self._engine_seen is not None:
                print(f"ductbot console: {engine_line(snapshot).replace('**', '')}", flush=True)
            self._engine_seen = snapshot.engine
        timing = self.runner.timing()
        if snapshot.estopped:
            state = "🛑 **E-STOPPED** — zero torque, latched: press Reset"
        elif snapshot.running:
            state = "▶ **RUNNING**"
        else:
            state = "⏸ **PAUSED**"
        lines = [
            state,
            f"controller **{snapshot.controller}**, d(t) "
            f"{'on' if snapshot.disturbance_on else 'off'}, payload {snapshot.payload_kg:.2f} kg"
            + (", recording" if snapshot.recording else ""),
            f"sim {snapshot.sim_t_s:.2f} s · wall {timing.wall_t_s:.1f} s · loop "
            f"{timing.mean_rate_hz:.0f} Hz · p99 period error {timing.p99_period_error_ms:.2f} ms"
            f" · missed {timing.missed_periods} ({100 * timing.missed_fraction:.2f} %)",
            "|e| "
            + ", ".join(f"{SHORT_NAMES[j]} {abs(snapshot.e[j]):.1e}" for j in range(5))
            + f" · ‖Ŵ‖ {snapshot.weight_norm:.1f}",
        ]
        lines.append(engine_line(snapshot))
        reference = snapshot.reference_kind
        if reference == "path":
            reference += f" {100 * snapshot.path_progress:.0f} %"
        lines.append(
            f"reference **{reference}** · brush tip error {1e3 * snapshot.brush_error_m:.1f} mm"
            f" (RMS {1e3 * snapshot.brush_rms_error_m:.1f}, max "
            f"{1e3 * snapshot.brush_max_error_m:.1f} mm since it started)"
        )
        if snapshot.link is not None:
            link, robot = snapshot.link, snapshot.link.get("robot", {})

            lines.append(
                f"link **{link['link_state']}** (last state {ms(1e3 * link['last_state_age_s'])}"
                f" ms ago) · round trip p50 {ms(robot.get('rtt_ms_p50'))} / "
                f"p99 {ms(robot.get('rtt_ms_p99'))} ms, oldest answer "
                f"{ms(robot.get('worst_command_age_ms'))} ms (slowest here "
                f"{ms(link.get('slowest_answer_ms'))} ms) · robot: stale "
                f"{robot.get('stale', '–')}, "
                f"out of order {robot.get('out_of_order', '–')}, malformed "
                f"{robot.get('malformed', '–')}, zero-torque periods "
                f"{robot.get('zero_torque_periods', '–')} · here: malformed states "
                f"{link['malformed_states']}"
            )
        if snapshot.saturated.any():
            names = [Q1_JOINT_NAMES[j] for j in np.flatnonzero(snapshot.saturated)]
            lines.append(f"⚠ torque saturated: {', '.join(names)}")
        if snapshot.error:
            lines.append(f"⚠ {snapshot.error}")
        self.status.content = "  \n".join(lines)

    def _display_loop(self) -> None:
        next_scene = next_plot = next_status = next_trail = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            try:
                snapshot = self.runner.snapshot()
                self.teleop.watchdog()
                view_3d = self.view_3d.value
                if view_3d and now >= next_scene:
                    self._update_scene(snapshot)
                    next_scene = max(next_scene + 1.0 / SCENE_HZ, now)
                if view_3d and now >= next_trail:
                    self._update_trails(snapshot)
                    next_trail = max(next_trail + 1.0 / TRAIL_HZ, now)
                if now >= next_plot:
                    self._update_plots()
                    next_plot = max(next_plot + 1.0 / PLOT_HZ, now)
                if now >= next_status:
                    self._update_status(snapshot)
                    next_status = max(next_status + 1.0 / STATUS_HZ, now)
            except Exception as error:  # the display must never die silently
                self.status.content = f"⚠ display error: {type(error).__name__}: {error}"
            time.sleep(0.005)

    def close(self) -> None:
        self._stop.set()
        self._display.join(timeout=2.0)
        self.runner.close()
        if self._zenoh is not None:
            self._console_token.undeclare()
            self._zenoh.close()


class _HandshakeFailures(logging.Filter):
    """websockets logs a connection to the console's port that does not speak HTTP (a port
    probe, a load balancer's health check) as "opening handshake failed" with three chained
    tracebacks. This turns it into one line, and at most one a minute (with the count)."""

    def __init__(self):
        super().__init__()
        self._next_s, self._quiet = 0.0, 0

    def filter(self, record: logging.LogRecord) -> bool:
        if record.getMessage() != "opening handshake failed":
            return True
        now = time.monotonic()
        if now < self._next_s:
            self._quiet += 1
            return False
        reason = record.exc_info[1] if record.exc_info else None
        record.msg = "ductbot console: a connection that was not a browser was refused" + (
            f" ({reason})" if reason else ""
        )
        if self._quiet:
            record.msg += f"; {self._quiet} more since the last such line"
        record.args, record.exc_info, record.exc_text = (), None, None
        record.levelno, record.levelname = logging.WARNING, "WARNING"
        self._next_s, self._quiet = now + 60.0, 0
        return True


def quiet_handshake_failures() -> None:
    """Install `_HandshakeFailures` on websockets' server logger (once)."""
    logger = logging.getLogger("websockets.server")
    if not any(isinstance(f, _HandshakeFailures) for f in logger.filters):
        logger.addFilter(_HandshakeFailures())


def engine_line(snapshot) -> str:
    """What runs the loop, for the status panel (`app.runner.LoopCore`'s engines)."""
    if snapshot.engine != "compiled":
        return f"engine **Python** · {snapshot.engine_status or 'the reference implementation'}"
    swap = snapshot.engine_swap
    if swap is None:
        return "engine **compiled**"
    text = f"engine **compiled** since {swap['wall_s']:.0f} s (started on Python"
    if swap.get("tau_engine_diff_Nm") is not None:
        text += f"; τ changed by {swap['tau_engine_diff_Nm']:.1e} N·m at the swap"
    return text + ")"


def serve(
    *,
    host: str,
    port: int,
    layout_path: str | None,
    scenario_name: str = "paper",
    loop_mode: str = "process",
    link=None,
    command_started_s: float | None = None,
) -> int:
    """`ductbot serve`. command_started_s: time.monotonic() when the command started, for the
    "ready in … s" line (default: now)."""
    started_s = time.monotonic() if command_started_s is None else command_started_s
    try:
        layout = load_layout(layout_path) if layout_path else default_layout()
        scenario = load_scenario(scenario_name)
    except (DuctLayoutError, ScenarioError, OSError) as error:
        print(f"ductbot serve: {error}")
        return 2
    import signal

    signal.signal(signal.SIGTERM, signal.default_int_handler)  # SIGTERM cleans up like Ctrl-C
    quiet_handshake_failures()
    server = console = None
    try:  # Ctrl-C or SIGTERM at any point, start-up included, ends it cleanly
        server = viser.ViserServer(host=host, port=port, label="ductbot", verbose=False)
        url = f"http://{host}:{server.get_port()}"
        print(f"ductbot console: {url}  starting… (Ctrl-C to stop)", flush=True)
        try:
            console = Console(
                server, scenario, DuctScene.build(layout), loop_mode=loop_mode, link=link
            )
        except RuntimeError as error:  # the loop process did not start
            print(f"ductbot serve: {error}", file=sys.stderr)
            return 1
        snapshot = console.runner.snapshot()
        print(
            f"ductbot console: {url}  ready {time.monotonic() - started_s:.1f} s after the "
            "command "
            f"({engine_line(snapshot).replace('**', '')})",
            flush=True,
        )
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass
    finally:
        if console is not None:
            console.close()
        if server is not None:
            server.stop()
    return 0
