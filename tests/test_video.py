"""The MP4 export: frames, duration and size as asked, the robot moves in it, and a
missing extra or bad input fails in one line without leaving a file."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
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
