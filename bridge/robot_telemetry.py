"""What the robot side tells about its link: the counters (`LinkCounters`), the figures on
`<ns>/ductbot/link` (JSON at 10 Hz), the journal's lines for the guard's mode changes and floods.

Used by `bridge.zenoh_robot.RobotNode`: `after_period` once a period (the guard's events and the
floods journalled, the figures published when due), `figures` for the onboard loop's snapshot.
Which side was late: `bridge.zenoh_robot`'s module docstring (`worst_command_age_ms`, `last_stale`).
"""

from __future__ import annotations

import collections
import json
import time
from dataclasses import dataclass, field

import numpy as np

from bridge.wire import Wire

TELEMETRY_PERIOD_S = 0.1  # the link's figures go out at 10 Hz


@dataclass
class LinkCounters:
    """What the robot node has seen of the controller's commands."""

    states_published: int = 0
    commands_received: int = 0
    commands_applied: int = 0
    stale: int = 0
    out_of_order: int = 0
    seq_far_ahead: int = 0  # a sequence number more than SEQ_AHEAD_MAX ahead: refused
    malformed: int = 0
    oversized: int = 0  # a payload over its key's limit, refused before decoding
    refused: int = 0  # well-formed but the plant refused it (e.g. a limit)
    refused_stopped: int = 0  # valid, but the guard was stopped, lost or e-stopped
    zero_torque_periods: int = 0
    hold_periods: int = 0  # the controlled stop applied
    controls_received: int = 0
    controls_malformed: int = 0
    controls_refused: int = 0  # out of order, far ahead, or a re-arm for an old state
    estops: int = 0
    robot_states_lost: int = 0  # a paced robot's read_state found no state (its own link)
    robot_gaps: int = 0  # the robot's states paused (paced), and came back
    last_gap_ms: float = 0.0
    overruns: int = 0  # a state more than 1.5 periods after the last (paced) / missed periods
    worst_period_ms: float = 0.0
    saturation_stops: int = 0  # the law saturated for 50 ms: handed to the controlled stop
    clock_backwards: int = 0  # the robot's stamps went back
    clock_jumps: int = 0  # the robot's stamps ran ahead of this node's clock
    worst_command_age_ms: float = 0.0  # the oldest answer that arrived (stale ones included)
    last_stale: str = ""  # when the last stale command came, and how late
    last_error: str = ""
    rtt_s: collections.deque = field(default_factory=lambda: collections.deque(maxlen=2000))
    # each period's work, from its state taken to its torque sent (and, onboard, the next one
    # computed): the budget a paced robot's period leaves (the last 2000)
    work_s: collections.deque = field(default_factory=lambda: collections.deque(maxlen=2000))

    def to_dict(self) -> dict:
        out = {k: v for k, v in self.__dict__.items() if k not in ("rtt_s", "work_s")}
        for name, values in (("rtt_ms", self.rtt_s), ("work_ms", self.work_s)):
            ms = np.array(values) * 1e3
            out[f"{name}_p50"] = float(np.percentile(ms, 50)) if len(ms) else None
            out[f"{name}_p99"] = float(np.percentile(ms, 99)) if len(ms) else None
        out["work_ms_max"] = float(ms.max()) if len(ms) else None
        return out


class RobotTelemetry:
    """The figures of `node` (a `RobotNode`) and their publisher on `wire` (module docstring)."""

    def __init__(self, node, session, wire: Wire):
        self.node = node
        self._pub = session.declare_publisher(wire.telemetry())
        self._next_s = 0.0

    def figures(self) -> dict:
        """What `<ns>/ductbot/link` carries: the counters, the peers heard, the guard's mode,
        the traffic per key, the journal's path."""
        node = self.node
        with node.lock:
            figures = node.counters.to_dict()
        figures["peers_alive"] = node.peers.alive_sorted()
        figures["mode"], figures["mode_reason"] = node.guard.mode, node.guard.reason
        figures["on_release"] = node.guard.on_release
        figures["inbound"] = {name: key.figures() for name, key in node.inbound.items()}
        if node.onboard is not None:
            figures["inbound"]["loop_command"] = node.onboard.inbound.figures()
        figures["journal"] = str(node.journal.path) if node.journal.path else ""
        figures["robot_gap"] = node.robot_gap
        figures["exiting"] = node.exiting
        figures["delay_periods"] = node.delay.periods
        return figures

    def link_figures(self) -> dict:
        """The figures in the shape a console's `ZenohRobot.link_figures` has (for the onboard
        loop's snapshot)."""
        figures = self.figures()
        guard = self.node.guard
        return {
            "link_state": "onboard",
            "last_state_age_s": 0.0,
            "lost_reason": guard.reason if guard.mode == "lost" else "",
            "states_received": figures["states_published"],
            "malformed_states": 0,
            "slowest_answer_ms": None,
            "robot_alive": True,
            "robot": figures,
        }

    def after_period(self) -> None:
        """The guard's mode changes and the keys' floods into the journal; the figures out
        when due."""
        node = self.node
        for mode, reason in node.guard.events:
            node.journal.write("mode", mode=mode, why=reason)
        node.guard.events.clear()
        for name, key in node.inbound.items():
            if key.flooded:
                node.journal.write("flood", key=name, per_s=round(key.per_s),
                                   senders=dict(key.senders.most_common(4)))  # fmt: skip
        now = time.monotonic()
        if now >= self._next_s:
            figures = json.dumps(self.figures())
            self._pub.put(figures)
            recording = getattr(node.robot, "recording", None)  # `RecordedRobot`
            if recording is not None:
                recording.text("link", figures)
            self._next_s = now + TELEMETRY_PERIOD_S
