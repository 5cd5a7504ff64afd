"""The Demonstrations folder (``serve --collect DIR``): task, time limit, start, save,
mark failed, discard, and their keys and gamepad buttons (:func:`episode_key`); the logic
is :class:`mmteleop.runtime.demonstrations.DemoSession`."""

from __future__ import annotations

import threading
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

import viser

from mmteleop.exceptions import MmteleopError
from mmteleop.runtime.commands import Reset, StartRecording, StopRecording
from mmteleop.runtime.demonstrations import DemoSession
from mmteleop.runtime.input_map import EPISODE_ACTIONS, episode_help_rows

from ._host import Host, add_operator_button


def _demos(view: Host) -> DemoSession:
    demos = view.app.demos
    if demos is None:  # the folder exists only with serve --collect
        raise RuntimeError("not collecting demonstrations")
    return demos


OUTCOME_TITLES = {"success": "Episode saved", "failed": "Episode marked failed",
                  "discarded": "Episode discarded"}
_HOW = {a: (pad, key) for a, (_, pad, key) in zip(EPISODE_ACTIONS, episode_help_rows())}
"""Each action's gamepad and keyboard way (``("hold Back + Start", "Shift + N")``)."""
_KEY_ACTIONS = ThreadPoolExecutor(max_workers=1, thread_name_prefix="mmteleop-episode-key")
"""Where the keys' actions run (in order, off viser's event loop)."""


def start_episode(view: Host) -> None:
    """Record a new episode (asked of the loop; its answer is told when it comes)."""
    demos = _demos(view)
    try:
        path, meta = demos.begin()
    except MmteleopError as exc:
        view.notify("Episode not started", str(exc))
        return

    def answered(fut: Future[Any], latest: bool) -> None:
        try:
            fut.result()
        except Exception as exc:
            demos.abandon()
            view.notify("Episode not started", str(exc))
        view.app.refresh_roles()

    view.requests.send("recording", StartRecording(path, meta), answered=answered)


def finish_episode(view: Host, outcome: str) -> None:
    """Stop the episode's recording, then (off the GUI's threads) write it with
    ``outcome``, and reset the robot for the next one."""
    demos = _demos(view)
    if not demos.claim_stop():
        return  # none in progress, or already being stopped

    def write() -> None:
        try:
            entry = demos.finish(outcome)
        except Exception as exc:
            view.notify("Episode not written", str(exc))
        else:
            view.notify(OUTCOME_TITLES[outcome], f"{entry.file}: {entry.frames} frames, "
                        f"{entry.duration:.1f} s", color="green")
        view.requests.send("reset", Reset())  # robot home, target at its home pose
        view.app.refresh_roles()

    def answered(fut: Future[Any], latest: bool) -> None:
        try:
            fut.result()
        except Exception as exc:
            demos.release_stop()
            view.notify("Episode not stopped", str(exc))
            return
        threading.Thread(target=write, name="mmteleop-episode", daemon=True).start()

    view.requests.send("recording", StopRecording(), answered=answered)


def episode_key(view: Host, action: str) -> None:
    """The operator pressed the key or button of ``action`` (one of
    :data:`~mmteleop.runtime.input_map.EPISODE_ACTIONS`): posted, never waited for (the
    device channel calls this on viser's event loop)."""
    _KEY_ACTIONS.submit(_key_action, view, action)


def _key_action(view: Host, action: str) -> None:
    demos = _demos(view)
    if action == "start":
        start_episode(view)  # refused in one notice while one is in progress
    elif not demos.recording:
        pad, key = _HOW["start"]
        view.notify("No episode in progress", f"Start one first ({key}, or {pad} on a "
                    "gamepad).", color="yellow")
    else:
        finish_episode(view, action)  # nothing if it is already being stopped


def keys_markdown() -> str:
    """The folder's line on the keys and buttons."""
    keys = ", ".join(f"{_HOW[a][1].replace('Shift + ', '')} {w}" for a, w in zip(
        EPISODE_ACTIONS, ("start", "save", "failed", "discard")))
    pad = _HOW["start"][0].split(" + ")[0]
    buttons = " / ".join(_HOW[a][0].split(" + ")[1] for a in EPISODE_ACTIONS)
    return (f"**Keys:** Shift + ({keys}); gamepad: {pad} + {buttons} "
            "(click the 3D view first).")


def add_demos_folder(view: Host, gui: viser.GuiApi) -> dict[str, Any]:
    """The folder's inputs and buttons (by name)."""
    demos = _demos(view)
    with gui.add_folder("Demonstrations", order=2.5):
        task = gui.add_text("Task", initial_value=demos.task)
        limit = gui.add_number("Time limit [s] (0: none)", initial_value=demos.time_limit or 0,
                               min=0, max=3600, step=1)
        handles: dict[str, Any] = {"task": task, "limit": limit}
        handles["start"] = add_operator_button(
            view, gui, "Start episode", viser.Icon.PLAYER_RECORD,
            lambda: start_episode(view), refresh=False, color="red",
            hint="{1}, or {0} on a gamepad".format(*_HOW["start"]))
        for key, label, icon, color in (
                ("success", "Save (success)", viser.Icon.CHECK, "green"),
                ("failed", "Mark failed", viser.Icon.X, "orange"),
                ("discarded", "Discard", viser.Icon.TRASH, None)):
            handles[key] = add_operator_button(
                view, gui, label, icon, lambda o=key: finish_episode(view, o),
                refresh=False, color=color, hint="{1}, or {0} on a gamepad".format(*_HOW[key]))
        handles["status"] = gui.add_markdown(demos.status_text(None))
        handles["keys"] = gui.add_markdown(keys_markdown())

    @task.on_update
    def _(event: viser.GuiEvent) -> None:
        if view.is_operator(event):
            try:
                demos.set_task(task.value)
            except MmteleopError as exc:
                view.notify("Task not changed", str(exc))
                task.value = demos.task

    @limit.on_update
    def _(event: viser.GuiEvent) -> None:
        if view.is_operator(event):
            try:
                demos.set_time_limit(float(limit.value))
            except (MmteleopError, TypeError, ValueError) as exc:
                view.notify("Time limit not changed", str(exc))

    return handles


def refresh_demos(view: Host, handles: dict[str, Any], operator: bool,
                  elapsed: float | None) -> None:
    """Enable the buttons for the episode's state; the status lines; the time limit
    (an episode over it is marked failed)."""
    demos = _demos(view)
    recording, busy = demos.recording, demos.busy
    handles["start"].disabled = not operator or recording or busy
    for key in OUTCOME_TITLES:
        handles[key].disabled = not operator or not recording
    text = demos.status_text(elapsed)
    if handles["status"].content != text:
        handles["status"].content = text
    if operator and elapsed is not None and demos.timed_out(elapsed):
        view.notify("Time limit", f"{demos.time_limit:g} s reached: the episode is marked "
                    "failed")
        finish_episode(view, "failed")
