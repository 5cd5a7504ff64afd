"""The ε slider names the robot's sections where each alone does the work (issue 25,
item 4): "0 = platform · 1 = arm" for the embedded robot, every section of a
described one from its description."""

from __future__ import annotations

import pytest
from _robots import HAS_ERD

from mmteleop_app.page_robot import eps_label, eps_marks


def test_the_embedded_robot_names_its_two_sections() -> None:
    assert eps_label(eps_marks(("platform", "arm"))) == "ε (0 = platform · 1 = arm)"


@pytest.mark.skipif(not HAS_ERD, reason='needs the robots extra: pip install -e ".[robots]"')
@pytest.mark.parametrize("robot", ["tiago", "pr2"])
def test_a_described_robot_names_every_section_at_its_node(robot: str) -> None:
    from mmteleop.sim.simulation import Simulation

    sim = Simulation.for_robot(robot)
    names = tuple(s.name for s in sim.description.all_sections)
    marks = eps_marks(names, sim.controller.weighting().sections)
    assert [n for _, n in marks] == list(names) == ["platform", "torso", "arm"]
    assert eps_label(marks) == "ε (0 = platform · 0.5 = torso · 1 = arm)"
    for eps, name in marks:  # independent truth: that section alone moves there
        act = sim.controller.weighting().sections(eps)
        assert act[names.index(name)] == pytest.approx(1.0)
        assert sum(act) == pytest.approx(1.0)


def test_a_middle_section_that_does_not_lead_at_its_node_is_not_named() -> None:
    # A table putting the torso's peak elsewhere: at ε = 0.5 the arm leads.
    marks = eps_marks(("base", "torso", "arm"), lambda e: (1 - e, 0.1, e + 0.2))
    assert marks == ((0.0, "base"), (1.0, "arm"))
