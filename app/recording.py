"""MCAP logs of the control loop, readable by Foxglove, PlotJuggler and the `mcap` library.

One JSON message per control period on the topic `/ductbot/control` (schema below, JSON Schema,
so Foxglove shows field names and PlotJuggler flattens the arrays into per-joint series). Log
time = simulation or loop time [ns]. Vectors are in q1 order (θL, θR, θ1, θ2, θ3) except q, dq
(x, y, θ, θ1, θ2, θ3).
"""

from __future__ import annotations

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

    def close(self) -> None:
        if self._file.closed:
            return
        self._writer.finish()
        self._file.close()

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
