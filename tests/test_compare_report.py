"""The compare table and figure files, and ``mmteleop compare`` end to end."""

from __future__ import annotations

import csv
import dataclasses
from pathlib import Path

import pytest

from mmteleop import cli
from mmteleop.compare import SegmentMetrics, markdown_table, write_csv
from mmteleop.io import read_recording
from mmteleop.sim import scenario as scenario_module


def _row(name: str, t0: float, exact: bool | None) -> SegmentMetrics:
    return SegmentMetrics(name, t0, t0 + 1.0, 0.0, 1.0, 2.0, 0.1, -0.1, 0.2, 0.3, 0.4, 0.5,
                          None if exact is None else "arm", 0.0 if exact else 1.5, exact)


def test_markdown_orders_by_segment_and_csv_round_trips(tmp_path: Path) -> None:
    rows = [_row("a", 0.0, True), _row("a", 1.0, None), _row("b", 0.0, False)]
    text = markdown_table(rows)
    body = [line for line in text.splitlines()[2:]]
    assert [line.split("|")[1].strip() for line in body] == ["`a`", "`b`", "`a`"]
    assert "| yes |" in body[0] and "| no |" in body[1] and body[2].endswith("| — | — | — |")
    path = write_csv(rows, tmp_path / "t.csv")
    with path.open() as f:
        read = list(csv.DictReader(f))
    assert list(read[0]) == [f.name for f in dataclasses.fields(SegmentMetrics)]
    assert read[2]["still_exact"] == "False" and read[1]["still"] == ""


@pytest.fixture()
def short_paper(monkeypatch: pytest.MonkeyPatch) -> None:
    short = dataclasses.replace(scenario_module.paper_scenario(), duration=5.5)
    monkeypatch.setitem(scenario_module.SCENARIOS, "paper", lambda: short)


def test_cli_compare_writes_recordings_table_and_figure(
    tmp_path: Path, short_paper: None, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "cmp"
    assert cli.main(["compare", "paper", "--controllers", "weighted,exact-pinv", "--dt",
                     "0.002", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "exact-pinv  t =   5.0 s" in text  # progress while it runs
    assert sorted(p.name for p in out.iterdir()) == [
        "compare.csv", "compare.md", "compare.png", "exact-pinv.mcap", "weighted.mcap"]
    rec = read_recording(out / "exact-pinv.mcap")
    assert rec.metadata["controller"]["name"] == "exact-pinv"
    assert len(rec.states) == 2751 and rec.metadata["scenario"]["dt"] == 0.002
    table = (out / "compare.md").read_text()
    assert "| `weighted` | 0–5 | 0 |" in table and (out / "compare.png").stat().st_size > 10_000


def test_cli_compare_errors_are_one_line_and_leave_nothing(
    tmp_path: Path, short_paper: None, capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    out = tmp_path / "cmp"
    assert cli.main(["compare", "paper", "--controllers", "weighted,nope",
                     "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unknown controller 'nope'" in err and not out.exists()
    monkeypatch.setitem(__import__("sys").modules, "pink", None)
    assert cli.main(["compare", "paper", "--controllers", "weighted,pink",
                     "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert 'pip install -e ".[bench]"' in err and err.count("\n") == 1 and not out.exists()
    (tmp_path / "file").write_text("x")
    assert cli.main(["compare", "paper", "--out", str(tmp_path / "file")]) == 1
    assert "is a file" in capsys.readouterr().err
