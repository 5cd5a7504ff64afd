"""Recording management of a running loop: one recorder at a time, never lost, never
overwriting a file.

The control thread hands every step to :meth:`RecordingSession.write`; other threads
start, stop and poll the recording. A failed recorder (disk full, file gone) is reaped
by :meth:`RecordingSession.reap_failed` and the session goes on without it.
"""

from __future__ import annotations

import logging
import os
import threading
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

if TYPE_CHECKING:
    from mmteleop.io.foxglove_robot import FoxgloveRobot
    from mmteleop.io.master_raw import MasterRawSample
    from mmteleop.io.record_batch import ExtraChannels
    from mmteleop.state import StepState

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class RecordingStatus:
    """State of the current (or last) recording.

    Attributes:
        path: File being written.
        active: True while states are still being written.
        n_written: States written so far.
        bytes_written: Size of the file so far [bytes].
        elapsed: Simulated time recorded so far [s] (a reset does not count backwards).
        error: Why the recording failed (the session goes on), else None.
        identity: ``(st_dev, st_ino)`` of the file the recorder created, if it says.
    """

    path: Path
    active: bool
    n_written: int
    bytes_written: int
    elapsed: float
    error: str | None
    identity: tuple[int, int] | None = None


class RecorderLike(Protocol):
    """What the loop needs of :class:`mmteleop.io.recording.Recorder`."""

    def write(self, state: StepState) -> None: ...  # noqa: D102
    def close(self) -> None: ...  # noqa: D102

    @property
    def path(self) -> Path: ...  # noqa: D102
    @property
    def n_written(self) -> int: ...  # noqa: D102
    @property
    def bytes_written(self) -> int: ...  # noqa: D102
    @property
    def elapsed(self) -> float: ...  # noqa: D102
    @property
    def error(self) -> str | None: ...  # noqa: D102


RecorderFactory = Callable[[Path, Mapping[str, Any]], RecorderLike]


def default_recorder_factory(
    path: Path, metadata: Mapping[str, Any], pace: Callable[[float], object] | None = None,
    urdf_path: Path | None = None, joint_names: Sequence[str] | None = None,
    foxglove: bool = True, robot: FoxgloveRobot | None = None,
) -> RecorderLike:
    """A :class:`mmteleop.io.recording.Recorder` whose writer thread calls ``pace``.

    The recorder writes ``t = n dt`` with the loop's period ``metadata["loop"]["dt"]``
    (the time since the recording started, exact), if the metadata has it.

    Args:
        path: The MCAP file to write.
        metadata: Written into the recording's header.
        pace: Called by the writer thread before each piece of work that holds the GIL,
            with its expected duration [s] (e.g.
            :meth:`~mmteleop.runtime.loop.ControlLoop.yield_to_step`).
        urdf_path: The embedded robot's URDF, for the Foxglove channels
            (:class:`~mmteleop.io.foxglove.FoxgloveChannels`) if no ``robot``; the
            shipped one if None.
        joint_names: Its 11 coordinate names; the embedded robot's if None.
        foxglove: Write the Foxglove channels.
        robot: The robot of the Foxglove channels, any robot
            (:func:`~mmteleop.io.foxglove.foxglove_robot`: built once per loop).
    """
    from mmteleop.io import open_recorder
    from mmteleop.io.foxglove import FoxgloveChannels
    from mmteleop.io.master_raw import MasterRawChannel

    loop = metadata.get("loop")
    dt = loop.get("dt") if isinstance(loop, Mapping) else None
    channels: list[ExtraChannels] = [MasterRawChannel()]  # /master/raw: written if fed
    if foxglove:
        channels.append(FoxgloveChannels(urdf_path, joint_names, robot=robot))
    # The session chose a name nothing held: O_EXCL, so nothing can take it meanwhile.
    return open_recorder(path, metadata, pace=pace, dt=dt if isinstance(dt, float) else None,
                    channels=channels, exclusive=True)


class RecordingSession:
    """The recording in progress (at most one) and the status of the last one.

    Thread-safe: :meth:`write` runs in the control thread, everything else in any other.

    Args:
        factory: Builds the recorder for a path and its metadata.
    """

    def __init__(self, factory: RecorderFactory) -> None:
        self._factory = factory
        self._lock = threading.Lock()
        self._recorder: RecorderLike | None = None
        self._last: RecordingStatus | None = None
        self._write_errors = 0
        self._n_states = 0  # states handed to the recorder in progress

    @property
    def recorder(self) -> RecorderLike | None:
        """The recorder in progress, if any."""
        return self._recorder

    @property
    def active(self) -> bool:
        """True while a recording is in progress."""
        return self._recorder is not None

    def start(self, path: Path, metadata: Mapping[str, Any]) -> Path:
        """Start recording to ``path``, or to ``name-1.mcap``, ... if it exists.

        Args:
            path: The file asked for.
            metadata: Written into the recording's header.

        Returns:
            The path actually written.

        Raises:
            RuntimeError: a recording is already in progress (stop it first).
            Exception: whatever the recorder raises when it cannot open the file.
        """
        path = _unique_path(path)
        with self._lock:
            if self._recorder is not None:
                raise RuntimeError(f"already recording to {self._recorder.path}")
            path.parent.mkdir(parents=True, exist_ok=True)
            self._recorder = self._factory(path, metadata)
            self._last = None
            self._n_states = 0
        logger.info("recording to %s", path)
        return path

    def write(self, state: StepState) -> None:
        """Hand one step to the recorder in progress (control thread; never raises)."""
        with self._lock:
            rec = self._recorder
            if rec is not None:
                self._n_states += 1
                try:
                    rec.write(state)
                except Exception as exc:  # the recorder reports via .error; keep going
                    if self._write_errors < 5:
                        logger.warning("recording write failed: %s", exc)
                    self._write_errors += 1

    def note_master_raw(self, sample: MasterRawSample) -> bool:
        """Hand a raw device sample to the recording in progress, stamped with the next
        state's index (:mod:`mmteleop.io.master_raw`; any thread, never raises).

        Returns:
            True if a recording with a ``/master/raw`` channel took it.
        """
        from mmteleop.io.master_raw import MasterRawChannel

        with self._lock:
            rec = self._recorder
            for channel in getattr(rec, "extras", ()):
                if isinstance(channel, MasterRawChannel):
                    channel.note(self._n_states, sample)
                    return True
        return False

    def stop(self) -> RecordingStatus | None:
        """Finalise the recording in progress. Returns its final status (None if none)."""
        with self._lock:
            rec, self._recorder = self._recorder, None
            if rec is not None:  # closing takes a while: never report "no recording" meanwhile
                self._last = _status_of(rec, active=False)
        if rec is None:
            return None
        try:
            rec.close()
        except Exception as exc:  # the file is as complete as it gets; report it
            logger.exception("closing recording %s failed", rec.path)
            status = _status_of(rec, active=False, error=f"close failed: {exc}")
        else:
            status = _status_of(rec, active=False)
        self._last = status
        logger.info(
            "recording finished: %s (%d states, %d bytes)",
            status.path, status.n_written, status.bytes_written,
        )
        return status

    def status(self) -> RecordingStatus | None:
        """Status of the recording in progress, else of the last finished one."""
        rec = self._recorder
        if rec is not None:
            return _status_of(rec, active=True)
        return self._last

    def reap_failed(self) -> RecordingStatus | None:
        """Finalise the recording in progress if it failed; returns its status if so.

        A recorder that hit a write error (disk full, ...) has stopped writing and says
        why in ``.error``. A file that disappeared (its folder removed: writes to the
        unlinked file would still succeed and be lost) counts as failed too.
        """
        rec = self._recorder
        if rec is None:
            return None
        error = _failure_of(rec)
        if error is None:
            return None
        with self._lock:
            if self._recorder is not rec:  # stopped meanwhile
                return None
            self._recorder = None
            # closing takes a while: never report "no recording" meanwhile
            self._last = _status_of(rec, active=False, error=error)
        try:
            rec.close()
        except Exception:  # pragma: no cover - close never raises; be safe anyway
            logger.exception("closing failed recording %s", rec.path)
        status = _status_of(rec, active=False, error=error)
        self._last = status
        logger.error("%s (%d states written)", status.error, status.n_written)
        return status


def _failure_of(rec: RecorderLike) -> str | None:
    """Why ``rec`` failed (its own error, or its file disappeared), else None."""
    try:
        error = rec.error
        gone = error is None and not rec.path.exists()
    except Exception as exc:  # pragma: no cover - defensive
        error, gone = f"recording status unavailable: {exc}", False
    if gone:
        return f"recording to {rec.path} stopped: the file disappeared (folder removed?)"
    return error


def _status_of(rec: RecorderLike, *, active: bool, error: str | None = None) -> RecordingStatus:
    def safe(name: str, default: Any) -> Any:
        try:
            return getattr(rec, name)
        except Exception:  # pragma: no cover - defensive: status must never raise
            return default

    return RecordingStatus(
        path=Path(safe("path", Path("?"))),
        active=active,
        n_written=int(safe("n_written", 0)),
        bytes_written=int(safe("bytes_written", 0)),
        elapsed=float(safe("elapsed", 0.0)),
        error=error or safe("error", None),
        identity=safe("identity", None),
    )


def _unique_path(path: Path) -> Path:
    """``path``, or ``name-1.mcap``, ... : the first name nothing holds, not even a
    dangling symbolic link (the recorder then creates it with ``O_EXCL``)."""
    if not os.path.lexists(path):
        return path
    stem, suffix = path.stem, path.suffix
    for k in range(1, 10000):
        cand = path.with_name(f"{stem}-{k}{suffix}")
        if not os.path.lexists(cand):
            return cand
    raise FileExistsError(f"no free file name next to {path}")
