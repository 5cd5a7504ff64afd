"""Bounded fuzzing (issue 11): random GUI updates over the real websocket protocol, and
random mutations of a recording through export and replay.

Never a traceback, never a hang, bounded memory: the server keeps stepping and keeps
serving new browsers whatever a client sends; a damaged recording is read as far as it
is sound or refused with one line. Example counts are small (CI runs this in well under
a minute); the generators aim at the edges: NaN, inf, huge and mistyped values, wrong
lengths, bit flips, truncations, absurd declared lengths.
"""

from __future__ import annotations

import logging
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from _viser_ws import WsClient, connect, wait_until
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mmteleop.exceptions import MmteleopError
from mmteleop.io import Recorder, read_recording
from mmteleop.io.export import export_csv
from mmteleop.runtime.commands import GetStats

REPO = Path(__file__).resolve().parent.parent


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * 4096 / 1e6


# ------------------------------------------------------------------ GUI updates

_floats = st.floats(allow_nan=True, allow_infinity=True, width=64)
_scalars = st.one_of(st.none(), st.booleans(), st.integers(-(2**63), 2**63 - 1), _floats,
                     st.text(max_size=50), st.binary(max_size=50))
_values = st.one_of(
    _scalars,
    st.lists(_floats, max_size=12).map(tuple),
    st.lists(_scalars, max_size=6),
    st.dictionaries(st.text(max_size=5), _scalars, max_size=3),
    st.text(min_size=1000, max_size=5000),
    st.integers(1, 20_000).map(lambda n: [0.5] * n),  # up to ~180 kB: over the frame cap
)


WRONG_TYPES: list[Any] = ["abc", "", "1e9", "NaN", [1.0, 2.0], [], ["a", None],
                         {"a": 1}, {}, None, 2**63 - 1, -(2**63), 1e308, -1e308,
                         float("nan"), float("inf"), float("-inf"), True, b"\x00\xff",
                         [float("nan")] * 3, [1e308, -1e308, 0.0]]
"""What each control receives in :func:`test_every_control_takes_every_wrong_type` (and
the random fuzz, among its values)."""


@pytest.fixture(autouse=True)
def _quiet_viser() -> None:
    """pytest resets the warning hooks for every test: put the page's back on."""
    from mmteleop_app import noise

    noise.install()


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory) -> Any:
    from mmteleop_app.teleop import TeleopApp

    app = TeleopApp(port=0, rate=200.0, realtime=False)
    app.recordings_dir = tmp_path_factory.mktemp("fuzz-runs")  # a fuzzed click records
    app.loop.start()
    try:
        yield app
    finally:
        app.close()


class _Session:
    """One operator browser, reconnected whenever the server dropped it."""

    def __init__(self, app: Any) -> None:
        self.app = app
        self.client, self.view = connect(app)

    def ensure(self) -> None:
        if self.client._ws.state.name != "OPEN" or self.view.id not in self.app.views:
            self.client.close()
            self.client, self.view = connect(self.app)

    def uuids(self) -> list[str]:
        """Every input of this browser's page: its own controls (client-scoped) and the
        server's shared ones. (The server's alone are none: the fuzz sent no GUI update
        at all while it drew from them; issue 26.)"""
        handles = {**self.app.server.gui._gui_input_handle_from_uuid,
                   **self.view.client.gui._gui_input_handle_from_uuid}
        assert handles, "no controls to fuzz"
        return sorted(handles)

    def controls(self) -> list[tuple[str, str]]:
        """``(uuid, label)`` of every input of this browser's page, the buttons last (so
        that they act on the wrong values left in the other inputs)."""
        handles = self.view.client.gui._gui_input_handle_from_uuid
        return [(u, str(h.label)) for u, h in sorted(
            handles.items(), key=lambda uh: ("Button" in type(uh[1]).__name__, uh[0]))]


@pytest.fixture(scope="module")
def session(served: Any) -> Any:
    s = _Session(served)
    yield s
    s.client.close()


@settings(max_examples=50, deadline=None, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(data=st.data())
def test_random_gui_updates_never_break_the_server(served: Any, session: Any,
                                                   capfd: pytest.CaptureFixture[str],
                                                   data: st.DataObject) -> None:
    session.ensure()
    client: WsClient = session.client
    kind = data.draw(st.sampled_from(["gui", "gui", "gui", "gizmo", "gizmo", "raw"]))
    uuids = session.uuids()  # (outside the try: an empty list is the test's failure)
    try:
        if kind == "gui":
            # An index, not sampled_from(uuids): the page's inputs may change between
            # examples (a modal's button), and hypothesis needs the same draws.
            uuid = uuids[data.draw(st.integers(0, 10_000)) % len(uuids)]
            key = data.draw(st.sampled_from(["value", "value", "disabled", "max", "nonsense"]))
            value = data.draw(st.one_of(st.sampled_from(WRONG_TYPES), _values))
            client.send({"type": "GuiUpdateMessage", "uuid": uuid,
                         "updates": {key: value}})
        elif kind == "gizmo":
            client.send({"type": "TransformControlsUpdateMessage", "name": "/target",
                         "wxyz": data.draw(_values), "position": data.draw(_values),
                         "owner": data.draw(st.sampled_from(["", session.view.id, None]))})
        else:
            import asyncio

            raw = data.draw(st.binary(max_size=300))
            asyncio.run_coroutine_threadsafe(client._ws.send(raw), client._loop).result(10)
    except Exception:  # the server closed this connection: allowed, it reconnects
        pass
    steps = served.loop.call(GetStats()).steps
    assert wait_until(lambda: served.loop.call(GetStats()).steps > steps + 2, 30.0)
    err = capfd.readouterr().err
    assert "Traceback" not in err and "Task failed" not in err, err[-3000:]




def test_every_control_takes_every_wrong_type(served: Any, session: Any,
                                              caplog: pytest.LogCaptureFixture,
                                              capfd: pytest.CaptureFixture[str]) -> None:
    """Every input of the operator's page gets each wrong type in turn (strings, lists,
    dicts, None, huge numbers, NaN, inf): no traceback on stderr or in the log, the loop
    keeps stepping with a finite command, the page keeps its seat (issue 26)."""
    session.ensure()
    assert wait_until(lambda: served.seat.operator == session.view.id, 30.0)
    controls = session.controls()
    assert len(controls) >= 10, controls
    with caplog.at_level(logging.INFO):
        for uuid, _label in controls:
            for value in WRONG_TYPES:
                session.ensure()
                try:
                    session.client.gui_update(uuid, value)
                except Exception:  # the server closed this connection: it reconnects
                    pass
            steps = served.loop.call(GetStats()).steps
            assert wait_until(lambda: served.loop.call(GetStats()).steps > steps + 2, 30.0), _label
            if served.seat.take_control(session.view.id):  # after *Release control*
                served.refresh_roles()
    session.ensure()
    probe, view = connect(served)  # the last frames are handled: a new page is whole
    probe.close()
    _, err = capfd.readouterr()
    assert "Traceback" not in err and "Task failed" not in err, err[-3000:]
    bad = [r for r in caplog.records if r.exc_info or "never retrieved" in r.getMessage()]
    assert not bad, [r.getMessage() for r in bad][:5]
    assert served.loop.running
    assert np.all(np.isfinite(served.loop.status().command.p_world_target))
    assert 0.0 <= served.loop.status().command.eps <= 1.0


def test_after_the_gui_fuzz_the_server_is_whole(served: Any, session: Any,
                                                caplog: pytest.LogCaptureFixture) -> None:
    rss = _rss_mb()
    with caplog.at_level(logging.ERROR):
        for _ in range(20):  # the same attack again: memory levels off
            session.ensure()
            try:
                session.client.send({"type": "TransformControlsUpdateMessage",
                                     "name": "/target", "wxyz": [0.5] * 5000,
                                     "position": "x", "owner": ""})
            except Exception:
                pass
    new, view = connect(served)  # a browser arriving now gets the whole page
    try:
        assert view.download_btn is not None and served.loop.running
        assert np.all(np.isfinite(served.loop.status().command.p_world_target))
        q = served.loop.status().command.q_world_target
        assert abs(float(np.linalg.norm(q)) - 1.0) < 1e-9
    finally:
        new.close()
    assert _rss_mb() - rss < 150.0
    # (a mistyped value's rate-limited WARNING may come after the block, when viser's
    # handlers get to the messages: only errors count)
    assert not [r for r in caplog.records
                if r.name.startswith("mmteleop") and r.levelno >= logging.ERROR]


# ------------------------------------------------------------------ recordings


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    from mmteleop.sim import Command, Simulation

    path = tmp_path_factory.mktemp("fuzz") / "good.mcap"
    sim = Simulation()
    command = Command(p_world_target=np.array([1.2, 0.3, 0.6]), eps=0.5)
    with Recorder(path, {"scenario": "fuzz"}, flush_period=0.01) as rec:
        for _ in range(400):
            rec.write(sim.step(0.01, command))
    return path.read_bytes()


_mutations = st.lists(
    st.one_of(
        st.tuples(st.just("flip"), st.integers(0, 10**9), st.integers(0, 7)),
        st.tuples(st.just("truncate"), st.integers(0, 10**9), st.just(0)),
        st.tuples(st.just("huge"), st.integers(0, 10**9),
                  st.sampled_from([2**64 - 1, 2**40, 2**31, 2**26 + 1])),
    ),
    min_size=1, max_size=4,
)


def _mutate(data: bytes, mutations: list[tuple[str, int, int]]) -> bytes:
    buf = bytearray(data)
    for op, where, arg in mutations:
        if not buf:
            break
        at = where % len(buf)
        if op == "flip":
            buf[at] ^= 1 << arg
        elif op == "truncate":
            del buf[at:]
        else:  # an absurd little-endian uint64 length where one may be read
            buf[at:at + 8] = arg.to_bytes(8, "little")
    return bytes(buf)


@settings(max_examples=80, deadline=None, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(mutations=_mutations)
def test_mutated_recordings_read_or_refuse_in_one_line(recording: bytes, tmp_path: Path,
                                                       mutations: list[Any]) -> None:
    path = tmp_path / "mutated.mcap"
    path.write_bytes(_mutate(recording, mutations))
    try:
        rec = read_recording(path)
    except MmteleopError as exc:
        assert "\n" not in str(exc) and len(str(exc)) < 400
        return
    assert len(rec.states) <= 400
    for state in rec.states:
        assert np.isfinite(state.t) and np.isfinite(state.eps)
    if rec.states:
        export_csv(rec, tmp_path / "out.csv")


def test_mutated_recordings_never_grow_memory(recording: bytes, tmp_path: Path) -> None:
    rng = np.random.default_rng(11)
    rss = _rss_mb()
    for i in range(60):
        ops = [("huge", int(rng.integers(0, len(recording))), 2**40),
               ("flip", int(rng.integers(0, len(recording))), int(rng.integers(0, 8)))]
        path = tmp_path / f"m{i}.mcap"
        path.write_bytes(_mutate(recording, ops))
        try:
            read_recording(path)
        except MmteleopError:
            pass
    assert _rss_mb() - rss < 150.0


@pytest.mark.parametrize("mutation", [
    [("truncate", 700, 0)],
    [("flip", 2000, 3), ("flip", 5000, 1)],
    [("huge", 40, 2**64 - 1)],
    [("truncate", 0, 0)],
])
def test_export_and_replay_commands_never_show_a_traceback(
        recording: bytes, tmp_path: Path, mutation: list[Any]) -> None:
    path = tmp_path / "mutated.mcap"
    path.write_bytes(_mutate(recording, mutation))
    export = subprocess.run(
        [sys.executable, "-m", "mmteleop", "export", str(path), "--csv",
         str(tmp_path / "out.csv")], check=False, capture_output=True, text=True, timeout=300,
        cwd=REPO)
    assert export.returncode in (0, 1), export.stderr
    assert "Traceback" not in export.stderr
    if export.returncode == 1:
        assert len(export.stderr.strip().splitlines()) == 1, export.stderr
        assert not (tmp_path / "out.csv").exists()
    try:
        rec = read_recording(path)
    except MmteleopError:
        return
    if not rec.states:
        return
    from mmteleop_app.replay import ReplayApp

    app = ReplayApp(rec, host="127.0.0.1", port=0, label=path.name)
    try:
        viewer = WsClient(app.port)
        viewer.close()
    finally:
        app.close()
