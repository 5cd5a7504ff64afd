"""Files: recordings (MCAP) written and read, and their exports (CSV, figures)."""

from __future__ import annotations

from mmteleop.io.recorder import Recorder
from mmteleop.io.recording import Recording, read_recording

__all__ = ["Recorder", "Recording", "read_recording"]
