"""mmteleop_app.status: the live page's status texts and recording file names."""

from __future__ import annotations

from mmteleop_app.status import MAX_FILE_NAME, format_bytes, role_text, sanitize_file_name


def test_format_bytes() -> None:
    assert format_bytes(0) == "0 B"
    assert format_bytes(999) == "999 B"
    assert format_bytes(1234567) == "1.2 MB"
    assert format_bytes(5 * 10**12) == "5000.0 GB"


def test_file_names_from_the_page_are_plain_mcap_names() -> None:
    assert sanitize_file_name("run 1", "d.mcap") == "run_1.mcap"
    assert sanitize_file_name("../../etc/passwd", "d.mcap") == "passwd.mcap"
    assert sanitize_file_name("C:\\x\\y.mcap", "d.mcap") == "y.mcap"
    assert sanitize_file_name("...", "d.mcap") == "d.mcap"
    long = sanitize_file_name("a" * 500, "d.mcap")
    assert long.endswith(".mcap") and len(long) <= MAX_FILE_NAME


def test_role_text() -> None:
    assert role_text(True, False, True, 3).startswith("**You are the operator.**")
    assert "operator token" in role_text(False, True, True, None)
    assert "operator token" not in role_text(False, True, False, None)
    assert "client 4 is operating" in role_text(False, False, False, 4)
