"""The served runtime: the control loop's thread and clock, its inputs, the operator seat.

One concept per module: :mod:`~mmteleop.runtime.loop` (the thread, its clock, the step),
:mod:`~mmteleop.runtime.inputs` (validated setters and the request mailbox),
:mod:`~mmteleop.runtime.leash` (the workspace an operator's target is kept in),
:mod:`~mmteleop.runtime.playback` (scenario playback), :mod:`~mmteleop.runtime.session`
(recording), :mod:`~mmteleop.runtime.history`, :mod:`~mmteleop.runtime.stats`,
:mod:`~mmteleop.runtime.reach`, :mod:`~mmteleop.runtime.ghosts` (other controllers on the same
input), :mod:`~mmteleop.runtime.realtime` (``SCHED_FIFO``, PM QoS),
:mod:`~mmteleop.runtime.operator` (the seat), :mod:`~mmteleop.runtime.access`,
:mod:`~mmteleop.runtime.ratelog` (rate-limited log lines); the one API of either loop:
:mod:`~mmteleop.runtime.client` (:class:`LoopClient`) and
:mod:`~mmteleop.runtime.commands` (the requests, :class:`LoopStatus`); the loop in a
process of its own: :mod:`~mmteleop.runtime.loop_spec` (what it is built from),
:mod:`~mmteleop.runtime.exchange` (the shared memory), :mod:`~mmteleop.runtime.loop_process`
(its side) and :mod:`~mmteleop.runtime.remote_loop` (the page's side).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from mmteleop._lazy import lazy_exports

if TYPE_CHECKING:
    from mmteleop.control.policies import EPS_SOURCES
    from mmteleop.runtime.access import (
        OperatorAccess,
        Verdict,
        check_token_text,
        generate_token,
        is_loopback_host,
    )
    from mmteleop.runtime.client import REQUEST_TIMEOUT, LoopClient
    from mmteleop.runtime.commands import (
        AddGhost,
        ClearGhosts,
        GetStats,
        LoopStatus,
        NoteMasterRaw,
        Pause,
        PlayScenario,
        ReapFailedRecording,
        ReleaseOperator,
        RemoveGhost,
        Request,
        Reset,
        Resume,
        SetEps,
        SetEpsSource,
        SetGains,
        SetSlipNoise,
        SetTarget,
        SetVy,
        StartRecording,
        StopRecording,
        StopScenario,
    )
    from mmteleop.runtime.ghosts import MAX_GHOSTS, Ghost, GhostSet, GhostStatus
    from mmteleop.runtime.history import History, HistorySnapshot
    from mmteleop.runtime.input_map import InputMap, load_input_map
    from mmteleop.runtime.inputs import InputLimits, validate_quaternion
    from mmteleop.runtime.leash import TargetLeash
    from mmteleop.runtime.loop import ControlLoop
    from mmteleop.runtime.loop_spec import LoopSpec
    from mmteleop.runtime.master import MasterInput, MasterSample, MasterSettings
    from mmteleop.runtime.master_feed import MasterFeed, load_master
    from mmteleop.runtime.operator import OperatorSeat
    from mmteleop.runtime.ratelog import RateLimitedLog
    from mmteleop.runtime.reach import ReachCheck, reach_check
    from mmteleop.runtime.realtime import IdleLatencyRequest, request_realtime
    from mmteleop.runtime.remote_loop import LoopGone, RemoteLoop
    from mmteleop.runtime.replies import LatestOnly
    from mmteleop.runtime.session import RecordingStatus
    from mmteleop.runtime.stats import LoopStats

_EXPORTS = {
    "REQUEST_TIMEOUT": "mmteleop.runtime.client",
    "LoopClient": "mmteleop.runtime.client",
    "AddGhost": "mmteleop.runtime.commands",
    "ClearGhosts": "mmteleop.runtime.commands",
    "GetStats": "mmteleop.runtime.commands",
    "LoopStatus": "mmteleop.runtime.commands",
    "NoteMasterRaw": "mmteleop.runtime.commands",
    "Pause": "mmteleop.runtime.commands",
    "PlayScenario": "mmteleop.runtime.commands",
    "ReapFailedRecording": "mmteleop.runtime.commands",
    "ReleaseOperator": "mmteleop.runtime.commands",
    "RemoveGhost": "mmteleop.runtime.commands",
    "Request": "mmteleop.runtime.commands",
    "Reset": "mmteleop.runtime.commands",
    "Resume": "mmteleop.runtime.commands",
    "SetEps": "mmteleop.runtime.commands",
    "SetEpsSource": "mmteleop.runtime.commands",
    "SetGains": "mmteleop.runtime.commands",
    "SetSlipNoise": "mmteleop.runtime.commands",
    "SetTarget": "mmteleop.runtime.commands",
    "SetVy": "mmteleop.runtime.commands",
    "StartRecording": "mmteleop.runtime.commands",
    "StopRecording": "mmteleop.runtime.commands",
    "StopScenario": "mmteleop.runtime.commands",
    "EPS_SOURCES": "mmteleop.control.policies",
    "OperatorAccess": "mmteleop.runtime.access",
    "Verdict": "mmteleop.runtime.access",
    "check_token_text": "mmteleop.runtime.access",
    "generate_token": "mmteleop.runtime.access",
    "is_loopback_host": "mmteleop.runtime.access",
    "MAX_GHOSTS": "mmteleop.runtime.ghosts",
    "Ghost": "mmteleop.runtime.ghosts",
    "GhostSet": "mmteleop.runtime.ghosts",
    "GhostStatus": "mmteleop.runtime.ghosts",
    "History": "mmteleop.runtime.history",
    "HistorySnapshot": "mmteleop.runtime.history",
    "InputMap": "mmteleop.runtime.input_map",
    "load_input_map": "mmteleop.runtime.input_map",
    "InputLimits": "mmteleop.runtime.inputs",
    "validate_quaternion": "mmteleop.runtime.inputs",
    "TargetLeash": "mmteleop.runtime.leash",
    "ControlLoop": "mmteleop.runtime.loop",
    "LoopSpec": "mmteleop.runtime.loop_spec",
    "MasterInput": "mmteleop.runtime.master",
    "MasterSample": "mmteleop.runtime.master",
    "MasterSettings": "mmteleop.runtime.master",
    "MasterFeed": "mmteleop.runtime.master_feed",
    "load_master": "mmteleop.runtime.master_feed",
    "OperatorSeat": "mmteleop.runtime.operator",
    "RateLimitedLog": "mmteleop.runtime.ratelog",
    "ReachCheck": "mmteleop.runtime.reach",
    "reach_check": "mmteleop.runtime.reach",
    "IdleLatencyRequest": "mmteleop.runtime.realtime",
    "request_realtime": "mmteleop.runtime.realtime",
    "LoopGone": "mmteleop.runtime.remote_loop",
    "RemoteLoop": "mmteleop.runtime.remote_loop",
    "LatestOnly": "mmteleop.runtime.replies",
    "RecordingStatus": "mmteleop.runtime.session",
    "LoopStats": "mmteleop.runtime.stats",
}

__all__ = [
    "EPS_SOURCES",
    "MAX_GHOSTS",
    "REQUEST_TIMEOUT",
    "AddGhost",
    "ClearGhosts",
    "ControlLoop",
    "GetStats",
    "Ghost",
    "GhostSet",
    "GhostStatus",
    "History",
    "HistorySnapshot",
    "IdleLatencyRequest",
    "InputLimits",
    "InputMap",
    "LatestOnly",
    "LoopClient",
    "LoopGone",
    "LoopSpec",
    "LoopStats",
    "LoopStatus",
    "MasterFeed",
    "MasterInput",
    "MasterSample",
    "MasterSettings",
    "NoteMasterRaw",
    "OperatorAccess",
    "OperatorSeat",
    "Pause",
    "PlayScenario",
    "RateLimitedLog",
    "ReachCheck",
    "ReapFailedRecording",
    "RecordingStatus",
    "ReleaseOperator",
    "RemoteLoop",
    "RemoveGhost",
    "Request",
    "Reset",
    "Resume",
    "SetEps",
    "SetEpsSource",
    "SetGains",
    "SetSlipNoise",
    "SetTarget",
    "SetVy",
    "StartRecording",
    "StopRecording",
    "StopScenario",
    "TargetLeash",
    "Verdict",
    "check_token_text",
    "generate_token",
    "is_loopback_host",
    "load_input_map",
    "load_master",
    "reach_check",
    "request_realtime",
    "validate_quaternion",
]

__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
