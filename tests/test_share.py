"""The page's Export HTML: a child process per request, one per browser at a time, at
most two at once, the file sent to the browser that asked."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from test_html_export import _record, decode_scene

from mmteleop_app.share import MAX_EXPORTS, HtmlShare


class _Client:
    """What the share needs of a viser ClientHandle: a file download."""

    def __init__(self) -> None:
        self.files: list[tuple[str, bytes, bool]] = []

    def send_file_download(self, name: str, content: bytes, save_immediately: bool) -> None:
        self.files.append((name, content, save_immediately))


@pytest.fixture()
def notes() -> tuple[list[tuple[str, str, str]], Any]:
    seen: list[tuple[str, str, str]] = []
    return seen, lambda title, body, color: seen.append((title, body, color))


def test_one_export_per_browser_and_a_cap_on_all(tmp_path: Path, notes: Any) -> None:
    seen, notify = notes
    rec = _record(tmp_path / "demo run.mcap", seconds=1.0)
    share = HtmlShare()
    clients = [_Client() for _ in range(MAX_EXPORTS + 1)]
    assert share.request(clients[0], rec, notify)
    assert not share.request(clients[0], rec, notify)  # its first one still runs
    assert seen[-1][0] == "Export running"
    assert share.request(clients[1], rec, notify)
    assert not share.request(clients[2], rec, notify)  # two run already
    assert seen[-1][0] == "Exports busy"
    for thread in share.threads:
        thread.join(timeout=300)
    for client in clients[:2]:
        ((name, content, now),) = client.files
        assert name == "demo run.html" and now
        scene = decode_scene(content.decode("utf-8"))
        assert scene["durationSeconds"] == pytest.approx(29 / 30)  # 1 s at 100 Hz: 0..0.99
    assert clients[2].files == []
    assert [t for t, _, _ in seen].count("Exported") == 2
    assert share.request(clients[0], rec, notify)  # done: it may ask again
    share.threads[-1].join(timeout=300)


def test_nothing_recorded_or_a_failed_export_is_said(tmp_path: Path, notes: Any) -> None:
    seen, notify = notes
    share = HtmlShare()
    client = _Client()
    assert not share.request(client, None, notify)
    assert seen[-1][0] == "Nothing to export"
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"garbage" * 100)
    assert share.request(client, bad, notify)
    share.threads[-1].join(timeout=300)
    title, body, color = seen[-1]
    assert (title, color) == ("Export failed", "red")
    assert body.startswith("mmteleop export: error:") and "\n" not in body
    assert client.files == []
