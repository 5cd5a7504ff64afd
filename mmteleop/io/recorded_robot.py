"""The robot a recording shows: the embedded one, or the described robot of its metadata.

What the HTML and the video exports need to draw a recording of any robot
(docs/robots.md): the description (rebuilt from the ``robot_description`` metadata),
its sections' names and colours, their activations at an ε, and the line printed over
the scene. The embedded robot keeps the exports' two-section rule and label
(:func:`~mmteleop.io.clip.hud_text`) exactly.

The live page draws its robot through the same builder (:func:`published_robot`),
from the metadata the loop publishes at start, the embedded robot included as a
described one (issue 23): its process then needs neither Pinocchio nor the kernels.

A described robot's URDF is looked for where it was recorded; if it is not there (a
recording from another machine), the description's own ``urdf`` value is resolved on
this one (``example-robot-data:…``), so a missing robots extra gives its usual line.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from mmteleop.exceptions import ParamsError
from mmteleop.io.clip import hud_text
from mmteleop.io.metadata import RunMetadata
from mmteleop.robot.description import RobotDescription
from mmteleop.robot.recorded import description_from_metadata
from mmteleop.sections import SectionWeighting
from mmteleop.state import StepState
from mmteleop.weighting import WeightParams, section_activation

__all__ = [
    "ARM_RGB",
    "FROZEN_RGB",
    "PLATFORM_RGB",
    "RecordedRobot",
    "published_robot",
    "recorded_description",
    "recorded_robot",
    "section_rgb",
]

PLATFORM_RGB = (31, 119, 180)
"""Colour of the first section, the platform (as on the page)."""
ARM_RGB = (255, 127, 14)
"""Colour of the last section, the arm (as on the page)."""
FROZEN_RGB = (185, 185, 190)
"""Colour of a frozen section (as on the page)."""
_MIDDLE_RGB = ((44, 160, 44), (148, 103, 189), (23, 190, 207), (188, 189, 34))


def section_rgb(k: int) -> tuple[tuple[int, int, int], ...]:
    """The colours of ``k`` sections, base to tip: blue, then green, violet, …, orange
    (``mmteleop_app.robot_scene.section_colors``; repeated: the library never imports
    the app)."""
    return (PLATFORM_RGB, *(_MIDDLE_RGB[i % 4] for i in range(k - 2)), ARM_RGB)


def recorded_description(metadata: Mapping[str, Any]) -> RobotDescription | None:
    """The described robot of a recording's metadata; None for the embedded robot.

    :func:`mmteleop.robot.recorded.description_from_metadata`, but for the embedded
    robot, which keeps the exports' own two-section scene and label.

    Raises:
        ParamsError: as :func:`~mmteleop.robot.recorded.description_from_metadata`.
    """
    desc = description_from_metadata(metadata)
    return None if desc is None or desc.name == "embedded" else desc


@dataclass(frozen=True)
class RecordedRobot:
    """The robot of a recording, as the exports draw it.

    Attributes:
        description: The described robot; None: the embedded one.
        weights: The recorded weight parameters of eqs. 9-11 (None: the defaults).
        section_names: One name per section, base to tip.
        colors: One colour per section.
    """

    description: RobotDescription | None
    weights: WeightParams | None
    section_names: tuple[str, ...]
    colors: tuple[tuple[int, int, int], ...]
    _weighting: SectionWeighting | None = field(init=False, default=None, repr=False,
                                                compare=False)

    def __post_init__(self) -> None:
        weighting = None
        if self.description is not None:  # its rule and activation tables, as simulated
            weighting = SectionWeighting.for_description(self.description,
                                                         self.weights or WeightParams())
        object.__setattr__(self, "_weighting", weighting)

    @property
    def weighting(self) -> SectionWeighting | None:
        """A described robot's k-section ``W(eps)`` (None: the embedded robot's rule)."""
        return self._weighting

    @property
    def name(self) -> str:
        """The robot's name (its description's; ``"embedded"`` for the embedded one)."""
        return "embedded" if self.description is None else self.description.name

    @property
    def has_slip(self) -> bool:
        """Whether the robot's base can slip (any base but a fixed one)."""
        return self.description is None or bool(self.description.base_inputs)

    def activation(self, eps: float) -> tuple[float, ...]:
        """Each section's activation at ``eps`` (1 free, 0 frozen), base to tip."""
        if self._weighting is None:
            return section_activation(eps, self.weights)
        return tuple(float(a) for a in self._weighting.sections(eps))

    def hud_text(self, t: float, state: StepState) -> str:
        """The line over the scene, every robot alike (:func:`~mmteleop.io.clip.hud_text`):
        the recording's time ``t`` [s], ε, each section's share of the motion (summing
        to 100 %) and, after them, the activations themselves."""
        return hud_text(t, state, self.weights, self.section_names,
                        self.activation(state.eps))


def recorded_robot(metadata: Mapping[str, Any], weights: WeightParams | None, *,
                   keep_embedded: bool = False) -> RecordedRobot:
    """The :class:`RecordedRobot` of a recording's metadata.

    Args:
        metadata: The recording's metadata.
        weights: Its weight parameters (``RunMetadata.weights``).
        keep_embedded: Keep the embedded robot's description too (the live page draws
            every robot from its description); default: the exports' own scene.

    Raises:
        ParamsError: see :func:`recorded_description`.
    """
    desc = (description_from_metadata(metadata) if keep_embedded
            else recorded_description(metadata))
    if desc is None:
        return RecordedRobot(None, weights, ("platform", "arm"), (PLATFORM_RGB, ARM_RGB))
    names = tuple(s.name for s in desc.all_sections)
    return RecordedRobot(desc, weights, names, section_rgb(len(names)))


def published_robot(metadata: Mapping[str, Any]) -> RecordedRobot:
    """The robot a live page draws, from the metadata its loop publishes (the same dict
    a recording of it starts with: :meth:`~mmteleop.sim.simulation.Simulation.metadata`),
    the embedded robot included as a described one.

    Raises:
        ParamsError: the metadata names no robot, or it cannot be drawn here.
    """
    robot = recorded_robot(metadata, RunMetadata.from_metadata(metadata).weights,
                           keep_embedded=True)
    if robot.description is None:
        raise ParamsError("the control loop published no robot description")
    return robot
