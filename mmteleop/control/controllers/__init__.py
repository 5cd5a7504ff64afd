"""Controllers as plug-ins: the default ``weighted`` one and the readings it departs from.

:data:`CONTROLLERS` maps a short name to a :class:`ControllerPlugin` (name, one-line
description, class); :func:`make_controller` builds one for a model. Modules:
:mod:`.registry` (the names), :mod:`.variants` (``literal``, ``exact-pinv``,
``unweighted``: eq. 17 in numpy with other weights, undamped), :mod:`.pink_ik`
(``pink``: pink's QP, ``[bench]`` extra).
"""

from __future__ import annotations

from mmteleop.control.controllers.pink_ik import ExtraMissingError, PinkController, pink_available
from mmteleop.control.controllers.registry import (
    CONTROLLERS,
    DEFAULT_CONTROLLER,
    ControllerPlugin,
    available_controllers,
    make_controller,
    parse_controller_names,
)
from mmteleop.control.controllers.variants import (
    ExactPinvController,
    LiteralController,
    UnweightedController,
    exact_settings,
)

__all__ = [
    "CONTROLLERS",
    "DEFAULT_CONTROLLER",
    "ControllerPlugin",
    "ExactPinvController",
    "ExtraMissingError",
    "LiteralController",
    "PinkController",
    "UnweightedController",
    "available_controllers",
    "exact_settings",
    "make_controller",
    "parse_controller_names",
    "pink_available",
]
