"""Described robots served: a generated URDF through ``serve --robot FILE.toml`` (start,
answer, record, stop, export), and TIAGo's page in a real browser (three section bars)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from _robots import HAS_ERD, write_holonomic_arm
from test_app_browser import (  # the launch flags and helpers of the page's browser tests
    _MAIN_CANVAS_JS,
    EPS_LABEL,
    _canvas_is_not_blank,
    _dismiss_notifications,
    _free_port,
    _wait_for_port,
    _wait_until,
    launch,  # noqa: F401 - a fixture
)

from mmteleop.io import read_recording

REPO = Path(__file__).resolve().parents[1]


def _serve(robot: str, tmp_path: Path, record: Path | None = None) -> tuple[int, Any]:
    port = _free_port()
    args = [sys.executable, "-m", "mmteleop", "serve", "--robot", robot, "--port", str(port),
            "--no-realtime"]
    if record is not None:
        args += ["--record", str(record)]
    env = dict(os.environ, PYTHONPATH=f"{REPO}{os.pathsep}{REPO / 'app'}")
    proc = subprocess.Popen(args, cwd=tmp_path, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    _wait_for_port(port, timeout=180.0, proc=proc)
    return port, proc


def _stop(proc: Any) -> str:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
    return proc.stdout.read() if proc.stdout else ""


def _recorded(record: Path) -> int:
    """States flushed to ``record`` so far (0 before its first chunk)."""
    try:
        return len(read_recording(record).states)
    except Exception:  # not created yet, or caught between two writes
        return 0


def test_a_generated_urdf_serves_records_and_exports(tmp_path: Path) -> None:
    toml = write_holonomic_arm(tmp_path)
    record = tmp_path / "session.mcap"
    port, proc = _serve(str(toml), tmp_path, record)
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=30) as r:
            assert r.status == 200 and b"<html" in r.read().lower()
        assert _wait_until(lambda: _recorded(record) > 10, 120.0)
    finally:
        out = _stop(proc)
    assert proc.returncode == 0, out
    rec = read_recording(record)
    assert rec.metadata["robot_description"]["name"] == "gen_arm"
    assert len(rec.states) > 10 and all(s.q.shape == (6,) for s in rec.states)
    res = subprocess.run([sys.executable, "-m", "mmteleop", "export", str(record), "--csv",
                          str(tmp_path / "s.csv")], capture_output=True, text=True,
                         env=dict(os.environ, PYTHONPATH=f"{REPO}{os.pathsep}{REPO / 'app'}"),
                         timeout=120, check=False)
    assert res.returncode == 0, res.stderr


def test_serve_with_a_bad_description_is_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('urdf = "nope.urdf"\n', encoding="utf-8")
    res = subprocess.run([sys.executable, "-m", "mmteleop", "serve", "--robot", str(bad)],
                         capture_output=True, text=True, timeout=120, check=False,
                         env=dict(os.environ, PYTHONPATH=f"{REPO}{os.pathsep}{REPO / 'app'}"))
    assert res.returncode == 1 and len(res.stderr.strip().splitlines()) == 1
    assert "key 'urdf'" in res.stderr


@pytest.fixture()
def tiago(tmp_path: Path) -> Iterator[int]:
    if not HAS_ERD:
        pytest.skip('needs the robots extra: pip install -e ".[robots]"')
    port, proc = _serve("tiago", tmp_path)
    try:
        yield port
    finally:
        _stop(proc)


def _open_slow(browser: Any, port: int) -> Any:
    """``test_app_browser._open`` with longer waits: TIAGo's 65 meshes (114k triangles)
    take minutes to show in software WebGL on a loaded 2-core machine (77 s measured)."""
    page = browser.new_page(viewport={"width": 1600, "height": 1000})
    page.set_default_timeout(240_000)
    page.goto(f"http://127.0.0.1:{port}/", timeout=240_000)
    page.wait_for_function(_MAIN_CANVAS_JS + " >= 0", timeout=240_000)
    page.get_by_text(EPS_LABEL).first.wait_for(timeout=240_000)
    return page


def test_tiago_page_draws_and_has_three_section_bars(launch: Any, tiago: int) -> None:  # noqa: F811
    page = _open_slow(launch(), tiago)
    _dismiss_notifications(page, wait=2.0)
    bars = page.locator(".mantine-Progress-root")
    assert _wait_until(lambda: bars.count() == 3, 120.0), bars.count()
    assert page.get_by_text("torso", exact=False).count() >= 1
    assert _wait_until(lambda: _canvas_is_not_blank(page) > 5.0, 240.0)


def test_replay_draws_the_recorded_robot(tmp_path: Path) -> None:
    """The metadata carries the description: replay draws that robot, k sections."""
    from mmteleop.io import Recorder
    from mmteleop.robot.recorded import description_from_metadata
    from mmteleop.robot.shipped import robot_description
    from mmteleop.sim.scenario import reach_scenario, run_scenario
    from mmteleop.sim.simulation import Simulation
    from mmteleop_app.replay import ReplayApp
    from mmteleop_app.robot_scene import DescribedRobotScene

    sim = Simulation.for_robot(robot_description(str(write_holonomic_arm(tmp_path))))
    out = tmp_path / "r.mcap"
    with Recorder(out, sim.metadata()) as rec:
        run_scenario(reach_scenario(sim), dt=0.05, sim=sim, on_step=rec.write)
    recording = read_recording(out)
    desc = description_from_metadata(dict(recording.metadata))
    assert desc is not None and desc.joints == sim.description.joints
    app = ReplayApp(recording, port=_free_port(), label="r.mcap")
    try:
        assert isinstance(app.scene, DescribedRobotScene)
        app.seek(10.0)
        assert app._sections.k == 2  # noqa: SLF001
    finally:
        app.close()
