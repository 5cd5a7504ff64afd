"""A real ``mmteleop serve --collect`` killed in the middle of an episode (issue 28):
two episodes saved through the page's own buttons (a headless viser client clicks them
by their labels), a third started, then ``kill -9`` of the server's whole process group
(the page, the loop's process, multiprocessing's tracker). The two saved episodes are
intact and load (the collection's reader, ``dataset check``, and LeRobot's own
``LeRobotDataset`` where it is installed); no parquet file is partial and no temporary
file is left in the dataset."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from _viser_ws import WsClient, wait_until
from test_app_browser import _free_port, _wait_for_port

pq = pytest.importorskip("pyarrow.parquet")
pytest.importorskip("pandas")

from test_attacks_3 import _group_gone  # noqa: E402
from test_dataset import load_with_lerobot  # noqa: E402

from mmteleop.io.dataset import Collection  # noqa: E402
from mmteleop.io.recording import read_recording  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
ENV = dict(os.environ, PYTHONPATH=f"{REPO}{os.pathsep}{REPO / 'app'}")


def _states(path: Path) -> int:
    """States readable in ``path`` so far (0 before its first chunk)."""
    try:
        return len(read_recording(path).states)
    except Exception:  # not created yet, or caught between two writes
        return 0


def _ledger(root: Path) -> list[dict[str, object]]:
    try:
        return list(json.loads((root / "collection.json").read_text())["episodes"])
    except (OSError, ValueError):
        return []


def _click(client: WsClient, label: str) -> None:
    """Click the button ``label`` once the server has enabled it."""
    assert wait_until(lambda: label in client.gui
                      and not client.props[client.gui[label]].get("disabled"), 60.0), label
    client.click(client.gui[label])


def test_a_killed_serve_keeps_the_saved_episodes(tmp_path: Path) -> None:
    root, port = tmp_path / "demos", _free_port()
    log = (tmp_path / "serve.log").open("w")
    proc = subprocess.Popen(
        [sys.executable, "-m", "mmteleop", "serve", "--collect", str(root), "--task",
         "reach the box", "--port", str(port), "--no-realtime"],
        cwd=tmp_path, env=ENV, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    client = None
    try:
        _wait_for_port(port, timeout=180.0, proc=proc)
        client = WsClient(port, keep_gui=True)  # the first browser: it operates
        for n in range(3):
            _click(client, "Start episode")
            raw = root / "episodes" / f".episode-{n:06d}.raw.mcap.part"
            assert wait_until(lambda: _states(raw) > 100, 120.0), (tmp_path / "serve.log"
                                                                     ).read_text()
            if n == 2:
                break  # killed in the middle of this one
            _click(client, "Save (success)")
            assert wait_until(lambda: len(_ledger(root)) == n + 1, 120.0)
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=60)
        assert wait_until(lambda: _group_gone(proc.pid), 60.0)
    finally:
        if client is not None:
            client.close(abort=True)
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=60)
        log.close()

    # On disk as the kill left it: whole parquet files, no temporary ones.
    dataset = root / "lerobot"
    for path in dataset.rglob("*.parquet"):
        pq.read_table(path)  # a partial file would not parse
    left = [p for p in dataset.rglob("*") if p.name.startswith(".") or p.suffix == ".part"]
    assert left == []
    info = json.loads((dataset / "meta" / "info.json").read_text())
    ledger = _ledger(root)
    assert info["total_episodes"] == 2 and [e["info"]["outcome"] for e in ledger] == [
        "success", "success"]
    assert info["total_frames"] == sum(int(e["frames"]) for e in ledger)  # type: ignore
    assert (root / "episodes" / ".episode-000002.raw.mcap.part").exists()  # the killed one

    # dataset check, on the folder as the kill left it: clean (nothing left by a crash).
    check = subprocess.run([sys.executable, "-m", "mmteleop", "dataset", "check", str(root)],
                           capture_output=True, text=True, env=ENV, timeout=300, check=False)
    assert check.returncode == 0 and check.stderr == "", check.stderr
    assert "episodes: 2 in the dataset of 2 success, 0 failed" in check.stdout, check.stdout
    assert f"frames: {info['total_frames']} at 50 fps" in check.stdout, check.stdout
    assert "dropped steps: 0" in check.stdout and "warning" not in check.stdout, check.stdout

    # The collection's own reader: the two episodes, whole; the next is number 3.
    collection = Collection(root)
    assert [e.file for e in collection.entries] == ["episode-000000.mcap",
                                                    "episode-000001.mcap"]
    for entry in collection.entries:
        rec = read_recording(root / "episodes" / entry.file)
        assert len(rec.states) == entry.steps and not rec.truncated
        assert rec.metadata["episode"]["task"] == "reach the box"
    assert collection.next_index() == 3
    loaded = load_with_lerobot(dataset, info["total_frames"] - 1)  # None: no lerobot here
    if loaded is not None:
        assert loaded["episodes"] == 2 and loaded["frames"] == info["total_frames"]
        assert loaded["episode_index"] == 1 and loaded["task"] == "reach the box"
