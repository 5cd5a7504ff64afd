"""Shared helpers of the robot tests: the shipped robots, a generated URDF, random q."""

from __future__ import annotations

import importlib.metadata
import math
from pathlib import Path

import numpy as np
import pytest

from mmteleop.model import RobotModel
from mmteleop.robot.description import RobotDescription, load_description


def _has_erd() -> bool:
    try:
        importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError:
        return False
    return True


HAS_ERD = _has_erd()
_SKIP = pytest.mark.skipif(not HAS_ERD, reason='needs the robots extra: pip install -e ".[robots]"')
SHIPPED = ["embedded", pytest.param("tiago", marks=_SKIP), pytest.param("pr2", marks=_SKIP)]
"""The shipped robots, TIAGo and PR2 skipped where example-robot-data is missing."""


def arm_urdf(n: int = 6, name: str = "gen_arm") -> str:
    """A URDF of an ``n``-joint serial arm (alternating z / y axes) with no base joints."""
    parts = ['<?xml version="1.0"?>', f'<robot name="{name}">', '  <link name="base_link"/>']
    parent = "base_link"
    for k in range(1, n + 1):
        axis = "0 0 1" if k % 2 else "0 1 0"
        z = 0.3 if k == 1 else 0.25
        parts += [f'  <link name="l{k}"/>',
                  f'  <joint name="j{k}" type="revolute"><parent link="{parent}"/>'
                  f'<child link="l{k}"/><origin xyz="0.02 0 {z}" rpy="0 0 0"/>'
                  f'<axis xyz="{axis}"/><limit lower="-2.9" upper="2.9" effort="10" '
                  f'velocity="{1.5 + 0.1 * k:g}"/></joint>']
        parent = f"l{k}"
    parts += ['  <link name="tool"/>',
              f'  <joint name="tool_joint" type="fixed"><parent link="{parent}"/>'
              '<child link="tool"/><origin xyz="0.1 0 0" rpy="0 0 0"/></joint>', "</robot>"]
    return "\n".join(parts) + "\n"


def write_holonomic_arm(folder: Path, n: int = 6) -> Path:
    """A generated ``n``-DoF arm URDF on a holonomic base and its description (TOML)."""
    (folder / "gen_arm.urdf").write_text(arm_urdf(n), encoding="utf-8")
    joints = ", ".join(f'"j{k}"' for k in range(1, n + 1))
    home = "\n".join(f"j{k} = {0.4 * (-1) ** k:g}" for k in range(1, n + 1))
    toml = folder / "gen_arm.toml"
    toml.write_text(
        f'name = "gen_arm"\nurdf = "gen_arm.urdf"\nframe = "tool"\n\n[base]\n'
        f'kind = "holonomic"\n\n[[section]]\nname = "arm"\njoints = [{joints}]\n\n'
        f"[home]\n{home}\n", encoding="utf-8")
    return toml


def holonomic_arm_description(folder: Path, n: int = 6) -> RobotDescription:
    """:func:`write_holonomic_arm`, loaded."""
    return load_description(write_holonomic_arm(folder, n))


def random_configuration(model: RobotModel, rng: np.random.Generator) -> np.ndarray:
    """A random configuration: base pose anywhere, joints 0.1 inside their limits."""
    q = model.home_configuration()
    lo = np.where(np.isfinite(model.joint_lower), model.joint_lower, -math.pi)
    hi = np.where(np.isfinite(model.joint_upper), model.joint_upper, math.pi)
    margin = np.minimum(0.1, 0.25 * (hi - lo))
    q = model.with_joint_positions(q, rng.uniform(lo + margin, hi - margin))
    if model.n_base:
        model.set_base_pose(q, *rng.uniform(-2.0, 2.0, 2), rng.uniform(-math.pi, math.pi))
    return q


def record_reach(robot: str | Path, path: Path, seconds: float = 3.5, dt: float = 0.01) -> Path:
    """A recording of the first ``seconds`` of the ``reach`` scenario on ``robot`` (a
    shipped name or a TOML file): the base drives 0.3 m ahead (ε = 0) in about 3 s."""
    import dataclasses

    from mmteleop.io import Recorder
    from mmteleop.robot.shipped import robot_description
    from mmteleop.sim.scenario import reach_scenario, run_scenario
    from mmteleop.sim.simulation import Simulation

    sim = Simulation.for_robot(robot_description(robot))
    scenario = dataclasses.replace(reach_scenario(sim), duration=seconds)
    with Recorder(path, sim.metadata()) as rec:
        run_scenario(scenario, dt=dt, sim=sim, on_step=rec.write)
    return path
