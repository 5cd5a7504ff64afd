"""The MP4 export: frames, duration and size as asked, the robot moves in it, and a
missing extra or bad input fails in one line without leaving a file."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from _robots import HAS_ERD, record_reach
from test_html_export import _project, _record

from mmteleop.cli import main
from mmteleop.io import read_recording
from mmteleop.io.clip import Clip, frame_camera

SIZE = (320, 180)


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _record(tmp_path_factory.mktemp("video") / "run.mcap")


def _decode(path: Path) -> tuple[dict, list[np.ndarray]]:
    ffmpeg = pytest.importorskip("imageio_ffmpeg")
    reader = ffmpeg.read_frames(str(path))
    meta = next(reader)
    w, h = meta["size"]
    frames = [np.frombuffer(f, np.uint8).reshape(h, w, 3).astype(float) for f in reader]
    return meta, frames


def test_video_has_the_frames_and_shows_the_robot_moving(recording: Path,
                                                         tmp_path: Path) -> None:
    pytest.importorskip("imageio_ffmpeg")
    from mmteleop.io.video import export_video

    rec = read_recording(recording)
    out = export_video(rec, tmp_path / "demo.mp4", fps=30.0, start=0.5, end=3.5, size=SIZE)
    meta, frames = _decode(out.path)
    assert meta["codec"] == "h264"
    assert tuple(meta["size"]) == SIZE and meta["fps"] == 30.0
    assert len(frames) == out.n_frames == 91  # 3 s at 30 fps, both ends
    assert meta["duration"] == pytest.approx(91 / 30, abs=0.05)

    # Where the robot is (platform and gripper, projected with the export's camera)
    # frames 0 and 90 differ; elsewhere (grid, HUD aside) they hardly do.
    clip = Clip.of(rec.states, 30.0, 0.5, 3.5)
    view = frame_camera([rec.states[int(i)] for i in clip.indices], aspect=SIZE[0] / SIZE[1])
    diff = np.abs(frames[0] - frames[90]).max(axis=2) > 30.0
    near = np.zeros_like(diff)
    for k in (0, 90):
        s = rec.states[int(clip.indices[k])]
        for p in (np.array([s.base[0], s.base[1], 0.3]), s.p_world_ee):
            x, y = _project(view, p, SIZE[0], SIZE[1])
            r = 40  # px: the platform's 0.58-m activation ring moves with it
            near[max(0, int(y) - r):int(y) + r, max(0, int(x) - r):int(x) + r] = True
    hud = (slice(0, 36), slice(0, 115))  # the HUD box (top left) changes with the time
    near[hud] = False
    far = ~near
    far[hud] = False
    assert diff[near].mean() > 0.05, diff[near].mean()
    assert diff[near].mean() > 5 * diff[far].mean(), (diff[near].mean(), diff[far].mean())
    # and the HUD shows different times: its box changed
    assert np.abs(frames[0][hud] - frames[90][hud]).max() > 50


def test_missing_extra_is_one_line(recording: Path, tmp_path: Path,
                                   monkeypatch: pytest.MonkeyPatch,
                                   capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # import fails
    out = tmp_path / "demo.mp4"
    assert main(["export", str(recording), "--video", str(out)]) == 1
    err = capsys.readouterr().err.strip()
    assert err.splitlines() == [
        'mmteleop export: error: the video export needs imageio-ffmpeg: '
        'pip install -e ".[video]"']
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("case", ["corrupt", "order", "folder", "encoder fails"])
def test_bad_input_leaves_no_file(case: str, recording: Path, tmp_path: Path,
                                  monkeypatch: pytest.MonkeyPatch,
                                  capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("imageio_ffmpeg")
    out = tmp_path / "demo.mp4"
    args = ["export", str(recording), "--video", str(out)]
    if case == "corrupt":
        bad = tmp_path / "bad.mcap"
        bad.write_bytes(b"not an mcap file at all" * 10)
        args[1] = str(bad)
    elif case == "order":
        args += ["--start", "2", "--end", "2"]
    elif case == "folder":
        args[3] = str(tmp_path / "missing" / "demo.mp4")
    else:
        from mmteleop.io import video

        def broken(*a: object, **k: object) -> None:
            raise video.UsageError("renderer broke")

        monkeypatch.setattr(video, "_blend_discs", broken)
    before = sorted(tmp_path.iterdir())
    assert main(args) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("mmteleop export: error: "), err
    assert sorted(tmp_path.iterdir()) == before


@pytest.mark.skipif(not HAS_ERD, reason='needs the robots extra: pip install -e ".[robots]"')
def test_tiago_video_shows_its_meshes_moving(tmp_path: Path) -> None:
    """A TIAGo recording (the base drives 0.25 m between the first and the last frame):
    the MP4 decodes, and around TIAGo's head and base body (meshes only) the frames
    differ; outside the robot's whole extent they hardly do."""
    pytest.importorskip("imageio_ffmpeg")
    from mmteleop.io.recorded_robot import recorded_description
    from mmteleop.io.video_robot import DescribedRobotMesh

    rec_path = record_reach("tiago", tmp_path / "tiago.mcap")
    out = tmp_path / "tiago.mp4"
    assert main(["export", str(rec_path), "--video", str(out), "--start", "0.1",
                 "--end", "3.0"]) == 0
    meta, frames = _decode(out)
    assert meta["codec"] == "h264" and len(frames) == 88  # 2.9 s at 30 fps, both ends
    w, h = meta["size"]
    rec = read_recording(rec_path)
    clip = Clip.of(rec.states, 30.0, 0.1, 3.0)
    view = frame_camera([rec.states[int(i)] for i in clip.indices], aspect=w / h)
    robot = DescribedRobotMesh(recorded_description(rec.metadata), budget=100)  # poses only
    diff = np.abs(frames[0] - frames[-1]).max(axis=2) > 30.0
    near = np.zeros_like(diff)
    extent = []
    for k in (0, len(frames) - 1):
        s = rec.states[int(clip.indices[k])]
        links = robot.link_poses(s)
        for p in (links["head_2_link"][:3, 3], links["base_link"][:3, 3] + [0, 0, 0.2]):
            x, y = _project(view, p, w, h)
            near[max(0, int(y) - 30):int(y) + 30, max(0, int(x) - 30):int(x) + 30] = True
        extent += [T[:3, 3] for T in links.values()] + [s.p_world_target]
        extent += [np.array([s.base[0] + dx, s.base[1] + dy, 0.0])
                   for dx in (-0.55, 0.55) for dy in (-0.55, 0.55)]
    xy = np.array([_project(view, p, w, h) for p in extent])
    lo, hi = xy.min(axis=0) - 40, xy.max(axis=0) + 40
    far = np.ones_like(diff)
    far[max(0, int(lo[1])):int(hi[1]), max(0, int(lo[0])):int(hi[0])] = False
    far[:160, :340] = False  # the HUD box: its time and bars change
    assert far.mean() > 0.2
    assert diff[near].mean() > 0.1, diff[near].mean()
    assert diff[near].mean() > 5 * diff[far].mean(), (diff[near].mean(), diff[far].mean())


def test_hud_counts_recording_time_and_shows_shares(recording: Path, monkeypatch: pytest.MonkeyPatch
                                                    ) -> None:
    """Issue 25, item 6: with --start 2 the first frame reads t = 2.0 s (the recording's
    time, not the clip's); the bars are shares of the motion, summing to 100 %, and the
    activations (no percent sign) are in the note, for the embedded robot too."""
    from mmteleop.io import video
    from mmteleop.weighting import section_activation, shares_percent

    drawn: list[tuple[str, list, str | None]] = []
    monkeypatch.setattr(video, "_draw_hud",
                        lambda img, line, rows, fonts, note=None: drawn.append((line, rows, note)))
    rec = read_recording(recording)
    clip = Clip.of(rec.states, 10.0, start=2.0)
    video.render_frames(rec, clip, size=(160, 90))(0)
    ((line, rows, note),) = drawn
    state = rec.states[int(clip.indices[0])]
    assert line.startswith("t =   2.0 s"), line
    a = section_activation(state.eps)
    assert [round(share * 100) for _, share, _ in rows] == shares_percent(a)
    assert sum(round(share * 100) for _, share, _ in rows) == 100
    assert note == f"activations {a[0]:.2f} / {a[1]:.2f}"
