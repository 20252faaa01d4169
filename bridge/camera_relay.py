"""The agent's camera relay: a real robot's cameras, bridged to its own Zenoh (zenoh-bridge-ros2dds
or rmw_zenoh), reach the consoles on the agent's console session.

The agent keeps its two sessions apart (`app.robot.node`): a console never reaches the robot's
topics, so nothing the robot's bridge publishes reaches a console unless the agent passes it on.
This relay subscribes to every camera on the robot's side (`Wire.camera("*")`,
`<ns>/camera/<name>/image_raw/compressed`, any profile) and puts each frame, as it came
(`sensor_msgs/msg/CompressedImage` bytes, not decoded: the console decodes and checks them), on
the same camera's key of the console side — at most `max_fps` frames a second per camera (a
robot's camera at 30 fps should not fill the operator's link; the newest frame goes, the
ones between are dropped and counted), none larger than `MAX_IMAGE_BYTES`.

zenoh-bridge-ros2dds publishes a ROS camera topic from its own session, so the agent connected
to it hears it; a camera node that is a Zenoh peer of its own needs its endpoint in the agent's
`--connect` too (Zenoh peers do not route for each other).
"""

from __future__ import annotations

import threading
import time

from bridge.wire import MAX_IMAGE_BYTES, Wire


class CameraRelay:
    def __init__(self, robot_session, robot_wire: Wire, console_session, console_wire: Wire,
                 *, max_fps: float = 10.0):  # fmt: skip
        if not (0.0 < max_fps <= 120.0):
            raise ValueError(f"camera max_fps must be in (0, 120], got {max_fps!r}")
        self._console_session, self._console_wire = console_session, console_wire
        self._min_interval_s = 1.0 / max_fps
        self._publishers: dict[str, object] = {}
        self._last_sent: dict[str, float] = {}
        self._lock = threading.Lock()
        self.forwarded = 0
        self.dropped_rate = 0  # frames between two that went (max_fps)
        self.refused = 0  # not a camera key, or larger than MAX_IMAGE_BYTES
        self._subscriber = robot_session.declare_subscriber(
            robot_wire.camera("*", subscribe=True), self._arrived
        )

    def _arrived(self, sample) -> None:
        name = Wire.camera_name(str(sample.key_expr))
        payload = sample.payload
        if name is None or len(payload) > MAX_IMAGE_BYTES:
            with self._lock:
                self.refused += 1
            return
        now = time.monotonic()
        with self._lock:
            if now - self._last_sent.get(name, -1e9) < self._min_interval_s:
                self.dropped_rate += 1
                return
            self._last_sent[name] = now
            publisher = self._publishers.get(name)
            if publisher is None:
                publisher = self._publishers[name] = self._console_session.declare_publisher(
                    self._console_wire.camera(name)
                )
            self.forwarded += 1
        publisher.put(payload.to_bytes())

    def counters(self) -> dict:
        with self._lock:
            return {"forwarded": self.forwarded, "dropped_rate": self.dropped_rate,
                    "refused": self.refused, "cameras": sorted(self._publishers)}  # fmt: skip

    def close(self) -> None:
        self._subscriber.undeclare()
        with self._lock:
            for publisher in self._publishers.values():
                publisher.undeclare()
            self._publishers.clear()
