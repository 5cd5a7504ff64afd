"""What the bench times: the controller and loop micro-benchmarks, the headless
scenario, and pink solving the same step."""

from __future__ import annotations

import dataclasses
import gc
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from mmteleop.bench.timing import CLOCK, Factory, summarise_ns


def _bench_command() -> Any:
    """The command used throughout: the paper's first target at ``eps = 0.5``."""
    from mmteleop.sim.scenario import PAPER_ORIENTATION, PAPER_TARGET_1
    from mmteleop.sim.simulation import Command

    return Command(p_world_target=np.array(PAPER_TARGET_1),
                   q_world_target=np.array(PAPER_ORIENTATION), eps=0.5)


# ------------------------------------------------------------------ 1-3: micro-benchmarks


def micro_cases(recorder: Any) -> dict[str, Factory]:
    """The micro-benchmark cases: floor, controller, its parts, loop step, with recording.

    Args:
        recorder: A :class:`mmteleop.io.recording.Recorder` to write to (``with_recording``).
    """
    import pinocchio as pin

    from mmteleop.control.reference import ReferenceController
    from mmteleop.sim.simulation import Simulation

    cmd = _bench_command()
    dt = 0.001
    base = Simulation()
    model, controller = base.model, base.controller
    q = base.q0.copy()
    kin0 = model.kinematics(q)
    pm, pd, fid = model.model, model.data, model.ee_frame_id
    frame = pin.LOCAL_WORLD_ALIGNED
    p_t, q_t, eps = cmd.p_world_target, cmd.q_world_target, cmd.eps

    def floor() -> Callable[[], object]:
        def call() -> object:
            pin.computeJointJacobians(pm, pd, q)
            pin.updateFramePlacement(pm, pd, fid)
            return pin.getFrameJacobian(pm, pd, fid, frame)

        return call

    def kinematics() -> Callable[[], object]:
        return lambda: model.kinematics(q)

    def controller_only() -> Callable[[], object]:
        return lambda: controller.compute(q, p_t, q_t, eps, kin=kin0)

    def controller_step_parts() -> Callable[[], object]:
        return lambda: controller.compute(q, p_t, q_t, eps, kin=model.kinematics(q))

    def controller_step() -> Callable[[], object]:
        return lambda: controller.compute(q, p_t, q_t, eps)

    numpy_controller = ReferenceController(controller.gains, controller.settings, model)

    def controller_numpy() -> Callable[[], object]:
        return lambda: numpy_controller.compute(q, p_t, q_t, eps, kin=model.kinematics(q))

    sim_plain = Simulation()
    sim_rec = Simulation()

    def loop_step() -> Callable[[], object]:
        sim_plain.reset()
        return lambda: sim_plain.step(dt, cmd)

    def loop_step_recording() -> Callable[[], object]:
        sim_rec.reset()
        write = recorder.write
        return lambda: write(sim_rec.step(dt, cmd))

    return {
        "floor": floor,
        "kinematics": kinematics,
        "controller": controller_only,
        "controller_step_parts": controller_step_parts,
        "controller_numpy": controller_numpy,
        "controller_step": controller_step,
        "loop_step": loop_step,
        "loop_step_recording": loop_step_recording,
    }


MICRO_LABELS = {
    "floor": "floor: pin Jacobians + frame placement + frame Jacobian",
    "kinematics": "  model.kinematics (floor + S mapping + EEKinematics)",
    "controller": "  controller.compute(kin=...) alone (eq. 17, kernel)",
    "controller_step_parts": "  model.kinematics + controller.compute(kin=...)",
    "controller_numpy": "  the same on the numpy reference (ReferenceController)",
    "controller_step": "controller step: controller.compute (one kernel call)",
    "loop_step": "loop step: Simulation.step",
    "loop_step_recording": "loop step + Recorder.write",
}


# ------------------------------------------------------------------------ 4: scenario


def scenario_run(seconds: float | None, recording: bool, folder: Path) -> dict[str, Any]:
    """Run the paper scenario headless at 1 kHz through :func:`run_scenario`.

    Args:
        seconds: Simulated length (None: the whole scenario).
        recording: Write every state with a :class:`Recorder` (the time to close the
            file counts).
        folder: Where to put the recording.

    Returns:
        Per-step times, the real-time factor overall and over 1 s chunks, and the
        garbage collections per generation during the run (``gc_collections``).
    """
    from mmteleop.io import open_recorder
    from mmteleop.sim.scenario import paper_scenario, run_scenario
    from mmteleop.sim.simulation import Simulation

    dt = 0.001
    scenario = paper_scenario()
    if seconds is not None:
        scenario = dataclasses.replace(scenario, duration=float(seconds))
    n_steps = int(round(scenario.duration / dt)) + 1
    stamps = np.empty(n_steps + 1, dtype=np.int64)
    idx = [1]
    sim = Simulation()
    sim.reset()
    path = folder / f"scenario-{int(recording)}.mcap"
    # A full collection now, not inside the run: the process's older objects (the bench's
    # rows, an imported app: 130-190k) make one take 90-220 ms, and where it would fall
    # depends on what ran before, not on recording (docs/performance.md, fifth round)
    gc.collect()
    rec = open_recorder(path, sim.metadata()) if recording else None

    def on_step(state: Any) -> None:
        if rec is not None:
            rec.write(state)
        i = idx[0]
        stamps[i] = CLOCK()
        idx[0] = i + 1

    gc_before = [g["collections"] for g in gc.get_stats()]
    stamps[0] = CLOCK()
    run_scenario(scenario, dt=dt, sim=sim, on_step=on_step)
    end_steps = CLOCK()
    throttled = 0
    if rec is not None:
        rec.close()
        throttled = rec.n_throttled
    end = CLOCK()
    gc_runs = [g["collections"] - n for g, n in zip(gc.get_stats(), gc_before, strict=True)]
    per_step = np.diff(stamps[: idx[0]])
    wall = (end - stamps[0]) / 1e9
    chunk = int(round(1.0 / dt))
    n_chunks = per_step.size // chunk
    factors = np.array([chunk * dt / (per_step[k * chunk:(k + 1) * chunk].sum() / 1e9)
                        for k in range(n_chunks)]) if n_chunks else np.array([])
    return {
        "recording": recording,
        "sim_seconds": float(scenario.duration),
        "steps": int(per_step.size),
        "wall_seconds": wall,
        "close_seconds": (end - end_steps) / 1e9,
        "realtime_factor": float(scenario.duration / wall),
        "realtime_factor_chunk_median": float(np.median(factors)) if factors.size else None,
        "realtime_factor_chunk_p1": float(np.percentile(factors, 1)) if factors.size else None,
        "throttled_writes": throttled,
        "gc_collections": gc_runs,
        **summarise_ns(per_step),
    }


# ---------------------------------------------------------------------------- 5: pink


def pink_cases() -> tuple[dict[str, Factory] | None, str]:
    """Pink solving the same step on the same robot, or None and why not.

    Same URDF, same configuration and target as the controller step. The frame task's
    gain is ``K_p dt`` so that its velocity is ``K_p e`` (eq. 18); costs stand in for
    ``W(eps)``: position 1, orientation 0.1, a posture term (1e-3) and a per-joint
    damping term ``0.05 / sqrt(s_i)`` from the same activations ``s(eps = 0.5)``.
    Two variants: pink's default limits (configuration and velocity: a QP with
    inequalities) and none (``limits=[]``, a least-squares QP).
    """
    try:
        import pink
        import qpsolvers
        from pink.tasks import DampingTask, FrameTask, PostureTask
    except ImportError as exc:
        return None, f"pink not installed ({exc.name}); pip install 'mmteleop[bench]'"
    import pinocchio as pin

    from mmteleop.robot.params import DEFAULT_URDF_PATH
    from mmteleop.sim.simulation import Simulation
    from mmteleop.weighting import WeightParams, activations

    solvers = qpsolvers.available_solvers
    solver = next((s for s in ("daqp", "proxqp", "quadprog", "osqp") if s in solvers), None)
    if solver is None:
        return None, "no QP solver for pink; pip install 'qpsolvers[daqp]'"
    cmd = _bench_command()
    dt = 0.001
    sim = Simulation()
    q = sim.q0.copy()
    gains = sim.controller.gains
    model = pin.buildModelFromUrdf(str(DEFAULT_URDF_PATH))
    configuration = pink.Configuration(model, model.createData(), q)
    w, x, y, z = (float(v) for v in cmd.q_world_target)
    target = pin.SE3(pin.Quaternion(w, x, y, z).toRotationMatrix(), cmd.p_world_target.copy())
    ee = FrameTask("ee", position_cost=1.0, orientation_cost=0.1, gain=gains.kp * dt)
    ee.set_target(target)
    posture = PostureTask(cost=1e-3)
    posture.set_target(q)
    s = activations(cmd.eps, WeightParams())  # (10,) inputs v_x, omega, arm
    s_q = np.concatenate([[s[0], s[0], s[1]], s[2:]])  # x, y, phi, arm joints
    damping = DampingTask(cost=0.05 / np.sqrt(np.maximum(s_q, 1e-4)))
    tasks = [ee, posture, damping]

    def make(limits: list[Any] | None) -> Factory:
        def factory() -> Callable[[], object]:
            def call() -> object:
                configuration.update(q)
                return pink.solve_ik(configuration, tasks, dt, solver=solver, damping=1e-6,
                                     limits=limits)

            return call

        return factory

    return {"pink": make(None), "pink_nolimits": make([])}, (
        f"pink {getattr(pink, '__version__', '?')}, solver {solver}"
    )


PINK_LABELS = {
    "pink": "pink solve_ik (FrameTask + posture + damping, default limits)",
    "pink_nolimits": "pink solve_ik, limits=[]",
}
