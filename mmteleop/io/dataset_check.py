"""``mmteleop dataset check DIR``: a dataset's quality report, and its README card.

Per episode and overall: frames, duration, outcome and success rate (from the
collection's ledger), and three checks of the kind lerobot-doctor
(github.com/jashshah999/lerobot-doctor) makes, on the same definitions, so that the
two agree:

* **constant dimensions**: an observation dimension whose population std over every
  frame of every episode is 0 (lerobot-doctor's *Anomaly Detection*,
  ``_check_constant_observations``: "constant dimension(s) across ALL episodes");
* **action jumps**: frame-to-frame changes ``d`` of ``action`` within an episode,
  ``z = |d| / std(d)`` per dimension (``std`` over the whole dataset, 1 where it is 0),
  a jump where the mean of ``z`` over the dimensions exceeds ``k`` (default 8:
  lerobot-doctor's *Action Quality* threshold);
* **dropped steps**: consecutive timestamps more than 1.5 frame periods apart, and
  ``frame_index`` not ``0, 1, ..`` (lerobot-doctor's *Temporal Consistency*). An
  mmteleop export resamples on an exact grid, so this is 0 unless the files were
  edited; the check is there for datasets from elsewhere.

and the **eps coverage**: the share of frames in each tenth of [0, 1] (no lerobot-doctor
counterpart: eps is mmteleop's own).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mmteleop.exceptions import UsageError
from mmteleop.io.atomic import atomic_output
from mmteleop.io.dataset import LEDGER, Collection
from mmteleop.io.lerobot_state import read_columns, recover

DEFAULT_K = 8.0
EPS_BINS = 10


@dataclass(frozen=True)
class EpisodeReport:
    """One dataset episode: ``index`` (its episode_index), ``frames``, ``duration`` [s],
    ``outcome`` (from the ledger; ``"?"`` without one), action ``jumps``, ``dropped``
    steps and the mean ``eps``."""

    index: int
    frames: int
    duration: float
    outcome: str
    jumps: int
    dropped: int
    eps_mean: float


@dataclass(frozen=True)
class DatasetReport:
    """The whole report (see the module doc)."""

    root: Path
    fps: float
    k: float
    episodes: tuple[EpisodeReport, ...]
    counts: dict[str, Any]
    constant: dict[str, list[tuple[str, float]]]
    eps_histogram: tuple[float, ...]
    warnings: tuple[str, ...] = field(default=())

    @property
    def frames(self) -> int:
        """Frames in the dataset."""
        return sum(e.frames for e in self.episodes)

    @property
    def success_rate(self) -> float | None:
        """Successes over successes and failures of every episode recorded (discarded
        ones do not count); None when unknown."""
        done = self.counts.get("success", 0) + self.counts.get("failed", 0)
        return self.counts["success"] / done if done else None


def _dataset_root(path: Path) -> tuple[Path, Path | None]:
    """The dataset folder and the collection's ledger, if any."""
    if (path / "lerobot" / "meta" / "info.json").exists():
        return path / "lerobot", path / LEDGER
    if (path / "meta" / "info.json").exists():
        ledger = path.parent / LEDGER
        return path, ledger if ledger.exists() else None
    raise UsageError(f"{path} holds no dataset (no lerobot/meta/info.json nor "
                     f"meta/info.json)")


def _outcomes(ledger: Path | None, info: dict[str, Any]) -> tuple[dict[int, str],
                                                                  dict[str, Any]]:
    if ledger is None or not ledger.exists():
        return {}, dict(info.get("mmteleop_collection", {}))
    value = json.loads(ledger.read_text(encoding="utf-8"))
    by_episode = {e["dataset_episode"]: e["info"]["outcome"] for e in value["episodes"]
                  if e["dataset_episode"] is not None}
    return by_episode, dict(value["counts"])


def _jumps(action: np.ndarray, episode: np.ndarray, k: float) -> np.ndarray:
    """Per frame (but each episode's first): whether the change into it is a jump."""
    d = np.diff(action.astype(np.float64), axis=0)
    same = episode[1:] == episode[:-1]
    std = d[same].std(axis=0) if same.any() else np.ones(d.shape[1])
    std[std == 0] = 1.0
    z = np.abs(d) / std
    return np.concatenate([[False], same & (z.mean(axis=1) > k)])


def check_dataset(path: str | Path, k: float = DEFAULT_K) -> DatasetReport:
    """The report of the dataset at ``path`` (a collection, or a dataset folder)."""
    root, ledger = _dataset_root(Path(path))
    state = recover(root, remove=False)
    assert state.info is not None
    info = state.info
    fps = float(info["fps"])
    keys = [key for key in info["features"]]
    cols = {key: [] for key in keys}  # type: dict[str, list[np.ndarray]]
    for file in state.data_files():
        for key, values in read_columns(file, keys).items():
            cols[key].append(values)
    data = {key: np.concatenate(v) for key, v in cols.items()}
    episode = data["episode_index"]
    jumps = _jumps(data["action"].reshape(len(episode), -1), episode, k)
    gap = np.concatenate([[False], (np.diff(data["timestamp"].astype(np.float64)) > 1.5 / fps)
                          & (episode[1:] == episode[:-1])])
    by_episode, counts = _outcomes(ledger, info)
    reports = []
    for row in state.episodes:
        lo, hi = row["dataset_from_index"], row["dataset_to_index"]
        frames = data["frame_index"][lo:hi]
        dropped = int(gap[lo:hi].sum()) + int(not np.array_equal(frames, np.arange(hi - lo)))
        reports.append(EpisodeReport(row["episode_index"], hi - lo, (hi - lo) / fps,
                                     by_episode.get(row["episode_index"], "?"),
                                     int(jumps[lo:hi].sum()), dropped,
                                     float(data["observation.eps"][lo:hi].mean())))
    constant: dict[str, list[tuple[str, float]]] = {}
    for key, feature in info["features"].items():
        if not key.startswith("observation."):
            continue
        x = data[key].reshape(len(episode), -1).astype(np.float64)
        names = feature.get("names") or [str(i) for i in range(x.shape[1])]
        flat = [(str(names[i]), float(x[0, i])) for i in np.flatnonzero(x.std(axis=0) == 0)]
        if flat:
            constant[key] = flat
    hist, _ = np.histogram(data["observation.eps"], bins=EPS_BINS, range=(0.0, 1.0))
    warnings = tuple(f"left by a crash (not counted): {p}" for p in state.removed)
    return DatasetReport(root, fps, k, tuple(reports), counts, constant,
                         tuple((hist / max(len(episode), 1)).tolist()), warnings)


def _summary_lines(r: DatasetReport) -> list[str]:
    rate = "unknown" if r.success_rate is None else f"{100 * r.success_rate:.0f} %"
    c = r.counts
    recorded = (f" of {c.get('success', 0)} success, {c.get('failed', 0)} failed, "
                f"{c.get('discarded', 0)} discarded recorded" if c else "")
    lines = [f"episodes: {len(r.episodes)} in the dataset{recorded}",
             f"frames: {r.frames} at {r.fps:g} fps, duration {r.frames / r.fps:.1f} s",
             f"success rate: {rate}"]
    if r.constant:
        for key, dims in r.constant.items():
            lines.append(f"constant dimensions: {key}: " + ", ".join(
                f"{n} = {v:.4g}" for n, v in dims))
    else:
        lines.append("constant dimensions: none")
    lines.append(f"action jumps (> {r.k:g} sigma): {sum(e.jumps for e in r.episodes)}")
    lines.append(f"dropped steps: {sum(e.dropped for e in r.episodes)}")
    return lines


def _histogram_lines(r: DatasetReport) -> list[str]:
    out = []
    for i, share in enumerate(r.eps_histogram):
        lo, hi = i / EPS_BINS, (i + 1) / EPS_BINS
        out.append(f"  eps {lo:.1f}-{hi:.1f} {'#' * round(40 * share):<40} "
                   f"{100 * share:5.1f} %")
    return out


def format_report(r: DatasetReport) -> str:
    """The report as text, for the terminal."""
    lines = [f"dataset {r.root}", *_summary_lines(r), "eps coverage (share of frames):",
             *_histogram_lines(r), "per episode: index  frames  duration  outcome  jumps  "
             "dropped  mean eps"]
    lines += [f"  {e.index:5d}  {e.frames:6d}  {e.duration:7.2f} s  {e.outcome:8s} "
              f"{e.jumps:5d}  {e.dropped:7d}  {e.eps_mean:8.3f}" for e in r.episodes]
    lines += [f"warning: {w}" for w in r.warnings]
    return "\n".join(lines)


def card_markdown(r: DatasetReport) -> str:
    """The dataset's README card: what it is and the same numbers as the report."""
    rows = "\n".join(f"| {e.index} | {e.frames} | {e.duration:.2f} | {e.outcome} | "
                     f"{e.jumps} | {e.dropped} | {e.eps_mean:.3f} |" for e in r.episodes)
    summary = "\n".join(f"- {line}" for line in _summary_lines(r))
    hist = "\n".join(_histogram_lines(r))
    return f"""---
tags: [LeRobot, mmteleop, mobile-manipulator, teleoperation]
---
# mmteleop demonstrations

A LeRobot v3.0 dataset written by mmteleop (`mmteleop collect` or the page's
Demonstrations folder): one episode per saved demonstration of a mobile manipulator
under the weighted controller (docs/lerobot.md: the columns and the resampling).
Numbers from `mmteleop dataset check` (checks as lerobot-doctor defines them):

{summary}

eps coverage (share of frames in each tenth of [0, 1]):

```
{hist}
```

| episode | frames | duration [s] | outcome | action jumps | dropped steps | mean eps |
|---|---|---|---|---|---|---|
{rows}
"""


def write_card(where: Collection | str | Path, k: float = DEFAULT_K) -> Path | None:
    """(Re)write ``README.md`` of the dataset (a collection's ``lerobot/``); None if the
    collection has no dataset yet."""
    path = where.root if isinstance(where, Collection) else Path(where)
    try:
        report = check_dataset(path, k)
    except UsageError:
        return None
    out = report.root / "README.md"
    with atomic_output(out, "the dataset card") as tmp:
        tmp.write_text(card_markdown(report), encoding="utf-8")
    return out
