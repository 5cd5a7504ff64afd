"""Files: recordings (MCAP) written and read, and their exports (CSV, figures)."""

from __future__ import annotations

from mmteleop.io.recorder import Recorder
from mmteleop.io.recorder_process import ProcessRecorder, open_recorder
from mmteleop.io.recording import Recording, read_recording

__all__ = ["ProcessRecorder", "Recorder", "Recording", "open_recorder", "read_recording"]
