"""The console lets in only its operators' pages (`app.console.admission`, `page_filter`, the
control gate): the attack table, each case from a raw page speaking viser's own protocol
(msgpack messages over its websocket, as any script can), against a real console."""

from __future__ import annotations

import http.client
import time
import urllib.parse
from types import SimpleNamespace

import msgspec
import pytest
import viser
import websockets.sync.client as ws_client
from websockets.exceptions import InvalidStatus

from app.console.admission import (
    COOKIE_PREFIX,
    PageAdmission,
    connection_of,
    normalise_origin,
    open_server,
)
from app.console.console import Console
from app.console.control import ControlGate
from app.formats.scenario import load_scenario
from robot_description.duct import DuctScene, default_layout

SUBPROTOCOL = f"viser-v{viser.__version__}"
CAMERA = dict(
    wxyz=[1.0, 0, 0, 0],
    position=[0.0, 0, 3],
    fov=1.0,
    near=0.01,
    far=100.0,
    image_height=720,
    image_width=1000,
    look_at=[0.0, 0, 0],
    up_direction=[0.0, 0, 1],
)


@pytest.fixture(scope="module")
def console(tmp_path_factory):
    runs = tmp_path_factory.mktemp("runs")
    admission = PageAdmission(token=PageAdmission.new_token())
    server, url = open_server("127.0.0.1", 0, admission, label="ductbot")
    app = Console(server, load_scenario("paper"), DuctScene.build(default_layout()),
                  loop_mode="thread", record_dir=runs / "recordings",
                  admission=admission)  # fmt: skip
    admission.audit = app.audit
    yield app, url, runs
    app.close()
    server.stop()


def _parts(url):
    parts = urllib.parse.urlsplit(url)
    return parts.hostname, parts.port, urllib.parse.parse_qs(parts.query)["token"][0]


class Page:
    """A raw page: a websocket with the Origin and cookie a browser would send."""

    def __init__(self, url, *, origin=None, token="right", path="/"):
        host, port, right = _parts(url)
        headers = {}
        if token is not None:
            headers["Cookie"] = f"{COOKIE_PREFIX}{port}={right if token == 'right' else token}"
        self.ws = ws_client.connect(
            f"ws://{host}:{port}{path}",
            origin=origin if origin is not None else f"http://127.0.0.1:{port}",
            additional_headers=headers,
            subprotocols=[SUBPROTOCOL],
            open_timeout=10,
            max_size=None,
        )
        self.send("ViewerCameraMessage", **CAMERA)  # viser: a page is "connected" from it on

    def send(self, type_: str, **fields) -> None:
        self.ws.send(msgspec.msgpack.encode({"type": type_, **fields}))

    def update(self, handle, **updates) -> None:
        self.send("GuiUpdateMessage", uuid=handle._impl.uuid, updates=updates)

    def click(self, handle) -> None:
        self.update(handle, value=True)

    def close(self) -> None:
        self.ws.close()


def _wait(predicate, timeout_s=5.0, what="condition"):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.02)
    raise AssertionError(f"timed out: {what}")


def _client_ids(app):
    return set(app.server.get_clients())


def _open_page(app, url, **kw):
    before = _client_ids(app)
    page = Page(url, **kw)
    _wait(lambda: _client_ids(app) - before, what="the page to connect")
    (cid,) = _client_ids(app) - before
    return page, cid


def _fresh_pages(app, url, count=2):
    """`count` raw pages, opened once the pages of the test before are gone (the first, alone,
    takes control): [(page, client id), …]."""
    _wait(lambda: not app.server.get_clients(), what="earlier pages gone")
    return [_open_page(app, url) for _ in range(count)]


def _audited(app, event):
    return [line for line in app.audit_log.path.read_text().splitlines() if f'"{event}"' in line]


def test_a_foreign_origin_no_token_and_a_wrong_token_are_refused_at_the_door(console):
    app, url, _ = console
    refused = dict(app.admission.counts)
    cases = {
        "foreign origin": {"origin": "http://evil.example"},
        "another port's origin": {"origin": f"http://127.0.0.1:{_parts(url)[1] + 1}"},
        "no token": {"token": None},
        "wrong token": {"token": "guess"},
    }
    for what, kw in cases.items():
        with pytest.raises(InvalidStatus) as error:
            Page(url, **kw)
        assert error.value.response.status_code == 403, what
    counts = app.admission.counts
    assert counts["refused_origin"] - refused.get("refused_origin", 0) == 2
    assert counts["refused_token"] - refused.get("refused_token", 0) == 2
    assert len(_audited(app, "page refused")) >= 4
    # a token on the websocket's URL (a client that is not a browser) is let in
    _host, _port, right = _parts(url)
    Page(url, token=None, path=f"/?token={right}").close()


def test_the_page_needs_the_token_and_the_printed_url_sets_it(console):
    _app, url, _ = console
    host, port, right = _parts(url)

    def get(path, cookie=None):
        connection = http.client.HTTPConnection(host, port, timeout=10)
        connection.request("GET", path, headers={"Cookie": cookie} if cookie else {})
        response = connection.getresponse()
        return response.status, dict(response.getheaders()), response.read()

    status, _, body = get("/")
    assert status == 403 and b"token" in body  # an explanation, no GUI
    status, _, _ = get("/?token=guess")
    assert status == 403
    status, headers, _ = get(f"/?token={right}")
    assert status == 303 and headers["Location"] == "/"
    cookie = headers["Set-Cookie"].split(";")[0]
    assert cookie == f"{COOKIE_PREFIX}{port}={right}" and "HttpOnly" in headers["Set-Cookie"]
    status, _, body = get("/", cookie)
    assert status == 200 and b"<html" in body.lower()


def test_pages_may_send_values_and_nothing_else(console):
    """Each non-value property on E-STOP, Start, a gain slider and the path field, a share
    URL request and an upload: refused, counted, audited — and the operator's E-STOP, Start and
    sliders still work after all of them."""
    app, url, _ = console
    (operator, operator_id), (intruder, _) = _fresh_pages(app, url)
    try:
        _wait(lambda: app.gate.holder == operator_id, what="the page alone to take control")
        estop, start = app.run_panel.estop, app.run_panel.start
        slider, path_field = app.sliders.Lambda[0], app.sketch.file
        before = app.page_filter.figures()["refused"]
        for handle in (estop, start, slider, path_field):
            for updates in ({"update_cb": []}, {"disabled": False}, {"removed": True},
                            {"visible": False}, {"value": handle.value, "label": "x"}):  # fmt: skip
                intruder.update(handle, **updates)
        intruder.send("ShareUrlRequest")
        intruder.send("FileTransferStartUpload", source_component_uuid=slider._impl.uuid,
                      transfer_uuid="t", filename="x", mime_type="text/plain", part_count=1,
                      size_bytes=1)  # fmt: skip
        intruder.update(slider, value=float("nan"))
        intruder.update(slider, value=1e9)
        intruder.update(app.gains.preset, value="no such preset")
        _wait(lambda: sum(app.page_filter.figures()["refused"].values())
              - sum(before.values()) >= 4 * 5 + 2 + 3, what="every refusal counted")  # fmt: skip
        refused = app.page_filter.figures()["refused"]
        assert refused["property"] - before.get("property", 0) == 20
        assert refused["message"] - before.get("message", 0) == 2
        assert refused["value"] - before.get("value", 0) == 3  # NaN, 1e9, an unknown preset
        for handle in (estop, start, slider):
            assert handle._impl.update_cb, "a callback was removed"
            assert not handle._impl.removed and handle._impl.props.visible
        assert len(_audited(app, "page message refused")) >= 25
        # the operator's controls still work
        lambda_0 = float(app.runner.snapshot().gains.Lambda[0])
        operator.update(slider, value=round(lambda_0 + 0.5, 2))
        _wait(lambda: abs(app.runner.snapshot().gains.Lambda[0] - (lambda_0 + 0.5)) < 1e-6,
              what="the operator's slider")  # fmt: skip
        operator.click(start)
        _wait(lambda: app.runner.snapshot().running, what="the operator's Start")
        operator.click(estop)
        _wait(lambda: app.runner.snapshot().estopped, what="the operator's E-STOP")
    finally:
        intruder.close()
        operator.close()
        app.reset()


def test_a_spectators_driving_inputs_are_refused_before_they_apply(console):
    app, url, _ = console
    (operator, operator_id), (spectator, _) = _fresh_pages(app, url)
    try:
        _wait(lambda: app.gate.holder == operator_id, what="the first page in control")
        preset = app.gains.preset
        other_preset = next(o for o in preset._impl.props.options if o != preset.value)
        values = [
            (app.sliders.Lambda[0], 7.77),
            (app.teleop.speed, app.teleop.speed._impl.props.min),
            (app.teleop.turn, app.teleop.turn._impl.props.min),
            (app.teleop.brush_speed, app.teleop.brush_speed._impl.props.min),
            (app.sketch.mode, not app.sketch.mode.value),
            (app.sketch.pitch, app.sketch.pitch._impl.props.max),
            (preset, other_preset),
            (app.tuning.trials, 6),
            (app.controls.record, True),
            (app.sketch.file, "spectators-name"),
        ]
        before = [h.value for h, _ in values]
        refused = app.gate.refused
        for handle, value in values:
            spectator.update(handle, value=value)
        _wait(lambda: app.gate.refused - refused >= len(values), what="every change refused")
        time.sleep(0.2)
        assert [h.value for h, _ in values] == before
        assert not app.runner.snapshot().recording
    finally:
        spectator.close()
        operator.close()


def test_files_are_named_never_pathed(console, tmp_path):
    app, url, runs = console
    ((operator, operator_id),) = _fresh_pages(app, url, 1)
    try:
        _wait(lambda: app.gate.holder == operator_id, what="the page alone in control")
        paths = runs / "paths"
        paths.mkdir(exist_ok=True)
        outside = tmp_path / "outside.json"
        (paths / "link.json").symlink_to(outside)
        for name in ("../escape", str(tmp_path / "abs"), "a/b", "link", "", "x" * 65):
            operator.update(app.sketch.file, value=name)
            _wait(lambda n=name: app.sketch.file.value == n, what=f"the name {name!r}")
            operator.click(app.sketch.save)
            _wait(lambda: "not saved" in app.sketch.message.content, what=f"{name!r} refused")
            app.sketch.message.content = ""
        assert not outside.exists() and not (runs / "escape.json").exists()
        assert not (tmp_path / "abs.json").exists()
        operator.update(app.sketch.file, value="fine_name-1")
        _wait(lambda: app.sketch.file.value == "fine_name-1")
        operator.click(app.sketch.save)
        _wait(lambda: (paths / "fine_name-1.json").exists(), what="a good name saved")
    finally:
        operator.close()


def test_control_is_never_handed_over_unasked(console):
    app, url, _ = console
    (holder, holder_id), (other, other_id) = _fresh_pages(app, url)
    _wait(lambda: app.gate.holder == holder_id, what="the first page alone in control")
    app.gate.request(other_id)
    holder.close()
    _wait(lambda: holder_id not in app.server.get_clients(), what="the holder gone")
    time.sleep(0.2)
    assert app.gate.holder is None  # asked, alone — and still not handed control
    other.close()
    _wait(lambda: not app.server.get_clients())
    # a page without the token (a console that asks for none) never takes control by itself
    admission = PageAdmission(token=None)
    server, _ = open_server("127.0.0.1", 0, admission)
    gate = ControlGate(server, SimpleNamespace(admission=admission))
    try:
        port = server.get_port()
        page = ws_client.connect(f"ws://127.0.0.1:{port}/", origin=f"http://127.0.0.1:{port}",
                                 subprotocols=[SUBPROTOCOL], open_timeout=10)  # fmt: skip
        page.send(msgspec.msgpack.encode({"type": "ViewerCameraMessage", **CAMERA}))
        _wait(lambda: gate._pages, what="the tokenless page")
        assert gate.holder is None
        page.close()
    finally:
        server.stop()


def test_the_audit_log_says_who_opened_each_page(console):
    app, url, _ = console
    page, cid = _open_page(app, url)

    def opened():  # written once the page's panels are built, after viser lists the client
        return [line for line in _audited(app, "page opened") if f'"page {cid}"' in line]

    _wait(opened, what="the page's audit line")
    page.close()
    lines = opened()
    assert lines and '"remote": "127.0.0.1:' in lines[-1] and '"user_agent": "' in lines[-1]
    assert '"came_with_token": true' in lines[-1]


def test_a_proxys_user_header_and_an_allowed_origin_are_taken_when_asked_for():
    admission = PageAdmission(token="t0ken", allowed_origins=("https://console.example",),
                              trust_proxy_header="X-Forwarded-User")  # fmt: skip
    server, _ = open_server("127.0.0.1", 0, admission)
    try:
        port = server.get_port()
        page = ws_client.connect(
            f"ws://127.0.0.1:{port}/", origin="https://console.example",
            additional_headers={"Cookie": f"{COOKIE_PREFIX}{port}=t0ken",
                                "X-Forwarded-User": "alice"},
            subprotocols=[SUBPROTOCOL], open_timeout=10,
        )  # fmt: skip
        page.send(msgspec.msgpack.encode({"type": "ViewerCameraMessage", **CAMERA}))
        _wait(lambda: server.get_clients(), what="the proxied page")
        (cid,) = server.get_clients()
        who = admission.who(connection_of(server, cid))
        assert who["proxy_user"] == "alice" and who["came_with_token"], who
        page.close()
    finally:
        server.stop()


def test_allow_origin_is_an_origin():
    assert normalise_origin("https://Console.Example/") == "https://console.example"
    for bad in ("console.example", "ftp://x", "https://x/path", "https://x?q=1"):
        with pytest.raises(ValueError, match="--allow-origin"):
            normalise_origin(bad)
