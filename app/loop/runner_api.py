"""The commands every loop runner offers — `app.loop.runner`'s thread and process runners and
`app.loop.onboard_runner.OnboardRunner` (the loop on the robot side) — in one place: each implements
`_send` and the reads (`snapshot`, `history`, `timing`). Gains and a controller change are checked
for sampled-data stability (`GainsChecker`) in the caller's process before they are sent: a refused
set never reaches the loop."""

from __future__ import annotations

import numpy as np

from app.formats.scenario import Scenario
from app.loop.assembly import GainsChecker
from app.loop.core import CONTROLLERS
from app.loop.history import history_arrays
from controller.gains import Gains
from controller.stability import StabilityReport, require_stable


class RunnerApi:
    """The commands every runner offers; subclasses implement `_send` and the reads."""

    def __init__(self, scenario: Scenario):
        self.scenario = scenario
        self.rate_hz = scenario.rate_hz
        self.checker = GainsChecker(scenario)

    def start(self) -> None:
        self._send("start")

    def pause(self) -> None:
        self._send("pause")

    def stop(self) -> None:
        """Stop (IEC 60204-1 category 2: held with power): wheels brake, the arm holds against
        gravity, until Start (which resumes the reference from where it stopped)."""
        self._send("stop")

    def estop(self) -> None:
        """E-STOP (category 0): zero torque, latched until `reset()` (a re-arm leaves it)."""
        self._send("estop")

    def reset(self) -> None:
        """Initial state, paused, e-stop cleared, weights zeroed."""
        self._send("reset")

    def set_gains(self, gains: Gains) -> StabilityReport:
        """Check, then swap in at the next tick; UnstableGains (old gains kept) if refused."""
        report = require_stable(self.checker.check(gains, self.snapshot().controller))
        self._send("gains", gains)
        return report

    def set_controller(self, name: str) -> None:
        if name not in CONTROLLERS:
            raise ValueError(f"controller must be one of {list(CONTROLLERS)}, got {name!r}")
        require_stable(self.checker.check(self.snapshot().gains, name))
        self._send("controller", name)

    def set_disturbance(self, on: bool) -> None:
        self._send("disturbance", bool(on))

    def set_payload(self, payload_kg: float) -> None:
        if not (np.isfinite(payload_kg) and 0.0 <= payload_kg <= 20.0):
            raise ValueError(f"payload_kg must be in [0, 20] kg, got {payload_kg}")
        self._send("payload", float(payload_kg))

    def reset_weights(self) -> None:
        self._send("reset_weights")

    def run_path(self, path, network=None) -> None:
        """Switch to a planned path (`controller.planning.PlannedPath`, planned from the robot's
        state now), blended in over PATH_BLEND_S; `network` the RBF centres along it."""
        self._send("path", path, network)

    def teleop(self) -> None:
        """Switch to teleoperation (at rest until `jog`)."""
        self._send("teleop")

    def jog(self, forward_mps: float, turn_radps: float, brush_mps) -> None:
        """The latest hold-to-move command; the loop stops 200 ms after the last one."""
        values = [float(forward_mps), float(turn_radps), *(float(b) for b in brush_mps)]
        if len(values) != 5 or not np.all(np.isfinite(values)):
            raise ValueError(f"jog must be finite (forward, turn, brush (3,)), got {values}")
        self._send("jog", values[0], values[1], np.array(values[2:]))

    def jog_stop(self) -> None:
        self._send("jog_stop")

    def rearm(self) -> None:
        """After a lost link: command the remote robot again from its next state."""
        self._send("rearm")

    def set_recording(self, path) -> None:
        """Write the headless MCAP log to `path` from now on; None stops."""
        self._send("record", str(path) if path else None)

    def record_event(self, line: str) -> None:
        """An audit line (`app.loop.audit`) into the recording, if one is being written."""
        self._send("record_event", str(line))

    def record_image(self, camera: str, frame_id: str, image_format: str, data: bytes) -> None:
        """A camera frame (JPEG or PNG bytes) into the recording, if one is being written, at
        the loop's time."""
        self._send("record_image", camera, frame_id, image_format, bytes(data))


class ReceivedStatus:
    """The reads of a runner whose loop reports from elsewhere (another process, the robot
    side): the latest `_snapshot` and the `_history` rows, under `_lock`, with `_updated` (a
    Condition on it) notified on each report."""

    def wait_for(self, predicate, timeout: float = 5.0):
        """Block until a snapshot satisfies `predicate` (for tests and the console)."""
        with self._updated:
            if not self._updated.wait_for(lambda: predicate(self._snapshot), timeout=timeout):
                s = self._snapshot  # None until the loop's first report
                where = (
                    "no report from the loop yet"
                    if s is None
                    else (
                        f"it is at sim {s.sim_t_s:.3f} s, running {s.running}, error {s.error!r}, "
                        f"link {(s.link or {}).get('link_state', '-')}"
                    )
                )
                raise TimeoutError(
                    f"the loop did not reach the expected state in {timeout:g} s; {where}"
                )
            return self._snapshot

    def snapshot(self):
        with self._lock:
            return self._snapshot

    def history(self) -> dict[str, np.ndarray]:
        with self._lock:
            rows = list(self._history)
        return history_arrays(rows)
