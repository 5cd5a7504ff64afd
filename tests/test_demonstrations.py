"""Tests of :class:`mmteleop.runtime.demonstrations.DemoSession` on a loop stepped by hand
(the page's Demonstrations folder without a browser: tests/test_demos_browser.py)."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

from mmteleop.runtime.commands import SetTarget, StartRecording, StopRecording

pytest.importorskip("pyarrow")
pytest.importorskip("pandas")

from mmteleop.exceptions import UsageError  # noqa: E402
from mmteleop.io.recording import read_recording  # noqa: E402
from mmteleop.runtime.demonstrations import DemoSession  # noqa: E402
from mmteleop.runtime.loop import ControlLoop  # noqa: E402


def _record(loop: ControlLoop, demos: DemoSession, steps: int) -> None:
    path, meta = demos.begin()
    loop.call(StartRecording(path, meta))
    for _ in range(steps):
        loop.step_once()
    loop.call(StopRecording())


def test_episodes_of_a_live_loop_go_to_the_collection(tmp_path: Path) -> None:
    loop = ControlLoop(rate=200.0)
    demos = DemoSession(tmp_path / "c", "push", robot="embedded", time_limit=2.0)
    loop.call(SetTarget([1.2, 0.3, 0.6]))
    _record(loop, demos, 100)
    with pytest.raises(UsageError, match="in progress"):
        demos.begin()  # the first one is not finished yet
    assert demos.claim_stop() and not demos.claim_stop()  # one stop at a time
    assert not demos.timed_out(5.0)  # being stopped: the time limit does not fire again
    entry = demos.finish("success")
    # 100 steps of 5 ms: t = 0 .. 0.495 s, frames at 0, 20, .. 480 ms
    assert entry.frames == 25 and entry.dataset_episode == 0 and entry.steps == 100
    assert not demos.recording and demos.timed_out(5.0) is False
    _record(loop, demos, 40)
    assert demos.timed_out(2.0) and not demos.timed_out(1.9)
    demos.set_task("push harder")
    demos.finish("failed")
    rec = read_recording(tmp_path / "c" / "episodes" / "episode-000001.mcap")
    assert rec.metadata["episode"]["outcome"] == "failed"
    assert rec.metadata["episode"]["task"] == "push harder"
    assert rec.metadata["loop"]["dt"] == pytest.approx(0.005)  # the loop's own metadata
    assert len(rec.states) == 40 and rec.states[1].t == pytest.approx(0.005)
    assert not list((tmp_path / "c" / "episodes").glob(".*"))  # no raw file left
    info = json.loads((tmp_path / "c" / "lerobot" / "meta" / "info.json").read_text())
    assert info["total_episodes"] == 1 and info["mmteleop_collection"]["failed"] == 1
    assert "**Episodes:** 2 (1 saved, 1 failed, 0 discarded)" in demos.status_text(None)
    card = (tmp_path / "c" / "lerobot" / "README.md").read_text()
    assert "episodes: 1 in the dataset of 1 success, 1 failed, 0 discarded recorded" in card
    with pytest.raises(UsageError):
        demos.set_task("  ")
    with pytest.raises(UsageError):
        demos.set_time_limit(-1.0)
    with pytest.raises(UsageError, match="no episode"):
        demos.finish("success")


def test_the_devices_that_moved_the_target_go_in_the_episodes_metadata(tmp_path: Path) -> None:
    from mmteleop.runtime.master import MasterSample
    from mmteleop.runtime.master_feed import MasterFeed

    class Stick:
        name, rate = "stick", 50.0
        sample = MasterSample()

        def read(self) -> MasterSample:
            return self.sample

    loop = ControlLoop(rate=200.0)
    demos = DemoSession(tmp_path / "c", "push", robot="embedded")
    feed = MasterFeed(loop, Stick())
    feed.on_move = lambda name: demos.note_device(f"script:{name}")  # as serve --master
    feed.poll(0.0)  # (between episodes: nothing is noted)
    _record(loop, demos, 20)  # only the page
    assert demos.finish("success").info.input_device == "page"

    path, meta = demos.begin()
    loop.call(StartRecording(path, meta))
    demos.note_device("gamepad")  # the page's gamepad moved the target
    held = loop.status().command.p_world_target.copy()
    Stick.sample = MasterSample(linear=(1.0, 0.0, 0.0), deadman=True, frame="world")
    for k in range(1, 6):
        feed.poll(0.02 * k)
    # the script drove (its requests are applied at the loop's steps)
    assert _wait(lambda: loop.step_once() is not None
                 and loop.status().command.p_world_target[0] > held[0] + 1e-3)
    loop.call(StopRecording())
    entry = demos.finish("success")
    assert entry.info.input_device == "page+gamepad+script:stick"
    rec = read_recording(tmp_path / "c" / "episodes" / "episode-000001.mcap")
    assert rec.metadata["episode"]["input_device"] == "page+gamepad+script:stick"

    _record(loop, demos, 20)  # the next episode starts afresh
    assert demos.finish("failed").info.input_device == "page"


def _wait(cond: object, timeout: float = 30.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():  # type: ignore[operator]
            return True
        time.sleep(0.01)
    return False


_SERVER = """
import sys, time
from mmteleop.runtime.commands import StartRecording, StopRecording
from mmteleop.runtime.demonstrations import DemoSession
from mmteleop.runtime.loop import ControlLoop
loop = ControlLoop(rate=200.0)
demos = DemoSession(sys.argv[1], "push", robot="embedded")
loop.start()
for n in range(3):
    path, meta = demos.begin()
    loop.call(StartRecording(path, meta))
    if n == 2:
        print("recording", path, flush=True)
        time.sleep(600)  # killed in the middle of this episode
    while loop.status().recording_status.n_written < 60:
        time.sleep(0.01)
    loop.call(StopRecording())
    demos.finish("success")
    print("saved", n, flush=True)
"""


def test_a_server_killed_in_an_episode_keeps_the_earlier_ones(tmp_path: Path) -> None:
    """The page's path (a running loop recording the raw episode, DemoSession adding it)
    SIGKILLed in the middle of episode 2: episodes 0 and 1 and the dataset are intact,
    no parquet file is partial, and the collection goes on at episode 3."""
    import signal
    import subprocess
    import sys

    import pyarrow.parquet as pq

    root = tmp_path / "c"
    proc = subprocess.Popen([sys.executable, "-c", _SERVER, str(root)], text=True,
                            stdout=subprocess.PIPE, cwd=Path(__file__).resolve().parents[1])
    try:
        assert proc.stdout is not None
        lines = [proc.stdout.readline() for _ in range(3)]  # saved 0, saved 1, recording
        raw = Path(lines[2].split()[1])
        deadline = time.monotonic() + 60
        while not (raw.exists() and raw.stat().st_size > 0):
            assert time.monotonic() < deadline, "the episode never started recording"
            time.sleep(0.02)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=60)
    assert lines[:2] == ["saved 0\n", "saved 1\n"]
    for path in root.rglob("*.parquet"):
        pq.read_table(path)  # whole
    demos = DemoSession(root, "push", robot="embedded")
    assert [e.file for e in demos.collection.entries] == ["episode-000000.mcap",
                                                         "episode-000001.mcap"]
    info = json.loads((root / "lerobot" / "meta" / "info.json").read_text())
    assert info["total_episodes"] == 2
    for entry in demos.collection.entries:
        assert len(read_recording(root / "episodes" / entry.file).states) == entry.steps
    path, _ = demos.begin()  # the killed episode's raw file is not reused
    assert path.name == ".episode-000003.raw.mcap.part" and raw.exists()
