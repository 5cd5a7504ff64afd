"""The live page's controls of one browser, one module per folder of the page
(:mod:`.operator`, :mod:`.target`, :mod:`.robot`, :mod:`.record`): one function per
control, building it and wiring its callback."""

from __future__ import annotations

from ._host import Bound, Host, Page, Role, Shown

__all__ = ["Bound", "Host", "Page", "Role", "Shown"]
