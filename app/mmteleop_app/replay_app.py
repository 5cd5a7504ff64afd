"""Compatibility shim: the replay app is :mod:`app.replay` (importers move there)."""

from __future__ import annotations

from .replay import ReplayApp, replay, session_time

__all__ = ["ReplayApp", "replay", "session_time"]
