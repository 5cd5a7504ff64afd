"""The Operator folder: the token field, *Take control* and *Release control*."""

from __future__ import annotations

import logging
import math

import viser

from mmteleop.runtime.access import TakeOutcome, take_control

from .._viser_private import gui_uuid
from ._host import Host, release_hold

logger = logging.getLogger(__name__)

def add_token_input(gui: viser.GuiApi, required: bool) -> viser.GuiTextHandle:
    """The operator-token field, shown only where a token is required."""
    # Per-client widget: other viewers never receive what is typed here.
    token_in = gui.add_text(
        "Operator token", initial_value="", visible=required,
        hint="The token printed by `mmteleop serve` at start. Needed to take "
        "control when the server is reachable from the network.",
    )
    # Password-style: mask the typed characters (Chromium, Safari; elsewhere the
    # field is still cleared after every try).
    gui.add_html(
        "<style>.mantine-Flex-root:has(label[for='" + gui_uuid(token_in)
        + "']) input{-webkit-text-security:disc;}</style>",
        visible=required,
    )
    return token_in


def _say_take_result(view: Host, cid: int, outcome: TakeOutcome, retry_after: float,
                     failures: int, token_checked: bool) -> None:
    """Log and show what :func:`~mmteleop.runtime.access.take_control` decided."""
    if outcome is TakeOutcome.THROTTLED:
        view.app.refusals.warn_line(
            "throttled", "client %d: token try refused, back-off %.1f s left", cid, retry_after)
        view.notify("Too many wrong tokens", f"Try again in {math.ceil(retry_after)} s.")
        return
    if outcome is TakeOutcome.WRONG_TOKEN:
        view.app.refusals.warn_line(
            "wrong", "client %d: wrong operator token (%d in a row)", cid, failures)
        view.notify("Wrong token", f"Control refused. Next try in {retry_after:.0f} s.")
        return
    if token_checked:
        logger.info("client %d: operator token accepted", cid)
    if outcome is TakeOutcome.SEAT_TAKEN:
        view.notify("Control is taken", "Someone else is operating.", color="yellow")


def add_take_button(view: Host, gui: viser.GuiApi) -> viser.GuiButtonHandle:
    """*Take control*: the seat if it is free, with the token where one is required."""
    button = gui.add_button("Take control", icon=viser.Icon.HAND_STOP, color="green")

    @button.on_click
    def _(event: viser.GuiEvent) -> None:
        if event.client is None:
            return
        cid = event.client.client_id
        app = view.app
        typed = view.token_in.value
        result = take_control(app.access, app.seat, cid, typed)
        if result.token_checked:
            view.token_in.value = ""  # never leave the token on screen
        _say_take_result(view, cid, result.outcome, result.retry_after, result.failures,
                         result.token_checked)
        if result.outcome in (TakeOutcome.GRANTED, TakeOutcome.SEAT_TAKEN):
            app.refresh_roles()

    return button


def add_release_button(view: Host, gui: viser.GuiApi) -> viser.GuiButtonHandle:
    """*Release control*: the seat is free, the robot holds its pose."""
    button = gui.add_button("Release control", icon=viser.Icon.HAND_OFF)

    @button.on_click
    def _(event: viser.GuiEvent) -> None:
        app = view.app
        if event.client is not None and app.seat.release(event.client.client_id):
            release_hold(app)  # never waited for; after what was sent
            app.refresh_roles()

    return button
