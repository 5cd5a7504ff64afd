"""Bad input and faults: what a browser or the machine can throw at the served app.

Inputs go through viser's own message path (headless websocket clients on 127.0.0.1,
``tests/_viser_ws.py``); faults use real subprocesses where it matters (SIGKILL).
Measured numbers are printed (``pytest -s``) and asserted only within generous bands:
the CI machine is small and noisy.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from _recordings import wait_complete
from _served_child import ServedChild
from _viser_ws import WsClient, connect, served_app, uuid, wait_until

from mmteleop.bench import VIEWER_CODE, rss_bytes
from mmteleop.cli import main
from mmteleop.io import recorder_process
from mmteleop.io.recording import read_recording
from mmteleop.runtime import ControlLoop, reach_check
from mmteleop.runtime.commands import SetEps, SetTarget, StartRecording

REPO = Path(__file__).resolve().parent.parent
GIZMO = "/target_gizmo"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _env() -> dict[str, str]:
    return dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))


@pytest.fixture()
def app(tmp_path: Path) -> Iterator[Any]:
    with served_app(tmp_path) as a:
        yield a





def _finite_state(loop: ControlLoop) -> bool:
    s = loop.latest
    arrays = (s.e_p, s.e_o, s.dq, s.q, s.base, s.p_world_target, s.q_world_target)
    return all(np.all(np.isfinite(a)) for a in arrays) and np.isfinite([s.v_x, s.omega]).all()


# ------------------------------------------------------------------ bad input


def test_bad_values_from_a_client_are_rejected_or_clamped(app: Any) -> None:  # noqa: PLR0915 - a script of cases
    """NaN, ±inf, wrong types, wrong lengths, out of range, non-unit quaternions,
    sent as a client would; nothing reaches the controller that could make it NaN."""
    client, view = connect(app)
    notes: list[str] = []
    real_notify = view.notify
    view.notify = lambda title, body, color="red": (notes.append(title),
                                                    real_notify(title, body, color))
    loop = app.loop
    try:
        assert wait_until(lambda: app.seat.is_operator(view.id))
        loop.call(SetEps(0.5))

        def settle(cond: Any) -> None:
            assert wait_until(cond, timeout=30.0)
            assert loop.wait_steps(5, timeout=30.0)  # steps ran with what was applied
            assert _finite_state(loop)

        # eps: non-finite rejected (previous value kept and shown back), range clamped.
        for bad in (float("nan"), float("inf"), float("-inf"), "nan"):
            n = len(notes)
            client.gui_update(uuid(view.eps), bad)
            settle(lambda n=n: len(notes) > n)
            assert loop.status().command.eps == 0.5 and view.eps.value == 0.5
        for junk in ("abc", [0.1, 0.2], {"x": 1}, None):  # viser's cast refuses these
            client.gui_update(uuid(view.eps), junk)
        client.gui_update(uuid(view.eps), 7.0)
        settle(lambda: loop.status().command.eps == 1.0 and view.eps.value == 1.0)
        client.gui_update(uuid(view.eps), -3)
        settle(lambda: loop.status().command.eps == 0.0 and view.eps.value == 0.0)
        assert "Invalid ε" in notes

        # Target: non-finite / wrong length rejected, out of the box clamped and shown.
        p0 = loop.status().command.p_world_target.copy()
        for bad in ([float("nan"), 0.0, 0.5], [0.0, float("inf"), 0.5], [1.0, 2.0],
                    [1.0, 2.0, 3.0, 4.0]):
            n = len(notes)
            client.gui_update(uuid(view.target), bad)
            settle(lambda n=n: len(notes) > n)
            np.testing.assert_array_equal(loop.status().command.p_world_target, p0)
        # (Out of the box, then on the leash of the end effector: test_leash.)
        client.gui_update(uuid(view.target), [100.0, -100.0, 9.0])
        settle(lambda: not np.array_equal(loop.status().command.p_world_target, p0))
        held = loop.status().command.p_world_target.copy()
        leash = loop.status().limits.leash
        assert held[2] <= leash.z_max
        assert np.linalg.norm(held - loop.latest.p_world_ee) <= leash.radius + 0.05
        assert held[0] > p0[0] and held[1] < p0[1]  # towards what was sent
        assert wait_until(lambda: np.allclose(view.target.value, held))

        # Roll, pitch, yaw [°]: non-finite / wrong length rejected (orientation kept),
        # beyond ±180 / ±90 / ±180 clamped with a notice; the position never moves.
        q0 = loop.status().command.q_world_target.copy()
        for bad in ([float("nan"), 0.0, 0.0], [0.0, float("-inf"), 0.0], [1.0, 2.0]):
            n = len(notes)
            client.gui_update(uuid(view.rpy), bad)
            settle(lambda n=n: len(notes) > n)
            np.testing.assert_array_equal(loop.status().command.q_world_target, q0)
        client.gui_update(uuid(view.rpy), [500.0, -120.0, 30.0])
        settle(lambda: "Orientation kept within range" in notes
               and not np.array_equal(loop.status().command.q_world_target, q0))
        from scipy.spatial.transform import Rotation

        w, x, y, z = loop.status().command.q_world_target
        want = Rotation.from_euler("ZYX", [30.0, -90.0, 180.0], degrees=True)
        assert (Rotation.from_quat([x, y, z, w]) * want.inv()).magnitude() < 1e-9
        np.testing.assert_array_equal(loop.status().command.p_world_target, held)

        # Gains and slip: clamped to their ranges, NaN rejected.
        lim = loop.status().limits
        client.gui_update(uuid(view.robot.kp), 1e9)
        settle(lambda: loop.status().gains.kp == lim.gain_max
               and view.robot.kp.value == lim.gain_max)
        client.gui_update(uuid(view.robot.ko), -5.0)
        settle(lambda: loop.status().gains.ko == 0.0 and view.robot.ko.value == 0.0)
        n = len(notes)
        client.gui_update(uuid(view.robot.ko), float("nan"))
        settle(lambda: len(notes) > n)
        assert loop.status().gains.ko == 0.0
        client.gui_update(uuid(view.robot.v_y), 50.0)
        settle(lambda: loop.status().command.v_y == lim.v_y_max
               and view.robot.v_y.value == lim.v_y_max)
        client.gui_update(uuid(view.robot.v_y), float("-inf"))
        settle(lambda: view.robot.v_y.value == lim.v_y_max)
        client.gui_update(uuid(view.robot.v_y), 0.0)
        client.gui_update(uuid(view.robot.kp), 1.0)
        client.gui_update(uuid(view.robot.ko), 1.0)

        # eps source: only the offered choices.
        client.gui_update(uuid(view.eps_source), "__import__('os')")
        settle(lambda: view.eps_source.value == "manual")
        assert loop.status().eps_source == "manual"

        # File name: no directories, safe characters, bounded length.
        client.gui_update(uuid(view.file_name), "../../etc/" + "x" * 5000)
        settle(lambda: view.file_name.value.endswith(".mcap") and "/" not in view.file_name.value)
        assert len(view.file_name.value) <= 120

        # Gizmo: zero / junk quaternions and positions rejected; non-unit normalised;
        # out-of-box clamped; the applied pose is pushed back to the gizmo.
        loop.call(SetTarget([1.0, 0.2, 0.6], [1.0, 0.0, 0.0, 0.0]))
        before = loop.status().command
        assert wait_until(lambda: np.allclose(view.gizmo.position, before.p_world_target))
        # (The gizmo's Move mode applies only positions, its Rotate mode only
        # orientations: each junk value is sent in the mode that applies it.)
        from mmteleop_app.controls.target import set_gizmo_mode

        for mode, wxyz, pos in (("Rotate", (0.0, 0.0, 0.0, 0.0), (1.0, 0.2, 0.6)),
                                ("Move", (1.0, 0.0, 0.0, 0.0), (float("nan"), 0.2, 0.6)),
                                ("Rotate", (float("inf"), 0.0, 0.0, 0.0), (1.0, 0.2, 0.6)),
                                ("Move", (1.0, 0.0, 0.0, 0.0), (1.0, 2.0)),
                                ("Rotate", (1.0, 0.0), (1.0, 0.2, 0.6)),
                                ("Move", (1.0, 0.0, 0.0, 0.0), (1.0, 0.2, 0.6, 7.0))):
            set_gizmo_mode(view, mode)
            n = len(notes)
            client.drag(GIZMO, str(view.id), [(wxyz, pos)])
            settle(lambda n=n: len(notes) > n)
            now = loop.status().command
            np.testing.assert_array_equal(now.p_world_target, before.p_world_target)
            np.testing.assert_array_equal(now.q_world_target, before.q_world_target)
            assert wait_until(lambda: np.allclose(view.gizmo.position, before.p_world_target))
        set_gizmo_mode(view, "Move")
        client.drag(GIZMO, str(view.id), [((1.0, 0.0, 0.0, 0.0), (30.0, 0.2, -1.0))])
        # Out of the box (z < 0) and far: clamped, then on the end effector's leash.
        settle(lambda: not np.array_equal(loop.status().command.p_world_target,
                                          before.p_world_target))
        held = loop.status().command.p_world_target.copy()
        assert held[2] >= 0.0 and held[0] > before.p_world_target[0]
        radius = loop.status().limits.leash.radius
        assert np.linalg.norm(held - loop.latest.p_world_ee) <= radius + 0.05
        set_gizmo_mode(view, "Rotate")
        client.drag(GIZMO, str(view.id), [((2.0, 0.0, 0.0, 2.0), tuple(map(float, held)))])
        settle(lambda: abs(loop.status().command.q_world_target[0] - np.sqrt(0.5)) < 1e-12)
        h = np.sqrt(0.5)
        np.testing.assert_allclose(loop.status().command.q_world_target, [h, 0.0, 0.0, h])
        np.testing.assert_array_equal(loop.status().command.p_world_target, held)  # kept
        assert wait_until(lambda: np.allclose(view.gizmo.position, held))
        assert wait_until(lambda: np.allclose(view.gizmo.wxyz, [h, 0.0, 0.0, h]))

        # The session is alive and finite throughout; the client is still connected.
        assert loop.wait_steps(20) and _finite_state(loop) and loop.last_error is None
        assert view.id in app.views

        # A message viser cannot even decode (strings for a pose) makes viser drop the
        # connection: for the operator that is the dead-man (hold, seat free).
        client.drag(GIZMO, str(view.id), [(("a", "b", "c", "d"), ("x", "y", "z"))], end=False)
        assert wait_until(lambda: view.id not in app.views and app.seat.free, timeout=30.0)
        assert loop.wait_steps(2) and loop.latest.v_x == 0.0 and not np.any(loop.latest.dq)
    finally:
        client.close()


@pytest.mark.parametrize(
    "name, eps, offset",
    [("beyond the arm's reach, arm only", 1.0, (3.0, 0.0, 0.0)),
     ("above the arm's reach", 0.5, "top"),
     ("a height change with the platform alone", 0.0, (0.3, 0.0, 0.3)),
     ("inside the robot", 0.5, "inside"),
     ("far away, platform and arm", 0.5, (20.0, 20.0, 0.0))],
)
def test_unreachable_targets_stay_bounded_and_are_flagged(
    name: str, eps: float, offset: Any
) -> None:
    from mmteleop.runtime import TargetLeash
    from mmteleop_app.teleop import default_loop

    loop = default_loop(200.0)
    # No leash (a scenario's targets have none): the velocity limits alone bound it.
    loop.limits = loop.inputs.limits = dataclasses.replace(
        loop.status().limits, leash=TargetLeash(radius=1e3))
    p = loop.latest.p_world_ee
    if offset == "top":
        target = np.array([p[0], p[1], 2.0])
    elif offset == "inside":
        target = np.array([0.0, 0.0, 0.15])  # the platform's own body
    else:
        target = p + np.asarray(offset)
    loop.call(SetEps(eps))
    loop.call(SetTarget(target))
    limit = np.array([1.0, 1.5] + [2.0] * 8) * (1 + 1e-9)
    for _ in range(1200):  # 6 s
        s = loop.step_once()
        eta = np.concatenate([[s.v_x, s.omega], s.dq])
        assert _finite_state(loop), name
        assert np.all(np.abs(eta) <= limit), (name, eta)
    check = reach_check(loop.history.snapshot())
    err = float(np.linalg.norm(loop.latest.e_p))
    print(f"\n{name}: |e_p| = {err:.3f} m, out of reach: {check.out_of_reach}")
    if offset in ("inside",) or offset == (20.0, 20.0, 0.0):
        assert not check.out_of_reach  # reached (no collision model) / still progressing
    else:
        assert check.out_of_reach and err > 0.05


def test_the_page_says_when_the_target_is_out_of_reach(app: Any) -> None:
    client, view = connect(app)
    try:
        assert wait_until(lambda: app.seat.is_operator(view.id))
        app.loop.call(SetEps(0.5))
        p = app.loop.latest.p_world_ee
        app.loop.call(SetTarget([p[0], p[1], 2.0]))  # above what the arm can reach
        assert wait_until(lambda: view.reach_md.visible, timeout=30.0)
        assert "out of reach" in view.reach_md.content
        app.loop.call(SetTarget(p))  # back within reach: the message goes
        assert wait_until(lambda: not view.reach_md.visible, timeout=30.0)
    finally:
        client.close()


# ------------------------------------------------------------------ faults


def test_sigkill_keeps_the_recording_up_to_about_a_second(tmp_path: Path) -> None:
    """The recorder's promise (chunks flushed at least every 0.5 s): of the steps the loop
    ran before a SIGKILL, at most about a second's worth are missing from the file.

    The loop's own step count (reported by the child after every step) is the reference,
    not the wall clock: steps the loop dropped under load were never run, so they are no
    loss of the recording.
    """
    record = tmp_path / "killed.mcap"
    rate = 200.0
    child = ServedChild(_free_port(), record, rate)
    try:
        # At least 4 s of steps, however long a loaded machine takes to run them.
        assert child.wait_for_steps(int(4 * rate), timeout=120.0), child.output()
        executed = child.kill()
    finally:
        child.close()
    assert "mmteleop: recording to" in child.output(), child.output()
    # The recorder's own process outlives the kill: it sees its pipe close and finishes
    # the file (the thread recorder's file is cut: every chunk flushed is recovered).
    own_process = recorder_process.available()
    rec = wait_complete(record) if own_process else read_recording(record)
    assert rec.truncated != own_process and bool(rec.warnings) != own_process
    assert float(rec.metadata["loop"]["rate"]) == rate
    missing = executed - len(rec.states)
    print(f"\nSIGKILL after {executed} steps: {len(rec.states)} recovered, "
          f"{missing} missing ({missing / rate:.2f} s of steps)")
    assert len(rec.states) > 200
    # The report follows each step, so ``executed`` may miss the last few steps before the
    # kill (too few to matter against the budget). The budget: the states not yet down the
    # pipe (a block waits <= 20 ms), or the thread recorder's 0.5 s flush period plus the
    # writer's encode lag; with room for a loaded machine.
    assert missing <= (0.5 if own_process else 1.0) * rate
    ts = np.array([s.t for s in rec.states])
    # Complete steps in order, none missing inside: one fixed dt per step the loop ran.
    np.testing.assert_allclose(np.diff(ts), 1.0 / rate, rtol=1e-6)
    csv = tmp_path / "killed.csv"
    proc2 = subprocess.run(
        [sys.executable, "-m", "mmteleop", "export", str(record), "--csv", str(csv)],
        env=_env(), capture_output=True, text=True, timeout=120, check=False,
    )
    assert proc2.returncode == 0, proc2.stderr
    assert ("warning: recording is truncated" in proc2.stderr) != own_process
    assert len(csv.read_text().splitlines()) == len(rec.states) + 1


def _rec_text(view: Any) -> str:
    return str(view.rec_md.content)


def test_disk_full_mid_recording_stops_recording_not_the_session(
        app: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    from mmteleop.io.mcap_writer import CountingFile

    client, view = connect(app)
    notes: list[str] = []
    view.notify = lambda title, body, color="red": notes.append(f"{title}: {body}")
    loop = app.loop
    # The disk fills up when the flag file appears: a flag on disk, not in memory, so
    # that the recorder's own process (forked with this patch) sees it too.
    full = app.recordings_dir / "disk-is-full"
    real_write = CountingFile.write

    def write(self: CountingFile, data: bytes) -> int:
        if full.exists():
            raise OSError(28, "No space left on device")
        return real_write(self, data)

    monkeypatch.setattr(CountingFile, "write", write)
    try:
        path = loop.call(StartRecording(app.recordings_dir / "full.mcap"))
        assert wait_until(lambda: loop.status().recording_status.n_written > 50, timeout=30.0)
        full.touch()  # the next chunk flush fails
        assert wait_until(lambda: not loop.status().recording, timeout=30.0)
        st = loop.status().recording_status
        assert st is not None and not st.active and "No space left" in (st.error or "")
        assert wait_until(lambda: "Recording failed" in _rec_text(view))
        assert "No space left" in _rec_text(view)
        assert any(n.startswith("Recording stopped") for n in notes)
        n = loop.step_count
        assert loop.wait_steps(50) and loop.step_count >= n + 50  # the session goes on
        part = read_recording(path)
        assert part.truncated and len(part.states) >= st.n_written > 0
        print(f"\ndisk full: {len(part.states)} steps readable after the failure")
    finally:
        client.close()


def test_recording_folder_removed_mid_run(app: Any, tmp_path: Path) -> None:
    client, view = connect(app)
    loop = app.loop
    try:
        folder = tmp_path / "vanishing"
        folder.mkdir()
        loop.call(StartRecording(folder / "gone.mcap"))
        assert loop.wait_steps(100)
        shutil.rmtree(folder)
        assert wait_until(lambda: not loop.status().recording, timeout=30.0)
        st = loop.status().recording_status
        assert st is not None and "disappeared" in (st.error or "")
        assert wait_until(lambda: "Recording failed" in _rec_text(view))
        assert loop.wait_steps(50) and loop.last_error is None
    finally:
        client.close()


def test_recording_into_an_unwritable_place() -> None:
    loop = ControlLoop(rate=100.0)
    with pytest.raises(Exception, match="cannot record"):
        loop.call(StartRecording(Path("/proc/mmteleop-test.mcap")))
    assert not loop.status().recording
    loop.step_once()


def test_client_vanishing_mid_drag_holds_the_robot(app: Any) -> None:
    client, view = connect(app)
    loop = app.loop
    assert wait_until(lambda: app.seat.is_operator(view.id))
    loop.call(SetEps(0.5))
    p = loop.latest.p_world_ee
    poses = [((1.0, 0.0, 0.0, 0.0), (p + [0.05 * k, 0.03 * k, 0.0]).tolist()) for k in range(8)]
    client.drag(GIZMO, str(view.id), poses, end=False)  # no drag end: the tab dies
    assert wait_until(lambda: np.allclose(loop.status().command.p_world_target, poses[-1][1]))
    assert wait_until(lambda: abs(loop.latest.v_x) + float(np.abs(loop.latest.dq).sum()) > 0)
    client.close(abort=True)  # TCP reset, no close frame
    assert wait_until(lambda: app.seat.free, timeout=30.0)
    assert loop.wait_steps(2)
    s = loop.latest
    assert s.v_x == 0.0 and s.omega == 0.0
    np.testing.assert_allclose(s.dq, 0.0, atol=1e-12)
    np.testing.assert_allclose(loop.status().command.p_world_target, s.p_world_ee, atol=1e-3)
    # The seat is free: the next client takes control at once.
    other, view2 = connect(app)
    try:
        assert wait_until(lambda: app.seat.operator == view2.id)
    finally:
        other.close()


_VIEWER_CODE = VIEWER_CODE


def _burst(port: int, n: int) -> subprocess.Popen[str]:
    import viser

    return subprocess.Popen(
        [sys.executable, "-c", _VIEWER_CODE, str(port), str(n), viser.__version__],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=_env(),
    )


def test_viewer_bursts_and_a_slow_viewer_keep_the_loop_rate(tmp_path: Path) -> None:  # noqa: PLR0915 - a script of cases
    import warnings

    from mmteleop_app.teleop import TeleopApp, default_loop

    rate = 500.0
    loop = default_loop(rate)
    app = TeleopApp(host="127.0.0.1", port=_free_port(), loop=loop)
    th = threading.Thread(target=app.run_forever, daemon=True)
    th.start()
    warnings.filterwarnings("ignore", message="Queued a .* on a closed connection")
    rows: list[tuple[str, float, float]] = []

    def measure(label: str, seconds: float = 2.0) -> float:
        c0, t0 = loop.step_count, time.perf_counter()
        time.sleep(seconds)
        r = (loop.step_count - c0) / (time.perf_counter() - t0)
        rows.append((label, r, rss_bytes() / 2**20))
        return r

    try:
        time.sleep(1.0)
        base = measure("baseline", 1.5)
        rss0 = rss_bytes()
        slow = WsClient(app.port, read_delay=0.5)  # reads two messages a second
        stuck = WsClient(app.port, read_delay=None)  # never reads
        burst_rates = []
        for k in range(2):
            proc = _burst(app.port, 50)
            t0 = time.perf_counter()
            c0 = loop.step_count
            assert wait_until(lambda: len(app.views) >= 52, timeout=120.0)
            joined = time.perf_counter() - t0
            time.sleep(0.5)
            out, _ = proc.communicate(input="", timeout=120.0)  # EOF: all 50 leave
            assert wait_until(lambda: len(app.views) <= 2, timeout=60.0)
            burst_rates.append((loop.step_count - c0) / (time.perf_counter() - t0))
            received = json.loads(out.strip().splitlines()[-1])
            rows.append((f"burst {k + 1}: 50 joined in {joined:.1f} s, each got "
                         f"{np.mean([c[1] for c in received]) / 1e3:.0f} kB",
                         burst_rates[-1], rss_bytes() / 2**20))
        during = measure("slow + stuck viewer connected", 3.0)
        slow.close()
        stuck.close()
        assert wait_until(lambda: len(app.views) == 0, timeout=60.0)
        time.sleep(1.0)
        after = measure("all gone", 1.5)
        rss1 = rss_bytes()
        print("\nphase, control rate [Hz], RSS [MB]")
        for label, r, m in rows:
            print(f"  {label}: {r:.0f} Hz, {m:.0f} MB")
        print(f"  RSS growth after the bursts: {(rss1 - rss0) / 2**20:+.1f} MB")
        # What the viewers must never do is stall the loop (a blocked send, the GIL held
        # through a burst): that would show as a rate near zero. How close each phase gets
        # to the target rate is the business of ``mmteleop bench`` (served phases); here
        # the bounds leave room for a machine busy with other work (the loop's wake-ups
        # come late there and whole periods are dropped), so they are wide on purpose.
        assert base > 0.4 * rate
        assert min(burst_rates) > 0.25 * rate  # a burst dents, never stalls, the loop
        assert during > 0.4 * rate and after > 0.4 * rate
        assert rss1 - rss0 < 80 * 2**20
        assert loop.last_error is None
    finally:
        app.close()
        th.join(timeout=5)


# ------------------------------------------------------------------ command line


@pytest.mark.parametrize(
    "args, needle",
    [
        (["serve", "--port", "0"], "port must be in"),
        (["serve", "--port", "65536"], "port must be in"),
        (["serve", "--rate", "nan"], "--rate must be in"),
        (["serve", "--rate", "inf"], "--rate must be in"),
        (["serve", "--rate", "3000"], "--rate must be in"),
        (["serve", "--rate", "-5"], "--rate must be in"),
        (["serve", "--token", ""], "must not be empty"),
        (["serve", "--token", "has space"], "must not contain spaces"),
        (["serve", "--host", "no.such.host.invalid"], "cannot resolve host"),
        (["serve", "--record", "/no/such/folder/x.mcap"], "folder does not exist"),
        (["serve", "--record", "/proc/x.mcap", "--port", "1"], "cannot"),
    ],
)
def test_serve_arguments_fail_with_one_line(
    args: list[str], needle: str, capsys: pytest.CaptureFixture[str]
) -> None:
    if "--port" not in args:
        args = [*args, "--port", str(_free_port())]
    try:
        status = main(args)
    except SystemExit as exc:  # argparse errors
        status = int(exc.code or 0)
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert status != 0
    assert len(err) == 1 and needle in err[0], err


def test_serve_record_into_proc_fails_cleanly(capsys: pytest.CaptureFixture[str]) -> None:
    port = _free_port()
    assert main(["serve", "--port", str(port), "--record", "/proc/x.mcap"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cannot record to /proc/x.mcap" in err[0]
    with socket.socket() as s:  # no server was left behind
        s.bind(("127.0.0.1", port))
