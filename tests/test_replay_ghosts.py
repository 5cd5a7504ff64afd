"""Replay with ghosts: the other controllers of a compare run on the same timeline."""

from __future__ import annotations

import dataclasses
import socket
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mmteleop.compare import run_compare
from mmteleop.io import read_recording
from mmteleop.sim.scenario import paper_scenario


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def compare_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("cmp")
    short = dataclasses.replace(paper_scenario(), duration=3.0)
    run_compare(short, ["weighted", "exact-pinv", "literal"], out, dt=0.002)
    return out


def test_ghost_names_come_from_the_metadata(compare_dir: Path) -> None:
    from mmteleop_app.replay_ghosts import MAX_REPLAY_GHOSTS, load_ghosts

    recs = [(p.stem.upper(), read_recording(p))
            for p in (compare_dir / "exact-pinv.mcap", compare_dir / "literal.mcap")]
    assert [g.name for g in load_ghosts(recs)] == ["exact-pinv", "literal"]
    with pytest.raises(ValueError, match="at most"):
        load_ghosts(recs * MAX_REPLAY_GHOSTS)


def test_replay_draws_the_ghosts_where_their_recordings_were(compare_dir: Path) -> None:
    from mmteleop_app.ghost_plots import overlay_labels
    from mmteleop_app.replay import ReplayApp
    from mmteleop_app.replay_ghosts import load_ghosts

    ghosts = load_ghosts([("x", read_recording(compare_dir / "exact-pinv.mcap"))])
    app: Any = ReplayApp(read_recording(compare_dir / "weighted.mcap"), port=_free_port(),
                         ghosts=ghosts)
    try:
        app.seek(2.5)
        app._frame(0, 0.0)
        assert app.ghost_scene.drawn == ["exact-pinv"]
        ghost = ghosts[0]
        shown = ghost.state_at(2.5)
        assert shown.t == pytest.approx(2.5, abs=0.002)
        # at eps = 0 the exact-pinv ghost's arm has moved, the robot's has not
        robot = app.state_at(2.5)
        assert np.abs(shown.q - robot.q).max() > 0.01 and np.all(robot.dq == 0.0)
        series = app.plots.handles[0].series
        assert overlay_labels(series) == ["|e_p| exact-pinv"]
        data = app.plots.handles[0].data
        assert data[-1][-1] == pytest.approx(np.linalg.norm(shown.e_p), abs=5e-3)
    finally:
        app.close()


def test_cli_replay_takes_at_most_two_ghosts(
    compare_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from mmteleop import cli

    ghost = str(compare_dir / "literal.mcap")
    args = ["replay", str(compare_dir / "weighted.mcap"), *["--ghost", ghost] * 3]
    assert cli.main(args) == 1
    assert "at most two --ghost recordings" in capsys.readouterr().err
