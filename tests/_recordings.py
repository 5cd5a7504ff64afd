"""Waiting for a recording that the recorder's own process is still finishing."""

from __future__ import annotations

from pathlib import Path

from _viser_ws import wait_until

from mmteleop.io import Recording, read_recording


def wait_complete(path: Path, timeout: float = 60.0) -> Recording:
    """The recording at ``path`` once its file is complete (summary and footer: what the
    recorder's process writes last, also after its caller was killed), else as read
    after ``timeout`` seconds (then ``truncated``)."""
    wait_until(lambda: not read_recording(path).truncated, timeout=timeout, period=0.05)
    return read_recording(path)
