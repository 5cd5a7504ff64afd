"""What a LeRobot dataset on disk holds, as far as ``meta/info.json`` commits it.

:func:`~mmteleop.io.lerobot.append_episodes` writes each new data and ``meta/episodes``
file under a temporary name and renames it, then ``tasks``, ``stats`` and, last,
``info.json``: its ``total_episodes`` is the commit. A process killed between two of
those renames leaves files beyond the commit (a data file, an episodes file) and
perhaps a temporary ``.NAME.*.part``; :func:`recover` removes them, so the dataset is
again exactly its committed episodes (LeRobot loads every ``data/*/*.parquet``: an
orphan file would add rows). No partial parquet file can exist: a file has its final
name only once it is complete.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mmteleop.exceptions import RecordingError, UsageError, one_line

__all__ = ["CHUNKS_SIZE", "DATA_PATH", "EPISODES_PATH", "TASKS_PATH", "DatasetState",
           "read_columns", "recover"]

DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
TASKS_PATH = "meta/tasks.parquet"
CHUNKS_SIZE = 1000
"""Files per chunk folder (LeRobot's ``chunks_size``): file ``k`` of the dataset is
``chunk-{k // 1000}/file-{k % 1000}``."""


@dataclass(frozen=True)
class DatasetState:
    """The committed contents of a dataset folder.

    Attributes:
        root: The dataset folder.
        info: ``meta/info.json``, None for a new dataset.
        episodes: One dict per committed episode (the ``meta/episodes`` rows but the
            statistics), in episode order.
        tasks: Task string -> ``task_index``.
        removed: Files :func:`recover` removed (left by a crash).
    """

    root: Path
    info: dict[str, Any] | None
    episodes: tuple[dict[str, Any], ...]
    tasks: dict[str, int] = field(default_factory=dict)
    removed: tuple[Path, ...] = ()

    @property
    def n_episodes(self) -> int:
        """Committed episodes."""
        return len(self.episodes)

    @property
    def n_frames(self) -> int:
        """Committed frames."""
        return int(self.episodes[-1]["dataset_to_index"]) if self.episodes else 0

    @property
    def n_files(self) -> int:
        """Data files (one per append): the next one's index."""
        files = {(e["data/chunk_index"], e["data/file_index"]) for e in self.episodes}
        return len(files)

    def data_files(self) -> list[Path]:
        """The committed data files, in order."""
        files = sorted({(e["data/chunk_index"], e["data/file_index"]) for e in self.episodes})
        return [self.root / DATA_PATH.format(chunk_index=c, file_index=f) for c, f in files]

    def check(self, layouts: set[tuple[tuple[str, ...], tuple[str, ...]]], fps: float
              ) -> None:
        """Raise UsageError unless episodes of these ``layouts`` (one ``(state names,
        action names)`` per robot) at ``fps`` fit this dataset (one robot, its fps, as
        many inputs in ``action``: a dataset written before ``action`` held a holonomic
        base's ``v_y`` has one fewer)."""
        states = {names for names, _ in layouts}
        sizes = {len(inputs) for _, inputs in layouts}
        held = sizes
        if self.info is not None:
            features = self.info["features"]
            states.add(tuple(features["observation.state"]["names"]))
            held = {int(features["action"]["shape"][0])}
            sizes |= held
            if float(self.info["fps"]) != float(fps):
                raise UsageError(f"the dataset {self.root} is at {self.info['fps']} fps, "
                                 f"not {fps:g}")
        if len(states) > 1:
            raise UsageError("the recordings are of robots with different joints; "
                             "export them to separate datasets")
        if len(sizes) > 1:
            new = sorted(sizes - held) or sorted(sizes)
            raise UsageError(f"the dataset {self.root}'s action has {min(held)} inputs, "
                             f"these episodes' {new[-1]} (a dataset made before action "
                             "held every input?): add them to a new dataset")

    def data_columns(self, keys: Sequence[str]) -> dict[str, list[np.ndarray]]:
        """Each column of every committed data file: ``key -> [array per file]``."""
        out: dict[str, list[np.ndarray]] = {k: [] for k in keys}
        for path in self.data_files():
            for key, values in read_columns(path, keys).items():
                out[key].append(values)
        return out


    def episode_stats(self, keys: Sequence[str], stats: Sequence[str]
                      ) -> dict[str, dict[str, np.ndarray]]:
        """The committed episodes' statistics, from their ``meta/episodes`` rows (the
        data files are not read): ``key -> stat -> (n_episodes, d)`` float64 arrays."""
        columns = [f"stats/{k}/{s}" for k in keys for s in stats]
        files = sorted({(e["meta/episodes/chunk_index"], e["meta/episodes/file_index"])
                        for e in self.episodes})
        parts: dict[str, list[np.ndarray]] = {c: [] for c in ["episode_index", *columns]}
        for chunk, file in files:
            path = self.root / EPISODES_PATH.format(chunk_index=chunk, file_index=file)
            for name, values in read_columns(path, list(parts)).items():
                parts[name].append(values)
        index = np.concatenate(parts.pop("episode_index"))
        order = np.argsort(index, kind="stable")
        order = order[index[order] < self.n_episodes]
        out: dict[str, dict[str, np.ndarray]] = {k: {} for k in keys}
        for k in keys:
            for s in stats:
                values = np.concatenate(parts[f"stats/{k}/{s}"]).astype(np.float64)
                out[k][s] = values.reshape(len(index), -1)[order]
        return out


def read_columns(path: Path, keys: Sequence[str]) -> dict[str, np.ndarray]:
    """Columns of a data file as arrays: ``(n,)`` for scalars, ``(n, d)`` for vectors,
    in the stored dtype."""
    import pyarrow.parquet as pq

    table = pq.read_table(path, columns=list(keys))
    out: dict[str, np.ndarray] = {}
    for key in keys:
        column = table.column(key).combine_chunks()
        if hasattr(column, "flatten"):  # a list column
            flat = column.flatten().to_numpy(zero_copy_only=False)
            out[key] = np.asarray(flat).reshape(len(column), -1)
        else:
            out[key] = column.to_numpy(zero_copy_only=False)
    return out


def _load_json(path: Path) -> dict[str, Any] | None:
    if not path.exists():
        return None
    try:
        value = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise RecordingError(f"cannot read {path}: {one_line(exc)}") from None
    if not isinstance(value, dict):
        raise RecordingError(f"{path} is not a JSON object")
    return value


_ROW_KEYS = ("episode_index", "tasks", "length", "data/chunk_index", "data/file_index",
             "dataset_from_index", "dataset_to_index", "meta/episodes/chunk_index",
             "meta/episodes/file_index")


def _episode_rows(root: Path, committed: int) -> tuple[list[dict[str, Any]], list[Path]]:
    """The committed rows of every ``meta/episodes`` file, and the files beyond them."""
    import pyarrow.parquet as pq

    rows: list[dict[str, Any]] = []
    orphans: list[Path] = []
    for path in sorted((root / "meta" / "episodes").glob("chunk-*/file-*.parquet")):
        table = pq.read_table(path, columns=list(_ROW_KEYS)).to_pylist()
        if table and all(r["episode_index"] < committed for r in table):
            rows.extend(table)
        else:
            orphans.append(path)
    rows.sort(key=lambda r: r["episode_index"])
    if [r["episode_index"] for r in rows] != list(range(committed)):
        raise RecordingError(f"{root}: meta/episodes does not hold episodes 0 .. "
                             f"{committed - 1} that meta/info.json counts")
    return rows, orphans


def _tasks(root: Path) -> dict[str, int]:
    import pandas as pd

    path = root / TASKS_PATH
    if not path.exists():
        return {}
    frame = pd.read_parquet(path)
    return {str(t): int(i) for t, i in zip(frame.index, frame["task_index"], strict=True)}


def recover(root: str | Path, *, remove: bool = True) -> DatasetState:
    """The committed state of the dataset at ``root``, after removing what a crash left
    (with ``remove``; else only listed in :attr:`DatasetState.removed`, for a reader).

    Removed: ``data`` and ``meta/episodes`` files that no committed episode uses, and
    temporary ``.*.part`` files. For a folder without ``meta/info.json`` (a new
    dataset, or one killed before its first commit) every parquet file and the stats
    go. ``stats.json`` is then stale only if something was removed (see
    :func:`~mmteleop.io.lerobot.repair`).

    Raises:
        RecordingError: the files cannot be read, or contradict ``info.json``.
    """
    root = Path(root)
    info = _load_json(root / "meta" / "info.json")
    try:
        rows, orphans = _episode_rows(root, int(info["total_episodes"]) if info else 0)
        used = {(r["data/chunk_index"], r["data/file_index"]) for r in rows}
        for path in sorted((root / "data").glob("chunk-*/file-*.parquet")):
            chunk, file = int(path.parent.name[6:]), int(path.stem[5:])
            if (chunk, file) not in used:
                orphans.append(path)
        orphans.extend(root.glob("**/.*.part"))
        if info is None:
            orphans.extend(p for p in (root / TASKS_PATH, root / "meta" / "stats.json")
                           if p.exists())
        for path in orphans if remove else ():
            path.unlink()
        tasks = _tasks(root)
    except (OSError, ValueError, KeyError) as exc:
        raise RecordingError(f"cannot read the dataset {root}: {one_line(exc)}") from None
    return DatasetState(root, info, tuple(rows), tasks, tuple(orphans))
