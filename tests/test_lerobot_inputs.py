"""A LeRobot dataset's ``action`` is the recorded robot's whole input vector ``eta``.

On a holonomic base (PR2, a generated arm on one) ``eta`` holds the lateral ``v_y``;
the dataset's ``action`` must be every input of the robot's description, in its order
and with its names, each the mean over the frame's interval of what the recording
says was applied, recomputed here from the recording alone; ``observation.state`` the
whole configuration (base pose, then the section joints).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from _robots import HAS_ERD, write_holonomic_arm

from mmteleop.io import Recorder, read_recording
from mmteleop.robot.shipped import robot_description
from mmteleop.sim.simulation import Command, Simulation

pa = pytest.importorskip("pyarrow")
pq = pytest.importorskip("pyarrow.parquet")
pytest.importorskip("pandas")

from mmteleop.io.lerobot import export_lerobot  # noqa: E402

DT = 0.004
FPS = 50  # 5 steps a frame
FIELD = {"v_x": "v_x", "v_y": "v_y", "omega": "omega"}


def _record(robot: str, path: Path) -> Path:
    """0.6 s driving sideways at eps = 0 (the base alone), then 0.4 s at eps = 1."""
    sim = Simulation.for_robot(robot_description(robot))
    p0, q0 = sim.ee_pose()
    with Recorder(path, sim.metadata(), dt=DT) as rec:
        for k in range(250):
            eps = 0.0 if k < 150 else 1.0
            rec.write(sim.step(DT, Command(p_world_target=p0 + np.array([0.1, 0.4, 0.0]),
                                           q_world_target=q0, eps=eps)))
    return path


@pytest.mark.parametrize("robot", [pytest.param("pr2", marks=pytest.mark.skipif(
    not HAS_ERD, reason='needs the robots extra: pip install -e ".[robots]"')), "generated"])
def test_action_is_every_input_the_recording_applied(robot: str, tmp_path: Path) -> None:
    if robot == "generated":
        robot = str(write_holonomic_arm(tmp_path, 5))
    rec = read_recording(_record(robot, tmp_path / "run.mcap"))
    desc = rec.metadata["robot_description"]
    inputs = desc["input_names"]
    n_base = len(inputs) - len(rec.states[0].dq)
    assert "v_y" in inputs[:n_base]
    export_lerobot(rec.path, tmp_path / "ds", fps=FPS)
    info = json.loads((tmp_path / "ds" / "meta" / "info.json").read_text())
    features = info["features"]
    assert features["action"]["names"] == inputs
    assert features["action"]["shape"] == [len(inputs)]
    assert features["observation.state"]["names"] == rec.metadata["joint_names"]
    assert features["observation.state"]["shape"] == [3 + len(desc["joints"])]
    table = pq.read_table(tmp_path / "ds" / "data" / "chunk-000" / "file-000.parquet")
    action = np.array(table.column("action").to_pylist())
    state = np.array(table.column("observation.state").to_pylist())
    t = np.array([s.t for s in rec.states]) - rec.states[0].t
    assert len(action) == 50  # steps at t = 0 .. 0.996 s
    for f in range(len(action)):
        inside = [s for s, ts in zip(rec.states, t, strict=True)
                  if f / FPS - 1e-9 <= ts < (f + 1) / FPS - 1e-9] or [rec.states[-1]]
        eta = [[*(getattr(s, FIELD[n]) for n in inputs[:n_base]), *s.dq] for s in inside]
        assert np.allclose(action[f], np.mean(eta, axis=0), rtol=1e-5, atol=1e-6), f
        at = inside[0]
        assert np.allclose(state[f], [*at.base, *at.q], rtol=1e-6, atol=1e-6)
    v_y = action[:, inputs.index("v_y")]
    assert np.abs(v_y[:25]).max() > 0.05  # the base drives sideways: v_y is in the data


def test_a_dataset_without_v_y_is_not_grown_with_it(tmp_path: Path) -> None:
    """A dataset written before ``action`` held ``v_y`` (one input fewer, as its
    ``info.json`` says) still reads, but refuses episodes whose action has it."""
    from mmteleop.exceptions import UsageError
    from mmteleop.io.lerobot import append_episodes, resample_recording
    from mmteleop.io.lerobot_state import recover

    rec = read_recording(_record(str(write_holonomic_arm(tmp_path, 3)), tmp_path / "r.mcap"))
    export_lerobot(rec.path, tmp_path / "ds", fps=FPS)
    path = tmp_path / "ds" / "meta" / "info.json"
    info = json.loads(path.read_text())
    info["features"]["action"]["shape"] = [len(info["features"]["action"]["names"]) - 1]
    path.write_text(json.dumps(info))
    assert recover(tmp_path / "ds").n_episodes == 1
    with pytest.raises(UsageError, match="action has 5 inputs, these episodes' 6"):
        append_episodes(tmp_path / "ds", [resample_recording(rec, FPS)], FPS)
