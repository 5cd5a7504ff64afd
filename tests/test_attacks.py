"""The weaknesses found by attacking the server and the file readers (issue 11), one test each.

Each test reproduces an attack from ``docs/reliability.md`` on a small scale and checks
the defence: loopback only, bounded in count and time.
"""

from __future__ import annotations

import argparse
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from mmteleop.cli import TOKEN_ENV, _check_port_free, build_parser, operator_token
from mmteleop.exceptions import UsageError


def _time_wait_port() -> int:
    """A loopback port whose last connection the server side closed first (TIME_WAIT)."""
    srv = socket.socket()
    srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    port = srv.getsockname()[1]
    client = socket.create_connection(("127.0.0.1", port))
    conn, _ = srv.accept()
    conn.close()  # the server side closes first, so its end of the connection waits
    client.recv(1)
    client.close()
    srv.close()
    return port


def test_w12_a_port_in_time_wait_is_free_for_a_restart() -> None:
    port = _time_wait_port()
    with socket.socket() as plain:  # the attack's premise: a plain bind is refused
        with pytest.raises(OSError):
            plain.bind(("127.0.0.1", port))
    _check_port_free("127.0.0.1", port)  # the server itself could listen: no error


def test_w12_a_port_really_in_use_is_still_refused() -> None:
    with socket.socket() as srv:
        srv.bind(("127.0.0.1", 0))
        srv.listen(1)
        with pytest.raises(UsageError, match="cannot listen"):
            _check_port_free("127.0.0.1", srv.getsockname()[1])


def _serve_args(*argv: str) -> argparse.Namespace:
    return build_parser().parse_args(["serve", *argv])


def test_w8_token_from_a_file_or_the_environment(tmp_path: Path,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "token"
    path.write_text("s3cret-token\nignored second line\n", encoding="utf-8")
    assert operator_token(_serve_args("--token-file", str(path)), {}) == "s3cret-token"
    assert operator_token(_serve_args(), {TOKEN_ENV: "from-env"}) == "from-env"
    assert operator_token(_serve_args(), {}) is None
    assert capsys.readouterr().err == ""  # neither way warns


def test_w8_a_token_on_the_command_line_warns(capsys: pytest.CaptureFixture[str]) -> None:
    assert operator_token(_serve_args("--token", "visible"), {}) == "visible"
    assert "process list" in capsys.readouterr().err


@pytest.mark.parametrize("content", ["", "\n", "has space\n"])
def test_w8_a_bad_token_file_is_one_line(tmp_path: Path, content: str) -> None:
    path = tmp_path / "token"
    path.write_text(content, encoding="utf-8")
    with pytest.raises(UsageError, match="--token-file"):
        operator_token(_serve_args("--token-file", str(path)), {})
    with pytest.raises(UsageError, match="cannot read"):
        operator_token(_serve_args("--token-file", str(tmp_path / "missing")), {})


def test_w8_token_and_token_file_exclude_each_other(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "mmteleop", "serve", "--token", "a", "--token-file", "f"],
        capture_output=True, text=True, timeout=60,
    )
    assert proc.returncode == 2
    assert "not allowed with" in proc.stderr
    assert "Traceback" not in proc.stderr
