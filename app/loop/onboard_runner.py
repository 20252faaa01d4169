"""The console's side of the loop on the robot (control placement "onboard"): `OnboardRunner`,
the runner API (`app.loop.runner_api`) for a loop that runs on the robot side
(`app.robot.onboard`): operator commands and a heartbeat go over the wire
(`app.loop.onboard_protocol`), snapshots, history and timing come back in the status."""

from __future__ import annotations

import collections
import dataclasses
import json
import os
import threading
import time
from pathlib import Path

import numpy as np

from app.formats.scenario import Scenario
from app.loop.core import Snapshot
from app.loop.history import HISTORY_RATE_HZ
from app.loop.onboard_protocol import (
    HEARTBEAT_S,
    REFUSAL_SHOWN_S,
    REFUSED,
    STARVED_BEAT_S,
    STATUS_TIMEOUT_S,
    gains_to_dict,
    loop_keys,
    path_to_dict,
    recordings_key,
    snapshot_from_dict,
)
from app.loop.runner_api import ReceivedStatus, RunnerApi
from bridge.clock import Timing
from bridge.wire import encode_control
from controller.exceptions import ControllerError

# zenoh is imported inside `OnboardRunner.__init__`: a console that never puts its loop on the
# robot (and every module importing `app.loop.runner`, the spawned loop process too) skips it


class OnboardRunner(ReceivedStatus, RunnerApi):
    """The runner API (`app.loop.runner`) for a loop that runs on the robot side: commands go over
    the wire, snapshots, history and timing come back in the status."""

    def __init__(self, scenario: Scenario, link, *, history_s: float = 10.0, wait: bool = True):
        import zenoh

        super().__init__(scenario)
        self.link = link
        self.wire = link.wire()
        self.session = link.session()
        command_key, status_key = loop_keys(self.wire)
        self._pub = self.session.declare_publisher(
            command_key, congestion_control=zenoh.CongestionControl.BLOCK, express=True
        )
        self._control = self.session.declare_publisher(
            self.wire.control(), congestion_control=zenoh.CongestionControl.BLOCK, express=True
        )
        self._lock = threading.Lock()
        self._send_lock = threading.Lock()
        self._updated = threading.Condition(self._lock)
        self._snapshot: Snapshot | None = None
        self._timing: dict | None = None
        self.onboard: dict = {}
        self._history = collections.deque(maxlen=int(history_s * HISTORY_RATE_HZ))
        self._status_seq = 0
        self._seq = 0
        self._sender = os.urandom(8).hex()
        self._control_seq = 0
        self._closed = threading.Event()
        self._status_at, self._lost = time.monotonic(), False
        self._refused, self._refused_shown_at = 0, -1e9  # this console's refusals, shown 3 s
        self._sub = self.session.declare_subscriber(status_key, self._on_status)
        self._token = self.session.liveliness().declare_token(
            self.wire.liveliness(f"controller-{self._sender}")
        )
        self._heartbeat = threading.Thread(target=self._beat, name="ductbot-heartbeat", daemon=True)
        self._send("heartbeat")  # takes onboard control: the loop is created on the robot side
        self._heartbeat.start()
        if wait:
            self.wait_started()

    def _beat(self) -> None:
        """The heartbeat, and the robot side judged lost after STATUS_TIMEOUT_S without a status
        — but never by a beat that itself woke late: a console starved for longer than a few
        beats (its process off the CPU, or its GIL held) has its statuses waiting unread, and
        judged at once would declare a live robot side lost. After a late wake the status
        receiver gets two beats to catch up; a robot side really gone is then
        declared at most 40 ms later. The robot side holds the robot on its own rule either
        way (`app.robot.onboard`)."""
        beat_at = judge_from = time.monotonic()
        while not self._closed.wait(HEARTBEAT_S):
            now = time.monotonic()
            if now - beat_at > STARVED_BEAT_S:
                judge_from = now + 2 * HEARTBEAT_S
            beat_at = now
            self._send("heartbeat")
            with self._updated:
                checked = time.monotonic()  # after the send, which may have blocked
                quiet_s = checked - self._status_at
                snapshot = self._snapshot
                quiet = snapshot is not None and quiet_s > STATUS_TIMEOUT_S
                if quiet and checked >= judge_from and not self._lost:
                    self._lost = True
                    link = dict(snapshot.link or {}, link_state="lost")
                    self._snapshot = dataclasses.replace(
                        snapshot,
                        running=False,
                        link=link,
                        error=f"link lost: no status from the robot side for "
                        f"{quiet_s * 1e3:.0f} ms — the robot side holds the robot; Re-arm "
                        "when it is back",
                    )
                    self._updated.notify_all()

    def _on_status(self, sample) -> None:
        try:
            status = json.loads(sample.payload.to_string())
            snapshot = snapshot_from_dict(status["snapshot"])
        except (ValueError, KeyError, TypeError, ControllerError):
            return
        with self._updated:
            self._status_at, self._lost = time.monotonic(), False
            if self._snapshot is not None and snapshot.sim_t_s < self._snapshot.sim_t_s - 0.5:
                self._history.clear()  # a reset
            self._snapshot, self._timing = snapshot, status["timing"]
            self._status_seq, self.onboard = status["status_seq"], status.get("onboard", {})
            driver = self.onboard.get("driver")
            refused = self.onboard.get("refused", 0)
            if self.onboard.get("refused_sender") == self._sender and refused > self._refused:
                self._refused, self._refused_shown_at = refused, time.monotonic()
            if time.monotonic() - self._refused_shown_at < REFUSAL_SHOWN_S:  # on its page too
                self._snapshot = dataclasses.replace(
                    snapshot, error=f"{REFUSED} {self.onboard['last_refused']}"
                )
            elif driver and driver != self._sender:  # say so: this console's commands are refused
                self._snapshot = dataclasses.replace(
                    snapshot, error=f"another console drives the robot ({driver}): this one's "
                    "commands are refused until it leaves"
                )  # fmt: skip
            for row in status["rows"]:
                t, e, tau, xy, xyd, wn, brush = row
                self._history.append(
                    (t, np.array(e), np.array(tau), np.array(xy), np.array(xyd), wn, brush)
                )
            self._updated.notify_all()

    def _send(self, name: str, *args) -> None:
        if name == "estop":  # also to the guard: zero torque the moment it is read
            self._control_seq += 1
            self._control.put(encode_control(name, self._control_seq, 0, self._sender))
        if name in ("record_image", "record_event"):  # no recording with the loop on the robot
            return
        if name == "path":
            args = (path_to_dict(args[0]),)
        elif name == "gains":
            args = (gains_to_dict(args[0]),)
        elif name == "jog":
            args = ([args[0], args[1], *np.asarray(args[2]).tolist()],)
        elif name == "record":  # the span's rosbag2 on the robot side, fetched when it ends
            self._record(args[0])
            return
        elif name in ("disturbance", "payload"):
            with self._lock:
                if self._snapshot is not None:
                    self._snapshot = dataclasses.replace(
                        self._snapshot, error=f"{name}: not with the loop on the robot"
                    )
            return
        payload = {"op": name, "args": args[0] if args else None}
        with self._send_lock:  # numbered and put in one step: the heartbeat thread sends too
            self._seq += 1
            message = {"sender": self._sender, "seq": self._seq, "status_seq": self._status_seq}
            self._pub.put(json.dumps({**message, **payload}))

    fetches_recordings = True  # Record writes on the robot side; `fetched` says where it came
    fetched: dict | None = None

    def _record(self, path) -> None:
        """Record on (`path`: where the console wants it; the rosbag2 comes as
        `<path stem>.rosbag2`) or off (None: fetched in a thread of its own, `fetched`)."""
        self.fetched = None
        if path:
            self._record_to = Path(path).with_suffix(".rosbag2")
            self._send("record_start")
            return
        name = self.onboard.get("recording", {}).get("name")
        target, self._record_to = getattr(self, "_record_to", None), None
        self._send("record_stop")
        if target is not None and name:
            threading.Thread(target=self._fetch, args=(name, target), daemon=True,
                             name="ductbot-fetch-recording").start()  # fmt: skip

    def _fetch(self, name: str, target: Path, timeout_s: float = 60.0) -> None:
        """The robot side's span `name`, file by file (`app.robot.span_recordings`), into
        the directory `target`; `fetched` says where it went, or where it stays and why."""
        deadline = time.monotonic() + timeout_s
        status: dict = {}
        while time.monotonic() < deadline:
            status = self.onboard.get("recording", {})
            if status.get("name") == name and status.get("state") in ("ready", "failed"):
                break
            time.sleep(0.05)
        left = f"left on the robot at {status.get('path', '?')}"
        if status.get("state") != "ready" or status.get("name") != name:
            self.fetched = {"error": f"recording {name}: not ready — {left}"}
            return
        key = f"{recordings_key(self.wire)}/{name}"
        try:
            target.mkdir(parents=True, exist_ok=False)
            for file_name, size in status["files"].items():
                with open(target / file_name, "wb") as out:
                    while out.tell() < size:
                        chunk = self._chunk(f"{key}/{file_name}/{out.tell()}")
                        if not chunk:
                            raise OSError(f"no answer for {file_name} at byte {out.tell()}")
                        out.write(chunk)
        except OSError as error:
            self.fetched = {"error": f"recording {name}: {error} — {left}"}
            return
        self.fetched = {"path": str(target), "files": status["files"]}

    def _chunk(self, key: str) -> bytes:
        for reply in self.session.get(key, timeout=10.0):
            if reply.ok is not None:
                return reply.ok.payload.to_bytes()
        return b""

    def release(self) -> None:
        """Hand the robot back to the node (`OnboardLoop._release`): the loop there ends."""
        self._send("release")

    def wait_started(self, timeout_s: float = 300.0, progress=None) -> None:
        started = time.monotonic()
        with self._updated:
            while self._snapshot is None:
                if progress is not None:
                    progress(time.monotonic() - started)
                if time.monotonic() - started > timeout_s:
                    raise RuntimeError(f"no status from the robot side within {timeout_s:g} s")
                self._updated.wait(timeout=0.2)

    def timing(self) -> Timing:
        with self._lock:
            return Timing(**self._timing)

    def close(self) -> None:
        self._closed.set()
        self._heartbeat.join(timeout=1.0)
        try:
            self._sub.undeclare()
            self._token.undeclare()
        finally:
            self.session.close()
