"""The console in a real browser: headless Chromium driven by Playwright, against the real
console (viser server + control loop process). Without a Chromium these tests skip with the
reason; CI sets DUCTBOT_REQUIRE_BROWSER=1, which turns a missing Chromium into a failure."""

from __future__ import annotations

import os
import shutil
import time

import numpy as np
import pytest

from app.console import Console
from app.scenario import load_scenario
from robot_description.duct import DuctScene, default_layout

pytestmark = pytest.mark.browser

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
LAUNCH_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


def _require_browser():
    reason = None
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        reason = "playwright is not installed (pip install -e '.[test]')"
    if reason is None and CHROMIUM is None:
        reason = "no Chromium on this machine (apt-get install -y chromium)"
    if reason is not None:
        if os.environ.get("DUCTBOT_REQUIRE_BROWSER") == "1":
            pytest.fail(f"browser tests required but {reason}")
        pytest.skip(reason)


@pytest.fixture(scope="module")
def console():
    _require_browser()
    import viser

    server = viser.ViserServer(host="127.0.0.1", port=0, label="ductbot", verbose=False)
    app = Console(server, load_scenario("paper"), DuctScene.build(default_layout()))
    yield app, f"http://127.0.0.1:{server.get_port()}"
    app.close()
    server.stop()


@pytest.fixture(scope="module")
def browser():
    _require_browser()
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        instance = p.chromium.launch(executable_path=CHROMIUM, args=LAUNCH_ARGS)
        yield instance
        instance.close()


def open_console(browser, url):
    page = browser.new_page(viewport={"width": 1000, "height": 720})
    page.goto(url)
    page.get_by_role("button", name="E-STOP", exact=True).wait_for(timeout=60_000)
    return page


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


PLOT_STATE = """() => Object.values(window.__viserTestpoints?.uplots ?? {}).map(u => {
    const c = u.chart, x = c.data[0];
    return {n: x.length, first: x[0], last: x[x.length - 1], min: c.scales.x.min,
            max: c.scales.x.max};
})"""


def test_plots_advance_and_their_x_scale_covers_the_data_on_every_load(console, browser):
    app, url = console
    app.runner.start()
    wait_until(lambda: len(app.runner.history()["t"]) > 50, what="history")
    for load in range(5):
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
