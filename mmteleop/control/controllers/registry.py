"""The controllers by name: one interface, a short name and a one-line description each.

Every controller is a :class:`~mmteleop.control.reference.ReferenceController` (the
interface :class:`~mmteleop.sim.simulation.Simulation` steps):
``compute(q, p_world_target, quat_world_target, eps, kin=None) -> ControlOutput``,
i.e. from the model (attached as ``controller.model``), the state ``q`` and the
command (target and ``eps``) to ``eta`` and the task errors (eqs. 18-20).
:func:`make_controller` builds one for a model, with that model's joint limits.
"""

from __future__ import annotations

import importlib
import importlib.util
from dataclasses import dataclass
from typing import TYPE_CHECKING

from mmteleop.control.limits import JointLimits
from mmteleop.control.settings import ControllerSettings, Gains, SingularityDamping
from mmteleop.exceptions import UsageError

if TYPE_CHECKING:
    from mmteleop.control.reference import ReferenceController
    from mmteleop.model import RobotModel

__all__ = [
    "CONTROLLERS",
    "DEFAULT_CONTROLLER",
    "ControllerPlugin",
    "available_controllers",
    "make_controller",
    "parse_controller_names",
]

DEFAULT_CONTROLLER = "weighted"
"""The controller of the demo and the paper scenario."""


@dataclass(frozen=True)
class ControllerPlugin:
    """A controller the simulation, the compare run and the page's ghosts can use.

    Attributes:
        name: Short name (``--controllers``, recordings' metadata, the ghosts' labels).
        description: One line: what it is and what it shows.
        target: Its class, as ``"module:Class"``; imported at first use (:attr:`cls`),
            so that the names and descriptions load no kernel (the page's process
            lists them: issue 23).
        needs: The optional extra it needs (``"bench"``), or None.
    """

    name: str
    description: str
    target: str
    needs: str | None = None

    @property
    def cls(self) -> type[ReferenceController]:
        """Its class; built as ``cls(gains, settings, model)``."""
        module, name = self.target.split(":")
        cls: type[ReferenceController] = getattr(importlib.import_module(module), name)
        return cls

    def available(self) -> bool:
        """Whether it can be built here: its extra, if any, is installed (found, not
        imported: pink imports Pinocchio; :func:`~.pink_ik.pink_available` imports it)."""
        return self.needs is None or _bench_installed()


_WEIGHTED = "mmteleop.control.controller"
_VARIANTS = "mmteleop.control.controllers.variants"
_PINK = "mmteleop.control.controllers.pink_ik"
_QP_SOLVERS = ("daqp", "proxsuite", "quadprog", "osqp")
"""The modules of the QP solvers pink is run with (``pink_ik``'s solvers)."""


def _bench_installed() -> bool:
    find = importlib.util.find_spec
    return (find("pink") is not None and find("qpsolvers") is not None
            and any(find(m) is not None for m in _QP_SOLVERS))


CONTROLLERS: dict[str, ControllerPlugin] = {
    p.name: p
    for p in (
        ControllerPlugin("weighted", "eq. 17 with the normalised activations of W(eps) and "
                         "damping (the default; docs/paper-departures.md)",
                         f"{_WEIGHTED}:WeightedController"),
        ControllerPlugin("literal", "eq. 17 as printed: eq. 9's f_1 on the platform, exact "
                         "weighted pseudo-inverse, no activation rescaling",
                         f"{_VARIANTS}:LiteralController"),
        ControllerPlugin("exact-pinv", "the paper's weighting (Section-3 assignment) with the "
                         "exact weighted pseudo-inverse of eq. 15",
                         f"{_VARIANTS}:ExactPinvController"),
        ControllerPlugin("unweighted", "plain Moore-Penrose pseudo-inverses, eps ignored",
                         f"{_VARIANTS}:UnweightedController"),
        ControllerPlugin("pink", "pink's QP differential IK: frame + posture tasks, W(eps) as "
                         "a damping cost (needs the [bench] extra)",
                         f"{_PINK}:PinkController", "bench"),
    )
}
"""Every controller, by name, in the order they are listed."""


def available_controllers() -> list[str]:
    """Names of the controllers that can be built here."""
    return [name for name, p in CONTROLLERS.items() if p.available()]


def parse_controller_names(text: str) -> list[str]:
    """``"weighted,literal"`` -> ``["weighted", "literal"]``, checked.

    Raises:
        UsageError: empty, repeated or unknown names (the message lists the known ones).
    """
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise UsageError("no controller given")
    unknown = [n for n in names if n not in CONTROLLERS]
    if unknown:
        raise UsageError(f"unknown controller {unknown[0]!r}; known: {', '.join(CONTROLLERS)}")
    if len(set(names)) != len(names):
        raise UsageError("a controller is named twice")
    return names


def make_controller(
    name: str,
    model: RobotModel,
    gains: Gains | None = None,
    settings: ControllerSettings | None = None,
) -> ReferenceController:
    """The controller ``name`` for ``model``.

    Args:
        name: A key of :data:`CONTROLLERS`.
        model: The robot; attached to the controller (it evaluates the kinematics).
        gains: ``K_p``, ``K_o``; the defaults if None.
        settings: Its settings; None: the simulation's default (the model's joint
            limits, singularity damping), which each variant adapts to its reading.

    Raises:
        UsageError: an unknown name.
        ExtraMissingError: its extra is not installed (one line, with the pip command).
    """
    plugin = CONTROLLERS.get(name)
    if plugin is None:
        raise UsageError(f"unknown controller {name!r}; known: {', '.join(CONTROLLERS)}")
    if settings is None:
        settings = ControllerSettings(joint_limits=JointLimits.from_model(model),
                                      singularity=SingularityDamping())
    return plugin.cls(gains, settings, model)
