"""The console in a real browser: headless Chromium driven by Playwright, against the real
console (viser server + control loop process). Without a Chromium these tests skip with the
reason; CI sets DUCTBOT_REQUIRE_BROWSER=1, which turns a missing Chromium into a failure."""

from __future__ import annotations

import contextlib
import re
import time

import numpy as np
import pytest

from app.bench.live import LAUNCH_ARGS
from app.console.console import Console
from app.formats.scenario import load_scenario
from robot_description.duct import DuctScene, default_layout

pytestmark = pytest.mark.browser


@pytest.fixture(scope="module")
def console(chromium):
    from app.console.admission import PageAdmission, open_server

    admission = PageAdmission(token=PageAdmission.new_token())
    server, url = open_server("127.0.0.1", 0, admission, label="ductbot")
    app = Console(server, load_scenario("paper"), DuctScene.build(default_layout()),
                  admission=admission)  # fmt: skip
    admission.audit = app.audit
    # pages open with the 3D view off (software WebGL on two cores: the scene costs a third of
    # Chromium's CPU and most of the console's display work); a test that looks at the scene
    # asks for it (`scene_shown`)
    app.views.default_3d = False
    yield app, url  # the URL with its token, as `ductbot serve` prints it
    app.close()
    server.stop()


@pytest.fixture(scope="module")
def browser(chromium):
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        instance = p.chromium.launch(executable_path=chromium, args=LAUNCH_ARGS)
        yield instance
        instance.close()


@contextlib.contextmanager
def scene_shown(app):
    """Pages opened meanwhile show the 3D view (the module's pages do not)."""
    app.views.default_3d = True
    try:
        yield
    finally:
        app.views.default_3d = False


def open_console(browser, url):
    page = browser.new_page(viewport={"width": 1000, "height": 720})
    try:
        page.goto(url)
        page.get_by_role("button", name="E-STOP", exact=True).wait_for(timeout=60_000)
    except BaseException:
        page.close()  # a page left open would be the next test's "earlier page"
        raise
    return page


def shows(page, text: str) -> bool:
    """Whether `text` is on the page and visible (polled from here: a page busy rendering
    answers a Playwright `wait_for` late)."""
    found = page.get_by_text(text, exact=False)
    return found.count() > 0 and found.first.is_visible()


def wait_until(predicate, timeout=15.0, what="condition"):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def test_page_connects_and_webgl_draws_the_robot(console, browser):
    app, url = console
    with scene_shown(app):
        page = open_console(browser, url)
    try:
        page.get_by_text("ductbot", exact=True).first.wait_for()
        page.wait_for_function(
            "() => window.__viserMutable?.nodeRefFromName?.['/robot'] != null", timeout=30_000
        )
        page.wait_for_function(
            "() => (window.__viserTestpoints?.rendererInfo?.render?.triangles ?? 0) > 1000",
            timeout=30_000,
        )
        assert len(app.server.get_clients()) >= 1
    finally:
        page.close()


def test_estop_in_the_browser_zeroes_torque_within_a_period_and_latches(console, browser):
    app, url = console
    page = open_console(browser, url)
    try:
        page.get_by_role("button", name="Start", exact=True).click()
        wait_until(
            lambda: app.runner.snapshot().sim_t_s > 0.5 and app.runner.snapshot().tau_cmd_Nm.any(),
            what="the loop to run",
        )
        page.get_by_role("button", name="E-STOP", exact=True).click()
        snapshot = wait_until(lambda: (s := app.runner.snapshot()).estopped and s, what="e-stop")
        np.testing.assert_array_equal(snapshot.tau_cmd_Nm, np.zeros(5))
        # Within one control period of the command reaching the loop's process.
        assert snapshot.estop_latency_s <= 1.0 / app.runner.rate_hz + 0.5e-3
        page.get_by_text("E-STOPPED", exact=False).wait_for()
        page.get_by_role("button", name="Start", exact=True).click()
        time.sleep(0.3)
        later = app.runner.snapshot()
        assert later.estopped and later.sim_t_s == pytest.approx(snapshot.sim_t_s)
        np.testing.assert_array_equal(later.tau_cmd_Nm, np.zeros(5))
        page.get_by_role("button", name="Reset", exact=True).click()
        wait_until(lambda: not app.runner.snapshot().estopped, what="reset")
    finally:
        page.close()


def _slider_thumb(page, handle):
    return page.locator(f'[id="{handle._impl.uuid}"] [role="slider"]')


def test_moving_a_lambda_slider_changes_the_loops_gains_and_other_browsers_see_it(console, browser):
    app, url = console
    first, second = open_console(browser, url), open_console(browser, url)
    try:
        page_folder = first.get_by_text("Λ per joint", exact=True)
        page_folder.click()
        second.get_by_text("Λ per joint", exact=True).click()
        slider = app.sliders.Lambda[0]
        before = float(app.runner.snapshot().gains.Lambda[0])
        thumb = _slider_thumb(first, slider)
        thumb.focus()
        for _ in range(10):
            thumb.press("ArrowRight")
        expected = round(before + 10 * 0.01, 6)
        wait_until(
            lambda: abs(app.runner.snapshot().gains.Lambda[0] - expected) < 1e-9,
            what="the loop to use the new Λ",
        )
        other = _slider_thumb(second, slider)
        wait_until(
            lambda: abs(float(other.get_attribute("aria-valuenow")) - expected) < 1e-6,
            what="the second browser to show the new Λ",
        )
    finally:
        first.close()
        second.close()


def test_a_gain_outside_its_slider_never_reaches_the_loop(console):
    """A value for a gain's slider that is not a finite number inside the slider's range — nan,
    inf, beyond either end: what viser's `float()` makes of what any client sends (its number
    box beside the slider clamps what a page types) — is refused naming the slider and its
    range; the loop keeps its gains and the slider is put back to them."""
    app, _ = console
    _fresh(app)
    alpha = app.sliders.alpha
    in_use = app.runner.snapshot().gains
    try:
        for sent in (float("nan"), float("inf"), 41.0, 0.5):
            alpha.value = sent  # viser calls the panel's callback here, as for a client's
            assert f"α (1/s) must be a number in [1, 40], got {sent!r}" in app.gains.message.content
            assert app.runner.snapshot().gains == in_use and alpha.value == in_use.alpha
        alpha.value = 20.0  # inside: applied through the stability check as ever
        app.runner.wait_for(lambda s: s.gains.alpha == 20.0, timeout=10)
    finally:
        app.gains.apply(app.scenario.gains)


PLOT_STATE = """() => Object.values(window.__viserTestpoints?.uplots ?? {}).map(u => {
    const c = u.chart, x = c.data[0];
    return {n: x.length, first: x[0], last: x[x.length - 1], min: c.scales.x.min,
            max: c.scales.x.max};
})"""


def test_plots_advance_and_their_x_scale_covers_the_data_on_every_load(console, browser):
    app, url = console
    app.runner.start()
    wait_until(lambda: len(app.runner.history()["t"]) > 50, what="history")
    for load in range(3):
        page = open_console(browser, url)
        try:
            page.wait_for_function(
                "() => Object.keys(window.__viserTestpoints?.uplots ?? {}).length >= 4",
                timeout=30_000,
            )
            time.sleep(1.5)
            first = page.evaluate(PLOT_STATE)
            time.sleep(1.0)
            later = page.evaluate(PLOT_STATE)
            for a, b in zip(first, later, strict=True):
                assert b["n"] > 10, (load, b)
                assert b["last"] > a["last"], (load, "plot did not advance", a, b)
                assert b["min"] is not None and b["max"] is not None, (load, b)
                assert b["min"] <= b["first"] + 1e-6 and b["max"] >= b["last"] - 0.2, (load, b)
        finally:
            page.close()


def _screen_point(client, canvas_box, p_world):
    """Pixel (x, y) of a world point in the client's view: the camera pose as the client
    reports it (viser: OpenCV convention, +z forward, +y down) and its vertical fov."""
    camera = client.camera
    w, x, y, z = camera.wxyz
    R = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
    p_cam = R.T @ (np.asarray(p_world, dtype=float) - np.asarray(camera.position))
    focal_px = canvas_box["height"] / 2 / np.tan(camera.fov / 2)
    return (
        canvas_box["x"] + canvas_box["width"] / 2 + focal_px * p_cam[0] / p_cam[2],
        canvas_box["y"] + canvas_box["height"] / 2 + focal_px * p_cam[1] / p_cam[2],
    )


def _fresh(app):
    # the pages of the test before are gone first: a page in control that closes while the
    # robot moves stops it (`app.console.control`), and that must not land in this test
    wait_until(lambda: not app.server.get_clients() and not app.gate._pages, timeout=20,
               what="earlier pages closed")  # fmt: skip
    with app.gate._lock:  # and the disconnect handler done with them (it holds the lock)
        pass
    app.reset()  # what the Reset button does: paused, at the start, paper reference
    app.sketch._clear()
    wait_until(lambda: app.runner.snapshot().sim_t_s == 0.0, what="reset")


def test_three_clicks_on_the_floor_become_waypoints_and_the_robot_drives_through_them(
    console, browser
):
    app, url = console
    _fresh(app)
    with scene_shown(app):
        page = open_console(browser, url)
    try:
        page.wait_for_function(
            "() => window.__viserMutable?.nodeRefFromName?.['/duct'] != null", timeout=30_000
        )
        client = wait_until(lambda: list(app.server.get_clients().values())[-1], what="client")
        client.camera.position = (0.55, -0.9, 1.4)  # above and beside the first straight
        client.camera.look_at = (0.55, 0.0, 0.0)
        client.camera.up_direction = (0.0, 0.0, 1.0)
        time.sleep(1.5)  # the client applies the pose and reports it back
        page.get_by_label("Sketch mode").check()  # its folder is open by default
        wait_until(lambda: app.sketch.mode.value, what="sketch mode on")
        canvas = page.locator("canvas").first.bounding_box()
        wanted = [(0.35, 0.06), (0.6, -0.05), (0.85, 0.04)]
        for k, (x, y) in enumerate(wanted):
            before = app.sketch.clicks
            page.mouse.click(*_screen_point(client, canvas, (x, y, 0.0)))
            wait_until(lambda b=before: app.sketch.clicks > b, timeout=30, what=f"click {k}")
        placed = np.array(app.sketch.points.lists()[0])
        assert placed.shape == (3, 2), app.sketch.message.content
        np.testing.assert_allclose(placed, wanted, atol=0.01)
        page.wait_for_function(
            "() => window.__viserMutable?.nodeRefFromName?.['/sketch/waypoint/2'] != null",
            timeout=30_000,
        )

        page.get_by_role("button", name="Run path", exact=True).click()
        wait_until(lambda: app.runner.snapshot().reference_kind == "path", what="path running")
        nearest = np.full(3, np.inf)

        def done():
            s = app.runner.snapshot()
            d = np.linalg.norm(placed - s.state.base_pose[:2], axis=1)
            nearest[:] = np.minimum(nearest, d)
            return s.path_progress >= 1.0 and s

        end = wait_until(done, timeout=60, what="the path to finish")
        time.sleep(0.5)
        assert np.all(nearest < 0.02), nearest  # it drove through every waypoint
        assert end.brush_max_error_m < 0.015
    finally:
        page.close()


def test_teleop_moves_while_held_and_stops_on_release(console, browser):
    app, url = console
    _fresh(app)
    app.select_reference("teleop")  # from rest: nothing moves until a button is held
    app.runner.start()
    page = open_console(browser, url)
    try:
        page.get_by_text("Teleop", exact=True).click()
        button = page.get_by_role("button", name="Forward", exact=True)
        button.hover()
        page.mouse.down()
        moving = wait_until(
            lambda: (
                (s := app.runner.snapshot()).reference_kind == "teleop"
                and s.ref_dq1d[0] > 0.5
                and s
            ),
            timeout=30,
            what="the jogged reference to move",
        )
        assert moving.ref_dq1d[0] == pytest.approx(moving.ref_dq1d[1])  # straight ahead
        time.sleep(0.5)
        released = time.monotonic()
        page.mouse.up()  # returns once the (busy, software-rendered) page took the event
        wait_until(
            lambda: not np.any(app.runner.snapshot().ref_dq1d), timeout=10, what="stop on release"
        )
        stopped_after_s = time.monotonic() - released
        at_rest = app.runner.snapshot().state.base_pose.copy()
        time.sleep(0.5)
        assert not np.any(app.runner.snapshot().ref_dq1d)  # and it stays stopped
        print(f"teleop: reference at rest {stopped_after_s:.2f} s after the release")
        assert np.linalg.norm(app.runner.snapshot().state.base_pose[:2] - at_rest[:2]) < 0.01
    finally:
        page.close()


def test_a_first_start_says_what_it_does_from_the_first_moment_and_start_moves_the_robot(
    browser, tmp_path
):
    """`ductbot serve` on an empty compile cache, a page opened as soon as the port is: the
    page shows a status before the controls exist (never an empty scene), then the controls
    with the engine named (Python while the compile runs in the background); Start moves the
    robot at once."""
    import os
    import re
    import subprocess
    import sys
    from pathlib import Path

    script = Path(sys.executable).with_name("ductbot")
    process = subprocess.Popen(
        [str(script), "serve", "--port", "0"],
        cwd=Path(__file__).resolve().parents[1],
        env={**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba")},
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    page = browser.new_page(viewport={"width": 1000, "height": 720})
    try:
        for line in process.stdout:
            if "starting…" in line:
                break
        url = re.search(r"(http://\S+)", line).group(1)
        page.goto(url)
        page.get_by_text(re.compile("starting the (console|control loop)|PAUSED")).wait_for(
            timeout=30_000
        )
        page.get_by_text("compiling the control code in the background", exact=False).wait_for(
            timeout=60_000
        )
        assert page.get_by_text("engine Python", exact=False).count() >= 1
        page.get_by_role("button", name="Start", exact=True).click()
        try:
            page.wait_for_function(
                r"""() => {
                    const m = document.body.innerText.match(/RUNNING[\s\S]*?sim ([\d.]+) s/);
                    return m && parseFloat(m[1]) > 0.2; }""",
                timeout=30_000,
                polling=250,  # innerText forces a layout: not at every frame of a busy page
            )
        except Exception as error:  # say what the page said instead
            text = page.evaluate("() => document.body.innerText")
            raise AssertionError(
                f"the robot did not move after Start; the page: {text[:1500]!r}"
            ) from error
        page.get_by_role("button", name="E-STOP", exact=True).click()
        page.get_by_text("E-STOPPED", exact=False).wait_for(timeout=10_000)
    finally:
        page.close()
        process.terminate()
        process.wait(timeout=20)


def test_space_e_stops_from_anywhere_on_the_page_and_keys_drive(console, browser):
    """The keyboard (`app.console.hotkeys`): Space on the page — with focus on the body, and
    with focus on a slider in a folder — e-stops the running loop; Enter after Reset starts it;
    ↑ in teleop moves a short step that stops by itself."""
    app, url = console
    _fresh(app)
    page = open_console(browser, url)
    try:
        page.get_by_text("Keys:", exact=False).first.wait_for()
        for focus in ("body", "slider"):
            app.runner.start()
            wait_until(lambda: app.runner.snapshot().running, what="the loop to run")
            if focus == "slider":
                page.get_by_role("slider").first.focus()
            else:
                page.locator("body").click(position={"x": 5, "y": 700})
            page.keyboard.press("Space")
            snapshot = wait_until(lambda: (s := app.runner.snapshot()).estopped and s,
                                  what=f"Space ({focus}) to e-stop")  # fmt: skip
            np.testing.assert_array_equal(snapshot.tau_cmd_Nm, np.zeros(5))
            app.reset()
            wait_until(lambda: not app.runner.snapshot().estopped, what="reset")
        page.locator("body").click(position={"x": 5, "y": 700})
        page.keyboard.press("Enter")
        wait_until(lambda: app.runner.snapshot().running, what="Enter to start")
        app.select_reference("teleop")
        wait_until(lambda: app.runner.snapshot().reference_kind == "teleop", what="teleop")
        start = app.runner.snapshot().state.base_pose.copy()
        presses = app.hotkeys.presses
        page.keyboard.press("ArrowUp")
        wait_until(lambda: app.hotkeys.presses > presses, what="↑ to reach the console")
        # the step is short (≈ 0.13 s at 0.1 m/s): its motion, not its rate, is waited for
        wait_until(lambda: np.linalg.norm(app.runner.snapshot().state.base_pose[:2] - start[:2])
                   > 0.0005, what="↑ to move the platform")  # fmt: skip
        wait_until(lambda: not np.any(app.runner.snapshot().ref_dq1d), timeout=5,
                   what="the step to end by itself")  # fmt: skip
        time.sleep(0.3)  # the blend to rest
        moved = np.linalg.norm(app.runner.snapshot().state.base_pose[:2] - start[:2])
        print(f"↑: one press moved the platform {1e3 * moved:.1f} mm")
        assert 0.0005 < moved < 0.1
        assert app.hotkeys.presses >= 4
    finally:
        page.close()


def test_a_wall_pass_shows_what_is_clean_in_the_view_and_the_status(console, browser, tmp_path):
    """Coverage in the console (`app.console.coverage_view`): the demo wall pass running, the
    left wall's clean share grows, the page draws the clean cells and the status says it; the
    Report folder's button writes the cleaning report and the page downloads it."""
    import json

    from controller.planning import wall_pass
    from robot_description.coverage import BRUSH_RADIUS_M
    from robot_description.duct import Surface

    app, url = console
    _fresh(app)
    with scene_shown(app):
        page = open_console(browser, url)
    try:
        # the console's wall pass on a patch ahead of the robot (it stands at the origin)
        waypoints, targets = wall_pass(
            app.duct, Surface.LEFT_WALL, (0.8, 0.25, 0.08), (1.4, 0.25, 0.24), pitch_m=0.04,
            inset_m=BRUSH_RADIUS_M, mount_offset_m=float(app.sketch.arm.p_base_joint1[0]),
        )  # fmt: skip
        app.sketch.points.replace(waypoints, targets)
        assert app.sketch.run_path(), app.sketch.message.content
        wait_until(lambda: app.coverage.grid.fraction(Surface.LEFT_WALL) > 0.01, timeout=60,
                   what="the brush to clean some of the left wall")  # fmt: skip
        page.get_by_text(re.compile(r"cleaned .*left wall \d")).first.wait_for(timeout=20_000)
        page.wait_for_function(
            "() => window.__viserMutable?.nodeRefFromName?.['/coverage'] != null", timeout=20_000
        )
        assert app.coverage.grid.fraction(Surface.RIGHT_WALL) == 0.0
        per_add_us = 1e6 * app.coverage.add_seconds / max(1, app.coverage.adds)
        print(f"coverage: {app.coverage.adds} samples, {per_add_us:.0f} µs each")
        # the Report folder's button: the report written under runs/reports and downloaded
        app.report.report_dir = tmp_path
        page.get_by_text("Report", exact=True).click()
        with page.expect_download(timeout=60_000) as download:
            page.get_by_role("button", name="Cleaning report").click()
            wait_until(lambda: "writing" not in app.report.line.content, timeout=60,
                       what="the report written")  # fmt: skip
            print("report:", app.report.line.content)
        saved = tmp_path / "downloaded.html"
        download.value.save_as(saved)
        assert app.report.last_written.read_bytes() == saved.read_bytes()
        metrics = json.loads((app.report.last_written.parent / "metrics.json").read_text())
        assert metrics["source"] == "console"
        assert metrics["coverage"]["surfaces"]["left_wall"]["all"] > 0.005
        assert len(metrics["snapshots"]) == 3
        report = browser.new_page()
        try:
            report.goto(saved.as_uri())
            report.get_by_text("Area cleaned").wait_for()
            drawn = report.evaluate(
                "() => [...document.images].map(i => [i.alt, i.complete && i.naturalWidth > 0])"
            )
            assert {"coverage_left_wall.png", "before", "after"} <= {a for a, ok in drawn if ok}
        finally:
            report.close()
        app.reset()
        assert app.coverage.cleaned_cells() == 0
    finally:
        page.close()


def test_the_camera_pane_shows_new_frames_of_the_duct(console, browser, tmp_path):
    """The camera pane (`app.console.camera_pane`): frames rendered in their own process arrive
    in the page — rendered once while the robot is at rest, changing while it drives — and Off
    hides it; a recording carries the frames (foxglove.CompressedImage) beside the control ticks."""
    import base64
    import io
    import json

    from mcap.reader import make_reader
    from PIL import Image

    app, url = console
    _fresh(app)
    page = open_console(browser, url)
    try:
        wait_until(lambda: app.camera.frames >= 1, timeout=60, what="camera frames")
        page.get_by_text("robot at rest", exact=False).first.wait_for(timeout=10_000)
        frames = app.camera.frames
        time.sleep(0.6)
        assert app.camera.frames == frames  # a robot at rest is not rendered again
        sources = set()

        def picture_src():
            return page.evaluate(
                "() => [...document.querySelectorAll('img')].map(i => i.src)"
                ".filter(s => s.startsWith('blob:') || s.startsWith('data:image/jpeg'))[0] ?? null"
            )

        app.runner.start()
        deadline = time.monotonic() + 20
        while len(sources) < 3 and time.monotonic() < deadline:
            src = picture_src()
            if src:
                sources.add(src)
            time.sleep(0.3)
        print(f"camera: {app.camera.frames} frames, render {app.camera.render_ms:.0f} ms; "
              f"{len(sources)} different pictures seen in the page")  # fmt: skip
        assert len(sources) >= 3, sources
        page.get_by_text("ms old", exact=False).first.wait_for(timeout=10_000)
        recording = tmp_path / "console.mcap"
        app.runner.set_recording(recording)
        app.runner.wait_for(lambda s: s.recording)
        frames = app.camera.frames
        wait_until(lambda: app.camera.frames >= frames + 4, timeout=30, what="recorded frames")
        app.audit("note", client="test", text="an audit line while recording")
        time.sleep(0.3)
        app.runner.set_recording(None)
        app.runner.wait_for(lambda s: not s.recording)
        with open(recording, "rb") as handle:
            messages = list(make_reader(handle).iter_messages())
        images = [(sc, ch, m) for sc, ch, m in messages if ch.topic == "/ductbot/camera/front"]
        ticks = [m for _, ch, m in messages if ch.topic == "/ductbot/control"]
        assert len(images) >= 2 and len(ticks) > 100, (len(images), len(ticks))
        audit = [json.loads(m.data) for _, ch, m in messages if ch.topic == "/ductbot/audit"]
        assert any(a.get("text") == "an audit line while recording" for a in audit), audit
        schema, _, message = images[-1]
        assert schema.name == "foxglove.CompressedImage"
        frame = json.loads(message.data)
        assert frame["format"] == "jpeg" and frame["frame_id"] == "front_camera"
        picture = Image.open(io.BytesIO(base64.b64decode(frame["data"])))
        assert picture.size == (320, 240)
        t_image = message.log_time
        assert ticks[0].log_time <= t_image <= ticks[-1].log_time + 10**9  # on the loop's clock
        # each page's own camera: a second page switched off leaves the first one's pane on
        ids = set(app.server.get_clients())
        other = open_console(browser, url)
        try:
            (other_id,) = wait_until(lambda: set(app.server.get_clients()) - ids, what="page 2")
            app.camera.choose("off", client_id=other_id)
            wait_until(lambda: shows(other, "camera: off"), timeout=30, what="page 2 off")
            frames = app.camera.frames
            wait_until(lambda: app.camera.frames >= frames + 3, what="the first page's frames")
            assert page.get_by_text("camera: off", exact=False).count() == 0
        finally:
            other.close()
        app.camera.choose("off")
        wait_until(lambda: shows(page, "camera: off"), timeout=30, what="page 1 off")
        frames = app.camera.frames
        time.sleep(0.6)
        assert app.camera.frames == frames  # no rendering while every page has it off
        app.camera.choose("front")
    finally:
        page.close()


def test_the_cleaning_report_opens_from_disk_and_shows_its_pictures(browser, demo_run, tmp_path):
    """`ductbot report` on a headless wall pass: one HTML file that Chromium opens from disk
    (file://, nothing fetched) with the coverage pictures and before/after pictures drawn."""
    import shutil
    import subprocess

    from tests.ductbot_cli import REPO, ductbot_command

    run = tmp_path / "run"
    shutil.copytree(demo_run, run)  # the report is written into the run directory
    done = subprocess.run([*ductbot_command(), "report", str(run)], cwd=REPO,
                          capture_output=True, text=True, check=True)  # fmt: skip
    assert "self-contained" in done.stdout
    page = browser.new_page()
    requests = []
    page.on("request", lambda r: requests.append(r.url))
    try:
        page.goto((run / "report.html").as_uri())
        page.get_by_text("Area cleaned").wait_for()
        drawn = page.evaluate(
            "() => [...document.images].map(i => [i.alt, i.complete && i.naturalWidth > 0])"
        )
        alts = {alt for alt, ok in drawn if ok}
        assert {"coverage_left_wall.png", "before", "after"} <= alts, drawn
        assert all(ok for _, ok in drawn)
        assert page.get_by_text("left wall", exact=False).count() >= 1
        assert all(url.startswith(("file:", "data:")) for url in requests), requests
    finally:
        page.close()


def test_the_report_refuses_a_directory_without_a_run(tmp_path):
    import subprocess

    from tests.ductbot_cli import ductbot_command

    done = subprocess.run([*ductbot_command(), "report", str(tmp_path)], capture_output=True,
                          text=True)  # fmt: skip
    assert done.returncode == 2 and "no metrics.json" in done.stderr


def test_one_page_drives_the_others_watch_stop_and_take_over(console, browser):
    """`app.console.control`: the first page is in control; a second page is a spectator —
    its Start is disabled and, forced, refused with the reason — but its E-STOP stops the robot;
    it asks for control, the holder grants it; the new holder's page closing while the robot
    moves stops it (a controlled stop) and nobody holds control until the page left takes it;
    the audit log has it all."""
    import json

    app, url = console
    _fresh(app)
    first = open_console(browser, url)
    second = None
    try:
        first.get_by_text("You are in control", exact=False).wait_for(timeout=20_000)
        second = open_console(browser, url)
        second.get_by_text("Spectating", exact=False).wait_for(timeout=20_000)
        start_first = first.get_by_role("button", name="Start", exact=True)
        start_second = second.get_by_role("button", name="Start", exact=True)
        wait_until(lambda: start_second.is_disabled(), what="the spectator's Start disabled")
        assert start_first.is_enabled()
        assert second.get_by_role("button", name="E-STOP", exact=True).is_enabled()
        start_second.click(force=True)  # a click on it does nothing
        time.sleep(1.0)
        assert not app.runner.snapshot().running
        # a Start that reaches the console from the spectator anyway (a page that had not yet
        # applied its disabling, a hand-made client): refused, and the page is told why
        import types

        spectator = next(c for c in app.server.get_clients().values()
                         if c.client_id != app.gate.holder)  # fmt: skip
        refused = app.gate.refused
        app.gate.guard("Start", lambda _: app.runner.start())(types.SimpleNamespace(
            client=spectator))  # fmt: skip
        assert app.gate.refused == refused + 1 and not app.runner.snapshot().running
        second.get_by_text("Not in control", exact=False).first.wait_for(timeout=10_000)
        second.get_by_text("has control", exact=False).first.wait_for(timeout=10_000)
        # the holder drives; the spectator's E-STOP stops it
        start_first.click()
        app.runner.wait_for(lambda s: s.running and s.sim_t_s > 0.2)
        second.get_by_role("button", name="E-STOP", exact=True).click()
        app.runner.wait_for(lambda s: s.estopped)
        first.get_by_role("button", name="Reset", exact=True).click()
        app.runner.wait_for(lambda s: not s.estopped and s.sim_t_s == 0.0)
        # hand-over: request, grant
        second.get_by_role("button", name="Request control").click()
        grant = first.get_by_role("button", name=re.compile("Grant control to page"))
        grant.wait_for(timeout=10_000)
        grant.click()
        second.get_by_text("You are in control", exact=False).wait_for(timeout=10_000)
        wait_until(lambda: start_first.is_disabled(), what="the old holder's Start disabled")
        wait_until(lambda: start_second.is_enabled(), what="the new holder's Start enabled")
        start_second.click()
        app.runner.wait_for(lambda s: s.running and s.sim_t_s > 0.3)
        # the holder's page closes while the robot moves: a controlled stop, and control is
        # nobody's until a page takes it with a click (never handed over unasked)
        second.close()
        second = None
        app.runner.wait_for(lambda s: s.stopped, timeout=10)
        first.get_by_text("Nobody is in control", exact=False).wait_for(timeout=10_000)
        assert app.gate.holder is None
        first.get_by_role("button", name="Take control").click()
        first.get_by_text("You are in control", exact=False).wait_for(timeout=10_000)
        events = [json.loads(line) for line in app.audit_log.path.read_text().splitlines()]
        kinds = [e["event"] for e in events]
        assert {"control", "refused", "E-STOP", "requested control", "page closed", "stop",
                "Start"} <= set(kinds), kinds  # fmt: skip
        assert any(e["event"] == "refused" and e["action"] == "Start" for e in events)
        assert all("time" in e and "unix_s" in e for e in events)
    finally:
        if second is not None:
            second.close()
        first.close()


def test_each_page_has_its_own_3d_view_and_follow(console, browser):
    """`app.console.page_view`: one page's 3D view off hides the scene on that page only; one
    page following the robot moves that page's camera only."""
    app, url = console
    _fresh(app)
    ids = set(app.server.get_clients())
    with scene_shown(app):
        first = open_console(browser, url)
    (first_id,) = wait_until(lambda: set(app.server.get_clients()) - ids, what="page 1")
    with scene_shown(app):
        second = open_console(browser, url)
    triangles = "() => window.__viserTestpoints?.rendererInfo?.render?.triangles ?? 0"
    try:
        for page in (first, second):
            page.wait_for_function(f"({triangles})() > 1000", timeout=30_000)
        first.get_by_text("View", exact=True).click()
        first.get_by_role("checkbox", name="3D view").click()
        first.wait_for_function(f"({triangles})() < 200", timeout=20_000)
        # the other page still shows the duct (a frame's count, read between two of its render
        # calls, once read 2: polled, not read once)
        second.wait_for_function(f"({triangles})() > 1000", timeout=5_000, polling=100)
        assert app.views.any_3d()
        first.get_by_role("checkbox", name="3D view").click()
        first.wait_for_function(f"({triangles})() > 1000", timeout=20_000)
        # follow: only the first page's camera turns to the robot
        clients = app.server.get_clients()
        second_id = next(c for c in clients if c not in ids and c != first_id)
        looks = {c: np.array(clients[c].camera.look_at) for c in (first_id, second_id)}
        first.get_by_role("checkbox", name="Follow robot").click()
        wait_until(lambda: [c.client_id for c in app.views.following()] == [first_id],
                   what="page 1 following")  # fmt: skip
        app.runner.start()
        app.runner.wait_for(lambda s: s.sim_t_s > 2.0, timeout=30)
        app.runner.pause()
        pose = app.runner.snapshot().state.base_pose

        def looks_at_robot():
            look_at = app.server.get_clients()[first_id].camera.look_at
            return np.allclose(look_at[:2], pose[:2], atol=0.05)

        wait_until(looks_at_robot, what="page 1's camera on the robot")
        assert np.allclose(app.server.get_clients()[second_id].camera.look_at, looks[second_id])
    finally:
        first.close()
        second.close()


def test_a_page_from_another_origin_cannot_open_the_consoles_websocket(console, browser):
    """Cross-site websocket hijacking: a page served from another origin (here another port on
    127.0.0.1 — the same site, so the operator's cookie goes along) opens the console's
    websocket from its JavaScript in the operator's browser: refused at the door."""
    import http.server
    import threading
    import urllib.parse

    import viser

    app, url = console
    port = urllib.parse.urlsplit(url).port
    evil = (f"<script>const ws = new WebSocket('ws://127.0.0.1:{port}/', "
            f"['viser-v{viser.__version__}']); window.result = 'pending';"
            "ws.onopen = () => window.result = 'open';"
            "ws.onclose = () => { if (window.result !== 'open') window.result = 'refused'; };"
            "</script>").encode()  # fmt: skip

    class Evil(http.server.BaseHTTPRequestHandler):
        def do_GET(self):
            self.send_response(200)
            self.send_header("Content-Type", "text/html")
            self.end_headers()
            self.wfile.write(evil)

        def log_message(self, *args):
            pass

    site = http.server.HTTPServer(("127.0.0.1", 0), Evil)
    threading.Thread(target=site.serve_forever, daemon=True).start()
    context = browser.new_context()
    try:
        operator = context.new_page()
        operator.goto(url)  # the operator's console: the cookie is in this browser
        operator.get_by_role("button", name="E-STOP", exact=True).wait_for(timeout=60_000)
        refused = app.admission.counts["refused_origin"]
        page = context.new_page()
        page.goto(f"http://127.0.0.1:{site.server_port}/")
        page.wait_for_function("() => window.result !== 'pending'", timeout=10_000)
        assert page.evaluate("window.result") == "refused"
        assert app.admission.counts["refused_origin"] == refused + 1
    finally:
        context.close()
        site.shutdown()


def test_the_tune_folder_tunes_in_the_background_and_applies_the_best(console, browser, tmp_path):
    """`app.console.tune_panel`: Start tuning runs `ductbot tune` on the console's scenario in
    a process of its own, the page shows its progress, and Apply best puts the tuned gains
    through the stability check into the loop and onto the sliders."""
    from app.formats.gains import load_gains_file

    app, url = console
    _fresh(app)
    app.tuning.tune_dir = tmp_path
    app.tuning.trials.value, app.tuning.variants.value, app.tuning.seconds.value = 5, 2, 2.0
    page = open_console(browser, url)
    try:
        page.get_by_text("Tune", exact=True).click()
        page.get_by_role("button", name="Start tuning").click()
        page.get_by_text(re.compile(r"tuning: \d+/5 trials")).first.wait_for(timeout=120_000)
        apply = page.get_by_role("button", name="Apply best")
        apply.wait_for(timeout=240_000)
        tuned = load_gains_file(app.tuning.out / "gains.toml")
        apply.click()
        app.runner.wait_for(lambda s: s.gains == tuned, timeout=10)
        slider = app.sliders.Lambda[0]  # moved right after the loop took the gains
        end = time.monotonic() + 10
        while abs(slider.value - tuned.Lambda[0]) >= 1e-3 * tuned.Lambda[0] + 0.01:
            assert time.monotonic() < end, (slider.value, tuned.Lambda[0])
            time.sleep(0.05)
        assert (app.tuning.out / "held_out.md").is_file()
    finally:
        page.close()
        app.gains.apply(app.scenario.gains)
