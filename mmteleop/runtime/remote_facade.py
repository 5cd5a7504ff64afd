"""The reads and requests of :class:`~mmteleop.runtime.remote_loop.RemoteLoop`: the
:class:`~mmteleop.runtime.facade.LoopFacade` of a loop in another process.

Reads come from the status blob the loop's process rewrites after every request and
every few steps; each request is a call of the loop's method of the same name in its
process, answered after its next step (:meth:`RemoteFacade._call`).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from mmteleop.runtime.facade import LoopFacade

if TYPE_CHECKING:
    from collections.abc import Mapping

    from mmteleop.runtime.ghosts import GhostStatus
    from mmteleop.runtime.session import RecordingStatus


def _request(name: str) -> Callable[..., Any]:
    """A method that runs ``LoopFacade.<name>`` in the loop's process, with its
    signature and docstring (:meth:`RemoteFacade._call`)."""

    def method(self: RemoteFacade, *args: Any, **kwargs: Any) -> Any:
        return self._call(name, *args, **kwargs)

    return functools.wraps(getattr(LoopFacade, name))(method)


def _read(name: str) -> Any:
    """A property that reads ``LoopFacade.<name>`` from the status blob (same docstring)."""
    return property(lambda self: self._status()[name], doc=getattr(LoopFacade, name).__doc__)


def _read_call(name: str) -> Callable[..., Any]:
    """A method that returns what ``LoopFacade.<name>()`` returned in the loop's process
    when it last wrote its status (same docstring)."""

    def method(self: RemoteFacade) -> Any:
        return self._status()[name]

    return functools.wraps(getattr(LoopFacade, name))(method)


class RemoteFacade:
    """The status reads and the requests of a loop in another process (module doc)."""

    ghosts: Any  # RemoteLoop's RemoteGhosts
    gone: str | None
    segment: Any

    def _status(self) -> dict[str, Any]:  # pragma: no cover - RemoteLoop's
        raise NotImplementedError

    def _call(self, name: str, *args: Any, **kwargs: Any) -> Any:  # pragma: no cover
        raise NotImplementedError

    # ---------------------------------------------------------------- reads of the status

    command = _read("command")
    command_revision = _read("command_revision")
    gains = _read("gains")
    paused = _read("paused")
    eps_source = _read("eps_source")
    slip_noise = _read("slip_noise")
    scenario_active = _read("scenario_active")
    recording = _read("recording")
    scenario_progress = _read_call("scenario_progress")
    recording_status = _read_call("recording_status")

    def ghost_status(self) -> GhostStatus:
        """See :meth:`GhostSet.status <mmteleop.runtime.ghosts.GhostSet.status>`."""
        return self.ghosts.status()

    # ---------------------------------------------------------------- requests

    set_target = _request("set_target")
    set_eps = _request("set_eps")
    set_eps_source = _request("set_eps_source")
    set_slip_noise = _request("set_slip_noise")
    set_v_y = _request("set_v_y")
    set_gains = _request("set_gains")
    pause = _request("pause")
    resume = _request("resume")
    reset = _request("reset")
    release_operator = _request("release_operator")
    play_scenario = _request("play_scenario")
    stop_scenario = _request("stop_scenario")
    remove_ghost = _request("remove_ghost")
    clear_ghosts = _request("clear_ghosts")

    def add_ghost(self, name: str) -> None:
        """See :meth:`LoopFacade.add_ghost <mmteleop.runtime.facade.LoopFacade.add_ghost>`
        (the ghost runs in the loop's process; the page reads it from the ghost blob)."""
        self._call("add_ghost", name)

    def start_recording(self, path: str | Path, metadata: Mapping[str, Any] | None = None) -> Path:
        """Start recording every step to ``path``; the loop's process writes the file (see
        :meth:`LoopFacade.start_recording <mmteleop.runtime.facade.LoopFacade.start_recording>`)."""
        return self._call("start_recording", path, metadata)

    def stop_recording(self) -> RecordingStatus | None:
        """Finalise the recording in progress. Returns its final status (None if none)."""
        if self.segment is None:
            return None
        return self._call("stop_recording")

    def reap_failed_recording(self) -> RecordingStatus | None:
        """Finalise the recording in progress if it failed; returns its status if so (see
        :meth:`LoopFacade.reap_failed_recording
        <mmteleop.runtime.facade.LoopFacade.reap_failed_recording>`)."""
        if self.gone is not None:
            return None
        return self._call("reap_failed_recording")
