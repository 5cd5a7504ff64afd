"""Tests of the growing dataset (issue 28): :mod:`mmteleop.io.dataset`, ``collect``.

A collection of generated episodes (:mod:`mmteleop.sim.demo`) is appended to one
episode at a time; the earlier data files must stay byte for byte and mtime as they
were, the result must equal a one-shot export of the same recordings, and a process
killed at any moment must leave the committed episodes loadable and no partial file.
LeRobot's own loader is used where it can be imported (in this interpreter, or the
one ``LEROBOT_PYTHON`` names, e.g. a separate venv with ``pip install lerobot``).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from _robots import HAS_ERD

pa = pytest.importorskip("pyarrow")
pq = pytest.importorskip("pyarrow.parquet")
pytest.importorskip("pandas")

from mmteleop.collect.episodes import collect_demo, record_episode  # noqa: E402
from mmteleop.io.dataset import Collection, EpisodeInfo  # noqa: E402
from mmteleop.io.lerobot import FEATURES, export_lerobot  # noqa: E402
from mmteleop.sim.demo import DemoParams, demo_episode, run_demo_episode  # noqa: E402
from mmteleop.sim.simulation import Simulation  # noqa: E402

REPO_ROOT = Path(__file__).resolve().parents[1]
SHORT = DemoParams(duration=1.0, ramp=0.4)
DT = 0.002


def _files(root: Path) -> dict[Path, tuple[bytes, int, int]]:
    """Every parquet file of a dataset: its bytes, mtime [ns] and inode (a file renamed
    over it would have another)."""
    return {p: (p.read_bytes(), p.stat().st_mtime_ns, p.stat().st_ino)
            for p in sorted(root.rglob("*.parquet")) if p.parent.name.startswith("chunk-")}


def _all_frames(root: Path) -> dict[str, np.ndarray]:
    """Every data file's rows, in file order, read with pyarrow."""
    tables = [pq.read_table(p) for p in sorted((root / "data").glob("chunk-*/file-*.parquet"))]
    table = pa.concat_tables(tables)
    return {k: np.array(table.column(k).to_pylist()) for k in table.column_names}


@pytest.fixture(scope="module")
def sim() -> Simulation:
    return Simulation()


@pytest.fixture(scope="module")
def grown(sim: Simulation, tmp_path_factory: pytest.TempPathFactory) -> dict[str, object]:
    """A collection of 2 episodes, then a third added: the files before and after."""
    root = tmp_path_factory.mktemp("collection")
    collection = Collection(root, include_failed=True)  # 1-s episodes: some fail
    collect_demo(collection, sim, 2, seed=3, dt=DT, params=SHORT)
    before = _files(collection.dataset_dir)
    collect_demo(Collection(root, include_failed=True), sim, 1, seed=3, dt=DT, params=SHORT)
    return {"root": root, "before": before, "after": _files(collection.dataset_dir)}


def test_appending_an_episode_rewrites_none_of_the_earlier_data_files(grown) -> None:  # noqa: ANN001
    root: Path = grown["root"]  # type: ignore[assignment]
    before, after = grown["before"], grown["after"]
    assert len(before) == 4  # 2 data files + 2 meta/episodes files (one per episode)
    for path, value in before.items():  # type: ignore[union-attr]
        assert after[path] == value, path  # type: ignore[index]
    new = sorted(set(after) - set(before))  # type: ignore[arg-type]
    assert [p.relative_to(root / "lerobot").as_posix() for p in new] == [
        "data/chunk-000/file-002.parquet", "meta/episodes/chunk-000/file-002.parquet"]
    info = json.loads((root / "lerobot" / "meta" / "info.json").read_text())
    frames = _all_frames(root / "lerobot")
    assert info["total_episodes"] == 3 and info["total_frames"] == len(frames["index"])
    assert (frames["index"] == np.arange(len(frames["index"]))).all()
    assert sorted(set(frames["episode_index"].tolist())) == [0, 1, 2]
    assert info["mmteleop_collection"]["success"] + info["mmteleop_collection"]["failed"] == 3


def test_the_grown_dataset_equals_a_one_shot_export_of_its_episodes(grown, tmp_path) -> None:  # noqa: ANN001
    root: Path = grown["root"]  # type: ignore[assignment]
    ledger = json.loads((root / "collection.json").read_text())
    kept = [e["file"] for e in ledger["episodes"] if e["dataset_episode"] is not None]
    folder = tmp_path / "kept"
    folder.mkdir()
    for name in kept:
        (folder / name).symlink_to(root / "episodes" / name)
    export_lerobot(folder, tmp_path / "export", fps=50)
    grown_frames, one_shot = _all_frames(root / "lerobot"), _all_frames(tmp_path / "export")
    for key in FEATURES:
        assert np.array_equal(grown_frames[key], one_shot[key]), key
    stats = json.loads((root / "lerobot" / "meta" / "stats.json").read_text())
    for key in FEATURES:  # over every frame of every file, recomputed here
        x = grown_frames[key].astype(np.float64).reshape(len(grown_frames["index"]), -1)
        assert np.allclose(stats[key]["mean"], x.mean(axis=0), rtol=1e-12, atol=1e-15), key
        assert stats[key]["max"] == x.max(axis=0).tolist() and stats[key]["count"] == [len(x)]
    episodes = pa.concat_tables([pq.read_table(p) for p in sorted(
        (root / "lerobot" / "meta" / "episodes").glob("chunk-*/*.parquet"))]).to_pydict()
    assert episodes["data/file_index"] == [0, 1, 2]
    assert episodes["dataset_from_index"][1:] == episodes["dataset_to_index"][:2]


def test_failed_and_discarded_episodes_stay_on_disk_but_out_of_the_dataset(
        sim: Simulation, tmp_path: Path) -> None:
    episode = demo_episode(sim, 0, 0, SHORT)
    states, _ = run_demo_episode(sim, episode, DT, SHORT)
    meta = {**sim.metadata(), "scenario": {"name": "demo", "dt": DT}}
    for include_failed in (False, True):
        collection = Collection(tmp_path / str(include_failed), include_failed=include_failed)
        for i, outcome in enumerate(("success", "failed", "discarded")):
            info = EpisodeInfo(index=i, task=f"task {outcome}", outcome=outcome,
                               robot="embedded", input_device="page")
            record_episode(collection, states, info, meta, DT)
        names = sorted(p.name for p in collection.episodes_dir.iterdir())
        assert names == [f"episode-00000{i}.mcap" for i in range(3)]  # every one kept
        info_json = json.loads((collection.dataset_dir / "meta" / "info.json").read_text())
        assert info_json["total_episodes"] == (2 if include_failed else 1)
        assert info_json["mmteleop_collection"] == {
            "success": 1, "failed": 1, "discarded": 1, "in_dataset": 2 if include_failed else 1,
            "include_failed": include_failed}
        tasks = pq.read_table(collection.dataset_dir / "meta" / "tasks.parquet").to_pydict()
        assert tasks["task"] == (["task success", "task failed"] if include_failed
                                 else ["task success"])


def _lerobot_python() -> str | None:
    try:
        import lerobot  # noqa: F401
    except ImportError:
        return os.environ.get("LEROBOT_PYTHON")
    return sys.executable


_LOAD = """
import json, sys
from lerobot.datasets.lerobot_dataset import LeRobotDataset
ds = LeRobotDataset(repo_id="local/mmteleop", root=sys.argv[1])
item = ds[int(sys.argv[2])]
print(json.dumps({"episodes": ds.num_episodes, "frames": ds.num_frames, "len": len(ds),
                  "episode_index": int(item["episode_index"]),
                  "frame_index": int(item["frame_index"]),
                  "state": item["observation.state"].tolist(), "task": item["task"]}))
"""


def load_with_lerobot(root: Path, item: int) -> dict[str, object] | None:
    """LeRobot's ``LeRobotDataset`` of ``root`` (offline) in a subprocess: its counts and
    frame ``item``; None where lerobot cannot be imported (see the module doc)."""
    python = _lerobot_python()
    if python is None:
        return None
    proc = subprocess.run([python, "-c", _LOAD, str(root), str(item)], capture_output=True,
                          text=True, timeout=600, check=False,
                          env={**os.environ, "HF_HUB_OFFLINE": "1"})
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.splitlines()[-1])  # type: ignore[no-any-return]


@pytest.mark.skipif(_lerobot_python() is None,
                    reason="lerobot is not importable (set LEROBOT_PYTHON to a python "
                    "with lerobot 0.4 to run this)")
def test_lerobot_loads_a_dataset_of_one_data_file_per_episode(grown) -> None:  # noqa: ANN001
    root: Path = grown["root"]  # type: ignore[assignment]
    frames = _all_frames(root / "lerobot")
    first_of_last = int(np.flatnonzero(frames["episode_index"] == 2)[0])
    got = load_with_lerobot(root / "lerobot", first_of_last)
    assert got is not None
    assert got["episodes"] == 3 and got["frames"] == got["len"] == len(frames["index"])
    assert got["episode_index"] == 2 and got["frame_index"] == 0
    assert np.array_equal(np.float32(got["state"]), frames["observation.state"][first_of_last])
    assert got["task"] == "move the tool to the target pose"


def _parquet_files_are_whole(root: Path) -> None:
    for path in root.rglob("*.parquet"):
        pq.read_table(path)  # a partial file would not parse


def test_a_collect_killed_at_any_moment_leaves_the_committed_episodes(tmp_path: Path) -> None:
    root = tmp_path / "c"
    args = [sys.executable, "-m", "mmteleop", "collect", "--scenario", "demo", "--episodes",
            "40", "--out", str(root), "--duration", "1", "--dt", str(DT), "--include-failed"]
    proc = subprocess.Popen(args, cwd=REPO_ROOT, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)
    ledger = root / "collection.json"
    try:
        deadline = time.monotonic() + 300
        while not (ledger.exists() and len(json.loads(ledger.read_text())["episodes"]) >= 2):
            assert proc.poll() is None and time.monotonic() < deadline, "no episode saved"
            time.sleep(0.02)
        first = _files(root / "lerobot")
        first_data = {p: v for p, v in first.items() if "data" in p.parts}
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=60)
    _parquet_files_are_whole(root)  # before any recovery: no file is half-written
    for path, value in first_data.items():
        assert _files(root / "lerobot")[path] == value  # written before: untouched
    collection = Collection(root)  # recovers: the leftovers of the kill are gone
    assert not list((root / "lerobot").rglob("*.part"))
    info = json.loads((root / "lerobot" / "meta" / "info.json").read_text())
    frames = _all_frames(root / "lerobot")
    assert info["total_frames"] == len(frames["index"]) == collection.counts()["frames"]
    assert info["total_episodes"] == collection.counts()["in_dataset"]
    assert sorted(set(frames["episode_index"].tolist())) == list(range(
        info["total_episodes"]))
    n = len(collection.entries)
    again = subprocess.run([*args[:7], "1", *args[8:]], cwd=REPO_ROOT, capture_output=True,
                           text=True, timeout=300, check=False)
    assert again.returncode == 0, again.stderr
    assert len(Collection(root).entries) == n + 1


@pytest.mark.skipif(not HAS_ERD, reason='needs the robots extra: pip install -e ".[robots]"')
def test_collect_on_tiago_varies_every_target_dimension(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "mmteleop", "collect", "--scenario", "demo",
                           "--episodes", "3", "--out", str(tmp_path), "--robot", "tiago",
                           "--duration", "1.5", "--dt", str(DT), "--include-failed"],
                          cwd=REPO_ROOT, capture_output=True, text=True, timeout=600,
                          check=False)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.count("  episode ") == 3
    frames = _all_frames(tmp_path / "lerobot")
    target = frames["observation.target_pose"]
    assert (target.std(axis=0) > 1e-3).all()  # no constant target dimension
    info = json.loads((tmp_path / "lerobot" / "meta" / "info.json").read_text())
    assert info["features"]["observation.state"]["names"][3] == "torso_lift_joint"


def test_collect_errors_are_one_line(tmp_path: Path) -> None:
    (tmp_path / "file").write_text("x")
    for extra, status in ((["--episodes", "0", "--out", "d"], 2),
                          (["--episodes", "1", "--out", str(tmp_path / "file")], 1),
                          (["--episodes", "1", "--out", "d", "--robot", "nosuch"], 1),
                          (["--episodes", "1", "--out", "d", "--task", " "], 1)):
        proc = subprocess.run([sys.executable, "-m", "mmteleop", "collect", "--scenario",
                               "demo", *extra], cwd=tmp_path, capture_output=True, text=True,
                              timeout=300, check=False,
                              env={**os.environ, "PYTHONPATH": os.pathsep.join(
                                  [str(REPO_ROOT), str(REPO_ROOT / "app")])})
        assert proc.returncode == status, (extra, proc.stderr)
        assert len(proc.stderr.strip().splitlines()) == 1, (extra, proc.stderr)
    assert not (tmp_path / "d").exists()
