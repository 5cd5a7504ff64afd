"""The controller of eq. 17 and what shapes its command: settings, limits, ε policies.

:class:`WeightedController` is the controller (compiled kernel, numpy fallback);
:class:`ReferenceController` is eq. 17 in plain numpy, the reference it is tested
against; :mod:`.controllers` holds every controller by name (plug-ins).
The private modules are the kernel (``_kernel``, ``_eq17``, ``_advance``,
``_layout``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from mmteleop._lazy import lazy_exports

if TYPE_CHECKING:
    from mmteleop.control.controller import WeightedController
    from mmteleop.control.controllers import CONTROLLERS, ControllerPlugin, make_controller
    from mmteleop.control.limits import JointLimits, VelocityLimits, manipulability
    from mmteleop.control.policies import (
        EPS_SOURCES,
        EpsPolicy,
        ManipulabilityEps,
        ManualEps,
        PolicyContext,
        ReachEps,
        ScriptedEps,
        make_eps_policy,
    )
    from mmteleop.control.reference import ReferenceController, solve_reference
    from mmteleop.control.settings import (
        ControllerSettings,
        ControlOutput,
        Gains,
        SingularityDamping,
        TertiaryObjective,
    )

_EXPORTS = {
    "WeightedController": "mmteleop.control.controller",
    "CONTROLLERS": "mmteleop.control.controllers",
    "ControllerPlugin": "mmteleop.control.controllers",
    "make_controller": "mmteleop.control.controllers",
    "JointLimits": "mmteleop.control.limits",
    "VelocityLimits": "mmteleop.control.limits",
    "manipulability": "mmteleop.control.limits",
    "EPS_SOURCES": "mmteleop.control.policies",
    "EpsPolicy": "mmteleop.control.policies",
    "ManipulabilityEps": "mmteleop.control.policies",
    "ManualEps": "mmteleop.control.policies",
    "PolicyContext": "mmteleop.control.policies",
    "ReachEps": "mmteleop.control.policies",
    "ScriptedEps": "mmteleop.control.policies",
    "make_eps_policy": "mmteleop.control.policies",
    "ReferenceController": "mmteleop.control.reference",
    "solve_reference": "mmteleop.control.reference",
    "ControllerSettings": "mmteleop.control.settings",
    "ControlOutput": "mmteleop.control.settings",
    "Gains": "mmteleop.control.settings",
    "SingularityDamping": "mmteleop.control.settings",
    "TertiaryObjective": "mmteleop.control.settings",
}

__all__ = [
    "CONTROLLERS",
    "EPS_SOURCES",
    "ControllerPlugin",
    "ControlOutput",
    "ControllerSettings",
    "EpsPolicy",
    "Gains",
    "JointLimits",
    "ManipulabilityEps",
    "ManualEps",
    "PolicyContext",
    "ReachEps",
    "ReferenceController",
    "ScriptedEps",
    "SingularityDamping",
    "TertiaryObjective",
    "VelocityLimits",
    "WeightedController",
    "make_controller",
    "make_eps_policy",
    "manipulability",
    "solve_reference",
]

__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
