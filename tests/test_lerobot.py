"""Tests of :mod:`mmteleop.io.lerobot`: LeRobot v3.0 datasets from recordings.

Loaded back as a LeRobot user would, with ``datasets.load_dataset("parquet", ...)``
(``datasets`` is a test-only dependency, in the ``all`` extra).
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mmteleop.io import Recorder, read_recording
from mmteleop.runtime.commands import SetTarget, StartRecording, StopRecording
from mmteleop.runtime.loop import ControlLoop
from mmteleop.sim.scenario import paper_scenario, run_scenario
from mmteleop.sim.simulation import Simulation

pa = pytest.importorskip("pyarrow")
pd = pytest.importorskip("pandas")
datasets = pytest.importorskip("datasets")

from mmteleop.io.lerobot import FEATURES, export_lerobot, feature_stats  # noqa: E402

REPO_ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two recordings: 1 s of the paper scenario at 1 kHz, 0.5 s of a 200-Hz page loop."""
    folder = tmp_path_factory.mktemp("runs")
    scenario = dataclasses.replace(paper_scenario(), duration=1.0)
    sim = Simulation()
    meta = {"scenario": {"name": "paper", "description": scenario.description, "dt": 0.001}}
    with Recorder(folder / "a_paper.mcap", meta, dt=0.001) as rec:
        run_scenario(scenario, dt=0.001, sim=sim, on_step=rec.write)
    loop = ControlLoop(rate=200.0)
    loop.call(SetTarget([1.3, 0.4, 0.6]))
    for _ in range(13):
        loop.step_once()
    loop.call(StartRecording(folder / "b_page.mcap"))
    for _ in range(100):
        loop.step_once()
    loop.call(StopRecording())
    return folder


@pytest.fixture(scope="module")
def dataset(runs: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("ds") / "lerobot"
    episodes = export_lerobot(runs, out, fps=50)
    assert [e.length for e in episodes] == [51, 25]
    return out


def _load(root: Path):  # noqa: ANN202
    files = sorted(str(p) for p in (root / "data").glob("chunk-*/file-*.parquet"))
    return datasets.load_dataset("parquet", data_files=files, split="train",
                                 cache_dir=str(root.parent / "hf-cache"))


def test_the_dataset_loads_and_matches_its_info(dataset: Path) -> None:
    info = json.loads((dataset / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 50
    data = _load(dataset)
    assert len(data) == info["total_frames"] == 76 and info["total_episodes"] == 2
    assert set(data.column_names) == set(info["features"]) == set(FEATURES)
    episodes = pa.parquet.read_table(
        dataset / "meta" / "episodes" / "chunk-000" / "file-000.parquet").to_pydict()
    assert episodes["length"] == [51, 25]
    assert episodes["dataset_from_index"] == [0, 51] and episodes["dataset_to_index"] == [51, 76]
    index = np.array(data["episode_index"])
    frame = np.array(data["frame_index"])
    for e, n in enumerate(episodes["length"]):
        assert (frame[index == e] == np.arange(n)).all()
        ts = np.array(data["timestamp"])[index == e]
        assert np.allclose(np.diff(ts), 1 / info["fps"], atol=1e-6)  # fps matches the data
    arrays = data.with_format("numpy")[:]  # the whole table, columns as stored
    for key, feature in info["features"].items():
        column = arrays[key]
        shape = tuple(feature["shape"])
        assert column.shape[1:] == (() if shape == (1,) else shape), key
        assert str(column.dtype) == feature["dtype"], key
    assert info["features"]["observation.state"]["names"][:3] == ["base_x", "base_y",
                                                                   "base_yaw"]
    tasks = pd.read_parquet(dataset / "meta" / "tasks.parquet")
    assert tasks.index.name == "task" and list(tasks["task_index"]) == [0, 1]
    assert list(tasks.index)[1] == "teleoperation" and episodes["tasks"][0][0].startswith(
        "paper: ")


def test_the_stats_match_values_recomputed_from_the_loaded_data(dataset: Path) -> None:
    data = _load(dataset)
    stats = json.loads((dataset / "meta" / "stats.json").read_text())
    episodes = pa.parquet.read_table(
        dataset / "meta" / "episodes" / "chunk-000" / "file-000.parquet").to_pydict()
    index = np.array(data["episode_index"])
    for key in FEATURES:
        x = np.array(data[key], dtype=np.float64).reshape(len(data), -1)
        got = stats[key]
        assert np.allclose(got["mean"], x.mean(axis=0), rtol=1e-12, atol=1e-15), key
        assert np.allclose(got["std"], x.std(axis=0), rtol=1e-9, atol=1e-15), key
        assert got["min"] == x.min(axis=0).tolist() and got["max"] == x.max(axis=0).tolist()
        assert got["count"] == [len(x)]
        assert np.allclose(got["q50"], np.median(x, axis=0), rtol=1e-12, atol=1e-15), key
        for e in (0, 1):
            for stat, value in (("mean", x[index == e].mean(axis=0)),
                                ("max", x[index == e].max(axis=0))):
                got_e = episodes[f"stats/{key}/{stat}"][e]
                assert np.allclose(got_e, value, rtol=1e-12, atol=1e-15), (key, stat)
    assert feature_stats(np.array([1.0, 2.0, 4.0]))["std"] == [np.std([1.0, 2.0, 4.0])]


def test_frames_are_the_recorded_states_and_actions_the_mean_inputs(
        runs: Path, dataset: Path) -> None:
    data = _load(dataset)
    index = np.array(data["episode_index"])
    state = np.array(data["observation.state"])[index == 0]
    action = np.array(data["action"])[index == 0]
    ee = np.array(data["observation.ee_pose"])[index == 0]
    eps = np.array(data["observation.eps"])[index == 0]
    rec = read_recording(runs / "a_paper.mcap")
    for f in (0, 1, 17, 50):
        s = rec.states[20 * f]  # 1 kHz -> 50 fps: frame f is step 20 f
        assert s.t == f / 50
        assert (state[f] == np.float32([*s.base, *s.q])).all()
        assert (ee[f] == np.float32([*s.p_world_ee, *s.q_world_ee])).all()
        assert eps[f] == np.float32(s.eps)
        steps = rec.states[20 * f: 20 * f + 20]
        mean = np.mean([[x.v_x, x.omega, *x.dq] for x in steps], axis=0)
        assert np.allclose(action[f], mean, rtol=1e-6, atol=1e-7)
    assert np.abs(action[:50, 0]).max() > 1e-3  # the platform drives at eps = 0


def test_the_cli_exports_a_folder_and_refuses_to_overwrite(runs: Path, tmp_path: Path) -> None:
    out = tmp_path / "ds"

    def export(*extra: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run([sys.executable, "-m", "mmteleop", "export", str(runs),
                               "--lerobot", str(out), *extra], check=False,
                              capture_output=True, text=True, timeout=300, cwd=REPO_ROOT)

    proc = export("--fps", "25")
    assert proc.returncode == 0, proc.stderr
    assert "2 episodes" in proc.stdout
    assert json.loads((out / "meta" / "info.json").read_text())["total_frames"] == 26 + 13
    again = export()
    assert again.returncode == 1 and len(again.stderr.splitlines()) == 1
    assert "not an empty folder" in again.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]  # no scratch folder left
    csv = subprocess.run([sys.executable, "-m", "mmteleop", "export", str(runs), "--csv",
                          str(tmp_path / "x.csv")], check=False, capture_output=True,
                         text=True, timeout=300, cwd=REPO_ROOT)
    assert csv.returncode == 1 and "only --lerobot takes a folder" in csv.stderr


def test_a_missing_extra_says_what_to_install(monkeypatch: pytest.MonkeyPatch,
                                              tmp_path: Path) -> None:
    from mmteleop.exceptions import UsageError

    monkeypatch.setitem(sys.modules, "pyarrow", None)  # import pyarrow -> ImportError
    with pytest.raises(UsageError, match=r'pip install -e "\.\[lerobot\]"'):
        export_lerobot(tmp_path / "x.mcap", tmp_path / "out")
    assert not (tmp_path / "out").exists()
