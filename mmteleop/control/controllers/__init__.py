"""Controllers as plug-ins: the default ``weighted`` one and the readings it departs from.

:data:`CONTROLLERS` maps a short name to a :class:`ControllerPlugin` (name, one-line
description, class); :func:`make_controller` builds one for a model. Modules:
:mod:`.registry` (the names), :mod:`.variants` (``literal``, ``exact-pinv``,
``unweighted``: eq. 17 in numpy with other weights, undamped), :mod:`.pink_ik`
(``pink``: pink's QP, ``[bench]`` extra).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from mmteleop._lazy import lazy_exports

if TYPE_CHECKING:
    from mmteleop.control.controllers.pink_ik import (
        ExtraMissingError,
        PinkController,
        pink_available,
    )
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

_EXPORTS = {
    "ExtraMissingError": "mmteleop.control.controllers.pink_ik",
    "PinkController": "mmteleop.control.controllers.pink_ik",
    "pink_available": "mmteleop.control.controllers.pink_ik",
    "CONTROLLERS": "mmteleop.control.controllers.registry",
    "DEFAULT_CONTROLLER": "mmteleop.control.controllers.registry",
    "ControllerPlugin": "mmteleop.control.controllers.registry",
    "available_controllers": "mmteleop.control.controllers.registry",
    "make_controller": "mmteleop.control.controllers.registry",
    "parse_controller_names": "mmteleop.control.controllers.registry",
    "ExactPinvController": "mmteleop.control.controllers.variants",
    "LiteralController": "mmteleop.control.controllers.variants",
    "UnweightedController": "mmteleop.control.controllers.variants",
    "exact_settings": "mmteleop.control.controllers.variants",
}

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

__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
