"""``mmteleop collect``, ``mmteleop dataset check`` and ``mmteleop scenario demo``."""

from __future__ import annotations

import argparse
import dataclasses

from mmteleop.exceptions import UsageError


def collect_command(args: argparse.Namespace) -> int:
    """``mmteleop collect --scenario demo --episodes N --out DIR``: generated episodes
    added to the collection at ``DIR`` (created, or grown)."""
    from mmteleop.collect.episodes import DEMO_TASK, DemoRun, collect_demo
    from mmteleop.io.dataset import Collection
    from mmteleop.io.dataset_check import write_card
    from mmteleop.sim.demo import DemoParams
    from mmteleop.sim.simulation import Simulation

    if args.scenario != "demo":
        raise UsageError(f"unknown --scenario {args.scenario!r}; known: demo")
    task = DEMO_TASK if args.task is None else args.task
    if not task.strip():
        raise UsageError("--task is empty")
    if args.out.exists() and not args.out.is_dir():
        raise UsageError(f"--out {args.out} is a file, not a collection folder")
    sim = Simulation.for_robot(args.robot)  # a bad robot fails here, before any output
    collection = Collection(args.out, fps=args.fps, include_failed=args.include_failed)
    params = DemoParams(duration=args.duration, ramp=min(2.5, args.duration / 3))
    first = collection.next_index()
    print(f"collect demo: {args.episodes} episodes of {params.duration:g} s on "
          f"{sim.description.name} (seed {args.seed}, episodes {first}.."
          f"{first + args.episodes - 1}) -> {args.out}", flush=True)

    def say(run: DemoRun) -> None:
        e = run.entry
        details = e.info.details or {}
        goal = ", ".join(f"{v:.2f}" for v in details.get("p_goal", ()))
        print(f"  episode {e.info.index}: eps {details.get('eps_source')}, goal ({goal}) "
              f"-> {e.info.outcome} (|e_p| {run.e_p:.3f} m, |e_v| {run.e_o:.3f}), "
              f"{e.frames} frames, {run.wall:.1f} s", flush=True)

    collect_demo(collection, sim, args.episodes, seed=args.seed, task=task, dt=args.dt,
                 params=params, say=say)
    counts = collection.counts()
    print(f"  {collection.dataset_dir}: {counts['in_dataset']} episodes, "
          f"{counts['frames']} frames; all episodes: {counts['success']} success, "
          f"{counts['failed']} failed, {counts['discarded']} discarded", flush=True)
    card = write_card(collection)
    if card is not None:
        print(f"  card: {card}")
    return 0


def dataset_command(args: argparse.Namespace) -> int:
    """``mmteleop dataset check DIR [--k K] [--card]``: the quality report."""
    from mmteleop.io.dataset_check import check_dataset, format_report, write_card

    print(format_report(check_dataset(args.dir, args.k)))
    if args.card:
        print(f"wrote {write_card(args.dir, args.k)}")
    return 0


def demo_scenario(args: argparse.Namespace) -> int:
    """``mmteleop scenario demo --out RUN.mcap [--seed S]``: episode 0 of the seed as a
    plain recording."""
    from mmteleop.io import open_recorder
    from mmteleop.sim.demo import DemoParams, demo_episode, run_demo_episode
    from mmteleop.sim.simulation import Simulation

    sim = Simulation.for_robot(args.robot)
    params = DemoParams()
    episode = demo_episode(sim, args.seed, 0, params)
    states, ok = run_demo_episode(sim, episode, args.dt, params)
    meta = sim.metadata()
    meta["scenario"] = {"name": "demo", "description": "a random reachable pose",
                        "dt": args.dt, "duration": params.duration,
                        **dataclasses.asdict(episode)}
    with open_recorder(args.out, meta, dt=args.dt) as rec:
        for state in states:
            rec.write(state)
    if rec.error:
        raise UsageError(f"recording failed: {rec.error}")
    print(f"scenario demo (seed {args.seed}): eps {episode.eps_source}, goal "
          f"{', '.join(f'{v:.2f}' for v in episode.p_goal)} -> "
          f"{'success' if ok else 'failed'}; {len(states)} steps -> {args.out}")
    return 0
