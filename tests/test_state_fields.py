"""The field table of the recorded state (issue 23 item 3): one declaration of a new
field, and the ring row, the history, the CSV and the JSON of a real recording carry it.

The new field is declared in a test-local subclass of StepState, the way a field is
declared in StepState itself (mmteleop.state_fields); the states are a real scenario's,
written by the real Recorder and read back by the real reader.
"""

from __future__ import annotations

import csv
import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from mmteleop.io import Recorder, read_recording
from mmteleop.io.export import CSV_COLUMNS, export_csv
from mmteleop.io.mcap_reader import scan_mcap
from mmteleop.runtime.history import History, HistorySnapshot
from mmteleop.runtime.state_ring import StateRing, history_from_rows, state_width
from mmteleop.sim.scenario import paper_scenario, run_scenario
from mmteleop.state import STATE_TOPIC, StepState
from mmteleop.state_fields import layout, number, table, vector


@dataclasses.dataclass(frozen=True)
class Probed(StepState):
    """StepState plus two fields, each declared in one line."""

    probe: np.ndarray = vector(2, "m", "A test probe", csv=("probe_a", "probe_b"),
                               history=True, optional=True)
    gain: float = number(0.5, "", "A test gain", csv="gain", optional=True)


def _probe(t: float) -> np.ndarray:
    return np.array([t, -2.0 * t])


@pytest.fixture(scope="module")
def states() -> list[Probed]:
    """A real run of the paper scenario (coarse steps), each state with its probe."""
    run = run_scenario(paper_scenario(), dt=0.05)
    names = [f.name for f in dataclasses.fields(StepState)]
    return [Probed(**{n: getattr(s, n) for n in names}, probe=_probe(s.t), gain=s.eps + 1.0)
            for s in run]


def test_the_table_is_the_class_body() -> None:
    names = [f.name for f in table(Probed)]
    assert names == [f.name for f in dataclasses.fields(StepState)] + ["probe", "gain"]
    assert "probe" not in [f.name for f in table(StepState)]
    assert "e_p: Position error" in (StepState.__doc__ or "")  # generated Attributes


def test_a_new_field_is_in_the_ring_row(states: list[Probed]) -> None:
    n = 8
    width = state_width(n, Probed)
    assert width == state_width(n) + 3
    ring = StateRing(np.zeros(16, dtype=np.int64), np.zeros((16, width)), n, fences=False,
                     state_class=Probed)
    s = states[len(states) // 2]
    ring.write(0, s)
    row = ring.read_row(0)
    assert row is not None
    probe = layout(Probed).row(n).column("probe")
    assert row[probe].tolist() == _probe(s.t).tolist()
    assert row[layout(Probed).row(n).column("gain")].tolist() == [s.eps + 1.0]
    back = ring.read(0)
    assert isinstance(back, Probed) and back.probe.tolist() == _probe(s.t).tolist()
    assert back.gain == s.eps + 1.0
    rows = np.stack([row, row])
    assert history_from_rows(rows, n, Probed).probe.tolist() == [_probe(s.t).tolist()] * 2


def test_a_new_field_is_in_the_history(states: list[Probed]) -> None:
    hist = History(len(states), 8, Probed)
    for s in states:
        hist.push(s)
    snap = hist.snapshot()
    assert isinstance(snap, HistorySnapshot)
    np.testing.assert_array_equal(snap.probe, np.array([_probe(s.t) for s in states]))
    assert "gain" not in snap.columns  # not marked history=True
    assert "probe" not in History(4).snapshot().columns


def test_a_new_field_is_in_the_json_and_the_csv_of_a_recording(
        states: list[Probed], tmp_path: Path) -> None:
    path = tmp_path / "probed.mcap"
    with Recorder(path, {"scenario": "paper"}, state_class=Probed) as rec:
        for s in states:
            rec.write(s)
    raw = scan_mcap(path, "mmteleop")
    topic = {c.id: c.topic for c in raw.channels.values()}
    messages = [json.loads(m.data) for m in raw.messages if topic[m.channel_id] == STATE_TOPIC]
    assert len(messages) == len(states)
    for m, s in zip(messages, states, strict=True):
        assert m["probe"] == _probe(s.t).tolist() and m["gain"] == s.eps + 1.0
    schema = next(json.loads(x.data) for x in raw.schemas.values()
                  if x.name == "mmteleop.State")
    assert schema["properties"]["probe"]["maxItems"] == 2
    assert "probe" not in schema["required"]

    recording = read_recording(path, state_class=Probed)
    back = recording.states
    assert [b.probe.tolist() for b in back] == [_probe(s.t).tolist() for s in states]
    assert HistorySnapshot.from_states(list(back)).probe.shape == (len(states), 2)

    out = export_csv(recording, tmp_path / "probed.csv")
    with open(out, newline="", encoding="utf-8") as f:
        rows = list(csv.reader(f))
    assert tuple(rows[0]) == (*CSV_COLUMNS, "probe_a", "probe_b", "gain")
    for row, s in zip(rows[1:], states, strict=True):
        assert [float(v) for v in row[-3:]] == [*_probe(s.t).tolist(), s.eps + 1.0]
        assert float(row[0]) == pytest.approx(s.t)

    # the same file read as plain StepState ignores the new field; a recording without
    # it read as Probed gets the defaults (an optional field)
    assert not hasattr(read_recording(path).states[0], "probe")
    plain = tmp_path / "plain.mcap"
    with Recorder(plain, {}) as rec:
        rec.write(StepState(t=0.0))
    old = read_recording(plain, state_class=Probed).states[0]
    assert old.probe.tolist() == [0.0, 0.0] and old.gain == 0.5
