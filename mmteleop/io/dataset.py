"""A collection of demonstrations that grows: episodes on disk, a LeRobot dataset beside.

::

    DIR/episodes/episode-000000.mcap     one recording per episode, every outcome
    DIR/episodes/.episode-000001.mcap.part   the one being written (never read)
    DIR/episodes/.episode-000001.raw.mcap.part   a live loop's, before its outcome
    DIR/collection.json                  the ledger: one entry per episode (outcome, ...)
    DIR/lerobot/                         LeRobot v3.0: the saved episodes only
    DIR/lerobot/README.md                the dataset card (mmteleop.io.dataset_check)

Each recording's ``"episode"`` metadata (:class:`EpisodeInfo`) says its task, outcome
(``success``, ``failed``, ``discarded``), robot, controller and input device.
:meth:`Collection.add` renames a finished recording into ``episodes/``, appends it to
``lerobot/`` if its outcome is in the dataset (``success``; ``failed`` too with
``include_failed``) with :func:`~mmteleop.io.lerobot.append_episodes` (one new data
file: the earlier ones are never rewritten), then writes the ledger. The dataset's
``meta/info.json`` carries the counts of every outcome (``mmteleop_collection``).

A crash loses at most the episode being recorded: a ``.part`` file is never added; an
episode renamed but not yet in the ledger is added when the collection is next opened
(once: if the dataset had already committed it, it is not appended again — episodes
are added one at a time, so the dataset is at most one episode ahead of the ledger).
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from mmteleop.exceptions import RecordingError, UsageError, one_line
from mmteleop.io.atomic import atomic_output
from mmteleop.io.lerobot import append_episodes, repair, resample_recording
from mmteleop.io.recorder_process import open_recorder
from mmteleop.io.recording import read_recording
from mmteleop.state import StepState

__all__ = ["EPISODE_KEY", "OUTCOMES", "Collection", "EpisodeInfo", "EpisodeEntry"]

EPISODE_KEY = "episode"
"""The recording metadata key of :class:`EpisodeInfo`."""
OUTCOMES = ("success", "failed", "discarded")
LEDGER = "collection.json"
_NAME = re.compile(r"^\.?episode-(\d{6})(\.raw)?\.mcap(\.part)?$")


@dataclass(frozen=True)
class EpisodeInfo:
    """What an episode is, stored in its recording's metadata (:data:`EPISODE_KEY`).

    Attributes:
        index: The episode's number in the collection (its file name).
        task: The task text (LeRobot's task string).
        outcome: One of :data:`OUTCOMES`.
        robot: The robot's name.
        controller: The controller's name.
        input_device: What drove it: ``"page"``, ``"gamepad"``, ``"scripted"`` ...
        details: Anything else (a generated episode's target, seed, eps source).
    """

    index: int
    task: str
    outcome: str
    robot: str
    controller: str = "weighted"
    input_device: str = "scripted"
    details: dict[str, Any] | None = None

    def __post_init__(self) -> None:
        if self.outcome not in OUTCOMES:
            raise UsageError(f"outcome must be one of {', '.join(OUTCOMES)}, "
                             f"got {self.outcome!r}")
        if not self.task.strip():
            raise UsageError("the task text is empty")

    def as_metadata(self) -> dict[str, Any]:
        """The metadata value."""
        return asdict(self)

    @classmethod
    def from_metadata(cls, meta: dict[str, Any], path: Path) -> EpisodeInfo:
        """Decode it from a recording's metadata.

        Raises:
            RecordingError: the recording is not an episode.
        """
        value = meta.get(EPISODE_KEY)
        try:
            if not isinstance(value, dict):
                raise TypeError("missing")
            return cls(**value)
        except (TypeError, UsageError) as exc:
            raise RecordingError(f"{path} is not an episode of a collection "
                                 f"(its {EPISODE_KEY!r} metadata: {one_line(exc)})") from None


@dataclass(frozen=True)
class EpisodeEntry:
    """One episode in the ledger.

    Attributes:
        file: The recording's name in ``episodes/``.
        info: Its :class:`EpisodeInfo`.
        steps: Recorded control steps.
        frames: Frames at the dataset's rate (whether or not it is in the dataset).
        duration: Recorded time [s].
        dataset_episode: Its ``episode_index`` in ``lerobot/``; None: not in it.
    """

    file: str
    info: EpisodeInfo
    steps: int
    frames: int
    duration: float
    dataset_episode: int | None

    def as_json(self) -> dict[str, Any]:
        """The ledger's JSON object."""
        return {**asdict(self), "info": self.info.as_metadata()}

    @classmethod
    def from_json(cls, value: dict[str, Any]) -> EpisodeEntry:
        """Back from :meth:`as_json`."""
        return cls(**{**value, "info": EpisodeInfo(**value["info"])})


class Collection:
    """The collection at ``root`` (created if missing; a crash's leftovers repaired).

    Args:
        root: The collection folder.
        fps: Frames per second of the dataset (a new one; an existing one keeps its own).
        include_failed: Failed episodes go into the dataset too (discarded ones never),
            from now on; None: as the ledger says (False for a new collection).

    Raises:
        UsageError: ``root`` is a file, or a dataset of another fps.
        RecordingError: the folder cannot be created or its files read.
    """

    def __init__(self, root: str | Path, *, fps: float = 50.0,
                 include_failed: bool | None = None) -> None:
        self.root = Path(root)
        if self.root.exists() and not self.root.is_dir():
            raise UsageError(f"{self.root} is a file, not a collection folder")
        try:
            self.episodes_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise RecordingError(f"cannot create {self.episodes_dir}: {one_line(exc)}"
                                 ) from None
        state = repair(self.dataset_dir)
        self.fps = float(state.info["fps"]) if state.info is not None else float(fps)
        self._entries, remembered = self._read_ledger()
        self.include_failed = remembered if include_failed is None else include_failed
        for path in self._unlisted():
            self._add_file(path, committed_ahead=state.n_episodes > self._in_dataset())
            state = repair(self.dataset_dir)

    # ------------------------------------------------------------------ where

    @property
    def episodes_dir(self) -> Path:
        """``root/episodes``."""
        return self.root / "episodes"

    @property
    def dataset_dir(self) -> Path:
        """``root/lerobot``: the LeRobot dataset."""
        return self.root / "lerobot"

    @property
    def entries(self) -> tuple[EpisodeEntry, ...]:
        """Every episode added, in order."""
        return tuple(self._entries)

    def next_index(self) -> int:
        """The number of the next episode (above every file in ``episodes/``)."""
        numbers = [int(m.group(1)) for p in self.episodes_dir.iterdir()
                   if (m := _NAME.match(p.name))]
        return max(numbers, default=-1) + 1

    def episode_path(self, index: int) -> Path:
        """The final recording of episode ``index``."""
        return self.episodes_dir / f"episode-{index:06d}.mcap"

    def part_path(self, index: int) -> Path:
        """Where episode ``index`` is written until it is added (hidden, ``.part``)."""
        return self.episodes_dir / f".episode-{index:06d}.mcap.part"

    def raw_path(self, index: int) -> Path:
        """Where a live loop records episode ``index`` before its outcome is known
        (:meth:`add_raw` then writes it with its outcome)."""
        return self.episodes_dir / f".episode-{index:06d}.raw.mcap.part"

    # ------------------------------------------------------------------ what

    def counts(self) -> dict[str, int]:
        """Episodes per outcome, and ``in_dataset``, ``frames`` (of the dataset)."""
        out = {k: 0 for k in OUTCOMES}
        for e in self._entries:
            out[e.info.outcome] += 1
        out["in_dataset"] = self._in_dataset()
        out["frames"] = sum(e.frames for e in self._entries if e.dataset_episode is not None)
        return out

    def included(self, outcome: str) -> bool:
        """Whether episodes of ``outcome`` go into the dataset."""
        return outcome == "success" or (outcome == "failed" and self.include_failed)

    def _in_dataset(self) -> int:
        return sum(e.dataset_episode is not None for e in self._entries)

    # ------------------------------------------------------------------ adding

    def record(self, states: Sequence[StepState], info: EpisodeInfo,
               metadata: Mapping[str, Any], dt: float | None) -> EpisodeEntry:
        """Write ``states`` as episode ``info.index`` (its :class:`EpisodeInfo` in the
        metadata) to its ``.part`` file and :meth:`add` it.

        Raises:
            RecordingError: the recording cannot be written, or the collection updated.
        """
        part = self.part_path(info.index)
        meta = {**metadata, EPISODE_KEY: info.as_metadata()}
        with open_recorder(part, meta, dt=dt, exclusive=True) as rec:
            for state in states:
                rec.write(state)
        if rec.error:
            part.unlink(missing_ok=True)
            raise RecordingError(f"episode {info.index}: recording failed: {rec.error}")
        return self.add(part)

    def add_raw(self, raw: str | Path, info: EpisodeInfo) -> EpisodeEntry:
        """Add a live loop's recording of an episode (:meth:`raw_path`) with its outcome
        now known: written again with ``info`` in its metadata (its states and the
        loop's metadata as they were), added, and the raw file removed.

        Raises:
            RecordingError: it cannot be read, or the episode not written.
        """
        raw = Path(raw)
        rec = read_recording(raw)
        if not rec.states:
            raise RecordingError(f"episode {info.index} has no steps")
        keep = {k: v for k, v in rec.metadata.items()
                if k not in ("schema_version", "software_version", "time_base")}
        period = rec.states[1].t - rec.states[0].t if len(rec.states) > 1 else None
        entry = self.record(rec.states, info, keep, period)
        raw.unlink(missing_ok=True)
        return entry

    def add(self, recording: str | Path) -> EpisodeEntry:
        """Add a finished recording (with :class:`EpisodeInfo` metadata) as the next
        episode: renamed to ``episodes/episode-N.mcap``, appended to the dataset if its
        outcome is included, then listed in the ledger.

        Raises:
            RecordingError: it cannot be read, is not an episode, or cannot be written.
        """
        source = Path(recording)
        index = EpisodeInfo.from_metadata(read_recording(source).metadata, source).index
        final = self.episode_path(index)
        if final.exists():
            raise RecordingError(f"episode {index} exists already: {final}")
        try:
            source.replace(final)
        except OSError as exc:
            raise RecordingError(f"cannot move {source} to {final}: {one_line(exc)}"
                                 ) from None
        return self._add_file(final, committed_ahead=False)

    def _add_file(self, path: Path, committed_ahead: bool) -> EpisodeEntry:
        rec = read_recording(path)
        info = EpisodeInfo.from_metadata(rec.metadata, path)
        episode = resample_recording(rec, self.fps)
        in_dataset = self.included(info.outcome)
        number = self._in_dataset() if in_dataset else None
        entry = EpisodeEntry(path.name, info, len(rec.states), episode.length,
                             float(rec.duration), number)
        entries = [*self._entries, entry]
        extra = {"mmteleop_collection": _counts(entries, self.include_failed)}
        fps: float = int(self.fps) if self.fps.is_integer() else self.fps
        if in_dataset and not committed_ahead:
            append_episodes(self.dataset_dir, [episode], fps, extra_info=extra)
        elif (self.dataset_dir / "meta" / "info.json").exists():
            append_episodes(self.dataset_dir, [], fps, extra_info=extra)
        self._entries = entries
        self._write_ledger()
        return entry

    # ------------------------------------------------------------------ the ledger

    def _unlisted(self) -> list[Path]:
        listed = {e.file for e in self._entries}
        return sorted(p for p in self.episodes_dir.glob("episode-*.mcap")
                      if p.name not in listed)

    def _read_ledger(self) -> tuple[list[EpisodeEntry], bool]:
        path = self.root / LEDGER
        if not path.exists():
            return [], False
        try:
            value = json.loads(path.read_text(encoding="utf-8"))
            return ([EpisodeEntry.from_json(e) for e in value["episodes"]],
                    bool(value["include_failed"]))
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise RecordingError(f"cannot read {path}: {one_line(exc)}") from None

    def _write_ledger(self) -> None:
        payload = {"fps": self.fps, "include_failed": self.include_failed,
                   "counts": self.counts(), "episodes": [e.as_json() for e in self._entries]}
        with atomic_output(self.root / LEDGER, "the ledger", error=RecordingError) as tmp:
            tmp.write_text(json.dumps(payload, indent=1) + "\n", encoding="utf-8")


def _counts(entries: list[EpisodeEntry], include_failed: bool) -> dict[str, Any]:
    out: dict[str, Any] = {k: sum(e.info.outcome == k for e in entries) for k in OUTCOMES}
    out["in_dataset"] = sum(e.dataset_episode is not None for e in entries)
    out["include_failed"] = include_failed
    return out
