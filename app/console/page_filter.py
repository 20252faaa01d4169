"""Only values come from pages: the console's check on every message a page sends.

viser applies every property a page names in a `GuiUpdateMessage` — its only check is
`hasattr` — so one message from any page could rewrite a shared control for everyone:
`{"update_cb": []}` silences the E-STOP button's callbacks, `{"disabled": false}` undoes what
the control gate disabled on a spectator's page, `{"removed": true}` hides a control. A page may
also ask the server to open a public share URL (`ShareUrlRequest`) or upload files.

`PageFilter` stands in front of viser's own dispatch (the server's and each page's
`_handle_incoming_message`): a message goes on only if it is one of `ALLOWED` and, for a GUI
update, names exactly one property, `value`, of an input that exists, with a value of the
input's kind — a finite number within the slider's or number's [min, max], one of a
dropdown's options, a bool for a checkbox, text of ≤ `MAX_TEXT` characters, a click for a
button. Anything else is refused, counted (`refused`, by kind), audited with the page and, for a
value, the page's control is put back to the console's value. Who may change which value is the
control gate's business (`app.console.control`); this is what any page may send at all.
"""

from __future__ import annotations

import math
import threading
import time
from collections import Counter

import viser
from viser import _messages

MAX_TEXT = 1000  # characters in a text input
AUDIT_PER_S = 50  # refusals audited a second per page at most; beyond, counted, one line a second

ALLOWED = (
    _messages.GuiUpdateMessage,  # checked: value only (`_value_refusal`)
    _messages.GuiButtonHoldMessage,  # a held button (teleop), gated by the panel
    _messages.CommandTriggerMessage,  # a hotkey, gated by `Hotkeys`
    _messages.ViewerCameraMessage,  # the page's own view
    _messages.ScenePointerMessage,  # a click in the scene (sketching), gated
    _messages.SceneNodeClickMessage,
    _messages.SceneNodeDragMessage,  # a sketch marker dragged, gated by the sketch panel
    _messages.TransformControlsUpdateMessage,  # a gizmo's pose (the console has none)
    _messages.TransformControlsDragStartMessage,
    _messages.TransformControlsDragEndMessage,
    _messages.GetRenderResponseMessage,  # answers to the server's own requests
    _messages.LocalStorageGetItemResponseMessage,
)


class PageFilter:
    """Installed on a `viser.ViserServer` by the console (module docstring)."""

    def __init__(self, server: viser.ViserServer, *, audit=None, label=None,
                 gate=None) -> None:  # fmt: skip
        """audit(event, **fields); label(client_id) → "page N"; gate(client_id, uuid) → ""
        if that page may change that input now, else what it tried (`ControlGate.refusal`)."""
        self.server, self.gate = server, gate
        self.audit = audit or (lambda event, **fields: None)
        self.label = label or (lambda cid: f"page {cid}")
        self.refused: Counter = Counter()
        self.passed = 0
        self._lock = threading.Lock()
        self._audit_window: dict = {}  # client id → (second started, lines, left out)
        ws = server._websock_server
        ws._handle_incoming_message = self._wrap(ws._handle_incoming_message, first=True)
        server.on_client_connect(self._connected)
        for client in server.get_clients().values():  # pages already open
            self._connected(client)

    def _connected(self, client: viser.ClientHandle) -> None:
        connection = client._websock_connection
        connection._handle_incoming_message = self._wrap(
            connection._handle_incoming_message, first=False
        )

    def _wrap(self, dispatch, *, first: bool):
        """viser hands each message to the server's dispatch, then to the page's: the first
        decides (and counts), the second reads the verdict it left on the message."""

        async def filtered(client_id, message) -> None:
            verdict = getattr(message, "_ductbot_verdict", None)
            if verdict is None:
                verdict = self._verdict(client_id, message, count=first)
                try:
                    message._ductbot_verdict = verdict
                except AttributeError:  # a frozen message class: decide again next time
                    pass
            if verdict == "":
                await dispatch(client_id, message)

        return filtered

    # ---------------------------------------------------------------------------- verdict
    def _verdict(self, client_id, message, *, count: bool) -> str:
        """ "" to pass it on, else why it is refused."""
        if not isinstance(message, ALLOWED):
            why = f"{type(message).__name__} is not a message a page may send"
            kind = "message"
        elif isinstance(message, _messages.GuiUpdateMessage):
            why, kind = self._update_refusal(client_id, message), "property"
            if why and set(message.updates) == {"value"}:
                kind = "value"
            elif not why and self.gate is not None and count:
                what = self.gate(client_id, message.uuid)
                if what:
                    why, kind = f"{what!r}: not in control", "not_in_control"
        else:
            why, kind = "", ""
        if count:
            with self._lock:
                if why:
                    self.refused[kind] += 1
                else:
                    self.passed += 1
            if why:
                self._audit_refusal(client_id, why)
                if kind in ("value", "not_in_control"):
                    self._put_back(client_id, message.uuid)
        return why

    def _audit_refusal(self, client_id, why: str) -> None:
        """An audit line per refusal, up to AUDIT_PER_S a second a page (a page flooding
        refusals must not fill the disk): then one line a second with the count left out."""
        now = time.monotonic()
        with self._lock:
            second, lines, quiet = self._audit_window.get(client_id, (now, 0, 0))
            if now - second >= 1.0:
                if quiet:
                    self.audit("page messages refused", client=self.label(client_id),
                               count=quiet, why="beyond the audit's lines a second")  # fmt: skip
                second, lines, quiet = now, 0, 0
            if lines < AUDIT_PER_S:
                lines += 1
                write = True
            else:
                quiet += 1
                write = False
            self._audit_window[client_id] = (second, lines, quiet)
        if write:
            self.audit("page message refused", client=self.label(client_id), why=why)

    def _handle(self, client_id, uuid: str):
        handle = self.server.gui._gui_input_handle_from_uuid.get(uuid)
        if handle is None:
            client = self.server.get_clients().get(client_id)
            if client is not None:
                handle = client.gui._gui_input_handle_from_uuid.get(uuid)
        return handle

    def _update_refusal(self, client_id, message) -> str:
        handle = self._handle(client_id, message.uuid)
        if handle is None or handle._impl.removed:
            return f"an update for no input of this console ({str(message.uuid)[:40]!r})"
        name = getattr(handle._impl.props, "label", "?")
        updates = message.updates
        if not isinstance(updates, dict) or set(updates) != {"value"}:
            props = sorted(map(str, updates)) if isinstance(updates, dict) else updates
            return f"{name!r}: a page may set only the value, not {props}"
        if getattr(handle._impl.props, "disabled", False):
            return f"{name!r} is disabled"
        return _value_refusal(handle, updates["value"])

    def _put_back(self, client_id, uuid: str) -> None:
        handle = self._handle(client_id, uuid)
        connection = getattr(self.server.get_clients().get(client_id), "_websock_connection",
                             None)  # fmt: skip
        if handle is None or connection is None:
            return
        try:
            connection.queue_message(_messages.GuiUpdateMessage(uuid, {"value": handle.value}))
        except Exception:
            pass

    def figures(self) -> dict:
        with self._lock:
            return {"passed": self.passed, "refused": dict(self.refused)}


def _value_refusal(handle, value) -> str:
    """ "" if `value` is one the input `handle` can hold, else why not (naming the range)."""
    impl, props = handle._impl, handle._impl.props
    name = getattr(props, "label", "?")
    current = impl.value
    if impl.is_button:
        return "" if value is True or value is False else f"{name!r}: a click is true or false"
    options = getattr(props, "options", None)
    if options is not None and not isinstance(current, tuple):
        if value in tuple(options):
            return ""
        return f"{name!r}: {value!r} is not one of {list(options)}"
    if isinstance(current, bool):
        return "" if isinstance(value, bool) else f"{name!r}: a checkbox is true or false"
    if isinstance(current, str):
        if not isinstance(value, str):
            return f"{name!r}: text expected"
        return "" if len(value) <= MAX_TEXT else f"{name!r}: text over {MAX_TEXT} characters"
    if isinstance(current, int | float):
        lo, hi = getattr(props, "min", None), getattr(props, "max", None)
        return _number_refusal(name, value, lo, hi)
    if isinstance(current, tuple):
        if not isinstance(value, list | tuple) or len(value) != len(current):
            return f"{name!r}: {len(current)} values expected"
        lo, hi = getattr(props, "min", None), getattr(props, "max", None)
        for i, v in enumerate(value):
            lo_i = lo[i] if isinstance(lo, tuple) else lo
            hi_i = hi[i] if isinstance(hi, tuple) else hi
            why = _number_refusal(f"{name}[{i}]", v, lo_i, hi_i)
            if why:
                return why
        return ""
    return f"{name!r}: a page may not set this input"


def _number_refusal(name, value, lo, hi) -> str:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        return f"{name!r}: a finite number expected, got {value!r}"
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        return f"{name!r}: {value} is outside [{lo}, {hi}]"
    return ""
