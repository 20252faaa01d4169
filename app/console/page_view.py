"""Each page's own view: its View folder (viser's per-page `client.gui`), second on the page
after Control — *3D view* and *Follow robot* — belongs to that page alone. One operator
switching the 3D view off (software WebGL renders this scene at a few frames per second, and a
browser applies plot updates with frames) or following the robot changes nobody else's view.

3D view off hides the duct, the robot, the trails and the coverage on that page only:
page-scoped frames named `/duct`, `/robot`, `/trails` and `/coverage`, invisible, shadow the
shared nodes for that page (viser draws a page's own variant of a node instead of the shared
one, and a hidden frame hides what hangs from it); on again, they are removed. The console
updates the shared scene while any page shows it. Follow robot points that page's camera at
the platform.
"""

from __future__ import annotations

import threading

import viser

VIEW_ORDER = -999.0  # right after the Control folder (app.console.control.CONTROL_ORDER)
HIDDEN_NODES = ("/duct", "/robot", "/trails", "/coverage")


class PageViews:
    def __init__(self, server: viser.ViserServer) -> None:
        self.server = server
        self._pages: dict[int, dict] = {}  # client id → its handles and hidden frames
        self._lock = threading.Lock()
        self.default_3d = True  # what a new page's 3D view starts as
        server.on_client_connect(self._opened)
        server.on_client_disconnect(self._closed)
        for client in server.get_clients().values():
            self._opened(client)

    def _opened(self, client: viser.ClientHandle) -> None:
        gui = client.gui
        with gui.add_folder("View", order=VIEW_ORDER, expand_by_default=False):
            view_3d = gui.add_checkbox(
                "3D view", self.default_3d,
                hint="This page only. Off: the duct, robot and trails are hidden here, for plots "
                "at full rate in a browser without a GPU (software WebGL renders this scene at "
                "a few frames per second, and the browser applies plot updates with frames).",
            )  # fmt: skip
            follow = gui.add_checkbox("Follow robot", False, hint="This page's camera only")
        page = {"client": client, "view_3d": view_3d, "follow": follow, "hidden": []}
        view_3d.on_update(lambda _: self._show(client.client_id, bool(view_3d.value)))
        with self._lock:
            self._pages[client.client_id] = page
        if not view_3d.value:
            self._show(client.client_id, False)

    def _closed(self, client: viser.ClientHandle) -> None:
        with self._lock:
            self._pages.pop(client.client_id, None)

    def _show(self, client_id: int, visible: bool) -> None:
        with self._lock:
            page = self._pages.get(client_id)
        if page is None:
            return
        client = page["client"]
        if visible:
            for handle in page["hidden"]:
                handle.remove()
            page["hidden"] = []
        elif not page["hidden"]:
            page["hidden"] = [client.scene.add_frame(name, show_axes=False, visible=False)
                              for name in HIDDEN_NODES]  # fmt: skip

    # ---------------------------------------------------------------------------- queries
    def set_view_3d(self, visible: bool, client_id: int | None = None) -> None:
        """Switch the 3D view of one page (or of every page open now)."""
        with self._lock:
            pages = [p for c, p in self._pages.items() if client_id in (None, c)]
        for page in pages:
            page["view_3d"].value = visible  # its on_update does the rest
            self._show(page["client"].client_id, visible)

    def any_3d(self) -> bool:
        """Whether some page shows the scene (or no page is open: nothing to save)."""
        with self._lock:
            pages = list(self._pages.values())
        return not pages or any(p["view_3d"].value for p in pages)

    def following(self) -> list:
        """The pages (ClientHandles) whose camera follows the robot."""
        with self._lock:
            return [p["client"] for p in self._pages.values() if p["follow"].value]

    def handles(self, client_id: int) -> dict:
        with self._lock:
            page = self._pages.get(client_id, {})
        return {k: v for k, v in page.items() if k in ("view_3d", "follow")}
