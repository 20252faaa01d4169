"""The console's status panel: what it is doing from the page's first moment (starting, then
running / paused / e-stopped), sim and wall time, the loop's timing, errors, the engine running the
loop, the reference and the brush error, the link to a remote robot."""

from __future__ import annotations

import time

import numpy as np
import viser

from app.console.gains_panel import SHORT_NAMES
from bridge.zenoh_client import ms_text as ms
from robot_description import Q1_JOINT_NAMES


class StatusPanel:
    """The status markdown, first of the panel; `update` also tells the terminal when the engine
    changes."""

    def __init__(self, server: viser.ViserServer):
        self.markdown = server.gui.add_markdown("**ductbot** — starting the console…")
        self._engine_seen: str | None = None

    def starting(self, started_s: float) -> None:
        self.markdown.content = (
            "**ductbot** — starting the control loop "
            f"({time.monotonic() - started_s:.1f} s); the controls appear when it runs"
        )

    def show(self, text: str) -> None:
        self.markdown.content = text

    def update(self, snapshot, timing, extra: str = "") -> None:
        if snapshot.engine != self._engine_seen:
            if self._engine_seen is not None:
                print(f"ductbot console: {engine_line(snapshot).replace('**', '')}", flush=True)
            self._engine_seen = snapshot.engine
        self.markdown.content = status_text(snapshot, timing) + (f"  \n{extra}" if extra else "")


def status_text(snapshot, timing) -> str:
    """The status panel's markdown for a loop `Snapshot` and its `Timing`."""
    if snapshot.estopped:
        state = "🛑 **E-STOPPED** — zero torque, latched: press Reset"
    elif snapshot.stopped:
        state = "⏹ **STOPPED** — held where it stopped: Start resumes"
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
        if robot.get("mode"):
            reason = f" ({robot['mode_reason']})" if robot.get("mode_reason") else ""
            lines.append(f"robot side: **{robot['mode']}**{reason}")
        lines.append(
            f"link **{link['link_state']}** (last state {ms(1e3 * link['last_state_age_s'])}"
            f" ms ago) · round trip p50 {ms(robot.get('rtt_ms_p50'))} / "
            f"p99 {ms(robot.get('rtt_ms_p99'))} ms, oldest answer "
            f"{ms(robot.get('worst_command_age_ms'))} ms (slowest here "
            f"{ms(link.get('slowest_answer_ms'))} ms) · robot: stale "
            f"{robot.get('stale', '–')}, "
            f"out of order {robot.get('out_of_order', '–')}, malformed "
            f"{robot.get('malformed', '–')}, held periods {robot.get('hold_periods', '–')}, "
            f"zero-torque periods {robot.get('zero_torque_periods', '–')} · here: malformed states "
            f"{link['malformed_states']}"
        )
    if snapshot.saturated.any():
        names = [Q1_JOINT_NAMES[j] for j in np.flatnonzero(snapshot.saturated)]
        lines.append(f"⚠ torque saturated: {', '.join(names)}")
    if snapshot.reference_held:
        lines.append(f"⚠ reference held back before a joint limit: {snapshot.reference_held}")
    if snapshot.error:
        lines.append(f"⚠ {snapshot.error}")
    return "  \n".join(lines)


def engine_line(snapshot) -> str:
    """What runs the loop, for the status panel (`app.loop.runner.LoopCore`'s engines)."""
    if snapshot.engine != "compiled":
        return f"engine **Python** · {snapshot.engine_status or 'the reference implementation'}"
    swap = snapshot.engine_swap
    if swap is None:
        return "engine **compiled**"
    text = f"engine **compiled** since {swap['wall_s']:.0f} s (started on Python"
    if swap.get("tau_engine_diff_Nm") is not None:
        text += f"; τ changed by {swap['tau_engine_diff_Nm']:.1e} N·m at the swap"
    return text + ")"
