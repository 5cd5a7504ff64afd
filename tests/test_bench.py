"""``mmteleop bench --json --quick``: structure and consistency of the report.

No wall-clock thresholds: only that every figure is a positive finite number and that
the ratios are the figures divided by the floor.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import math
from typing import Any

import numpy as np
import pytest

from mmteleop.bench import BenchConfig, format_report, summarise_ns
from mmteleop.cli import main

ROW_KEYS = ("median_us", "p99_us", "mean_us", "ratio_median", "ratio_p99")
MICRO_ROWS = ("floor", "kinematics", "controller", "controller_step", "loop_step",
              "loop_step_recording")
SERVED_KEYS = ("rate_achieved", "period_error_p99_ms", "step_median_us", "step_p99_us",
               "rss_before_mb", "rss_after_mb", "ratio_median", "ratio_p99")


def positive(x: Any) -> bool:
    return isinstance(x, (int, float)) and math.isfinite(x) and x > 0


@pytest.fixture(scope="module")
def bench_json() -> dict[str, Any]:
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        status = main(["bench", "--json", "--quick"])
    assert status == 0
    return json.loads(out.getvalue())


def test_structure(bench_json: dict[str, Any]) -> None:
    for key in ("machine", "config", "rows", "scenario", "pink", "served", "targets"):
        assert key in bench_json
    quick = dataclasses.asdict(BenchConfig.quick())
    assert bench_json["config"] == json.loads(json.dumps(quick))
    for name in MICRO_ROWS:
        assert name in bench_json["rows"], name


def test_rows_positive_and_ratios_consistent(bench_json: dict[str, Any]) -> None:
    rows = bench_json["rows"]
    floor = rows["floor"]["median_us"]
    assert rows["floor"]["ratio_median"] == pytest.approx(1.0)
    for name, row in rows.items():
        for key in ROW_KEYS:
            assert positive(row[key]), (name, key, row[key])
        assert row["p99_us"] >= row["median_us"]
        assert row["ratio_median"] == pytest.approx(row["median_us"] / floor, rel=1e-9)
        assert row["ratio_p99"] == pytest.approx(row["p99_us"] / floor, rel=1e-9)
        assert row["n"] >= 1


def test_scenario(bench_json: dict[str, Any]) -> None:
    floor = bench_json["rows"]["floor"]["median_us"]
    scen = bench_json["scenario"]
    assert [s["recording"] for s in scen] == [False, True]
    for s in scen:
        for key in ("realtime_factor", "wall_seconds", "sim_seconds", *ROW_KEYS):
            assert positive(s[key]), (key, s[key])
        assert s["steps"] == round(s["sim_seconds"] / 0.001) + 1
        assert s["realtime_factor"] == pytest.approx(s["sim_seconds"] / s["wall_seconds"])
        assert s["ratio_median"] == pytest.approx(s["median_us"] / floor)


def test_pink_row_or_reason(bench_json: dict[str, Any]) -> None:
    pink = bench_json["pink"]
    rows = bench_json["rows"]
    if pink["available"]:
        for name in ("pink", "pink_nolimits"):
            assert positive(rows[name]["median_us"])
        assert pink["speedup_vs_controller_step"] == pytest.approx(
            rows["pink"]["median_us"] / rows["controller_step"]["median_us"])
    else:
        assert "pink" not in rows and "pink" in pink["note"]


def test_served_loop(bench_json: dict[str, Any]) -> None:
    served = bench_json["served"]
    floor = bench_json["rows"]["floor"]["median_us"]
    assert [(p["viewers"], p["recording"], len(p["ghosts"])) for p in served] == [
        (0, False, 0), (1, False, 0), (8, False, 0), (8, True, 0),  # this one records
        (1, False, 1), (1, False, 2)]  # with ghost robots
    pink = "pink" if bench_json["pink"]["available"] else "unweighted"
    assert [p["ghosts"] for p in served[-2:]] == [["exact-pinv"], ["exact-pinv", pink]]
    for p in served:
        for key in SERVED_KEYS:
            assert positive(p[key]), (p["viewers"], key, p[key])
        assert 0.0 <= p["on_time_fraction"] <= 1.0
        assert p["viewers_counted"] == p["viewers"]  # viser's get_clients() saw them all
        assert p["steps"] > 1
        assert p["ratio_median"] == pytest.approx(p["step_median_us"] / floor)
        if p["viewers"]:
            assert p["bytes_received_per_viewer_per_s"] > 0  # scene updates streamed
            split = p["bytes_per_viewer_per_s_by_kind"]
            assert set(split) == {"scene", "plots", "other"}
            assert split["scene"] > 0
            # Every byte is attributed to one kind (up to rounding per frame).
            assert sum(split.values()) == pytest.approx(
                p["bytes_received_per_viewer_per_s"], rel=0.02)
        assert positive(p["tick_median_us"]) and p["tick_p99_us"] >= p["tick_median_us"]
        if p["ghosts"]:
            assert p["ghost_stride"] >= 1 and len(p["ghost_step_us"]) == len(p["ghosts"])
            assert p["ghost_rate"] == pytest.approx(p["rate_target"] / p["ghost_stride"])
    assert bench_json["browser"] == []  # the throttled browser is not part of --quick


def test_drag_phases_drive_the_target_over_the_websocket(bench_json: dict[str, Any]) -> None:
    """The drag phases (issue 23, item 2): in the baseline the page's own thread moves
    the target; in the drag phase nothing but the operator's process does, sending its
    poses as a browser does, and the target moves; the event loop's lag was sampled in
    each phase (the figures themselves are not asserted)."""
    drag = bench_json["drag"]
    assert [(p["viewers"], p["drag"]) for p in drag] == [(1, False), (1, True)]
    baseline, dragged = drag
    assert baseline["drag_updates_sent"] == 0 and baseline["target_moved"]
    assert dragged["target_moved"] and dragged["drag_updates_sent"] >= 25  # 60 Hz, 0.5 s
    for p in drag:
        assert p["probes"] > 0 and 0 <= p["lag_p50_ms"] <= p["lag_p99_ms"] <= p["lag_max_ms"]
        assert p["loop_steps"] > 0
    names = [t["name"] for t in bench_json["targets"]]
    assert "event-loop lag p99, drag, 1 viewers [ms]" in names
    assert "updates kept during a drag, 1 viewers" in names


def test_targets_listed_not_asserted(bench_json: dict[str, Any]) -> None:
    names = [t["name"] for t in bench_json["targets"]]
    assert any("controller step" in n for n in names)
    assert any("8 viewers" in n for n in names)
    for t in bench_json["targets"]:
        assert t["met"] in (True, False, None)
    # issue 24: what recording costs the headless scenario, from the two runs' wall times
    scen = {s["recording"]: s for s in bench_json["scenario"]}
    (cost,) = [t for t in bench_json["targets"] if t["name"].startswith("scenario 1 kHz, rec")
               and "/ not" in t["name"]]
    assert cost["value"] == pytest.approx(scen[True]["wall_seconds"] / scen[False]["wall_seconds"])
    assert cost["met"] == (cost["value"] <= 1.3)


def test_text_report_has_every_row(bench_json: dict[str, Any]) -> None:
    text = format_report(bench_json)
    for row in bench_json["rows"].values():
        assert row["label"] in text
    assert "served loop" in text and "target (issues 5, 17, 23, 24)" in text
    assert "event loop during a 60-Hz drag" in text
    assert "processes (1 kHz)" in text and "updates/s" in text
    assert "bytes per viewer" in text
    assert "(1), 2 ghosts" in text and "exact-pinv: ghosts at" in text


def test_summarise_ns() -> None:
    s = summarise_ns(np.array([1000, 2000, 3000]))
    assert s["median_us"] == 2.0 and s["n"] == 3


def _phase(n: int, updates_min: float, updates_median: float, cpu_page: float) -> dict[str, Any]:
    return {"viewers": n, "loop_process": True, "recording": False, "ghosts": [],
            "slow_viewers": 0, "on_time_fraction": 0.999, "period_error_p99_ms": 0.01,
            "updates_per_s_min": updates_min, "updates_per_s_median": updates_median,
            "cpu_page": cpu_page, "bytes_received_per_viewer_per_s": 5e4}


def test_issue_24_update_targets_and_the_cpu_per_viewer_update() -> None:
    from mmteleop.bench.scale import SCALE_COUNTS, cpu_per_update_ms, scale_targets

    assert 100 in SCALE_COUNTS
    phases = [_phase(50, 14.9, 16.0, 0.8), _phase(100, 8.0, 9.0, 0.9)]
    by_name = {t["name"]: t for t in scale_targets(phases)}
    fifty = by_name["loop process, 50 viewers: updates per viewer"]
    hundred = by_name["loop process, 100 viewers: updates per viewer"]
    assert (fifty["target"], fifty["met"]) == (">= 15 /s", False)
    assert (hundred["target"], hundred["met"]) == (">= 8 /s", True)
    assert "loop process, 100 viewers: on time" in by_name
    # 0.8 of a core over 50 viewers x 16 updates/s: 1 ms per viewer update.
    assert cpu_per_update_ms(phases[0]) == pytest.approx(1.0)
    assert cpu_per_update_ms(_phase(0, 0.0, 0.0, 0.1)) == 0.0
