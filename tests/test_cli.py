"""The command line: happy paths end to end, and every error as one clear line."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
from pathlib import Path

import pytest
from _procs import children, gone, segments_of

from mmteleop import __version__
from mmteleop.cli import main
from mmteleop.robot.params import DEFAULT_URDF_PATH


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "mmteleop", *args], capture_output=True,
                          text=True, timeout=300, check=False)


KERNEL_NOTICES = ("mmteleop: loading the controller kernel",
                  "mmteleop: compiled the controller kernel")
"""The kernel's progress notices on stderr: shown whenever loading it takes over a second,
which a busy machine can make of a mere cache hit; they are no part of an error message."""


def assert_one_line_error(proc: subprocess.CompletedProcess[str], needle: str) -> None:
    assert proc.returncode != 0
    assert "Traceback" not in proc.stderr
    lines = [line for line in proc.stderr.splitlines()
             if line.strip() and not line.startswith(KERNEL_NOTICES)]
    assert len(lines) == 1, proc.stderr
    assert needle in lines[0], lines[0]


def test_version_and_help() -> None:
    proc = run_cli("--version")
    assert proc.returncode == 0 and proc.stdout.strip() == f"mmteleop {__version__}"
    proc = run_cli("--help")
    assert proc.returncode == 0
    for command in ("serve", "scenario", "export", "replay", "urdf"):
        assert command in proc.stdout


def test_scenario_then_export(tmp_path: Path) -> None:
    rec = tmp_path / "run.mcap"
    proc = run_cli("scenario", "paper", "--out", str(rec), "--dt", "0.01")
    assert proc.returncode == 0, proc.stderr
    assert "3001 steps" in proc.stdout and "done" in proc.stdout
    out = tmp_path / "run.csv"
    plots = tmp_path / "plots"
    proc = run_cli("export", str(rec), "--csv", str(out), "--plots", str(plots))
    assert proc.returncode == 0, proc.stderr
    with out.open() as f:
        rows = list(csv.reader(f))
    assert rows[0][:3] == ["t", "eps", "target_x"] and len(rows[0]) == 44
    assert len(rows) == 3002
    assert float(rows[1][0]) == 0.0 and float(rows[-1][0]) == pytest.approx(30.0)
    assert {p.name for p in plots.glob("*.png")} >= {"overview.png", "position_errors.png"}


@pytest.mark.parametrize(
    "args, needle",
    [
        (("scenario", "nope", "--out", "x.mcap"), "invalid choice"),
        (("scenario", "paper", "--out", "x.mcap", "--dt", "-1"), "--dt must be in"),
        (("scenario", "paper", "--out", "x.mcap", "--dt", "nan"), "--dt must be in"),
        (("scenario", "paper", "--out", "x.mcap", "--dt", "abc"), "--dt must be a number"),
        (("serve", "--rate", "0"), "--rate must be in"),
        (("serve", "--rate", "1e9"), "--rate must be in"),
        (("serve", "--port", "70000"), "port must be in"),
        (("serve", "--port", "http"), "port must be an integer"),
        (("frobnicate",), "invalid choice"),
        (("export",), "required"),
    ],
)
def test_bad_arguments(args: tuple[str, ...], needle: str) -> None:
    assert_one_line_error(run_cli(*args), needle)


def test_bad_files(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cases = {
        "missing": tmp_path / "missing.mcap",
        "empty": tmp_path / "empty.mcap",
        "random": tmp_path / "random.mcap",
    }
    cases["empty"].write_bytes(b"")
    cases["random"].write_bytes(bytes(range(256)) * 40)
    for path in cases.values():
        for extra in (("--csv", str(tmp_path / "o.csv")), ("--plots", str(tmp_path / "p"))):
            assert main(["export", str(path), *extra]) == 1
            err = capsys.readouterr().err.strip().splitlines()
            assert len(err) == 1 and err[0].startswith("mmteleop export: error:"), err
    assert main(["export", str(cases["random"])]) == 1
    assert "nothing to do" in capsys.readouterr().err
    assert main(["replay", str(cases["missing"])]) == 1
    assert "error" in capsys.readouterr().err


def test_scenario_into_missing_folder(tmp_path: Path) -> None:
    proc = run_cli("scenario", "paper", "--out", str(tmp_path / "no" / "such" / "x.mcap"))
    assert_one_line_error(proc, "error")
    assert proc.stdout == ""  # the error comes before the run's header, not after it


def test_serve_on_a_port_in_use(capsys: pytest.CaptureFixture[str]) -> None:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        assert main(["serve", "--port", str(port)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"cannot listen on 127.0.0.1:{port}" in err[0]


def test_urdf_check_and_regenerate(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["urdf", "--check"]) == 0
    out = tmp_path / "robot.urdf"
    assert main(["urdf", "--out", str(out)]) == 0
    assert out.read_text() == DEFAULT_URDF_PATH.read_text()
    out.write_text(out.read_text().replace("0.55", "0.56"))
    assert main(["urdf", "--check", "--out", str(out)]) == 1
    assert "out of date" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text("h = 0.5\n")
    assert main(["urdf", "--params", str(bad), "--out", str(out)]) == 1
    assert "missing" in capsys.readouterr().err


def test_more_bad_inputs_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from mmteleop.io import Recorder

    empty = tmp_path / "empty.mcap"
    Recorder(empty, {}).close()  # a valid recording without a single step
    cases = [
        (["replay", str(empty)], "nothing to replay"),
        (["urdf", "--params", str(tmp_path / "x.toml")], "--params needs --out"),
        (["serve", "--record", str(tmp_path)], "it is a folder"),  # checked before the port
    ]
    (tmp_path / "plots.png").write_text("not a folder")
    cases.append((["scenario", "paper", "--out", str(tmp_path / "r.mcap"),
                   "--plots", str(tmp_path / "plots.png")], "is a file, not a folder"))
    for argv, needle in cases:
        assert main(argv) == 1, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and needle in err[0], (argv, err)
    assert not (tmp_path / "r.mcap").exists()  # refused before the run, not after it


def _steps_in(path: Path) -> int:
    """States in the part of a recording flushed so far (0 while there is none)."""
    from mmteleop.io.recording import read_recording

    try:
        return len(read_recording(path).states)
    except Exception:  # not created yet, or caught between two writes of its header
        return 0


@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM", "Ctrl-C"])
def test_serve_stops_cleanly_on_a_signal_even_when_sigint_was_ignored(
    tmp_path: Path, sig: str
) -> None:
    """A background job of a non-interactive shell starts with SIGINT ignored; Ctrl-C
    (kill -INT) and SIGTERM must still stop the server and finalise its recording. The
    control loop's own process (issue 17) ends with it and leaves no shared memory
    behind; a real Ctrl-C reaches both processes (the whole process group)."""
    import signal
    import socket
    import time

    from mmteleop.io.recording import read_recording

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    rec = tmp_path / "session.mcap"
    # `trap "" INT` starts the server with SIGINT ignored, as a background job would be.
    command = f'trap "" INT; exec "$0" -m mmteleop serve --port {port} --record "$1"'
    proc = subprocess.Popen(
        ["sh", "-c", command, sys.executable, str(rec)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        start_new_session=True,
    )
    loops: list[int] = []
    kids: list[int] = []
    segments: set[str] = set()
    head: list[str] = []
    try:
        assert proc.stdout is not None
        for line in proc.stdout:  # until the server serves (or the output ends)
            head.append(line)
            if "open http://" in line:
                break
        # More than 50 steps in the file (flushed at least every 0.5 s) before the signal,
        # however long that takes on a busy machine.
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and _steps_in(rec) <= 50:
            time.sleep(0.2)
        kids = children(proc.pid)  # the loop's process, multiprocessing's tracker
        loops = [pid for pid in kids if segments_of(pid)]
        segments = set().union(*map(segments_of, loops))
        if sig == "Ctrl-C":
            os.killpg(proc.pid, signal.SIGINT)
        else:
            proc.send_signal(getattr(signal, sig))
        tail, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    out = "".join(head) + tail
    assert proc.returncode == 0, out
    assert "mmteleop: recording to" in out and "mmteleop: stopped" in out
    assert "Traceback" not in out
    recording = read_recording(rec)
    assert not recording.truncated and len(recording.states) > 50
    assert len(loops) == 1 and len(segments) == 1, (loops, segments)
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and not all(map(gone, kids)):
        time.sleep(0.05)
    assert all(map(gone, kids)), "a child process outlived the server"
    assert not any(Path(seg).exists() for seg in segments), segments


def test_serve_realtime_is_the_default_and_can_be_turned_off() -> None:
    from mmteleop.cli import build_parser

    parser = build_parser()
    assert parser.parse_args(["serve"]).realtime is True
    assert parser.parse_args(["serve", "--no-realtime"]).realtime is False
