"""Demonstrations to a growing dataset: ``mmteleop collect`` and ``mmteleop dataset check``
(issue 28).

:func:`~mmteleop.collect.episodes.record_episode` writes one episode's states to its
recording and adds it to a :class:`~mmteleop.io.dataset.Collection`;
:mod:`.command` runs the commands.
"""

from __future__ import annotations

from mmteleop.collect.episodes import collect_demo, record_episode

__all__ = ["collect_demo", "record_episode"]
