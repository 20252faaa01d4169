"""The console's camera pane: the front or the brush camera (`robot_description.camera`), or
off, with the frame's age — each page's own choice: a Camera folder per page (viser's
`client.gui`, after its View folder), so one operator's switch changes nobody else's pane. Each
camera some page shows is rendered (or relayed) once and put in the panes of the pages that
chose it; nobody shows one, nothing is rendered.

In-process (the simulated robot here), frames render in a process of their own (spawned: no
interpreter lock shared with the GUI; the control loop has its own process anyway), at up to
CAMERA_FPS and at most RENDER_DUTY of a core (a frame takes ≈ 85 ms on this 2-core machine, so
≈ 4 fps while the robot moves: the camera must not take the core the pages and the console
need), and not at all while the robot is at rest (the picture would be the same; the pane says
"at rest"): a feed thread here sends the latest snapshot's pose, waits for the picture and puts
it in the pane (viser sends it to every page as JPEG). The render process keeps its own coverage
grid from the brush samples the console's `CoverageView` takes, so the dust it draws is gone
where the brush has been.

With a robot over Zenoh the pane shows whatever arrives on the robot's camera topics
(`sensor_msgs/msg/CompressedImage`, `bridge.wire.Wire.camera`): `ductbot robot --sim
--cameras …`, or a real robot's camera bridged to Zenoh; the age is the time since it arrived.
"""

from __future__ import annotations

import multiprocessing as mp
import threading
import time
import warnings

import numpy as np
import viser

CAMERA_FPS = 10.0
RENDER_DUTY = 0.35  # the render process's share of one core, at most (the frame rate follows)
AT_REST_RAD = 1e-6  # a pose closer than this to the last rendered one is not rendered again
CHOICES = ("off", "front", "brush")
CAMERA_ORDER = -998.0  # after the page's View folder (app.console.page_view.VIEW_ORDER)


def _render_main(layout_dict: dict, requests, replies) -> None:
    """The render process: ("render", camera, q, want_jpeg) → (image, render_ms, frame id,
    JPEG bytes or None); ("brush", q) marks the coverage; ("clear",) clears it; None ends."""
    from robot_description import DuctRobot
    from robot_description.camera import CAMERAS, CameraRenderer, encode_jpeg
    from robot_description.coverage import CoverageGrid
    from robot_description.duct import DuctLayout, DuctScene

    scene = DuctScene.build(DuctLayout.from_dict(layout_dict))
    robot = DuctRobot.load()
    coverage = CoverageGrid(scene)
    renderer = CameraRenderer(scene, coverage)
    replies.send(("ready", None))
    while (message := requests.recv()) is not None:
        kind = message[0]
        if kind == "brush":
            coverage.add(robot.brush_position(message[1]))
        elif kind == "clear":
            coverage.clear()
        elif kind == "render":
            _, camera, q, want_jpeg = message
            frame, intrinsics = CAMERAS[camera]
            started = time.perf_counter()
            image = renderer.render(robot.frame_pose(q, frame), intrinsics)
            render_ms = 1e3 * (time.perf_counter() - started)
            jpeg = encode_jpeg(image) if want_jpeg else None  # for the recording
            replies.send(("image", (image, render_ms, frame, jpeg)))


class CameraPane:
    """The Camera folder and its feed (module docstring)."""

    def __init__(self, server: viser.ViserServer, console, remote=None) -> None:
        """remote: (Zenoh session, Wire) of a robot over Zenoh; None: render here."""
        self.console, self._server = console, server
        self.frames = 0
        self.render_ms = 0.0
        self.remote = remote
        self.malformed = 0  # camera payloads that were not a CompressedImage
        self._latest: dict[str, tuple[float, object]] = {}  # camera → (arrival, ImageSample)
        self._subscribers = []
        self._options_lock = threading.Lock()
        self.options = CHOICES  # what a page may choose (a robot's own cameras join it)
        self.default = "front"  # a new page's choice (`choose`)
        self._pages: dict[int, dict] = {}  # client id → its dropdown, age line and image
        self._rendered_q: dict[str, np.ndarray] = {}  # camera → the pose of its last picture
        self._pictures: dict[str, np.ndarray] = {}  # camera → its last picture
        self._choice_lock = threading.Lock()
        self._chosen: dict[int, str] = {}  # client id → its choice, for a page still opening
        server.on_client_connect(self._page_opened)
        server.on_client_disconnect(self._page_closed)
        for client in server.get_clients().values():
            self._page_opened(client)
        self._stop = threading.Event()
        self._process = None
        if remote is not None:
            session, wire = remote
            self._subscribers.append(
                session.declare_subscriber(wire.camera("*", subscribe=True), self._arrived)
            )
            self._thread = threading.Thread(target=self._show_remote, daemon=True,
                                            name="ductbot-camera-feed")  # fmt: skip
            self._thread.start()
            return
        context = mp.get_context("spawn")
        self._requests, child_requests = context.Pipe()
        child_replies, self._replies = context.Pipe()
        self._process = context.Process(
            target=_render_main,
            args=(console.duct.layout.to_dict(), child_requests, child_replies),
            name="ductbot-camera",
            daemon=True,
        )
        self._process.start()
        self._send_lock = threading.Lock()
        self._thread = threading.Thread(target=self._feed, name="ductbot-camera-feed", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------------------ pages
    def _page_opened(self, client: viser.ClientHandle) -> None:
        gui = client.gui
        with self._choice_lock, gui.add_folder("Camera", order=CAMERA_ORDER):
            page = {
                "choice": gui.add_dropdown(
                    "Camera",
                    self.options,
                    initial_value=self._chosen.get(client.client_id, self.default),
                    hint="This page only",
                ),
                "age": gui.add_markdown("camera: starting…"),
                "image": gui.add_image(np.zeros((240, 320, 3), dtype=np.uint8), format="jpeg"),
            }
            self._pages[client.client_id] = page
        choice = page["choice"]
        choice.on_update(lambda _: self._chose(page, str(choice.value)))
        if choice.value == "off":
            self._off([page])

    def _chose(self, page: dict, camera: str) -> None:
        """A page's choice, said at once (the feed's next frame follows)."""
        if camera == "off":
            self._off([page])
        else:
            self._say([page], f"camera **{camera}**: starting…")

    def _page_closed(self, client: viser.ClientHandle) -> None:
        self._pages.pop(client.client_id, None)
        self._chosen.pop(client.client_id, None)

    def choose(self, camera: str, client_id: int | None = None) -> None:
        """Show `camera` on one page, or on every page open now and every page that opens
        later (client_id None)."""
        if camera not in self.options:
            raise ValueError(f"camera must be one of {list(self.options)}, got {camera!r}")
        with self._choice_lock:
            if client_id is None:
                self.default = camera
                self._chosen.clear()
            else:  # a page viser lists may not have its folder yet (`_page_opened` reads this)
                self._chosen[client_id] = camera
            for cid, page in list(self._pages.items()):
                if client_id in (None, cid):
                    page["choice"].value = camera

    def choices(self) -> dict[str, list[dict]]:
        """camera → the pages (their handles) that show it now, "off" included."""
        wanted: dict[str, list[dict]] = {}
        for page in list(self._pages.values()):
            wanted.setdefault(page["choice"].value, []).append(page)
        return wanted

    @staticmethod
    def _say(pages, text: str) -> None:
        with warnings.catch_warnings():  # a page closing meanwhile: viser warns, nothing lost
            warnings.simplefilter("ignore", UserWarning)
            for page in pages:
                page["age"].content = text

    @staticmethod
    def _show(pages, picture, camera: str | None = None) -> None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            for page in pages:
                page["image"].visible = True
                page["image"].image = picture
                page["shown"] = camera

    def _off(self, pages) -> None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            for page in pages:
                page["image"].visible = False
                page["shown"] = None
        self._say(pages, "camera: off")

    def _send(self, message) -> None:
        if self._process is None:
            return
        with self._send_lock:
            self._requests.send(message)

    def _arrived(self, sample) -> None:
        """A frame from the robot, on any camera's key: the dropdown offers every camera that
        has sent one (a real robot's cameras are named by its team)."""
        from bridge.wire import Wire, WireError, decode_compressed_image

        camera = Wire.camera_name(str(sample.key_expr))
        try:
            if camera is None:
                raise WireError(f"not a camera key: {sample.key_expr}")
            self._latest[camera] = (
                time.monotonic(),
                decode_compressed_image(sample.payload.to_bytes()),
            )
        except WireError:
            self.malformed += 1
            return
        with self._options_lock:
            if camera not in self.options:
                self.options = (*self.options, camera)
                for page in list(self._pages.values()):
                    page["choice"].options = self.options

    def _show_remote(self) -> None:
        """Put the newest frame of the chosen camera in the pane (decoded here: Pillow)."""
        import io

        from PIL import Image

        shown: dict[str, object] = {}  # camera → the frame its pages show
        pictures: dict[str, object] = {}
        while not self._stop.wait(1.0 / CAMERA_FPS):
            for camera, pages in self.choices().items():
                if camera == "off":
                    self._off(pages)
                    continue
                arrival, frame = self._latest.get(camera, (None, None))
                if frame is None:
                    self._say(pages, f"camera **{camera}**: no frames from the robot (yet)")
                    continue
                if frame is not shown.get(camera):
                    try:
                        pictures[camera] = np.asarray(
                            Image.open(io.BytesIO(frame.data)).convert("RGB")
                        )
                    except Exception as error:  # a robot's bad JPEG must not stop the pane
                        self._say(pages, f"camera **{camera}**: undecodable frame ({error})")
                        continue
                    shown[camera] = frame
                    self.frames += 1
                    if self._recording():
                        kind = "png" if "png" in frame.format else "jpeg"
                        self.console.runner.record_image(camera, frame.frame_id, kind, frame.data)
                self._show(pages, pictures[camera])
                age_ms = 1e3 * (time.monotonic() - arrival)
                self._say(pages, f"camera **{camera}** (from the robot) · frame {self.frames} · "
                          f"{age_ms:.0f} ms since it arrived")  # fmt: skip

    def latest_frames(self) -> dict:
        """camera → (arrival [s, monotonic], ImageSample): the newest frame of each of the
        robot's cameras (a robot over Zenoh; empty in-process)."""
        return dict(self._latest)

    def _recording(self) -> bool:
        """Whether the console's loop writes a recording (the frames shown go into it)."""
        runner = getattr(self.console, "runner", None)
        return runner is not None and runner.snapshot().recording

    def brush(self, q) -> None:
        """A brush sample for the render process's coverage (the console's coverage takes the
        same samples)."""
        self._send(("brush", np.asarray(q, dtype=float)))

    def clear(self) -> None:
        self._send(("clear",))
        self._rendered_q.clear()  # the dust is back: every camera's picture is stale

    def _feed(self) -> None:
        if not self._replies.poll(60.0):
            self._say(list(self._pages.values()), "camera: the render process did not start")
            return
        self._replies.recv()
        while not self._stop.is_set():
            started = time.monotonic()
            wanted = self.choices()
            self._off(wanted.pop("off", []))
            if not wanted:  # nobody looks: no rendering (≈ 0.7 core at 10 fps)
                self._stop.wait(0.2)
                continue
            snapshot = self.console.runner.snapshot()
            state = snapshot.state
            q = np.array([*state.base_pose, *state.q1[2:]])
            render_s = 0.0
            for camera, pages in sorted(wanted.items(), key=lambda item: item[0]):
                last = self._rendered_q.get(camera)
                if last is not None and np.max(np.abs(q - last)) < AT_REST_RAD:
                    self._say(pages, f"camera **{camera}** · frame {self.frames} · robot at rest")
                    for page in pages:  # a page that opened since has its picture too
                        if page.get("shown") != camera:
                            self._show([page], self._pictures[camera], camera)
                    continue
                self._send(("render", camera, q, snapshot.recording))
                if not self._replies.poll(5.0):
                    self._say(pages, "camera: no frame for 5 s")
                    continue
                _, (picture, render_ms, frame_id, jpeg) = self._replies.recv()
                self._rendered_q[camera] = q
                self._pictures[camera] = picture
                self._show(pages, picture, camera)
                if jpeg is not None:
                    self.console.runner.record_image(camera, frame_id, "jpeg", jpeg)
                self.frames += 1
                self.render_ms = render_ms
                render_s += 1e-3 * render_ms
                age_ms = 1e3 * (time.monotonic() - started)
                self._say(pages, f"camera **{camera}** · frame {self.frames} · {age_ms:.0f} ms "
                          f"old (render {render_ms:.0f} ms)")  # fmt: skip
            spent_s = time.monotonic() - started
            idle_s = max(1.0 / CAMERA_FPS - spent_s, render_s * (1.0 / RENDER_DUTY - 1.0))
            self._stop.wait(idle_s)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        for subscriber in self._subscribers:
            subscriber.undeclare()
        if self._process is None:
            return
        try:
            self._send(None)
        except (BrokenPipeError, OSError):
            pass
        self._process.join(timeout=2.0)
        if self._process.is_alive():
            self._process.kill()
