"""The served runtime: the control loop's thread and clock, its inputs, the operator seat."""

from __future__ import annotations

from mmteleop.runtime.access import (
    OperatorAccess,
    Verdict,
    check_token_text,
    generate_token,
    is_loopback_host,
)
from mmteleop.runtime.loop import (
    EPS_SOURCES,
    ControlLoop,
    History,
    HistorySnapshot,
    IdleLatencyRequest,
    InputLimits,
    LoopStats,
    OperatorSeat,
    ReachCheck,
    RecordingStatus,
    reach_check,
    request_realtime,
    validate_quaternion,
)

__all__ = [
    "EPS_SOURCES",
    "ControlLoop",
    "History",
    "HistorySnapshot",
    "IdleLatencyRequest",
    "InputLimits",
    "LoopStats",
    "OperatorAccess",
    "OperatorSeat",
    "ReachCheck",
    "RecordingStatus",
    "Verdict",
    "check_token_text",
    "generate_token",
    "is_loopback_host",
    "reach_check",
    "request_realtime",
    "validate_quaternion",
]
