"""The paper scenario under each controller reproduces the departures (asserted)."""

from __future__ import annotations

import pytest

from mmteleop.compare import ControllerRun, SegmentMetrics, run_compare
from mmteleop.sim.scenario import paper_scenario


@pytest.fixture(scope="module")
def runs() -> dict[str, ControllerRun]:
    out = run_compare(paper_scenario(), ["weighted", "exact-pinv", "literal", "unweighted"])
    return {r.name: r for r in out}


def _rows(run: ControllerRun, eps: float) -> list[SegmentMetrics]:
    return [r for r in run.rows if r.eps == eps]


def test_weighted_keeps_the_arm_exactly_still_at_eps_0(runs: dict[str, ControllerRun]) -> None:
    for row in _rows(runs["weighted"], 0.0):  # [0, 5) and [10, 12.3)
        assert row.still == "arm" and row.still_exact is True and row.arm_travel == 0.0
        assert row.final_e_z < -0.09  # Section 3: the Z error stays (target 0.10 lower)
    for row in _rows(runs["weighted"], 1.0):
        assert row.still == "platform" and row.still_exact is True


def test_exact_pinv_moves_the_arm_at_eps_0_and_fixes_z(runs: dict[str, ControllerRun]) -> None:
    for row in _rows(runs["exact-pinv"], 0.0):
        assert row.still_exact is False and row.arm_travel > 1.0  # [rad]
        assert abs(row.final_e_z) < 0.01  # the arm drove the Z error (almost) to 0
        assert row.still_max_speed > 0.5


def test_literal_gives_the_work_to_the_arm_at_eps_0(runs: dict[str, ControllerRun]) -> None:
    lit, exact = _rows(runs["literal"], 0.0)[0], _rows(runs["exact-pinv"], 0.0)[0]
    assert lit.arm_travel > 2.0 * exact.arm_travel
    assert lit.platform_turn < 0.5 * exact.platform_turn


def test_unweighted_never_freezes_a_section(runs: dict[str, ControllerRun]) -> None:
    assert all(r.still_exact is False for r in runs["unweighted"].rows if r.still)


def test_every_run_reaches_the_last_target(runs: dict[str, ControllerRun]) -> None:
    for run in runs.values():
        assert run.rows[-1].final_e_p < 1e-3 and len(run.rows) == 5
        assert run.recording is None and len(run.states) == 30001


def test_compare_reach_on_tiago_writes_its_table(tmp_path) -> None:  # noqa: ANN001
    """``mmteleop compare reach --robot tiago``: the weighted controller keeps every
    section but the base exactly still at eps = 0; exact-pinv does not."""
    import csv
    import subprocess
    import sys

    from _robots import HAS_ERD

    if not HAS_ERD:
        pytest.skip('needs the robots extra: pip install -e ".[robots]"')
    out = tmp_path / "cmp"
    done = subprocess.run(
        [sys.executable, "-m", "mmteleop", "compare", "reach", "--robot", "tiago",
         "--controllers", "weighted,exact-pinv", "--out", str(out), "--dt", "0.01"],
        capture_output=True, text=True, timeout=600, check=False)
    assert done.returncode == 0, done.stderr
    assert {p.name for p in out.iterdir()} == {"weighted.mcap", "exact-pinv.mcap",
                                               "compare.md", "compare.csv", "compare.png"}
    assert "tiago" in (out / "compare.md").read_text(encoding="utf-8")
    with (out / "compare.csv").open(encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 8  # 4 segments x 2 controllers
    weighted = [r for r in rows if r["controller"] == "weighted"]
    for r in weighted:  # the weighted controller reaches every target of the scenario
        assert float(r["final_e_p"]) < 1e-3, r
        if r["still"]:  # eps = 0: every joint still; eps = 1: the base (exactly)
            assert r["still_exact"] == "True" and float(r["still_max_speed"]) == 0.0, r
    assert float(weighted[0]["arm_travel"]) == 0.0 and float(weighted[0]["platform_travel"]) > 0.25
    # undamped, the exact weighted pseudo-inverse loses the shared segment (eps = 0.25)
    shared = {r["controller"]: r for r in rows if float(r["eps"]) == 0.25}
    assert float(shared["exact-pinv"]["final_e_p"]) > 10 * float(shared["weighted"]["final_e_p"])
