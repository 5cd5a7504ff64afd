"""The Compare folder: up to two ghost robots running other controllers on the same
input (:class:`mmteleop.runtime.GhostSet`); the chosen controller's one-line
description, the ghosts' rate and colours."""

from __future__ import annotations

from concurrent.futures import Future
from typing import Any

import viser

from mmteleop.control.controllers import CONTROLLERS, DEFAULT_CONTROLLER, available_controllers
from mmteleop.exceptions import MmteleopError
from mmteleop.runtime import MAX_GHOSTS, GhostStatus
from mmteleop.runtime.commands import AddGhost, ClearGhosts

from ..ghost_scene import ghost_hex
from ._host import Host, add_operator_button

FIRST_GHOST = "exact-pinv"
"""The controller the dropdown offers first: the departure the page shows best."""


def controller_text(name: object) -> str:
    """The line under the dropdown: what controller ``name`` is (its one-line
    description in :data:`~mmteleop.control.controllers.CONTROLLERS`); a name that is
    none of them (a crafted browser's value) gets a blank line."""
    plugin = CONTROLLERS.get(name) if isinstance(name, str) else None
    return "" if plugin is None else f"*{plugin.name}*: {plugin.description}."


def ghost_text(status: GhostStatus) -> str:
    """The folder's status line: each ghost in its colour, and the rate they step at."""
    if not status.names:
        return f"No ghost. Add up to {MAX_GHOSTS}: they get the robot's target and ε."
    names = ", ".join(f"<span style='color:{ghost_hex(k)}'>■</span> **{n}**"
                      for k, n in enumerate(status.names))
    when = ("every control step" if status.stride == 1
            else f"every {status.stride} control steps (the robot keeps its rate)")
    return f"Ghosts: {names}, stepped {when}: {status.rate:.0f} Hz."


class CompareControls:
    """The Compare folder of one browser: a controller dropdown, add and remove buttons
    and the ghosts' status line.

    Args:
        view: The browser's view.
        gui: Where to add the folder.
        order: The folder's place on the page.
    """

    def __init__(self, view: Host, gui: viser.GuiApi, order: float) -> None:
        self.view = view
        loop = view.app.loop
        names = [n for n in available_controllers() if n != DEFAULT_CONTROLLER] or [
            DEFAULT_CONTROLLER]
        with gui.add_folder("Compare", order=order, expand_by_default=False):
            self.choice = gui.add_dropdown(
                "Ghost controller", tuple(names),
                initial_value=FIRST_GHOST if FIRST_GHOST in names else names[0],
                hint="; ".join(f"{n}: {CONTROLLERS[n].description}" for n in names))
            self.about_md = gui.add_markdown(controller_text(self.choice.value))
            self.add_btn = add_operator_button(view, gui, "Add ghost", viser.Icon.GHOST,
                                               self._add, refresh=False)
            self.clear_btn = add_operator_button(view, gui, "Remove ghosts", viser.Icon.TRASH,
                                                 self._clear, refresh=False)
            self.status_md = gui.add_markdown(ghost_text(loop.ghosts.status()))
        self._shown = ""

        @self.choice.on_update
        def _(event: viser.GuiEvent) -> None:
            self.about_md.content = controller_text(self.choice.value)

    def _add(self) -> None:
        def answered(fut: Future[Any], latest: bool) -> None:
            try:
                fut.result()
            except (ValueError, MmteleopError) as exc:
                self.view.notify("Ghost not added", str(exc))

        self.view.requests.send("ghosts", AddGhost(str(self.choice.value)), answered=answered)

    def _clear(self) -> None:
        self.view.requests.send("ghosts", ClearGhosts())

    def enable(self, operator: bool) -> None:
        """Only the operator adds and removes ghosts."""
        self.add_btn.disabled = not operator
        self.clear_btn.disabled = not operator
        self.choice.disabled = not operator

    def sync(self) -> None:
        """Bring the status line up to date (only what changed is sent)."""
        text = ghost_text(self.view.app.loop.ghosts.status())
        if text != self._shown:
            self._shown = text
            self.status_md.content = text
