"""The recordings' time base: exact ``t = n dt`` since the start, log times on the
wall clock, old recordings (tests/data/v1_*.mcap, from the writer before this) read."""

from __future__ import annotations

import csv
import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader

from mmteleop.io import Recorder, read_recording
from mmteleop.io.export import export_csv
from mmteleop.io.metadata import TimeBase
from mmteleop.runtime.commands import Reset, StartRecording, StopRecording
from mmteleop.runtime.loop import ControlLoop
from mmteleop.sim.scenario import paper_scenario, run_scenario
from mmteleop.sim.simulation import Simulation
from mmteleop.state import STATE_TOPIC, StepState

DATA = Path(__file__).resolve().parent / "data"
REPO_ROOT = DATA.parents[1]
START_NS = 1_797_000_000_000_000_000


@pytest.fixture(scope="module")
def paper_1s(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[StepState]]:
    """1 s of the paper scenario at 1 kHz, recorded with its period."""
    path = tmp_path_factory.mktemp("times") / "paper.mcap"
    scenario = dataclasses.replace(paper_scenario(), duration=1.0)
    with Recorder(path, {"scenario": {"dt": 0.001}}, dt=0.001, start_ns=START_NS) as rec:
        states = run_scenario(scenario, dt=0.001, sim=Simulation(), on_step=rec.write)
    assert rec.error is None
    return path, states


def test_a_query_starting_at_every_k_dt_returns_step_k(paper_1s) -> None:  # noqa: ANN001
    path, states = paper_1s
    with open(path, "rb") as f:
        reader = make_reader(f)
        for k in range(len(states)):
            start = START_NS + k * 1_000_000  # the millisecond grid, in integers
            _, _, message = next(reader.iter_messages(topics=[STATE_TOPIC], starting_at=start))
            assert message.log_time == start
            assert json.loads(message.data)["t"] == k / 1000, k


def test_the_recorded_t_is_n_dt_and_the_rest_as_simulated(paper_1s) -> None:  # noqa: ANN001
    path, states = paper_1s
    rec = read_recording(path)
    assert not rec.retimed and rec.start_ns == START_NS
    assert rec.metadata["time_base"]["dt"] == 0.001
    assert [s.t for s in rec.states] == [k / 1000 for k in range(len(states))]
    for a, b in zip(states, rec.states, strict=True):
        assert a.to_json_dict() == b.to_json_dict()  # the simulation's t is exact too


def test_a_page_recording_starts_at_0_whatever_the_loop_clock(tmp_path: Path) -> None:
    loop = ControlLoop(rate=200.0)
    for _ in range(7):  # the server has run for 35 ms already
        loop.step_once()
    path = loop.call(StartRecording(tmp_path / "page.mcap"))
    for _ in range(30):
        loop.step_once()
    loop.call(Reset())  # the simulation's clock goes back to 0; the recording's does not
    for _ in range(10):
        loop.step_once()
    loop.call(StopRecording())
    rec = read_recording(path)
    assert [s.t for s in rec.states] == [k / 200 for k in range(40)]
    with open(path, "rb") as f:
        log_times = [m.log_time for _, _, m in make_reader(f).iter_messages(topics=[STATE_TOPIC])]
    start = rec.metadata["time_base"]["start_ns"]
    assert log_times == [start + k * 5_000_000 for k in range(40)]
    assert abs(start / 1e9 - rec.metadata["started_unix"]) < 60.0  # the wall clock


def test_the_csv_t_column_is_k_dt_exactly(paper_1s, tmp_path: Path) -> None:  # noqa: ANN001
    path, states = paper_1s
    out = export_csv(read_recording(path), tmp_path / "run.csv")
    rows = list(csv.reader(out.open()))[1:]
    assert [float(r[0]) for r in rows] == [k / 1000 for k in range(len(states))]
    assert [r[0] for r in rows][:12] == ["0.0", "0.001", "0.002", "0.003", "0.004", "0.005",
                                          "0.006", "0.007", "0.008", "0.009", "0.01", "0.011"]


# ---------------------------------------------------------------- old recordings


def test_an_old_scenario_recording_reads_with_exact_times() -> None:
    path = DATA / "v1_paper_0.2s.mcap"
    raw = read_recording(path, validate=False)  # exactly as written: summed times
    assert raw.states[-1].t == 0.20000000000000015 and not raw.retimed
    rec = read_recording(path)
    assert rec.retimed and rec.start_ns is None and not TimeBase.from_metadata(
        rec.metadata).since_start
    assert [s.t for s in rec.states] == [k / 1000 for k in range(201)]
    for a, b in zip(raw.states, rec.states, strict=True):  # only t is rebuilt
        assert dataclasses.replace(a, t=0.0).to_json_dict() == dataclasses.replace(
            b, t=0.0).to_json_dict()
    # and it is the run the simulation makes today
    scenario = dataclasses.replace(paper_scenario(), duration=0.2)
    now = run_scenario(scenario, dt=0.001, sim=Simulation())
    assert [s.to_json_dict() for s in now] == [s.to_json_dict() for s in rec.states]


def test_an_old_page_recording_starts_at_0() -> None:
    rec = read_recording(DATA / "v1_page_0.2s.mcap")
    raw = read_recording(DATA / "v1_page_0.2s.mcap", validate=False)
    assert raw.states[0].t == 0.5000000000000003  # the loop had run 0.5 s
    assert rec.retimed and [s.t for s in rec.states] == [k / 200 for k in range(41)]
    assert rec.start_ns == round(rec.metadata["started_unix"] * 1e9)


@pytest.mark.parametrize("name", ["v1_paper_0.2s", "v1_page_0.2s"])
def test_an_old_recording_exports(name: str, tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "mmteleop", "export", str(DATA / f"{name}.mcap"), "--csv",
         str(tmp_path / "old.csv"), "--plots", str(tmp_path / "plots")],
        check=False, capture_output=True, text=True, timeout=300, cwd=REPO_ROOT)
    assert proc.returncode == 0, proc.stderr
    rows = list(csv.reader((tmp_path / "old.csv").open()))
    rate = 1000 if "paper" in name else 200
    assert [float(r[0]) for r in rows[1:]] == [k / rate for k in range(len(rows) - 1)]
    assert len(list((tmp_path / "plots").glob("*.png"))) == 5
