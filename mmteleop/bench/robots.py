"""``mmteleop bench --robot`` and ``--scaling``: the controller step on any robot.

For a robot (shipped or described): the *floor* (its Pinocchio calls per step:
``computeJointJacobians`` + ``updateFramePlacement`` + ``getFrameJacobian``, on the
reduced model), one controller step (:meth:`WeightedController.compute`: Pinocchio, then
one compiled call; velocity limits, joint-limit fading and singularity damping on) and
one loop step (:meth:`Simulation.step`), as medians and ratios to the floor of the same
run. For the embedded robot also the default simulation's controller (no velocity
limits, as in the paper scenario).

The scaling rows time generated chains of ``n`` revolute joints on a holonomic base
(``n + 3`` inputs, two sections) the same way: how the cost grows as the robot grows.
"""

from __future__ import annotations

import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mmteleop.bench.timing import Factory, interleaved, summarise_ns

__all__ = ["chain_description", "format_robot_rows", "plot_scaling", "robot_rows", "scaling_rows"]


def chain_urdf(n: int) -> str:
    """A URDF of ``n`` revolute joints (axes z, y alternating), no base joints."""
    parts = ['<?xml version="1.0"?>', f'<robot name="chain{n}">', '  <link name="base_link"/>']
    parent = "base_link"
    for k in range(1, n + 1):
        axis = "0 0 1" if k % 2 else "0 1 0"
        parts += [f'  <link name="l{k}"/>',
                  f'  <joint name="j{k}" type="revolute"><parent link="{parent}"/>'
                  f'<child link="l{k}"/><origin xyz="0.01 0 {0.6 / n + 0.02:.4f}"/>'
                  f'<axis xyz="{axis}"/><limit lower="-3" upper="3" effort="1" '
                  'velocity="2"/></joint>']
        parent = f"l{k}"
    parts += ['  <link name="tool"/>', f'  <joint name="tool_joint" type="fixed"><parent '
              f'link="{parent}"/><child link="tool"/><origin xyz="0.05 0 0"/></joint>',
              "</robot>"]
    return "\n".join(parts) + "\n"


def chain_description(n: int, folder: Path) -> Any:
    """The description of :func:`chain_urdf` on a holonomic base, written to ``folder``."""
    from mmteleop.robot.description import load_description

    (folder / f"chain{n}.urdf").write_text(chain_urdf(n), encoding="utf-8")
    joints = ", ".join(f'"j{k}"' for k in range(1, n + 1))
    home = "\n".join(f"j{k} = {0.3 * (-1) ** k:g}" for k in range(1, n + 1))
    toml = folder / f"chain{n}.toml"
    toml.write_text(f'name = "chain{n}"\nurdf = "chain{n}.urdf"\nframe = "tool"\n[base]\n'
                    f'kind = "holonomic"\n[[section]]\nname = "arm"\njoints = [{joints}]\n'
                    f"[home]\n{home}\n", encoding="utf-8")
    return load_description(toml)


def _cases(desc: Any, embedded: bool) -> dict[str, Factory]:
    import pinocchio as pin

    from mmteleop.model import RobotModel
    from mmteleop.sim.simulation import Command, Simulation

    sim = Simulation(RobotModel(desc))
    sim.set_velocity_limits(True)  # every feature on: limits, fading, damping
    model, ctrl = sim.model, sim.controller
    q = model.home_configuration()
    p0, quat = sim.ee_pose()
    p_t = p0 + np.array([0.10, 0.05, -0.05])
    cmd = Command(p_world_target=p_t, q_world_target=quat, eps=0.7)
    pm, pd, fid, frame = model.model, model.data, model.ee_frame_id, pin.LOCAL_WORLD_ALIGNED

    def floor() -> Callable[[], object]:
        def call() -> object:
            pin.computeJointJacobians(pm, pd, q)
            pin.updateFramePlacement(pm, pd, fid)
            return pin.getFrameJacobian(pm, pd, fid, frame)

        return call

    def step() -> Callable[[], object]:
        return lambda: ctrl.compute(q, p_t, quat, 0.7)

    def loop() -> Callable[[], object]:
        sim.reset()
        return lambda: sim.step(0.001, cmd)

    cases: dict[str, Factory] = {"floor": floor, "controller_step": step, "loop_step": loop}
    if embedded:
        esim = Simulation()
        eq = esim.q0.copy()
        ectrl = esim.controller
        cases["embedded_controller_step"] = lambda: (
            lambda: ectrl.compute(eq, p_t, quat, 0.7))
    return cases


def _rows(desc: Any, reps: int, rounds: int, warmup: int, embedded: bool) -> dict[str, Any]:
    samples = interleaved(_cases(desc, embedded), reps, rounds, warmup)
    floor = summarise_ns(samples["floor"])["median_us"]
    rows = {}
    for name, ns in samples.items():
        row = summarise_ns(ns)
        row["ratio_median"] = row["median_us"] / floor
        rows[name] = row
    return rows


def robot_rows(robot: str, reps: int = 2000, rounds: int = 5, warmup: int = 300
               ) -> dict[str, Any]:
    """Floor, controller step and loop step of ``robot`` (name or description path)."""
    from mmteleop.robot.shipped import robot_description

    desc = robot_description(robot)
    rows = _rows(desc, reps, rounds, warmup, embedded=desc.name == "embedded")
    return {"robot": desc.name, "n_inputs": len(desc.input_names),
            "sections": list(desc.section_sizes), "rows": rows}


def scaling_rows(ns: Sequence[int] = (6, 10, 14, 18, 22, 26, 30), reps: int = 1000,
                 rounds: int = 3, warmup: int = 200) -> list[dict[str, Any]]:
    """Floor and controller step for generated chains of ``n`` joints on a holonomic base."""
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in ns:
            rows = _rows(chain_description(n, Path(tmp)), reps, rounds, warmup, False)
            out.append({"joints": n, "n_inputs": n + 3,
                        "floor_us": rows["floor"]["median_us"],
                        "step_us": rows["controller_step"]["median_us"],
                        "loop_us": rows["loop_step"]["median_us"],
                        "ratio": rows["controller_step"]["ratio_median"]})
    return out


_LABELS = {
    "floor": "floor: pin Jacobians + frame placement + frame Jacobian",
    "controller_step": "controller step: WeightedController.compute (one kernel call)",
    "loop_step": "loop step: Simulation.step",
    "embedded_controller_step": "  the embedded robot's own WeightedController.compute",
}


def format_robot_rows(report: dict[str, Any]) -> str:
    """The rows as a text table."""
    lines = [f"robot {report['robot']}: {report['n_inputs']} inputs, sections "
             f"{report['sections']}",
             f"  {'':58s} {'median':>9s} {'p99':>9s} {'x floor':>8s}"]
    for name, row in report["rows"].items():
        lines.append(f"  {_LABELS[name]:58s} {row['median_us']:7.2f}us {row['p99_us']:7.2f}us "
                     f"{row['ratio_median']:7.2f}x")
    for s in report.get("scaling", []):
        lines.append(f"  chain of {s['joints']:2d} joints ({s['n_inputs']:2d} inputs): floor "
                     f"{s['floor_us']:6.2f} us, step {s['step_us']:6.2f} us "
                     f"({s['ratio']:.2f}x), loop {s['loop_us']:6.2f} us")
    return "\n".join(lines)


def plot_scaling(rows: list[dict[str, Any]], path: Path) -> Path:
    """Controller step and floor against the number of inputs, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = [r["n_inputs"] for r in rows]
    fig, ax = plt.subplots(figsize=(7.0, 4.2))
    ax.plot(n, [r["floor_us"] for r in rows], "o-", label="floor (Pinocchio calls)")
    ax.plot(n, [r["step_us"] for r in rows], "s-", label="controller step")
    ax.plot(n, [r["loop_us"] for r in rows], "^-", label="loop step (with integration)")
    ax.set_xlabel("inputs (holonomic base + n-joint chain)")
    ax.set_ylabel("median per call [µs]")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend()
    ax2 = ax.twinx()
    ax2.plot(n, [r["ratio"] for r in rows], "k--", alpha=0.6, label="step / floor")
    ax2.set_ylabel("controller step / floor")
    ax2.set_ylim(bottom=0)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
