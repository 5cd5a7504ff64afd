"""Tests of ``mmteleop dataset check`` (:mod:`mmteleop.io.dataset_check`) and of the crash
recovery of a dataset (:mod:`mmteleop.io.lerobot_state`), on datasets built by hand:
the constant dimensions, jumps, gaps and eps values are put there, so the expected
report is known without running the checks' own arithmetic.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pyarrow")
pytest.importorskip("pandas")

from mmteleop.io.dataset_check import check_dataset, write_card  # noqa: E402
from mmteleop.io.lerobot import LeRobotEpisode, append_episodes, repair  # noqa: E402

REPO_ROOT = Path(__file__).resolve().parents[1]
FPS = 50
NAMES = ("base_x", "base_y", "base_yaw", *(f"joint_{k}" for k in range(1, 9)))


def _episode(n: int, eps: np.ndarray, seed: int, spike: int | None = None,
             gap: int | None = None) -> LeRobotEpisode:
    rng = np.random.default_rng(seed)
    t = np.arange(n) / FPS
    action = np.sin(t[:, None] + np.arange(10)[None, :])  # smooth: no jump
    if spike is not None:
        action[spike] += 50.0  # in every dimension: one change up, one down
    if gap is not None:
        t[gap:] += 2.0 / FPS  # two frame periods missing
    target = np.column_stack([rng.uniform(size=(n, 3)), np.tile([1.0, 0, 0, 0], (n, 1))])
    frames = {"observation.state": rng.uniform(size=(n, 11)), "action": action,
              "observation.ee_pose": rng.uniform(size=(n, 7)),
              "observation.target_pose": target, "observation.eps": eps, "timestamp": t}
    return LeRobotEpisode(Path(f"ep{seed}.mcap"), "task", NAMES,
                          {k: v.astype(np.float32) for k, v in frames.items()})


@pytest.fixture()
def dataset(tmp_path: Path) -> Path:
    root = tmp_path / "ds"
    append_episodes(root, [_episode(200, np.full(200, 0.05), 0)], FPS)
    eps = np.concatenate([np.full(100, 0.95), np.full(100, 0.55)])
    append_episodes(root, [_episode(200, eps, 1, spike=30, gap=20)], FPS)
    return root


def test_the_report_finds_what_was_put_in(dataset: Path) -> None:
    report = check_dataset(dataset)
    assert [e.frames for e in report.episodes] == [200, 200] and report.frames == 400
    assert report.constant == {"observation.target_pose": [
        ("qw", 1.0), ("qx", 0.0), ("qy", 0.0), ("qz", 0.0)]}
    assert [e.jumps for e in report.episodes] == [0, 2]  # up into frame 30, down out of it
    assert [e.dropped for e in report.episodes] == [0, 1]
    assert np.allclose(report.eps_histogram, [0.5, 0, 0, 0, 0, 0.25, 0, 0, 0, 0.25])
    assert report.success_rate is None  # no ledger: unknown


def test_the_cli_prints_it_and_the_card_says_the_same(dataset: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "mmteleop", "dataset", "check", str(dataset),
                           "--card"], cwd=REPO_ROOT, capture_output=True, text=True,
                          timeout=300, check=False)
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout
    assert "episodes: 2 in the dataset" in out and "frames: 400 at 50 fps" in out
    assert "constant dimensions: observation.target_pose: qw = 1, qx = 0, qy = 0, qz = 0" in out
    assert "action jumps (> 8 sigma): 2" in out and "dropped steps: 1" in out
    card = (dataset / "README.md").read_text()
    for line in ("episodes: 2 in the dataset", "action jumps (> 8 sigma): 2",
                 "dropped steps: 1", "eps 0.9-1.0"):
        assert line in card
    bad = subprocess.run([sys.executable, "-m", "mmteleop", "dataset", "check",
                          str(dataset / "nothing")], cwd=REPO_ROOT, capture_output=True,
                         text=True, timeout=300, check=False)
    assert bad.returncode == 1 and len(bad.stderr.strip().splitlines()) == 1


def test_a_crash_between_renames_is_undone_on_the_next_open(dataset: Path) -> None:
    """What a kill between the renames of an append leaves (a data file and an episodes
    file beyond info.json's count, a temporary file, stats of the lost episode) is
    removed, and the stats are those of the committed frames again."""
    info, stats = ((dataset / "meta" / name).read_text() for name in ("info.json",
                                                                       "stats.json"))
    append_episodes(dataset, [_episode(30, np.full(30, 0.5), 7)], FPS)
    (dataset / "meta" / "info.json").write_text(info)  # killed before its rename
    data = dataset / "data" / "chunk-000"
    (data / ".file-003.parquet.abc.part").write_bytes(b"PAR1 half")
    report = check_dataset(dataset)  # a reader counts what is committed, removes nothing
    assert report.frames == 400 and len(report.warnings) == 3
    state = repair(dataset)
    assert sorted(p.name for p in state.removed) == [".file-003.parquet.abc.part",
                                                     "file-002.parquet", "file-002.parquet"]
    assert sorted(p.name for p in data.iterdir()) == ["file-000.parquet", "file-001.parquet"]
    assert (dataset / "meta" / "stats.json").read_text() == stats
    assert (dataset / "meta" / "info.json").read_text() == info
    append_episodes(dataset, [_episode(10, np.full(10, 0.5), 2)], FPS)  # grows on from 2
    assert check_dataset(dataset).frames == 410


def test_write_card_without_a_dataset_writes_nothing(tmp_path: Path) -> None:
    assert write_card(tmp_path) is None and not list(tmp_path.iterdir())


def test_an_append_reads_no_earlier_data_file(dataset: Path, tmp_path: Path) -> None:
    """``stats.json`` is merged from the episodes' statistics in ``meta/episodes``: with
    the earlier data files moved away during the append, the stats are still those of
    every frame (min, max, count, mean, std; the quantiles as LeRobot merges them: the
    count-weighted mean of each episode's)."""
    import json

    import pyarrow.parquet as pq

    data = dataset / "data" / "chunk-000"
    away = tmp_path / "away"
    away.mkdir()
    for path in sorted(data.iterdir()):
        path.rename(away / path.name)
    append_episodes(dataset, [_episode(120, np.linspace(0.0, 1.0, 120), 5)], FPS)
    for path in sorted(away.iterdir()):
        path.rename(data / path.name)
    assert sorted(p.name for p in data.iterdir()) == [f"file-00{i}.parquet" for i in range(3)]
    tables = [pq.read_table(p).to_pydict() for p in sorted(data.iterdir())]
    stats = json.loads((dataset / "meta" / "stats.json").read_text())
    for key in ("observation.state", "action", "observation.eps", "timestamp"):
        x = [np.array(t[key], dtype=np.float64).reshape(len(t[key]), -1) for t in tables]
        every = np.concatenate(x)
        got = {k: np.array(v) for k, v in stats[key].items()}
        assert (got["min"] == every.min(axis=0)).all() and (got["max"] == every.max(axis=0)).all()
        assert got["count"].tolist() == [len(every)] == [520]
        assert np.allclose(got["mean"], every.mean(axis=0), rtol=1e-12, atol=1e-15), key
        assert np.allclose(got["std"], every.std(axis=0), rtol=1e-9, atol=1e-15), key
        weighted = sum(len(e) * np.quantile(e, 0.5, axis=0) for e in x) / len(every)
        assert np.allclose(got["q50"], weighted, rtol=1e-12, atol=1e-15), key
    assert check_dataset(dataset).frames == 520


def test_an_append_after_a_crash_does_not_merge_the_lost_episodes_stats(dataset: Path) -> None:
    """Killed after ``stats.json`` was renamed, before ``info.json``: its stats count the
    lost episode. The next append (without a repair) sees the count is not the committed
    frames' and merges the committed episodes' own statistics instead."""
    import json

    import pyarrow.parquet as pq

    info = (dataset / "meta" / "info.json").read_text()
    append_episodes(dataset, [_episode(30, np.full(30, 0.5), 7)], FPS)
    (dataset / "meta" / "info.json").write_text(info)  # killed before its rename
    append_episodes(dataset, [_episode(10, np.full(10, 0.25), 2)], FPS)
    files = sorted((dataset / "data" / "chunk-000").iterdir())
    eps = np.concatenate([np.array(pq.read_table(p).column("observation.eps").to_pylist())
                          for p in files])
    stats = json.loads((dataset / "meta" / "stats.json").read_text())["observation.eps"]
    assert len(files) == 3 and stats["count"] == [len(eps)] == [410]
    assert np.allclose(stats["mean"], [eps.mean()], rtol=1e-12, atol=0.0)
    assert stats["min"] == [eps.min()] and stats["max"] == [eps.max()]
