"""A described robot in the video: its meshes decimated to the budget, posed where the
recording has it, a missing mesh file drawn around (one line), a missing robots extra
one line; the vertex-clustering decimation on its own."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import pytest
import trimesh
from _robots import HAS_ERD, SHIPPED, arm_urdf, record_reach, write_holonomic_arm

from mmteleop.cli import main
from mmteleop.io import Recorder, read_recording
from mmteleop.io.mesh_decimate import TRIANGLE_BUDGET, decimate_to, share_budget
from mmteleop.io.raster import Camera
from mmteleop.io.recorded_robot import recorded_description
from mmteleop.io.video_robot import DescribedRobotMesh
from mmteleop.robot.shipped import robot_description

needs_erd = pytest.mark.skipif(not HAS_ERD,
                               reason='needs the robots extra: pip install -e ".[robots]"')


@needs_erd
def test_tiago_meshes_fit_the_budget() -> None:
    mesh = DescribedRobotMesh(robot_description("tiago"))
    assert mesh.n_source > 100_000  # TIAGo's URDF meshes
    assert 0.75 * TRIANGLE_BUDGET < mesh.n_triangles <= TRIANGLE_BUDGET


@pytest.mark.parametrize("robot", [*[r for r in SHIPPED if r != "embedded"], "generated"])
def test_tool_is_posed_where_the_recording_has_it(robot: str, tmp_path: Path) -> None:
    """The operating frame, posed by the video's own forward kinematics (URDF joints,
    base pose, locked joints at home, mimic joints), is Pinocchio's recorded one."""
    name = str(write_holonomic_arm(tmp_path)) if robot == "generated" else robot
    rec = read_recording(record_reach(name, tmp_path / "r.mcap", seconds=1.0, dt=0.02))
    desc = recorded_description(rec.metadata)
    assert desc is not None
    mesh = DescribedRobotMesh(desc, budget=2000)
    for state in rec.states[::10]:
        T = mesh.link_poses(state)[desc.frame]
        np.testing.assert_allclose(T[:3, 3], state.p_world_ee, atol=1e-6)
    cam = Camera(np.array([3.0, -3.0, 2.0]), np.zeros(3), 0.9, 64, 36)
    tris, colours, markers = mesh.draw(rec.states[-1], (1.0, 0.0, 0.0)[:len(desc.section_sizes)],
                                       cam, np.array([0.0, 0.0, 1.0]))
    assert len(tris) == len(colours) and len(markers) == len(desc.sections)


def _urdf_with_a_missing_mesh(folder: Path) -> Path:
    """The generated arm with a box on its first link and a mesh file that is not there
    on its second, and its description."""
    text = arm_urdf(3)
    text = text.replace('<link name="l1"/>', '<link name="l1"><visual><geometry>'
                        '<box size="0.1 0.1 0.3"/></geometry></visual></link>')
    text = text.replace('<link name="l2"/>', '<link name="l2"><visual><geometry>'
                        '<mesh filename="meshes/gone.stl"/></geometry></visual></link>')
    (folder / "gen_arm.urdf").write_text(text, encoding="utf-8")
    toml = folder / "gen_arm.toml"
    toml.write_text('name = "gen_arm"\nurdf = "gen_arm.urdf"\nframe = "tool"\n\n[base]\n'
                    'kind = "holonomic"\n\n[[section]]\nname = "arm"\n'
                    'joints = ["j1", "j2", "j3"]\n', encoding="utf-8")
    return toml


def test_missing_mesh_is_one_line_and_the_rest_is_drawn(
        tmp_path: Path, caplog: pytest.LogCaptureFixture,
        capsys: pytest.CaptureFixture[str]) -> None:
    toml = _urdf_with_a_missing_mesh(tmp_path)
    with caplog.at_level(logging.WARNING):
        mesh = DescribedRobotMesh(robot_description(str(toml)))
    lines = [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]
    assert len(lines) == 1 and "1 mesh file(s) not found" in lines[0], lines
    assert mesh.n_triangles == 12  # the box
    rec = record_reach(str(toml), tmp_path / "r.mcap", seconds=1.0, dt=0.02)
    pytest.importorskip("imageio_ffmpeg")
    capsys.readouterr()
    assert main(["export", str(rec), "--html", str(tmp_path / "r.html"),
                 "--video", str(tmp_path / "r.mp4")]) == 0
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert (tmp_path / "r.html").stat().st_size > 0 and (tmp_path / "r.mp4").stat().st_size > 0


@needs_erd
@pytest.mark.parametrize("export", ["--html", "--video"])
def test_missing_robots_extra_is_one_line(export: str, tmp_path: Path,
                                          monkeypatch: pytest.MonkeyPatch,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    """A TIAGo recording from a machine where the URDF was elsewhere, exported where
    example-robot-data is not installed: the robots extra's line, no file."""
    import importlib.metadata

    rec = read_recording(record_reach("tiago", tmp_path / "r.mcap", seconds=0.2, dt=0.02))
    meta = dict(rec.metadata)
    meta["robot_description"] = dict(meta["robot_description"],
                                     urdf="/elsewhere/tiago_description/robots/tiago.urdf")
    moved = tmp_path / "moved.mcap"
    with Recorder(moved, {k: v for k, v in meta.items()
                          if k not in ("schema_version", "software_version")}) as out:
        for state in rec.states:
            out.write(state)
    assert json.dumps(read_recording(moved).metadata["robot_description"]["urdf"]).startswith(
        '"/elsewhere')

    def missing(name: str) -> None:
        raise importlib.metadata.PackageNotFoundError(name)

    monkeypatch.setattr(importlib.metadata, "distribution", missing)
    capsys.readouterr()
    target = tmp_path / f"out{'.html' if export == '--html' else '.mp4'}"
    assert main(["export", str(moved), export, str(target)]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert err.startswith("mmteleop export: error: the recorded robot tiago cannot be drawn")
    assert err.endswith('pip install -e ".[robots]"'), err
    assert not target.exists()


def test_clustering_keeps_the_shape_within_the_budget() -> None:
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=0.2)  # 20480 faces
    v, f = decimate_to(sphere.vertices, sphere.faces, 1000)
    assert 500 < len(f) <= 1000
    np.testing.assert_allclose(np.linalg.norm(v[np.unique(f)], axis=1), 0.2, atol=0.02)
    v2, f2 = decimate_to(sphere.vertices, sphere.faces, 10**6)
    assert len(f2) == len(sphere.faces)  # under the budget: untouched


def test_budget_is_shared_by_area_and_never_exceeded() -> None:
    counts = np.array([50_000, 40_000, 30, 8])
    areas = np.array([2.0, 1.0, 0.5, 0.001])
    share = share_budget(counts, areas, 10_000)
    assert share.sum() <= 10_000
    assert share[0] > share[1] > share[2] and share[3] == 8  # small parts keep theirs
    assert (share <= counts).all()
    np.testing.assert_array_equal(share_budget(counts[2:], areas[2:], 10_000), counts[2:])
