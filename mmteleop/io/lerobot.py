"""LeRobot datasets (v3.0 layout) from recordings: one episode per recording.

Learning from demonstrations uses LeRobot-style datasets; :func:`export_lerobot` writes
one from any number of recordings (docs/lerobot.md has the mapping)::

    DIR/meta/info.json                                 features, dtypes, shapes, names, fps
    DIR/meta/stats.json                                min, max, mean, std, count, quantiles
    DIR/meta/tasks.parquet                             the task strings (index) -> task_index
    DIR/meta/episodes/chunk-000/file-000.parquet       one row per episode (+ its stats)
    DIR/data/chunk-000/file-000.parquet                one row per frame, every episode

Each recording is resampled to ``fps`` frames per second on its own time base (``t``
since the recording started): frame ``f`` is at ``f / fps``; its observation is the
state recorded at that time (the last one at or before it), its ``action`` the mean of
the applied inputs ``eta = [v_x, omega, qdot_1 .. qdot_8]`` over the states of the
frame's interval ``[f / fps, (f + 1) / fps)`` (so that an action times the frame
period is the motion it commands, eqs. 4-5). Written with pyarrow (and pandas, for
``tasks.parquet``, whose index LeRobot reads back as the task): the ``[lerobot]`` extra.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mmteleop.exceptions import RecordingError, UsageError, one_line
from mmteleop.io.atomic import atomic_folder, check_folder_free
from mmteleop.io.metadata import RunMetadata
from mmteleop.io.recording import Recording, read_recording

__all__ = ["CODEBASE_VERSION", "FEATURES", "LeRobotEpisode", "export_lerobot",
           "resample_recording"]

CODEBASE_VERSION = "v3.0"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
TASKS_PATH = "meta/tasks.parquet"
_POSE_NAMES = ["x", "y", "z", "qw", "qx", "qy", "qz"]
_ACTION_NAMES = ["v_x", "omega", *(f"qdot_{k}" for k in range(1, 9))]
_INDEX = {"dtype": "int64", "shape": [1], "names": None}
FEATURES: dict[str, dict[str, Any]] = {
    "observation.state": {"dtype": "float32", "shape": [11], "names": None},
    "action": {"dtype": "float32", "shape": [10], "names": _ACTION_NAMES},
    "observation.ee_pose": {"dtype": "float32", "shape": [7], "names": _POSE_NAMES},
    "observation.target_pose": {"dtype": "float32", "shape": [7], "names": _POSE_NAMES},
    "observation.eps": {"dtype": "float32", "shape": [1], "names": ["eps"]},
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": _INDEX,
    "episode_index": _INDEX,
    "index": _INDEX,
    "task_index": _INDEX,
}
"""The dataset's features (``observation.state``'s names are the recording's joint
names: ``base_x, base_y, base_yaw, joint_1 .. joint_8``)."""
_QUANTILES = {"q01": 0.01, "q10": 0.10, "q50": 0.50, "q90": 0.90, "q99": 0.99}
_EXTRA = 'LeRobot export needs pyarrow and pandas: pip install -e ".[lerobot]"'


@dataclass(frozen=True)
class LeRobotEpisode:
    """One recording resampled to the dataset's frame rate.

    Attributes:
        source: The recording.
        task: The task string (the scenario's description, or ``"teleoperation"``).
        joint_names: Names of ``observation.state``'s 11 entries.
        frames: One array per feature of :data:`FEATURES` but the indices, one row per
            frame: float32, shape ``(n_frames, *shape)`` (``(n_frames,)`` for shape [1]).
    """

    source: Path
    task: str
    joint_names: tuple[str, ...]
    frames: dict[str, np.ndarray]

    @property
    def length(self) -> int:
        """Number of frames."""
        return int(self.frames["timestamp"].shape[0])


def _task(recording: Recording) -> str:
    scenario = recording.metadata.get("scenario")
    if isinstance(scenario, dict) and isinstance(scenario.get("description"), str):
        return f"{scenario.get('name', 'scenario')}: {scenario['description']}"
    return "teleoperation"


def resample_recording(recording: Recording, fps: float) -> LeRobotEpisode:
    """``recording`` at ``fps`` frames per second (see the module doc).

    Raises:
        RecordingError: the recording has no states.
    """
    states = recording.states
    if not states:
        raise RecordingError(f"nothing to export: {recording.path} has no steps")
    t = np.array([s.t for s in states])
    n_frames = math.floor((t[-1] - t[0]) * fps + 1e-6) + 1
    frame_t = t[0] + np.arange(n_frames) / fps
    tol = 1e-9 * max(1.0, float(abs(t[-1])))
    at = np.searchsorted(t, frame_t + tol, side="right") - 1  # the state at each frame
    start = np.searchsorted(t, frame_t - tol, side="left")
    end = np.append(start[1:], len(states))
    end = np.maximum(end, start + 1)  # a frame shorter than a step: its own state
    start = np.minimum(start, len(states) - 1)
    eta = np.array([[s.v_x, s.omega, *s.dq] for s in states])
    sums = np.vstack([np.zeros(eta.shape[1]), np.cumsum(eta, axis=0)])
    action = (sums[end] - sums[start]) / (end - start)[:, None]

    def pick(get: Any) -> np.ndarray:
        return np.array([get(states[i]) for i in at.tolist()], dtype=np.float64)

    frames = {
        "observation.state": pick(lambda s: [*s.base, *s.q]),
        "action": action,
        "observation.ee_pose": pick(lambda s: [*s.p_world_ee, *s.q_world_ee]),
        "observation.target_pose": pick(lambda s: [*s.p_world_target, *s.q_world_target]),
        "observation.eps": pick(lambda s: s.eps),
        "timestamp": np.arange(n_frames) / fps,
    }
    joint_names = RunMetadata.from_metadata(recording.metadata).joint_names
    return LeRobotEpisode(recording.path, _task(recording), joint_names,
                          {k: v.astype(np.float32) for k, v in frames.items()})


def feature_stats(values: np.ndarray) -> dict[str, list[float]]:
    """LeRobot's statistics of one feature over frames (axis 0), as JSON lists.

    ``min, max, mean, std`` (population), ``count`` and the quantiles ``q01 .. q99``,
    each of the feature's shape (``[1]`` for a scalar feature), computed in float64.
    """
    x = np.asarray(values, dtype=np.float64).reshape(len(values), -1)
    out = {"min": x.min(axis=0), "max": x.max(axis=0), "mean": x.mean(axis=0),
           "std": x.std(axis=0), "count": np.array([len(x)], dtype=np.float64)}
    for name, q in _QUANTILES.items():
        out[name] = np.quantile(x, q, axis=0)
    return {k: v.tolist() for k, v in out.items()}


def _columns(episodes: Sequence[LeRobotEpisode], tasks: dict[str, int]
             ) -> dict[str, np.ndarray]:
    """Every episode's frames stacked, with the index columns."""
    cols: dict[str, np.ndarray] = {
        key: np.concatenate([e.frames[key] for e in episodes]) for key in episodes[0].frames
    }
    lengths = [e.length for e in episodes]
    cols["frame_index"] = np.concatenate([np.arange(n) for n in lengths]).astype(np.int64)
    cols["episode_index"] = np.repeat(np.arange(len(episodes)), lengths).astype(np.int64)
    cols["index"] = np.arange(sum(lengths), dtype=np.int64)
    cols["task_index"] = np.repeat([tasks[e.task] for e in episodes], lengths).astype(
        np.int64)
    return cols


def _arrow_table(columns: dict[str, np.ndarray]) -> Any:
    import pyarrow as pa

    arrays = {}
    for key, values in columns.items():
        if values.ndim == 2:
            arrays[key] = pa.array(list(values), type=pa.list_(pa.float32()))
        else:
            arrays[key] = pa.array(values)
    return pa.table(arrays)


def _episodes_table(episodes: Sequence[LeRobotEpisode], columns: dict[str, np.ndarray]
                    ) -> Any:
    """One row per episode, with its statistics (of its rows of the dataset's columns)."""
    import pyarrow as pa

    lengths = np.array([e.length for e in episodes])
    ends = np.cumsum(lengths)
    rows: dict[str, Any] = {
        "episode_index": list(range(len(episodes))),
        "tasks": [[e.task] for e in episodes],
        "length": lengths.tolist(),
        "data/chunk_index": [0] * len(episodes),
        "data/file_index": [0] * len(episodes),
        "dataset_from_index": (ends - lengths).tolist(),
        "dataset_to_index": ends.tolist(),
        "meta/episodes/chunk_index": [0] * len(episodes),
        "meta/episodes/file_index": [0] * len(episodes),
    }
    for lo, hi in zip(rows["dataset_from_index"], rows["dataset_to_index"], strict=True):
        for key, values in columns.items():
            for stat, value in feature_stats(values[lo:hi]).items():
                rows.setdefault(f"stats/{key}/{stat}", []).append(value)
    return pa.table(rows)


def _info(episodes: Sequence[LeRobotEpisode], fps: float, n_tasks: int) -> dict[str, Any]:
    features = json.loads(json.dumps(FEATURES))
    features["observation.state"]["names"] = list(episodes[0].joint_names)
    total = sum(e.length for e in episodes)
    return {
        "codebase_version": CODEBASE_VERSION, "robot_type": "mmteleop_mobile_manipulator",
        "total_episodes": len(episodes), "total_frames": total, "total_tasks": n_tasks,
        "chunks_size": 1000, "data_files_size_in_mb": 100, "video_files_size_in_mb": 200,
        "fps": fps, "splits": {"train": f"0:{len(episodes)}"}, "data_path": DATA_PATH,
        "video_path": None, "features": features,
    }


def _write(root: Path, episodes: Sequence[LeRobotEpisode], fps: float) -> None:
    """The dataset's files under ``root`` (an empty folder)."""
    import pandas as pd
    import pyarrow.parquet as pq

    tasks = {task: i for i, task in enumerate(dict.fromkeys(e.task for e in episodes))}
    columns = _columns(episodes, tasks)
    data = root / DATA_PATH.format(chunk_index=0, file_index=0)
    meta = root / EPISODES_PATH.format(chunk_index=0, file_index=0)
    for folder in (data.parent, meta.parent):
        folder.mkdir(parents=True)
    pq.write_table(_arrow_table(columns), data)
    pq.write_table(_episodes_table(episodes, columns), meta)
    pd.DataFrame({"task_index": list(tasks.values())},
                 index=pd.Index(list(tasks), name="task")).to_parquet(root / TASKS_PATH)
    stats = {key: feature_stats(values) for key, values in columns.items()}
    for name, payload in (("info.json", _info(episodes, fps, len(tasks))),
                          ("stats.json", stats)):
        (root / "meta" / name).write_text(json.dumps(payload, indent=4) + "\n",
                                          encoding="utf-8")


def _recordings(source: Path) -> list[Path]:
    if source.is_dir():
        paths = sorted(source.glob("*.mcap"))
        if not paths:
            raise UsageError(f"no recordings (*.mcap) in {source}")
        return paths
    return [source]


def export_lerobot(source: str | Path, out: str | Path, *, fps: float = 50.0
                   ) -> list[LeRobotEpisode]:
    """Write a LeRobot v3.0 dataset from a recording, or a folder of them (sorted by name).

    Args:
        source: A recording, or a folder whose ``*.mcap`` files each become an episode.
        out: The dataset folder to create; it must not exist (or be empty, or be a
            symbolic link, which is replaced: never written through). Nothing is left
            behind on error: the files go to a temporary folder first
            (:func:`~mmteleop.io.atomic.atomic_folder`).
        fps: Frames per second, positive; an integer is what LeRobot expects.

    Returns:
        The episodes written, in episode order.

    Raises:
        UsageError: no recording, a bad ``fps``, ``out`` exists and is not empty, the
            recordings are of different robots, or pyarrow / pandas are missing.
        RecordingError: a recording cannot be read, or the dataset cannot be written.
    """
    try:
        import pandas  # noqa: F401
        import pyarrow  # noqa: F401
    except ImportError:
        raise UsageError(_EXTRA) from None
    if not (math.isfinite(fps) and fps > 0):
        raise UsageError(f"--fps must be a positive number, got {fps!r}")
    out = Path(out)
    check_folder_free(out)  # before reading any recording
    episodes = [resample_recording(read_recording(p), fps) for p in _recordings(Path(source))]
    names = {e.joint_names for e in episodes}
    if len(names) > 1:
        raise UsageError("the recordings are of robots with different joints; "
                         "export them to separate datasets")
    fps_out: float = int(fps) if float(fps).is_integer() else float(fps)
    try:
        with atomic_folder(out, "the dataset", error=RecordingError) as scratch:
            _write(scratch, episodes, fps_out)
    except OSError as exc:
        raise RecordingError(f"cannot write {out}: {one_line(exc)}") from None
    return episodes
