"""Demonstrations collected from a live loop (``serve --collect DIR``): the episode in
progress, the task, the time limit, and what the page shows of the collection.

The page asks the loop to record episode ``N`` to the collection's raw file
(:meth:`DemoSession.begin`: the path and metadata to pass to ``start_recording``); when
the operator saves, marks failed or discards it, the page stops the recording and
:meth:`DemoSession.finish` writes it with its outcome and adds it to the collection
(:class:`~mmteleop.io.dataset.Collection`: ``episodes/``, the LeRobot dataset). The
loop itself knows nothing of episodes; a killed server loses at most the raw file of
the episode in progress.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mmteleop.exceptions import UsageError
from mmteleop.io.dataset import Collection, EpisodeEntry, EpisodeInfo
from mmteleop.io.dataset_check import write_card

__all__ = ["CollectOptions", "DemoSession"]


@dataclass(frozen=True)
class CollectOptions:
    """``serve --collect DIR --task T --time-limit S``: where and what to collect.

    Attributes:
        root: The collection folder.
        task: The first task text.
        time_limit: The episode time limit [s]; None: none.
    """

    root: Path
    task: str = "teleoperation"
    time_limit: float | None = None

    def session(self, robot: str) -> DemoSession:
        """The :class:`DemoSession` of these options for ``robot`` (its name)."""
        return DemoSession(self.root, self.task, robot=robot, time_limit=self.time_limit)


class DemoSession:
    """The page's collection of demonstrations.

    Args:
        root: The collection folder (created if needed).
        task: The task text of the next episodes.
        robot: The robot's name (each episode's metadata).
        controller: The controller's name.
        input_device: What the operator drives with (the page: its gizmo and boxes);
            each device that moves the target during an episode is added to it
            (:meth:`note_device`: ``"page+gamepad"``).
        time_limit: Longest episode [s]; None: no limit.
        include_failed: See :class:`~mmteleop.io.dataset.Collection`.

    Raises:
        UsageError: an empty task, a bad time limit, or a bad folder.
    """

    def __init__(self, root: str | Path, task: str, *, robot: str,
                 controller: str = "weighted", input_device: str = "page",
                 time_limit: float | None = None, include_failed: bool | None = None) -> None:
        self.collection = Collection(root, include_failed=include_failed)
        self.robot, self.controller, self.input_device = robot, controller, input_device
        self.task = ""
        self.set_task(task)
        self.time_limit: float | None = None
        self.set_time_limit(time_limit)
        self._lock = threading.Lock()
        self._current: int | None = None
        self._busy = False
        self._stopping = False
        self._devices: set[str] = set()  # what moved the target in this episode
        self.last: EpisodeEntry | None = None

    def set_task(self, text: str) -> None:
        """The task text of the next episodes (and of the one in progress).

        Raises:
            UsageError: it is empty.
        """
        if not text.strip():
            raise UsageError("the task text is empty")
        self.task = text.strip()

    def set_time_limit(self, seconds: float | None) -> None:
        """The longest episode [s]; None or 0: no limit.

        Raises:
            UsageError: negative or not finite.
        """
        if seconds is not None and not (math.isfinite(seconds) and seconds >= 0):
            raise UsageError(f"the time limit must be >= 0 s, got {seconds!r}")
        self.time_limit = float(seconds) if seconds else None

    @property
    def recording(self) -> bool:
        """An episode is in progress (started, not finished)."""
        return self._current is not None

    @property
    def busy(self) -> bool:
        """An episode is being written to the collection."""
        return self._busy

    def begin(self) -> tuple[Path, dict[str, Any]]:
        """A new episode: the file and the metadata to record it with.

        Raises:
            UsageError: an episode is in progress or being written.
        """
        with self._lock:
            if self._current is not None or self._busy:
                raise UsageError("an episode is in progress: save, mark failed or discard "
                                 "it first")
            index = self.collection.next_index()
            self._current = index
            self._devices = set()
        meta = {"demonstration": {"index": index, "task": self.task, "robot": self.robot}}
        return self.collection.raw_path(index), meta

    def note_device(self, name: str) -> None:
        """``name`` (``"gamepad"``, ``"keyboard"``, a ``--master`` script's) moved the
        target: it goes in the episode's ``input_device`` (nothing between episodes)."""
        with self._lock:
            if self._current is not None and name and name != self.input_device:
                self._devices.add(str(name)[:60])

    def abandon(self) -> None:
        """The loop refused to start the episode: none is in progress."""
        with self._lock:
            self._current = None

    def claim_stop(self) -> bool:
        """Whether the caller may stop the episode in progress (once: a second save, or
        the time limit meanwhile, is refused until :meth:`finish` or
        :meth:`release_stop`)."""
        with self._lock:
            if self._current is None or self._stopping:
                return False
            self._stopping = True
            return True

    def release_stop(self) -> None:
        """The loop refused to stop: the episode goes on."""
        with self._lock:
            self._stopping = False

    def timed_out(self, elapsed: float) -> bool:
        """Whether an episode of ``elapsed`` seconds [s] is over the time limit."""
        return (self.time_limit is not None and self.recording and not self._stopping
                and elapsed >= self.time_limit)

    def finish(self, outcome: str) -> EpisodeEntry:
        """Write the episode in progress (its recording stopped) with ``outcome`` and add
        it to the collection.

        Raises:
            UsageError: no episode is in progress, or a bad outcome.
            RecordingError: it cannot be read or written.
        """
        with self._lock:
            index = self._current
            if index is None:
                raise UsageError("no episode in progress")
            device = "+".join([self.input_device, *sorted(self._devices)])
            info = EpisodeInfo(index=index, task=self.task, outcome=outcome, robot=self.robot,
                               controller=self.controller, input_device=device)
            self._current, self._busy, self._stopping = None, True, False
        try:
            entry = self.collection.add_raw(self.collection.raw_path(index), info)
            write_card(self.collection)  # the dataset's README: dataset check's numbers
        finally:
            self._busy = False
        self.last = entry
        return entry

    def status_text(self, elapsed: float | None) -> str:
        """Markdown for the page: the episode counter, the dataset's frames and
        duration, the current episode's time (``elapsed`` [s], None if unknown)."""
        c = self.collection.counts()
        fps = self.collection.fps
        lines = [f"**Episodes:** {c['success'] + c['failed'] + c['discarded']} "
                 f"({c['success']} saved, {c['failed']} failed, {c['discarded']} discarded)",
                 f"**Dataset:** {c['in_dataset']} episodes, {c['frames']} frames, "
                 f"{c['frames'] / fps:.1f} s"]
        if self.recording:
            limit = f" / {self.time_limit:g} s" if self.time_limit is not None else ""
            shown = "…" if elapsed is None else f"{elapsed:.1f} s"
            lines.append(f"**Episode {self._current}:** recording, {shown}{limit}")
        elif self._busy:
            lines.append("**Writing the episode…**")
        else:
            lines.append("No episode in progress.")
        return "  \n".join(lines)
