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
the applied inputs ``eta`` over the states of the frame's interval ``[f / fps, (f + 1)
/ fps)`` (so that an action times the frame period is the motion it commands, eqs.
4-5). ``eta`` is the recorded robot's whole input vector, in its description's order
(``input_names``: the base's ``v_x, [v_y,] omega``, none for a fixed base, then the
section joints), and ``observation.state`` its whole configuration (the base pose, if
it has one, then the section joints); :func:`recorded_layout` reads both from the
metadata, the embedded robot's where a recording names no robot. Written with pyarrow
(and pandas, for ``tasks.parquet``, whose index LeRobot reads back as the task): the
``[lerobot]`` extra.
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
from mmteleop.io.atomic import atomic_folder, atomic_output, check_folder_free
from mmteleop.io.lerobot_state import (
    CHUNKS_SIZE,
    DATA_PATH,
    EPISODES_PATH,
    TASKS_PATH,
    DatasetState,
    recover,
)
from mmteleop.io.recording import Recording, read_recording
from mmteleop.robot.joints import ARM_JOINTS, BASE_JOINTS

__all__ = ["CODEBASE_VERSION", "FEATURES", "LeRobotEpisode", "RecordedLayout",
           "aggregate_stats", "append_episodes", "export_lerobot", "recorded_layout", "repair",
           "resample_recording"]

CODEBASE_VERSION = "v3.0"
_POSE_NAMES = ["x", "y", "z", "qw", "qx", "qy", "qz"]
_ACTION_NAMES = ["v_x", "omega", *ARM_JOINTS]
_BASE_INPUTS = {"v_x": "v_x", "v_y": "v_y", "omega": "omega"}  # input -> StepState field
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
"""The dataset's features, as for the embedded robot (``observation.state``'s names are
the recording's configuration names, ``action``'s its input names: shapes and names
follow the recorded robot, :func:`recorded_layout`)."""
_QUANTILES = {"q01": 0.01, "q10": 0.10, "q50": 0.50, "q90": 0.90, "q99": 0.99}
_EXTRA = 'LeRobot export needs pyarrow and pandas: pip install -e ".[lerobot]"'


@dataclass(frozen=True)
class LeRobotEpisode:
    """One recording resampled to the dataset's frame rate.

    Attributes:
        source: The recording.
        task: The task string (the scenario's description, or ``"teleoperation"``).
        joint_names: Names of ``observation.state``'s entries.
        frames: One array per feature of :data:`FEATURES` but the indices, one row per
            frame: float32, shape ``(n_frames, *shape)`` (``(n_frames,)`` for shape [1]).
        action_names: Names of ``action``'s entries (the robot's inputs; the embedded
            robot's by default).
    """

    source: Path
    task: str
    joint_names: tuple[str, ...]
    frames: dict[str, np.ndarray]
    action_names: tuple[str, ...] = tuple(_ACTION_NAMES)

    @property
    def length(self) -> int:
        """Number of frames."""
        return int(self.frames["timestamp"].shape[0])


def _task(recording: Recording) -> str:
    episode = recording.metadata.get("episode")
    if isinstance(episode, dict) and isinstance(episode.get("task"), str):
        return str(episode["task"])
    scenario = recording.metadata.get("scenario")
    if isinstance(scenario, dict) and isinstance(scenario.get("description"), str):
        return f"{scenario.get('name', 'scenario')}: {scenario['description']}"
    return "teleoperation"


@dataclass(frozen=True)
class RecordedLayout:
    """What a recording's states hold, by name.

    Attributes:
        state_names: The configuration's names: the base pose's (none for a fixed
            base), then the section joints'.
        input_names: The inputs ``eta`` in order: the base's, then the section joints'.
        n_base: Number of base inputs (0 fixed, 2 ``v_x, omega``, 3 ``v_x, v_y, omega``).
    """

    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    n_base: int


def _strings(value: Any) -> tuple[str, ...] | None:
    if isinstance(value, list) and all(isinstance(v, str) for v in value):
        return tuple(value)
    return None


def recorded_layout(recording: Recording) -> RecordedLayout:
    """The recorded robot's configuration and input names, from its metadata
    (``robot_description.input_names``, ``joint_names``); the embedded robot's for a
    recording that names no robot (made before recordings did).

    Raises:
        RecordingError: the names do not fit the recorded states.
    """
    meta = recording.metadata
    n_joints = len(recording.states[0].dq)
    rd = meta.get("robot_description")
    inputs = _strings(rd.get("input_names")) if isinstance(rd, dict) else None
    if inputs is None:  # no robot named: the embedded robot's inputs
        inputs = ("v_x", "omega", *(ARM_JOINTS if n_joints == len(ARM_JOINTS)
                                    else (f"joint_{k}" for k in range(1, n_joints + 1))))
    n_base = len(inputs) - n_joints
    if n_base not in (0, 2, 3) or not set(inputs[:n_base]) <= set(_BASE_INPUTS):
        raise RecordingError(f"{recording.path}: the recorded inputs {list(inputs)} do not "
                             f"fit its states ({n_joints} joints)")
    names = _strings(meta.get("joint_names"))
    n_state = (3 if n_base else 0) + n_joints
    if names is None or len(names) != n_state:
        names = (BASE_JOINTS if n_base else ()) + tuple(inputs[n_base:])
    return RecordedLayout(names, inputs, n_base)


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
    layout = recorded_layout(recording)
    base = [_BASE_INPUTS[name] for name in layout.input_names[:layout.n_base]]
    eta = np.array([[*(getattr(s, b) for b in base), *s.dq] for s in states])
    sums = np.vstack([np.zeros(eta.shape[1]), np.cumsum(eta, axis=0)])
    action = (sums[end] - sums[start]) / (end - start)[:, None]

    def pick(get: Any) -> np.ndarray:
        return np.array([get(states[i]) for i in at.tolist()], dtype=np.float64)

    frames = {
        "observation.state": pick(lambda s: [*s.base, *s.q] if layout.n_base else s.q),
        "action": action,
        "observation.ee_pose": pick(lambda s: [*s.p_world_ee, *s.q_world_ee]),
        "observation.target_pose": pick(lambda s: [*s.p_world_target, *s.q_world_target]),
        "observation.eps": pick(lambda s: s.eps),
        "timestamp": np.arange(n_frames) / fps,
    }
    return LeRobotEpisode(recording.path, _task(recording), layout.state_names,
                          {k: v.astype(np.float32) for k, v in frames.items()},
                          layout.input_names)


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


_STATS = ("min", "max", "mean", "std", "count", *_QUANTILES)


def aggregate_stats(per_episode: dict[str, np.ndarray]) -> dict[str, list[float]]:
    """One feature's statistics over several episodes from theirs (``stat -> (n, d)``,
    as :func:`feature_stats` gives them, one row per episode), as LeRobot's own
    ``aggregate_feature_stats`` merges them: ``min``, ``max``, ``count`` and ``mean``
    exact, ``std`` by the parallel algorithm (exact up to rounding), the quantiles the
    count-weighted mean of the episodes' (an approximation)."""
    counts = per_episode["count"][:, :1]
    total = counts.sum()
    mean = (per_episode["mean"] * counts).sum(axis=0) / total
    var = ((per_episode["std"] ** 2 + (per_episode["mean"] - mean) ** 2) * counts
           ).sum(axis=0) / total
    out = {"min": per_episode["min"].min(axis=0), "max": per_episode["max"].max(axis=0),
           "mean": mean, "std": np.sqrt(var), "count": np.array([total])}
    for name in _QUANTILES:
        out[name] = (per_episode[name] * counts).sum(axis=0) / total
    return {k: np.asarray(v, dtype=np.float64).tolist() for k, v in out.items()}


def _dataset_stats(state: DatasetState, columns: dict[str, np.ndarray],
                   new: dict[str, dict[str, list[list[float]]]]) -> dict[str, Any]:
    """``stats.json`` after an append of ``columns`` (whose episodes' statistics are
    ``new``: key -> stat -> one list per episode): over the new frames for a new
    dataset, else merged (:func:`aggregate_stats`) with the dataset's ``stats.json`` if
    it covers exactly the committed frames (its ``count``), else (a crash left it
    stale) with every committed episode's statistics from ``meta/episodes``. No earlier
    data file is read."""
    if state.n_episodes == 0:
        return {key: feature_stats(values) for key, values in columns.items()}
    earlier = _committed_stats(state, list(columns))
    return {key: aggregate_stats({
        stat: np.vstack([earlier[key][stat], np.array(new[key][stat], dtype=np.float64)
                         .reshape(len(new[key][stat]), -1)]) for stat in _STATS})
        for key in columns}


def _committed_stats(state: DatasetState, keys: list[str]) -> dict[str, dict[str, np.ndarray]]:
    """Statistics of the committed frames to merge with: ``key -> stat -> (n, d)``, one
    row (``stats.json``) or one per episode."""
    try:
        saved = json.loads((state.root / "meta" / "stats.json").read_text(encoding="utf-8"))
        rows = {key: {stat: np.array(saved[key][stat], dtype=np.float64).reshape(1, -1)
                      for stat in _STATS} for key in keys}
        if all(rows[key]["count"].tolist() == [[state.n_frames]] for key in keys):
            return rows
    except (OSError, ValueError, KeyError, TypeError):
        pass  # missing, unreadable or not ours: from the episodes' own
    return state.episode_stats(keys, _STATS)


def _columns(episodes: Sequence[LeRobotEpisode], tasks: dict[str, int], first_episode: int,
             first_index: int) -> dict[str, np.ndarray]:
    """Every episode's frames stacked, with the index columns (episodes numbered from
    ``first_episode``, frames from ``first_index``: what the dataset holds before them)."""
    cols: dict[str, np.ndarray] = {
        key: np.concatenate([e.frames[key] for e in episodes]) for key in episodes[0].frames
    }
    lengths = [e.length for e in episodes]
    cols["frame_index"] = np.concatenate([np.arange(n) for n in lengths]).astype(np.int64)
    cols["episode_index"] = np.repeat(first_episode + np.arange(len(episodes)),
                                      lengths).astype(np.int64)
    cols["index"] = first_index + np.arange(sum(lengths), dtype=np.int64)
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


def _episode_rows(episodes: Sequence[LeRobotEpisode], columns: dict[str, np.ndarray],
                  where: tuple[int, int]) -> dict[str, Any]:
    """One row per episode, with its statistics (of its rows of the dataset's columns):
    the ``meta/episodes`` table's columns; ``where``: the chunk and file index of the
    data file and of this table (the same)."""
    lengths = np.array([e.length for e in episodes])
    ends = np.cumsum(lengths)
    first = int(columns["index"][0])
    n = len(episodes)
    rows: dict[str, Any] = {
        "episode_index": (int(columns["episode_index"][0]) + np.arange(n)).tolist(),
        "tasks": [[e.task] for e in episodes],
        "length": lengths.tolist(),
        "data/chunk_index": [where[0]] * n,
        "data/file_index": [where[1]] * n,
        "dataset_from_index": (first + ends - lengths).tolist(),
        "dataset_to_index": (first + ends).tolist(),
        "meta/episodes/chunk_index": [where[0]] * n,
        "meta/episodes/file_index": [where[1]] * n,
    }
    for lo, hi in zip((ends - lengths).tolist(), ends.tolist(), strict=True):
        for key, values in columns.items():
            for stat, value in feature_stats(values[lo:hi]).items():
                rows.setdefault(f"stats/{key}/{stat}", []).append(value)
    return rows


def _info(episode: LeRobotEpisode, fps: float, totals: tuple[int, int, int],
          extra: dict[str, Any]) -> dict[str, Any]:
    """``meta/info.json``: the features (shapes of ``episode``'s frames), ``totals`` =
    (episodes, frames, tasks), and ``extra`` keys (e.g. the collection's counts)."""
    features = json.loads(json.dumps(FEATURES))
    features["observation.state"]["names"] = list(episode.joint_names)
    features["action"]["names"] = list(episode.action_names)
    for key, values in episode.frames.items():  # any robot: its own numbers of joints
        if values.ndim == 2:
            features[key]["shape"] = [int(values.shape[1])]
    n_episodes, n_frames, n_tasks = totals
    return {
        "codebase_version": CODEBASE_VERSION, "robot_type": "mmteleop_mobile_manipulator",
        "total_episodes": n_episodes, "total_frames": n_frames, "total_tasks": n_tasks,
        "chunks_size": CHUNKS_SIZE, "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 200, "fps": fps, "splits": {"train": f"0:{n_episodes}"},
        "data_path": DATA_PATH, "video_path": None, "features": features, **extra,
    }


def _write_json(path: Path, payload: Any) -> None:
    with atomic_output(path, path.name, error=RecordingError) as tmp:
        tmp.write_text(json.dumps(payload, indent=4) + "\n", encoding="utf-8")


def _write_parquet(path: Path, table: Any) -> None:
    import pyarrow.parquet as pq

    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_output(path, "parquet", error=RecordingError) as tmp:
        pq.write_table(table, tmp)


def _write_tasks(root: Path, tasks: dict[str, int]) -> None:
    import pandas as pd

    frame = pd.DataFrame({"task_index": list(tasks.values())},
                         index=pd.Index(list(tasks), name="task"))
    path = root / TASKS_PATH
    with atomic_output(path, "parquet", error=RecordingError) as tmp:
        frame.to_parquet(tmp)


def append_episodes(root: Path, episodes: Sequence[LeRobotEpisode], fps: float, *,
                    extra_info: dict[str, Any] | None = None) -> None:
    """Add ``episodes`` to the dataset at ``root`` (a new one if it has no ``info.json``).

    The episodes go to one new data file and one new ``meta/episodes`` file (the next
    file index of :data:`DATA_PATH`, :data:`CHUNKS_SIZE` files a chunk): the earlier
    files are never opened nor read. Then ``tasks.parquet``, ``stats.json`` (the new
    episodes' statistics merged with the earlier ones: :func:`_dataset_stats`) and, last,
    ``info.json``, which commits the episodes: each file goes to a temporary name and
    is renamed (:func:`~mmteleop.io.atomic.atomic_output`), and files a crash left
    beyond what ``info.json`` counts are removed by :func:`~mmteleop.io.lerobot_state.
    recover` first. An empty ``episodes`` only rewrites ``info.json`` (``extra_info``).

    Raises:
        UsageError: the episodes' fps or joints are not the dataset's.
        RecordingError: a file cannot be written.
    """
    state = recover(root)
    if state.info is not None and not episodes:
        _write_json(root / "meta" / "info.json", {**state.info, **(extra_info or {})})
        return
    if not episodes:
        raise UsageError("no episode to add to the dataset")
    state.check({(e.joint_names, e.action_names) for e in episodes}, fps)
    tasks = dict(state.tasks)
    for e in episodes:
        tasks.setdefault(e.task, len(tasks))
    columns = _columns(episodes, tasks, state.n_episodes, state.n_frames)
    where = divmod(state.n_files, CHUNKS_SIZE)
    _write_parquet(root / DATA_PATH.format(chunk_index=where[0], file_index=where[1]),
                   _arrow_table(columns))
    import pyarrow as pa

    rows = _episode_rows(episodes, columns, where)
    _write_parquet(root / EPISODES_PATH.format(chunk_index=where[0], file_index=where[1]),
                   pa.table(rows))
    _write_tasks(root, tasks)
    new = {key: {stat: rows[f"stats/{key}/{stat}"] for stat in _STATS} for key in columns}
    _write_json(root / "meta" / "stats.json", _dataset_stats(state, columns, new))
    totals = (state.n_episodes + len(episodes), state.n_frames + len(columns["index"]),
              len(tasks))
    extra = {k: v for k, v in (state.info or {}).items() if k.startswith("mmteleop")}
    _write_json(root / "meta" / "info.json",
                _info(episodes[0], fps, totals, {**extra, **(extra_info or {})}))


def repair(root: str | Path) -> DatasetState:
    """:func:`~mmteleop.io.lerobot_state.recover` the dataset at ``root`` and, if a crash
    had left files, rewrite its ``stats.json`` for the committed episodes as the appends
    wrote it: over the frames of a dataset of one data file, else merged from the
    episodes' statistics (:func:`aggregate_stats`)."""
    state = recover(root)
    if state.removed and state.info is not None and state.episodes:
        keys = list(state.info["features"])
        if state.n_files == 1:
            columns = {k: np.concatenate(v) for k, v in state.data_columns(keys).items()}
            stats = {key: feature_stats(values) for key, values in columns.items()}
        else:
            per_episode = state.episode_stats(keys, _STATS)
            stats = {key: aggregate_stats(per_episode[key]) for key in keys}
        _write_json(Path(root) / "meta" / "stats.json", stats)
    return state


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
    fps_out: float = int(fps) if float(fps).is_integer() else float(fps)
    try:
        with atomic_folder(out, "the dataset", error=RecordingError) as scratch:
            append_episodes(scratch, episodes, fps_out)
    except OSError as exc:
        raise RecordingError(f"cannot write {out}: {one_line(exc)}") from None
    return episodes
