"""Hardening, round two (issue 26), continued: the rows not in ``tests/test_attacks_2.py``.

Each test reproduces an attack on a small scale (loopback only, bounded in count and
time) and checks the defence; each was seen failing before its fix.
"""

from __future__ import annotations

import errno
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from mmteleop.exceptions import UsageError
from mmteleop.runtime import exchange
from mmteleop.runtime.commands import StartRecording
from mmteleop.runtime.exchange import Layout, Segment

REPO = Path(__file__).resolve().parent.parent


# ------------------------------------------------------------ H10: a full /dev/shm


_FILL_SEGMENT = """
import sys
from mmteleop.exceptions import UsageError
from mmteleop.runtime.exchange import Layout, Segment
try:
    seg = Segment(Layout())
except UsageError as exc:
    print("refused:", exc, flush=True)
    sys.exit(1)
print("created", seg.layout.nbytes, flush=True)
seg.ring.rows[:] = 1.0  # what a running loop does, step by step
seg.stamps[:] = 1
print("wrote all", flush=True)
seg.close()
"""


def _can_mount_a_private_tmpfs() -> bool:
    if shutil.which("unshare") is None or not sys.platform.startswith("linux"):
        return False
    probe = subprocess.run(["unshare", "-m", "--propagation", "private", "sh", "-c",
                            "mount -t tmpfs -o size=64k tmpfs /dev/shm"],
                           capture_output=True, timeout=30, check=False)
    return probe.returncode == 0


@pytest.mark.skipif(not _can_mount_a_private_tmpfs(),
                    reason="needs unshare -m and mount (root in a private mount namespace)")
def test_h10_a_full_dev_shm_refuses_at_start_in_one_line(tmp_path: Path) -> None:
    """The repro, for real: /dev/shm is a 1 MiB tmpfs (in a private mount namespace, so
    nothing else sees it) and the exchange needs ~15 MB. Without the reservation the
    segment is created sparse and the first write past 1 MiB is a SIGBUS (exit -7)."""
    script = tmp_path / "fill.py"
    script.write_text(_FILL_SEGMENT, encoding="utf-8")
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    run = subprocess.run(
        ["unshare", "-m", "--propagation", "private", "sh", "-c",
         f"mount -t tmpfs -o size=1m tmpfs /dev/shm && exec {sys.executable} {script}"],
        capture_output=True, text=True, timeout=120, env=env, check=False)
    assert run.returncode == 1, (run.returncode, run.stdout, run.stderr)
    lines = run.stdout.splitlines()
    assert len(lines) == 1 and lines[0].startswith("refused:"), run.stdout
    assert "/dev/shm" in lines[0] and "MB" in lines[0], lines[0]
    assert "Traceback" not in run.stderr, run.stderr


@pytest.mark.skipif(not _can_mount_a_private_tmpfs(),
                    reason="needs unshare -m and mount (root in a private mount namespace)")
def test_h10_serve_with_a_full_dev_shm_is_one_line(tmp_path: Path) -> None:
    """``mmteleop serve`` itself with a 1 MiB /dev/shm: exit 1, one line, no traceback."""
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    run = subprocess.run(
        ["unshare", "-m", "--propagation", "private", "sh", "-c",
         f"mount -t tmpfs -o size=1m tmpfs /dev/shm && exec {sys.executable} -m mmteleop "
         f"serve --port {_free_port()}"],
        capture_output=True, text=True, timeout=300, env=env, cwd=tmp_path, check=False)
    assert run.returncode == 1, (run.returncode, run.stdout, run.stderr)
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and "has no room" in lines[0] and "/dev/shm" in lines[0], lines


def test_h10_every_page_of_a_new_segment_is_backed_at_start() -> None:
    """Independent of the mechanism: the file behind a new segment has its whole size in
    allocated blocks (a sparse, merely truncated file has none), so no later write can
    need a page that a full /dev/shm would refuse."""
    seg = Segment(Layout(ring_slots=1024))
    try:
        st = os.fstat(seg.shm._fd)  # noqa: SLF001 - the file the pages come from
        assert st.st_blocks * 512 >= seg.layout.nbytes, (st.st_blocks, seg.layout.nbytes)
    finally:
        seg.close()


def test_h10_no_space_is_one_line_and_leaves_no_segment(monkeypatch: pytest.MonkeyPatch) -> None:
    made: list[str] = []
    real = exchange._reserve

    def full(fd: int, size: int) -> None:
        made.append(os.readlink(f"/proc/self/fd/{fd}"))
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(exchange, "_reserve", full)
    with pytest.raises(UsageError) as caught:
        Segment(Layout(ring_slots=1024))
    message = str(caught.value)
    assert "\n" not in message and "/dev/shm" in message and "MB" in message, message
    assert made and not os.path.exists(made[0]), made  # unlinked again
    monkeypatch.setattr(exchange, "_reserve", real)


# ------------------------------------------------- H2: no segment outlives its processes


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _segment_of(pid: int) -> str:
    """The /dev/shm entry process ``pid`` holds open, as its fd link reads (a name that
    was unlinked reads ``... (deleted)``)."""
    links = []
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            links.append(os.readlink(f"/proc/{pid}/fd/{fd}"))
        except OSError:
            continue
    shm = sorted({link for link in links if link.startswith("/dev/shm/")})
    assert len(shm) == 1, links
    return shm[0]


def _group_gone(pgid: int) -> bool:
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                if os.getpgid(int(entry)) == pgid:
                    return False
            except ProcessLookupError:
                continue
    return True


@pytest.mark.skipif(not os.path.isdir("/dev/shm"), reason="POSIX shared memory in /dev/shm")
def test_h2_a_process_group_kill_leaves_no_segment_and_the_recording(tmp_path: Path) -> None:
    """The repro: ``setsid mmteleop serve --rate 1000 --record F``, then ``kill -9 -PGID``
    (the page, the loop's process and multiprocessing's tracker at once)."""
    from _served_child import ServedChild
    from _viser_ws import wait_until

    from mmteleop.io import read_recording

    rate = 1000.0
    record = tmp_path / "group.mcap"
    child = ServedChild(_free_port(), record, rate, new_session=True, loop_process=True)
    try:
        assert child.wait_for_steps(int(3 * rate), timeout=180.0), child.output()
        link = _segment_of(child.proc.pid)
        executed = child.kill_group()
        assert wait_until(lambda: _group_gone(child.proc.pid), timeout=60.0)
    finally:
        child.close()
    name = link.removesuffix(" (deleted)")
    assert not os.path.exists(name), f"{name} outlived both processes"
    assert link.endswith(" (deleted)")  # no name left while they ran: nothing to leak
    rec = read_recording(record)
    missing = executed - len(rec.states)
    print(f"\nkill -9 -PGID after {executed} steps: {len(rec.states)} recovered, "
          f"{missing} missing ({missing / rate:.2f} s of steps)")
    assert rec.truncated and missing <= 1.0 * rate  # as for a single kill


def test_h2_killing_only_the_page_warns_of_no_leaked_segment(tmp_path: Path) -> None:
    """Killing the page alone: the loop holds and ends, and multiprocessing's tracker has
    no segment left to "clean up" (it used to print ``resource_tracker: There appear to be
    1 leaked shared_memory objects``)."""
    from _served_child import ServedChild

    child = ServedChild(_free_port(), tmp_path / "page.mcap", 200.0, loop_process=True)
    try:
        assert child.wait_for_steps(200, timeout=180.0), child.output()
        child.kill()  # the reader ends when the loop and the tracker have closed the pipe
    finally:
        child.close()
    assert "resource_tracker" not in child.output() and "leaked" not in child.output(), \
        child.output()


def test_h2_stale_segments_of_dead_creators_are_swept(tmp_path: Path) -> None:
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True, timeout=60)
    dead_pid = int(dead.stdout)
    folder = tmp_path / "shm"
    folder.mkdir()
    names = {"stale": f"{exchange.NAME_PREFIX}{dead_pid}_ab", "live":
             f"{exchange.NAME_PREFIX}{os.getpid()}_cd", "other": "psm_12345",
             "odd": f"{exchange.NAME_PREFIX}x_ef"}
    for name in names.values():
        (folder / name).write_bytes(b"\0" * 8)
    assert exchange.sweep_stale(str(folder)) == [names["stale"]]
    assert sorted(p.name for p in folder.iterdir()) == sorted(
        v for k, v in names.items() if k != "stale")


# ------------------------------------------------- H3: the export child dies with the page


_SLOW_EXPORT = """
import os, sys, time
import mmteleop.io
from mmteleop.cli import main

def slow(path):  # the export's first step takes long: the page is killed meanwhile
    with open(os.environ["TEST_CHILD_PID"] + ".part", "w") as f:
        f.write(str(os.getpid()))
    os.replace(os.environ["TEST_CHILD_PID"] + ".part", os.environ["TEST_CHILD_PID"])
    time.sleep(600)

mmteleop.io.read_recording = slow
sys.exit(main(sys.argv[1:]))
"""

_EXPORTING_PAGE = """
import os, sys, time
from pathlib import Path
from mmteleop_app.share import HtmlShare

share = HtmlShare(command=[sys.executable, sys.argv[1]])
share.request(object(), Path(sys.argv[2]), lambda *a: print(*a, flush=True))
time.sleep(600)
"""


def test_h3_the_export_child_dies_with_a_killed_page_and_its_folder_is_swept(
        tmp_path: Path) -> None:
    """The repro: click Export HTML, SIGKILL the page. The child is the real
    ``mmteleop`` command line (its export's read made slow), started by the page's
    :class:`HtmlShare` as *Export HTML* starts it."""
    from _procs import gone
    from _viser_ws import wait_until

    (tmp_path / "child.py").write_text(_SLOW_EXPORT, encoding="utf-8")
    (tmp_path / "page.py").write_text(_EXPORTING_PAGE, encoding="utf-8")
    recording = tmp_path / "r.mcap"
    recording.write_bytes(b"x")
    temp = tmp_path / "tmp"
    temp.mkdir()
    pid_file = tmp_path / "child.pid"
    env = dict(os.environ, TMPDIR=str(temp), TEST_CHILD_PID=str(pid_file),
               PYTHONPATH=os.pathsep.join([str(REPO), str(REPO / "app"),
                                           os.environ.get("PYTHONPATH", "")]))
    page = subprocess.Popen([sys.executable, str(tmp_path / "page.py"),
                             str(tmp_path / "child.py"), str(recording)], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        assert wait_until(pid_file.exists, timeout=120.0)
        child = int(pid_file.read_text())
        page.kill()
        page.wait(30)
        died = wait_until(lambda: gone(child), timeout=20.0)
    finally:
        if page.poll() is None:
            page.kill()
        if not gone(child):
            os.kill(child, 9)
    assert died, "the export child outlived its page"
    from mmteleop_app.share import sweep_stale_shares

    left = sorted(p.name for p in temp.iterdir())
    assert len(left) == 1 and left[0].startswith("mmteleop-share-"), left
    live = temp / f"mmteleop-share-{os.getpid()}-live"  # a running page's export
    live.mkdir()
    assert sweep_stale_shares(str(temp)) == left
    assert sorted(p.name for p in temp.iterdir()) == [live.name]


# ------------------------------------------------- H7: the download after the loop died


def _no_traceback(caplog: pytest.LogCaptureFixture, capfd: pytest.CaptureFixture[str]) -> str:
    out, err = capfd.readouterr()
    logged = [r for r in caplog.records if r.exc_info or "Traceback" in r.getMessage()]
    assert not logged, [r.getMessage() for r in logged]
    assert "Traceback" not in err and "Task failed" not in err, err
    return err


def test_h7_after_the_loop_dies_a_viewer_downloads_the_recovered_part(
        tmp_path: Path, caplog: pytest.LogCaptureFixture,
        capfd: pytest.CaptureFixture[str]) -> None:
    """The repro: SIGKILL the loop's process while it records, then a viewer clicks
    *Download last recording*: it gets the part the loop wrote (recoverable), and the
    kill logs no traceback."""
    import logging
    import signal

    from _recordings import wait_complete
    from _viser_ws import connect, served_app, uuid, wait_until

    from mmteleop.io import read_recording, recorder_process

    with served_app(tmp_path, loop_process=True) as app, caplog.at_level(logging.INFO):
        op, _ = connect(app)
        viewer, view = connect(app, keep_files=True)
        try:
            assert wait_until(lambda: app.seat.operator is not None)
            path = app.loop.call(StartRecording(tmp_path / "killed.mcap"))
            assert wait_until(lambda: app.loop.status().recording_status.n_written > 400,
                              timeout=60.0)
            os.kill(app.loop.process.pid, signal.SIGKILL)
            assert wait_until(lambda: app.loop.gone is not None, timeout=10.0)
            wait_complete(path)  # the recorder's own process finishes the file
            assert wait_until(lambda: not view.download_btn.disabled, timeout=30.0)
            viewer.click(uuid(view.download_btn))
            assert wait_until(lambda: any(f.complete for f in viewer.files.values()),
                              timeout=60.0)
            (got,) = [f for f in viewer.files.values() if f.complete]
        finally:
            viewer.close()
            op.close()
    assert got.filename == path.name and got.content == path.read_bytes()
    saved = tmp_path / "got.mcap"
    saved.write_bytes(got.content)
    rec = read_recording(saved)
    # complete where the recorder has a process of its own (it outlived the loop's)
    assert rec.truncated != recorder_process.available() and len(rec.states) > 400
    _no_traceback(caplog, capfd)


def test_issue25_9_stopping_with_a_browser_connected_prints_no_traceback(
        tmp_path: Path, caplog: pytest.LogCaptureFixture,
        capfd: pytest.CaptureFixture[str]) -> None:
    """Issue 25, item 9: stopping ``serve`` with the operator's browser connected printed
    ``Task failed with exception: ... LoopGone`` (its disconnect asked the stopped loop
    to hold). A stop is a normal event."""
    import logging

    from _viser_ws import connect, served_app, wait_until

    with caplog.at_level(logging.INFO):
        with served_app(tmp_path, loop_process=True) as app:
            op, _ = connect(app)
            assert wait_until(lambda: app.seat.operator is not None)
        try:  # the server stopped with the browser still connected: it is dropped
            assert wait_until(lambda: not app.views, timeout=30.0)
            assert wait_until(lambda: app.seat.operator is None, timeout=30.0)
        finally:
            if op._thread.is_alive():  # (dropped by the server: its loop has ended)
                op.close()
    _no_traceback(caplog, capfd)


# ------------------------------------------------- H9: the live Foxglove port off loopback

OFF_LOOPBACK = "192.0.2.1"  # TEST-NET-1: not loopback, and never bound by these tests


def test_h9_foxglove_off_loopback_is_refused_without_the_opt_in() -> None:
    """The repro: ``serve --foxglove-port 8765 --host 0.0.0.0`` (here a TEST-NET address,
    so that nothing is ever served off loopback): one line, before any port is bound."""
    run = subprocess.run([sys.executable, "-m", "mmteleop", "serve", "--host", OFF_LOOPBACK,
                          "--port", str(_free_port()), "--foxglove-port", str(_free_port())],
                         capture_output=True, text=True, timeout=120, cwd=REPO, check=False)
    assert run.returncode == 1, (run.stdout, run.stderr)
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and "--foxglove-public" in lines[0] and "token" in lines[0], lines


def test_h9_the_opt_in_binds_foxglove_where_the_page_is(monkeypatch: pytest.MonkeyPatch) -> None:
    """With ``--foxglove-public`` the stream is served on ``--host``; on loopback it stays
    on 127.0.0.1 without being asked."""
    from mmteleop import cli
    from mmteleop_app import entries

    calls: list[dict[str, object]] = []
    # Where the command line looks it up (at each call): nothing else keeps the stub.
    monkeypatch.setattr(entries, "serve", lambda **kw: calls.append(kw))
    monkeypatch.setattr(cli, "_check_port_free", lambda host, port: None)
    monkeypatch.setenv("MMTELEOP_TOKEN", "a-token-for-the-page-0123456789")
    assert cli.main(["serve", "--host", OFF_LOOPBACK, "--port", "18080", "--foxglove-port",
                     "18765", "--foxglove-public"]) == 0
    assert cli.main(["serve", "--port", "18080", "--foxglove-port", "18765"]) == 0
    assert [c["foxglove_host"] for c in calls] == [OFF_LOOPBACK, "127.0.0.1"]
