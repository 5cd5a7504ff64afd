"""What a live page draws of its robot: the scene, the charts and the sections' names.

Every robot, the embedded one included, is drawn from its description (docs/robots.md)
by :class:`~mmteleop_app.robot_scene.DescribedRobotScene`: one tint and one share bar
per section, and a joint chart with one series per joint. The description comes from
the metadata the loop publishes (the loop's :attr:`robot`, built by the builder replay
uses: :func:`~mmteleop.io.recorded_robot.published_robot`), not from a simulation of
the page's own (issue 23).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import viser

from mmteleop.exceptions import ParamsError

from .ghost_plots import ghost_overlay
from .ghost_scene import GhostScene
from .plots import PlotPanel, add_plot_panel
from .robot_scene import DescribedRobotScene

if TYPE_CHECKING:
    from mmteleop.io.recorded_robot import RecordedRobot


@dataclass(frozen=True)
class PageRobot:
    """The robot's parts of a page.

    Attributes:
        scene: Its scene (``update``, ``update_trails``, ...).
        plots: The live charts.
        sections: The robot's k-section weighting (``sections(eps)``).
        section_names: One name per section, base to tip.
        section_gui_colors: The GUI colour of each section's share bar.
        eps_marks: ``(eps, section name)`` where that section alone does the work
            (:func:`eps_marks`): the ε slider's label and marks.
    """

    scene: Any
    plots: PlotPanel
    sections: Any
    section_names: tuple[str, ...]
    section_gui_colors: tuple[str, ...]
    eps_marks: tuple[tuple[float, str], ...] = ((0.0, "platform"), (1.0, "arm"))


def eps_marks(names: Sequence[str],
              activations: Callable[[float], Sequence[float] | np.ndarray] | None = None
              ) -> tuple[tuple[float, str], ...]:
    """Where on ε's range each of the ``k`` sections ``names`` (base to tip) does the
    work: ``eps = i / (k - 1)`` for section ``i`` (the nodes of both built-in rules,
    ``mmteleop.sections``), kept only where ``activations(eps)`` says that section moves
    most (a description's own tables may put them elsewhere); the first and the last
    always."""
    k = len(names)
    if k < 2:
        return tuple((0.0, n) for n in names)
    marks = []
    for i, name in enumerate(names):
        eps = i / (k - 1)
        if 0 < i < k - 1 and activations is not None:
            if int(np.argmax(np.asarray(activations(eps), dtype=float))) != i:
                continue
        marks.append((round(eps, 2), name))
    return tuple(marks)


def eps_label(marks: Sequence[tuple[float, str]]) -> str:
    """The ε slider's label: ``"ε (0 = platform · 1 = arm)"``, every section named."""
    return "ε (" + " · ".join(f"{e:g} = {n}" for e, n in marks) + ")"


def build_page_robot(server: viser.ViserServer, robot: RecordedRobot) -> PageRobot:
    """The scene and charts of ``robot`` (a loop's :attr:`robot`) on ``server``.

    Raises:
        ParamsError: ``robot`` has no description.
    """
    desc, weighting = robot.description, robot.weighting
    if desc is None or weighting is None:
        raise ParamsError("the page draws a robot from its description: none was given")
    plots = add_plot_panel(server, "Live plots", n_joints=len(desc.joints))
    described = DescribedRobotScene(server, desc)
    names = tuple(s.name for s in desc.all_sections)
    return PageRobot(described, plots, weighting, names,
                     tuple(described.gui_colors), eps_marks(names, weighting.sections))


def build_ghosts(server: viser.ViserServer, loop: Any, plots: PlotPanel) -> GhostScene:
    """The ghost robots' scene and dashed chart series of ``loop.ghosts`` (issue 15), for
    any robot."""
    plots.overlay = ghost_overlay(
        lambda: [(name, hist) for name, _, hist in loop.ghosts.snapshots()])
    return GhostScene(server, loop.robot.description)


def add_heading(server: viser.ViserServer, section_names: tuple[str, ...]) -> None:
    """The page's heading (seen by viewers too): who drags, and what ε moves."""
    server.gui.add_markdown(
        f"**mmteleop** — the operator drags the gizmo; **ε** moves the work from "
        f"{section_names[0]} (0) to {section_names[-1]} (1).", order=0)  # two lines
