"""The ``reach`` scenario on every shipped robot and a generated one: issue 12's claims.

Segment 1 (eps = 0): every input but the first section's exactly 0; segment 2
(eps = 1): every input but the last section's; segments 3-4: at least two sections
move; the position error falls within each segment (every target is reachable by the
sections that move). And a generated URDF works end to end from its TOML file through
the command line: scenario, record, export.
"""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from _robots import SHIPPED, write_holonomic_arm

from mmteleop.io import read_recording
from mmteleop.robot.shipped import robot_description
from mmteleop.sim.scenario import REACH_SEGMENT, reach_scenario, reach_steps, run_scenario
from mmteleop.sim.simulation import Simulation

REPO = Path(__file__).resolve().parents[1]
DT = 0.004


@pytest.fixture(scope="module", params=[*SHIPPED, "generated"])
def run(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory):  # noqa: ANN201
    if request.param == "generated":
        desc = robot_description(str(write_holonomic_arm(tmp_path_factory.mktemp("g"))))
    else:
        desc = robot_description(request.param)
    sim = Simulation.for_robot(desc)
    states = run_scenario(reach_scenario(sim), dt=DT, sim=sim)
    return sim, states


def _segments(sim: Simulation, states):  # noqa: ANN001, ANN202
    t = np.arange(len(states)) * DT  # the scenario's clock (commands at k dt)
    base = np.array([[s.v_x, s.v_y, s.omega] for s in states])
    dq = np.array([s.dq for s in states])
    e_p = np.linalg.norm([s.e_p for s in states], axis=1)
    sizes = sim.description.section_sizes
    n_base = sim.model.n_base
    # per section: the largest |velocity| of its inputs, per step
    per_section = []
    start = 0
    for i, n in enumerate(sizes):
        if i == 0 and n_base:
            per_section.append(np.abs(base).max(axis=1))
        else:
            per_section.append(np.abs(dq[:, start:start + n]).max(axis=1))
            start += n
    return t, np.array(per_section).T, e_p


def test_eps_timeline_is_the_scenarios(run) -> None:  # noqa: ANN001
    sim, states = run
    k = len(sim.description.section_sizes)
    eps = sorted({s.eps for s in states})
    assert eps == sorted(set(reach_steps(k)))


def test_first_segment_moves_the_first_section_only(run) -> None:  # noqa: ANN001
    sim, states = run
    t, moving, e_p = _segments(sim, states)
    seg = t < REACH_SEGMENT
    assert np.all(moving[seg, 1:] == 0.0)  # exactly
    assert moving[seg, 0].max() > 1e-3
    assert e_p[seg][-1] < 0.05 * e_p[seg][0]  # the base reaches 0.30 m ahead


def test_second_segment_moves_the_last_section_only(run) -> None:  # noqa: ANN001
    sim, states = run
    t, moving, e_p = _segments(sim, states)
    seg = (t >= REACH_SEGMENT) & (t < 2 * REACH_SEGMENT)
    assert np.all(moving[seg, :-1] == 0.0)
    assert moving[seg, -1].max() > 1e-3
    assert e_p[seg][-1] < 1e-3


@pytest.mark.parametrize("segment", [2, 3])
def test_mixed_segments_share_the_work(run, segment: int) -> None:  # noqa: ANN001
    sim, states = run
    t, moving, e_p = _segments(sim, states)
    seg = (t >= segment * REACH_SEGMENT) & (t < (segment + 1) * REACH_SEGMENT)
    assert np.sum(moving[seg].max(axis=0) > 1e-4) >= 2
    assert e_p[seg][-1] < 2e-3


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    env = {"PYTHONPATH": f"{REPO}:{REPO / 'app'}", "PATH": "/usr/bin:/bin"}
    return subprocess.run([sys.executable, "-m", "mmteleop", *args], capture_output=True,
                          text=True, timeout=300, env=env, check=False)


def test_a_generated_urdf_end_to_end_scenario_record_export(tmp_path: Path) -> None:
    toml = write_holonomic_arm(tmp_path)
    out = tmp_path / "run.mcap"
    res = _cli("scenario", "reach", "--robot", str(toml), "--out", str(out), "--dt", "0.01")
    assert res.returncode == 0, res.stderr
    rec = read_recording(out)
    assert rec.metadata["robot_description"]["name"] == "gen_arm"
    assert rec.metadata["robot_description"]["input_names"][:3] == ["v_x", "v_y", "omega"]
    assert len(rec.states) == 3201 and rec.states[0].q.shape == (6,)
    res = _cli("export", str(out), "--csv", str(tmp_path / "run.csv"))
    assert res.returncode == 0, res.stderr
    with open(tmp_path / "run.csv", encoding="utf-8") as f:
        header = next(csv.reader(f))
    assert header[-12:] == [*(f"q{i}" for i in range(1, 7)), *(f"dq{i}" for i in range(1, 7))]


def test_cli_errors_are_one_line(tmp_path: Path) -> None:
    res = _cli("scenario", "paper", "--robot", str(write_holonomic_arm(tmp_path)),
               "--out", str(tmp_path / "x.mcap"))
    assert res.returncode == 1 and "use the reach scenario" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1 and not (tmp_path / "x.mcap").exists()
    bad = tmp_path / "bad.toml"
    bad.write_text('urdf = "gen_arm.urdf"\nframe = "tool"\n[base]\nkind = "holonomic"\n'
                   '[[section]]\njoints = ["j9"]\n', encoding="utf-8")
    res = _cli("scenario", "reach", "--robot", str(bad), "--out", str(tmp_path / "y.mcap"))
    assert res.returncode == 1 and len(res.stderr.strip().splitlines()) == 1
    assert "section[0].joints" in res.stderr and "'j1'" in res.stderr
