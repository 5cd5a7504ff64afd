"""``mmteleop bench --robot`` and ``--scaling``: the rows exist and are consistent."""

from __future__ import annotations

from pathlib import Path

from mmteleop.bench.robots import chain_description, format_robot_rows, robot_rows, scaling_rows
from mmteleop.model import RobotModel


def test_robot_rows_have_ratios_to_their_own_floor() -> None:
    report = robot_rows("embedded", reps=20, rounds=1, warmup=5)
    rows = report["rows"]
    assert set(rows) == {"floor", "controller_step", "loop_step", "embedded_controller_step"}
    assert rows["floor"]["ratio_median"] == 1.0
    for row in rows.values():
        assert row["median_us"] > 0 and row["n"] == 20
    assert "controller step" in format_robot_rows(report)


def test_generated_chains_have_the_stated_inputs(tmp_path: Path) -> None:
    for n in (6, 13):
        model = RobotModel(chain_description(n, tmp_path))
        assert model.n_inputs == n + 3 and model.description.section_sizes == (3, n)
    rows = scaling_rows((6, 9), reps=10, rounds=1, warmup=2)
    assert [r["n_inputs"] for r in rows] == [9, 12]
