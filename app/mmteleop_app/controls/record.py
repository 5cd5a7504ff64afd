"""The Record folder: file name, start, stop, download and HTML export of recordings."""

from __future__ import annotations

from concurrent.futures import Future
from typing import Any

import viser

from mmteleop.io.recorder import check_default_folder
from mmteleop.runtime.commands import StartRecording, StopRecording

from ..share import SHARE
from ..status import default_file_name, format_bytes, is_default_file_name, sanitize_file_name
from ._host import Host


def add_file_name(gui: viser.GuiApi) -> viser.GuiTextHandle:
    """The recording's file name, cleaned up as it is typed."""
    text = gui.add_text("File name", initial_value=default_file_name())

    @text.on_update
    def _(event: viser.GuiEvent) -> None:
        if event.client is None:
            return
        clean = sanitize_file_name(text.value, default_file_name())
        if clean != text.value:
            text.value = clean

    return text


def start_recording(view: Host) -> None:
    """Start recording to the typed file name in the app's recordings folder (asked of
    the loop without waiting; its answer is told when it comes)."""
    app = view.app
    typed = view.file_name.value
    if is_default_file_name(typed):  # as offered: named after the start, not the page load
        typed = default_file_name()
    name = sanitize_file_name(typed, default_file_name())
    view.file_name.value = name
    try:
        if not app.recordings_dir_explicit:
            check_default_folder(app.recordings_dir)
    except Exception as exc:
        view.notify("Recording not started", str(exc))
        return

    def answered(fut: Future[Any], latest: bool) -> None:
        try:
            path = fut.result()
        except Exception as exc:
            view.notify("Recording not started", str(exc))
            return
        view.notify("Recording", f"Writing {path}", color="green")
        app.refresh_roles()

    from ..devices import device_metadata  # (the devices import the controls)

    view.requests.send("recording", StartRecording(app.recordings_dir / name,
                                                   device_metadata(app)), answered=answered)


def stop_recording(view: Host) -> None:
    """Stop the recording and say what was saved (when the loop answers)."""
    app = view.app

    def answered(fut: Future[Any], latest: bool) -> None:
        try:
            status = fut.result()
        except Exception as exc:
            view.notify("Recording not stopped", str(exc))
            return
        if status is not None:
            app.remember_recording(status)
            view.notify(
                "Recording saved",
                f"{status.path.name}: {status.n_written} states, "
                f"{format_bytes(status.bytes_written)}",
                color="green",
            )
            view.file_name.value = default_file_name()
        app.refresh_roles()

    view.requests.send("recording", StopRecording(), answered=answered)


def add_download_button(view: Host, gui: viser.GuiApi) -> viser.GuiButtonHandle:
    """*Download last recording* (anybody may: viewers watch freely)."""
    button = gui.add_button("Download last recording", icon=viser.Icon.DOWNLOAD,
                            disabled=True)

    @button.on_click
    def _(event: viser.GuiEvent) -> None:
        app = view.app
        path = app.last_recording
        if event.client is None or path is None:
            return
        refusal = app.downloads.send_file(event.client, path, app.last_identity)
        if refusal is not None:
            view.notify("Download not started", refusal)

    return button


def add_export_html_button(view: Host, gui: viser.GuiApi) -> viser.GuiButtonHandle:
    """*Export HTML*: the last recording as one offline HTML page, sent to this browser
    (anybody may; :mod:`mmteleop_app.share` runs one export per browser at a time)."""
    button = gui.add_button("Export HTML", icon=viser.Icon.FILE_EXPORT)

    @button.on_click
    def _(event: viser.GuiEvent) -> None:
        if event.client is not None:
            SHARE.request(event.client, view.app.last_recording,
                          lambda title, body, color: view.notify(title, body, color=color),
                          view.app.downloads.send_bytes)

    return button
