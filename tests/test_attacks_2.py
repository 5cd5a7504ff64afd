"""Hardening, round two (issue 26): one regression test per row, each seen failing first.

Like ``tests/test_attacks.py``: each test reproduces an attack on a small scale (loopback
only, bounded in count and time) and checks the defence.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mmteleop.io import Recorder, read_recording
from mmteleop.io.export import PLOT_FILES, export_csv, export_plots
from mmteleop.state import StepState

REPO = Path(__file__).resolve().parent.parent
VICTIM_TEXT = "the victim's own text\n"


def _state(i: int, dt: float = 1e-3) -> StepState:
    t = i * dt
    return StepState(
        t=t, eps=0.5, p_world_target=np.array([1.0, 0.0, 0.8]),
        q_world_target=np.array([1.0, 0.0, 0.0, 0.0]),
        p_world_ee=np.array([0.9, 0.1 * t, 0.7]), q_world_ee=np.array([1.0, 0.0, 0.0, 0.0]),
        e_p=np.array([0.1, -0.1 * t, 0.1]), e_o=np.zeros(3), base=np.array([0.1 * t, 0.0, 0.0]),
        v_x=0.1, omega=0.0, v_y=0.0, q=np.full(8, 0.1 * t), dq=np.full(8, 0.1),
    )


@pytest.fixture(scope="module")
def recording_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("rec") / "r.mcap"
    with Recorder(path, {}, dt=1e-3) as rec:
        for i in range(200):
            rec.write(_state(i))
    return path


def _victim(folder: Path, name: str = "victim.txt") -> Path:
    victim = folder / name
    victim.write_text(VICTIM_TEXT, encoding="utf-8")
    return victim


def _assert_link_replaced(link: Path, victim: Path) -> None:
    """The export replaced the link by a file of its own; the link's target is intact."""
    assert victim.read_text(encoding="utf-8") == VICTIM_TEXT
    assert not link.is_symlink() and link.is_file() and link.stat().st_size > 0
    assert not [p for p in link.parent.iterdir() if p.name.endswith(".part")]


# ------------------------------------------------------------ H5: writers never follow a link


def test_h5_export_csv_replaces_a_link_and_never_writes_through_it(
    recording_file: Path, tmp_path: Path
) -> None:
    """The repro: ``ln -s victim.txt link.csv; mmteleop export R --csv link.csv``."""
    victim = _victim(tmp_path)
    link = tmp_path / "link.csv"
    link.symlink_to(victim.name)
    run = subprocess.run([sys.executable, "-m", "mmteleop", "export", str(recording_file),
                          "--csv", str(link)], capture_output=True, text=True, timeout=300,
                         cwd=REPO, check=False)
    assert run.returncode == 0, run.stderr
    _assert_link_replaced(link, victim)
    assert link.read_text(encoding="utf-8").startswith("t,")


def test_h5_export_csv_to_a_dangling_link_creates_no_file_at_its_target(
    recording_file: Path, tmp_path: Path
) -> None:
    target = tmp_path / "elsewhere.csv"
    link = tmp_path / "out.csv"
    link.symlink_to(target)
    export_csv(read_recording(recording_file), link)
    assert not target.exists() and link.is_file() and not link.is_symlink()


def test_h5_export_csv_that_fails_leaves_the_old_file_and_no_part(
    recording_file: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from mmteleop.exceptions import RecordingError
    from mmteleop.io import export as export_module

    out = tmp_path / "old.csv"
    out.write_text("old\n", encoding="utf-8")

    class Full:  # a disk that fills up after the header and two rows
        def __init__(self, f: Any) -> None:
            self.f, self.rows = f, 0

        def writerow(self, row: Any) -> None:
            if self.rows == 3:
                raise OSError(28, "No space left on device")
            self.f.write(",".join(map(str, row)) + "\n")
            self.rows += 1

    monkeypatch.setattr(export_module.csv, "writer", Full)
    with pytest.raises(RecordingError, match="No space left on device"):
        export_csv(read_recording(recording_file), out)
    assert out.read_text(encoding="utf-8") == "old\n"
    assert [p.name for p in tmp_path.iterdir()] == ["old.csv"]


def test_h5_export_plots_replace_links_and_never_write_through_them(
    recording_file: Path, tmp_path: Path
) -> None:
    victims = {name: _victim(tmp_path, f"victim-{name}.txt") for name in PLOT_FILES}
    out_dir = tmp_path / "figs"
    out_dir.mkdir()
    for name, victim in victims.items():
        (out_dir / name).symlink_to(victim)
    written = export_plots(read_recording(recording_file), out_dir)
    assert [p.name for p in written] == list(PLOT_FILES)
    for name, victim in victims.items():
        _assert_link_replaced(out_dir / name, victim)
        assert (out_dir / name).read_bytes()[:4] == b"\x89PNG"


def test_h5_export_lerobot_replaces_a_link_and_never_writes_through_it(
    recording_file: Path, tmp_path: Path
) -> None:
    pytest.importorskip("pyarrow")
    pytest.importorskip("pandas")
    from mmteleop.io.lerobot import export_lerobot

    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()  # an empty folder the link points to: it must stay empty
    link = tmp_path / "dataset"
    link.symlink_to(elsewhere)
    export_lerobot(recording_file, link, fps=50)
    assert not link.is_symlink() and (link / "meta" / "info.json").is_file()
    assert not any(elsewhere.iterdir())
    assert (link.stat().st_mode & 0o777) == (0o777 & ~_umask())  # not mkdtemp's 0700
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dataset", "elsewhere"]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def test_h5_export_html_already_replaces_a_link(recording_file: Path, tmp_path: Path) -> None:
    from mmteleop_app.html_export import export_html

    victim = _victim(tmp_path)
    link = tmp_path / "demo.html"
    link.symlink_to(victim)
    export_html(read_recording(recording_file), link, fps=10)
    _assert_link_replaced(link, victim)


def test_h5_export_video_already_replaces_a_link(recording_file: Path, tmp_path: Path) -> None:
    pytest.importorskip("imageio_ffmpeg")
    from mmteleop.io.video import export_video

    victim = _victim(tmp_path)
    link = tmp_path / "demo.mp4"
    link.symlink_to(victim)
    export_video(read_recording(recording_file), link, fps=5, size=(160, 96))
    _assert_link_replaced(link, victim)


# ------------------------------------------------- H8, H4: the URDF reader, before Pinocchio


def _arm_toml(folder: Path, urdf_text: str, n: int) -> Path:
    """A holonomic-base description of the ``n``-joint arm in ``urdf_text``."""
    from _robots import write_holonomic_arm

    toml = write_holonomic_arm(folder, n)
    (folder / "gen_arm.urdf").write_text(urdf_text, encoding="utf-8")
    return toml


def _one_line_exit_1(args: list[str], cwd: Path) -> str:
    run = subprocess.run([sys.executable, "-m", "mmteleop", *args], capture_output=True,
                         text=True, timeout=300, cwd=cwd, check=False)
    assert run.returncode == 1, (run.returncode, run.stderr[-2000:])
    assert "Traceback" not in run.stderr and "Fatal" not in run.stderr, run.stderr[-2000:]
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1, run.stderr[-2000:]
    return lines[0]


@pytest.mark.parametrize("attribute", ['lower="nan"', 'upper="nan"', 'lower="abc"',
                                       'lower="3" upper="-3"'])
def test_h8_a_bad_joint_limit_is_blamed_on_the_urdf_joint(tmp_path: Path, attribute: str) -> None:
    from _robots import arm_urdf

    from mmteleop.exceptions import ParamsError
    from mmteleop.robot.description import load_description

    good = 'lower="-2.9" upper="2.9"'
    text = arm_urdf(3)
    bad = text.replace(f'<child link="l2"/><origin xyz="0.02 0 0.25" rpy="0 0 0"/>'
                       f'<axis xyz="0 1 0"/><limit {good}',
                       f'<child link="l2"/><origin xyz="0.02 0 0.25" rpy="0 0 0"/>'
                       f'<axis xyz="0 1 0"/><limit {attribute}')
    assert bad != text
    toml = _arm_toml(tmp_path, bad, 3)
    with pytest.raises(ParamsError) as exc:
        load_description(toml)
    message = str(exc.value)
    assert "\n" not in message and "'home" not in message, message
    assert "gen_arm.urdf" in message and "joint 'j2'" in message, message
    assert "limit" in message, message


def test_h8_the_repro_names_the_joint_on_the_command_line(tmp_path: Path) -> None:
    from _robots import arm_urdf

    toml = _arm_toml(tmp_path, arm_urdf(3).replace('lower="-2.9"', 'lower="nan"', 1), 3)
    line = _one_line_exit_1(["scenario", "reach", "--robot", str(toml),
                             "--out", str(tmp_path / "r.mcap")], REPO)
    assert "joint 'j1'" in line and "lower" in line and "nan" in line, line
    assert "'home" not in line, line


def test_h4_a_10000_joint_chain_is_refused_before_pinocchio(tmp_path: Path) -> None:
    """The repro: ``scenario reach --robot big.toml`` on a 10,000-link chain (it used to
    crash in ``pin.buildModelFromUrdf``: exit 139)."""
    from _robots import arm_urdf

    toml = _arm_toml(tmp_path, arm_urdf(10_000), 10_000)
    line = _one_line_exit_1(["scenario", "reach", "--robot", str(toml),
                             "--out", str(tmp_path / "r.mcap")], REPO)
    assert "gen_arm.urdf" in line and "joints" in line and "1000" in line, line
    assert not (tmp_path / "r.mcap").exists()


def test_h4_the_caps_on_joints_depth_and_size(tmp_path: Path) -> None:
    from _robots import arm_urdf

    from mmteleop.exceptions import ParamsError
    from mmteleop.robot import urdf_joints
    from mmteleop.robot.urdf_joints import (
        MAX_URDF_BYTES,
        MAX_URDF_DEPTH,
        MAX_URDF_JOINTS,
        read_urdf_info,
    )

    path = tmp_path / "x.urdf"
    # Depth: a chain one link deeper than the cap (fewer joints than that cap).
    path.write_text(arm_urdf(MAX_URDF_DEPTH + 1), encoding="utf-8")
    with pytest.raises(ParamsError, match=f"deeper than {MAX_URDF_DEPTH}"):
        read_urdf_info(path)
    path.write_text(arm_urdf(MAX_URDF_DEPTH - 1), encoding="utf-8")  # + the tool: at the cap
    assert len(read_urdf_info(path).movable) == MAX_URDF_DEPTH - 1
    # Joints: a flat tree (depth 1) of more joints than the cap.
    star = ['<robot name="star">', '<link name="base_link"/>']
    for k in range(MAX_URDF_JOINTS + 1):
        star += [f'<link name="l{k}"/>', f'<joint name="j{k}" type="fixed"><parent '
                 f'link="base_link"/><child link="l{k}"/></joint>']
    path.write_text("\n".join([*star, "</robot>"]), encoding="utf-8")
    with pytest.raises(ParamsError, match=f"more than {MAX_URDF_JOINTS} joints"):
        read_urdf_info(path)
    path.write_text("\n".join([*star[:-2], "</robot>"]), encoding="utf-8")
    assert len(read_urdf_info(path).joints) == MAX_URDF_JOINTS
    # Size: checked on what is read, so a device or a growing file cannot get past it.
    path.write_text(arm_urdf(3) + " " * MAX_URDF_BYTES, encoding="utf-8")
    with pytest.raises(ParamsError, match="larger than"):
        read_urdf_info(path)
    assert urdf_joints.MAX_URDF_BYTES >= 16 * 2**20


def test_h4_caps_are_far_above_the_shipped_robots() -> None:
    from _robots import HAS_ERD

    from mmteleop.robot.shipped import robot_description
    from mmteleop.robot.urdf_joints import MAX_URDF_DEPTH, MAX_URDF_JOINTS, read_urdf_info

    for name in ("embedded", "tiago", "pr2") if HAS_ERD else ("embedded",):
        info = read_urdf_info(robot_description(name).urdf_path)
        assert 10 * len(info.joints) <= MAX_URDF_JOINTS, name
        assert 10 * info.depth <= MAX_URDF_DEPTH, (name, info.depth)


# ------------------------------------------------------- H1: mistyped values from a browser


def test_h1_mistyped_values_are_one_counted_line_and_the_control_is_reset(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """The repro: 500 GUI-update frames with a string for ε over the operator's socket
    (each used to be an unretrieved-task traceback from viser's cast)."""
    import gc
    import logging

    from _viser_ws import connect, served_app, uuid, wait_until

    from mmteleop_app.noise import held

    with served_app(tmp_path) as app, caplog.at_level(logging.INFO):
        op, view = connect(app)
        try:
            assert wait_until(lambda: app.seat.operator == view.id)
            notes: list[str] = []
            sent: list[dict[str, object]] = []
            real_queue = view.client._websock_connection.queue_message

            def watch(message: object) -> None:
                updates = getattr(message, "updates", None)
                if getattr(message, "uuid", None) == uuid(view.eps) and updates:
                    sent.append(dict(updates))
                if "Notification" in type(message).__name__:
                    notes.append(str(getattr(getattr(message, "props", None), "title", "")))
                real_queue(message)

            view.client._websock_connection.queue_message = watch
            eps_before = app.loop.status().command.eps
            for _ in range(500):
                op.gui_update(uuid(view.eps), "abc")
            # The sender's frames are handled in order: once a good value after them is
            # applied, all 500 bad ones have been.
            op.gui_update(uuid(view.eps), 0.25)
            assert wait_until(lambda: app.loop.status().command.eps == pytest.approx(0.25))
            gc.collect()  # an unretrieved task's traceback is logged when it is freed
        finally:
            op.close()
    assert eps_before != 0.25
    records = [r for r in caplog.records if r.levelno >= logging.WARNING]
    assert not [r for r in records if r.exc_info or "never retrieved" in r.getMessage()]
    lines = [r for r in records if "mistyped" in r.getMessage() or "abc" in r.getMessage()]
    assert 1 <= len(lines) <= 3, [r.getMessage() for r in lines]  # one per 10 s, counted
    assert len(lines) + held("gui-value") >= 500 or any(
        "more like it" in r.getMessage() for r in lines)
    assert "Invalid value" in notes  # the sender is told, briefly ...
    assert {"value": eps_before} in sent  # ... and its control shows the loop's ε again
