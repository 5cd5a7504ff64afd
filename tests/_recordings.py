"""Waiting for a recording that the recorder's own process is still finishing."""

from __future__ import annotations

import time
from pathlib import Path

from mmteleop.io import Recording, read_recording


def wait_complete(path: Path, timeout: float = 60.0) -> Recording:
    """The recording at ``path`` once its file is complete (summary and footer: what the
    recorder's process writes last, also after its caller was killed), else the last
    read after ``timeout`` seconds (then ``truncated``)."""
    give_up = time.monotonic() + timeout
    while True:
        rec = read_recording(path)
        if not rec.truncated or time.monotonic() > give_up:
            return rec
        time.sleep(0.05)
