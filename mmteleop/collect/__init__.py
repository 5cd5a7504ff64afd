"""Demonstrations to a growing dataset: ``mmteleop collect`` and ``mmteleop dataset check``
(issue 28).

:func:`~mmteleop.collect.episodes.collect_demo` adds generated episodes to a
:class:`~mmteleop.io.dataset.Collection`; :mod:`.command` runs the commands (the
report itself: :mod:`mmteleop.io.dataset_check`).
"""

from __future__ import annotations

from mmteleop.collect.episodes import collect_demo, record_episode

__all__ = ["collect_demo", "record_episode"]
