"""What a live page draws of its robot: the scene, the charts and the sections' names.

Every robot, the embedded one included, is drawn from its description (docs/robots.md)
by :class:`~mmteleop_app.robot_scene.DescribedRobotScene`: one tint and one share bar
per section, and a joint chart with one series per joint.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import viser

from .ghost_plots import ghost_overlay
from .ghost_scene import GhostScene
from .plots import PlotPanel, add_plot_panel
from .robot_scene import DescribedRobotScene


@dataclass(frozen=True)
class PageRobot:
    """The robot's parts of a page.

    Attributes:
        scene: Its scene (``update``, ``update_trails``, ...).
        plots: The live charts.
        weights: The controller's weighting settings.
        sections: The robot's k-section weighting (``sections(eps)``).
        section_names: One name per section, base to tip.
        section_gui_colors: The GUI colour of each section's share bar.
    """

    scene: Any
    plots: PlotPanel
    weights: Any
    sections: Any
    section_names: tuple[str, ...]
    section_gui_colors: tuple[str, ...]


def build_page_robot(server: viser.ViserServer, sim: Any) -> PageRobot:
    """The scene and charts of ``sim``'s robot on ``server``."""
    desc = sim.description
    plots = add_plot_panel(server, "Live plots", n_joints=sim.n_joints)
    weights = sim.controller.settings.weights
    described = DescribedRobotScene(server, desc)
    return PageRobot(described, plots, weights, sim.controller.weighting(),
                     tuple(s.name for s in desc.all_sections), tuple(described.gui_colors))


def build_ghosts(server: viser.ViserServer, loop: Any, plots: PlotPanel) -> GhostScene:
    """The ghost robots' scene and dashed chart series of ``loop.ghosts`` (issue 15), for
    any robot."""
    sim = loop.sim
    plots.overlay = ghost_overlay(
        lambda: [(name, hist) for name, _, hist in loop.ghosts.snapshots()])
    return GhostScene(server, sim.description)
