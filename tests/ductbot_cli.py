"""The installed `ductbot` console script, for the tests that run it as a user would, and
`ductbot robot --sim` in a process of its own (`RobotProcess`; the `robot_process` fixture in
conftest.py)."""

from __future__ import annotations

import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest


def ductbot_command() -> list[str]:
    """The venv's `ductbot` script (beside this interpreter), else the one on PATH."""
    script = Path(sys.executable).with_name("ductbot")
    if script.exists():
        return [str(script)]
    found = shutil.which("ductbot")
    if found is None:
        pytest.fail("the ductbot console script is not installed: pip install -e .")
    return [found]


REPO = Path(__file__).resolve().parents[1]


def scenario_with_duration(name: str, out_dir: Path, duration_s: float) -> str:
    """`app/scenarios/<name>.toml`, `duration_s` [s] of it (longer than its transient), written
    to `out_dir`: the tests run the packaged scenarios shorter than a user does."""
    import re

    text = (REPO / f"app/scenarios/{name}.toml").read_text()
    line = f"duration_s = {duration_s}"
    if re.search(r"(?m)^duration_s\s*=", text):
        text = re.sub(r"(?m)^duration_s\s*=.*$", line, text, count=1)
    else:  # the key goes before the first table
        table = re.search(r"(?m)^\[", text)
        assert table is not None, f"{name}.toml: no table to put duration_s before"
        text = text[: table.start()] + line + "\n\n" + text[table.start() :]
    path = out_dir / f"{name}-{duration_s:g}s.toml"
    path.write_text(text)
    return str(path)


class RobotProcess:
    """`ductbot robot --sim` listening on a free loopback port."""

    def __init__(self, *args: str, duration_s: float = 60.0, port: int | None = None, env=None,
                 scheme: str = "tcp"):  # fmt: skip
        from app.bench.link import free_port

        self.port = port or free_port()
        self.endpoint = f"{scheme}/127.0.0.1:{self.port}"
        self.proc = subprocess.Popen(
            [
                *ductbot_command(),
                "robot",
                "--sim",
                "--listen",
                self.endpoint,
                "--duration",
                str(duration_s),
                *args,
            ],
            cwd=REPO,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        line = self.proc.stdout.readline()  # printed once it serves
        assert "serving" in line, line + self.proc.stderr.read()
        self.banner = line

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGCONT)
            self.proc.kill()
        self.proc.wait(timeout=10)


VIEWER_CAMERA = dict(wxyz=[1.0, 0, 0, 0], position=[0.0, 0, 3], fov=1.0, near=0.01, far=100.0,
                     image_height=720, image_width=1000, look_at=[0.0, 0, 0],
                     up_direction=[0.0, 0, 1])  # fmt: skip


def raw_page(port: int, *, headers=None, origin=None):
    """A page without a browser on a viser server at 127.0.0.1:port: a websocket speaking
    viser's protocol (msgpack), "connected" once its first camera message is in."""
    import msgspec
    import viser
    import websockets.sync.client as ws_client

    ws = ws_client.connect(
        f"ws://127.0.0.1:{port}/", origin=origin or f"http://127.0.0.1:{port}",
        additional_headers=headers or {}, subprotocols=[f"viser-v{viser.__version__}"],
        open_timeout=10, max_size=None,
    )  # fmt: skip
    ws.send(msgspec.msgpack.encode({"type": "ViewerCameraMessage", **VIEWER_CAMERA}))
    return ws
