"""MCAP logs of the control loop, readable by Foxglove, PlotJuggler and the `mcap` library.

One JSON message per control period on the topic `/ductbot/control` (schema below, JSON Schema,
so Foxglove shows field names and PlotJuggler flattens the arrays into per-joint series). Log
time = simulation or loop time [ns]. Vectors are in q1 order (θL, θR, θ1, θ2, θ3) except q, dq
(x, y, θ, θ1, θ2, θ3). The console's recording carries the camera frames too (`write_image`,
topic `/ductbot/camera/<name>`, schema `foxglove.CompressedImage`).
"""

from __future__ import annotations

import base64
import json
from pathlib import Path

import numpy as np
from mcap.writer import CompressionType, Writer

TOPIC = "/ductbot/control"
SCHEMA_NAME = "ductbot.ControlTick"

_VECTOR6 = ("q", "dq")
_VECTOR5 = ("q1", "dq1", "q1d", "dq1d", "ddq1d", "e", "x2", "tau", "f_hat", "d_hat")
SCHEMA = {
    "title": SCHEMA_NAME,
    "type": "object",
    "properties": {
        "t": {"type": "number", "description": "time [s]"},
        **{
            k: {"type": "array", "items": {"type": "number"}, "minItems": 6, "maxItems": 6}
            for k in _VECTOR6
        },
        **{
            k: {"type": "array", "items": {"type": "number"}, "minItems": 5, "maxItems": 5}
            for k in _VECTOR5
        },
        "weight_norm": {"type": "number", "description": "‖Ŵ‖ (Frobenius)"},
        "saturated": {"type": "array", "items": {"type": "boolean"}},
    },
}
FIELDS = ("t", *_VECTOR6, *_VECTOR5, "weight_norm", "saturated")

# Camera frames: Foxglove's own `foxglove.CompressedImage` (its JSON form: bytes as base64), one
# topic per camera, so Foxglove's Image panel shows them beside the control plots.
IMAGE_TOPIC = "/ductbot/camera/{name}"
IMAGE_SCHEMA_NAME = "foxglove.CompressedImage"
IMAGE_SCHEMA = {
    "title": IMAGE_SCHEMA_NAME,
    "type": "object",
    "properties": {
        "timestamp": {
            "type": "object",
            "properties": {
                "sec": {"type": "integer", "minimum": 0},
                "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
            },
        },
        "frame_id": {"type": "string"},
        "data": {"type": "string", "contentEncoding": "base64"},
        "format": {"type": "string"},
    },
}


class McapRecorder:
    """Write control ticks to an MCAP file. Use as a context manager."""

    def __init__(self, path: str | Path, *, metadata: dict[str, str] | None = None):
        self.path = Path(path)
        self._file = open(self.path, "wb")
        self._writer = Writer(self._file, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library="ductbot")
        schema_id = self._writer.register_schema(
            SCHEMA_NAME, "jsonschema", json.dumps(SCHEMA).encode()
        )
        self._channel = self._writer.register_channel(TOPIC, "json", schema_id)
        if metadata:
            self._writer.add_metadata("ductbot", {k: str(v) for k, v in metadata.items()})
        self._sequence = 0
        self.count = 0
        self.images = 0
        self._image_channels: dict[str, int] = {}
        self._image_schema_id = None
        self._event_channel = None
        self.events = 0

    def write(self, record: dict) -> None:
        """record: FIELDS → numbers / sequences."""
        t_ns = round(record["t"] * 1e9)
        payload = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in record.items()}
        self._writer.add_message(
            self._channel,
            log_time=t_ns,
            publish_time=t_ns,
            data=json.dumps(payload, separators=(",", ":")).encode(),
            sequence=self._sequence,
        )
        self._sequence += 1
        self.count += 1

    def write_image(self, camera: str, t_s: float, jpeg: bytes, frame_id: str = "",
                    image_format: str = "jpeg") -> None:  # fmt: skip
        """One camera frame at loop time t_s [s] on `IMAGE_TOPIC` (a channel per camera)."""
        if self._image_schema_id is None:
            self._image_schema_id = self._writer.register_schema(
                IMAGE_SCHEMA_NAME, "jsonschema", json.dumps(IMAGE_SCHEMA).encode()
            )
        channel = self._image_channels.get(camera)
        if channel is None:
            channel = self._image_channels[camera] = self._writer.register_channel(
                IMAGE_TOPIC.format(name=camera), "json", self._image_schema_id
            )
        t_ns = max(0, round(t_s * 1e9))
        payload = {
            "timestamp": {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000},
            "frame_id": frame_id,
            "data": base64.b64encode(jpeg).decode("ascii"),
            "format": image_format,
        }
        data = json.dumps(payload).encode()
        self._writer.add_message(
            channel, log_time=t_ns, publish_time=t_ns, data=data, sequence=self.images
        )
        self.images += 1

    def write_event(self, t_s: float, line: str) -> None:
        """An audit line (`app.loop.audit`, JSON text) at loop time t_s on `/ductbot/audit`."""
        if self._event_channel is None:
            schema = self._writer.register_schema(
                "ductbot.AuditEvent", "jsonschema",
                json.dumps({"title": "ductbot.AuditEvent", "type": "object"}).encode(),
            )  # fmt: skip
            self._event_channel = self._writer.register_channel("/ductbot/audit", "json", schema)
        t_ns = max(0, round(t_s * 1e9))
        self._writer.add_message(self._event_channel, log_time=t_ns, publish_time=t_ns,
                                 data=line.encode(), sequence=self.events)  # fmt: skip
        self.events += 1

    def close(self) -> None:
        if self._file.closed:
            return
        self._writer.finish()
        self._file.close()

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
