"""``mmteleop compare SCENARIO --controllers A,B --out DIR``: the command's work."""

from __future__ import annotations

import argparse
import contextlib
from pathlib import Path

from mmteleop.exceptions import UsageError


def compare_command(args: argparse.Namespace) -> int:
    """``mmteleop compare``: each controller on one scenario, recorded, tabled, overlaid.

    Raises:
        UsageError: ``--out`` is a file (files of a failed run are removed).
    """
    from mmteleop.compare import run_compare, write_csv, write_figure, write_markdown
    from mmteleop.control.controllers import make_controller, parse_controller_names
    from mmteleop.sim.scenario import scenario_for
    from mmteleop.sim.simulation import Simulation

    names = parse_controller_names(args.controllers)
    sim = Simulation.for_robot(args.robot)  # a bad robot fails here, before any output
    scenario = scenario_for(args.name, sim)
    out: Path = args.out
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out} is a file, not a folder")
    for name in names:  # a missing extra fails here, before any output
        make_controller(name, sim.model)
    created = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    written = [out / f"{n}.mcap" for n in names] + [
        out / f"compare.{ext}" for ext in ("md", "csv", "png")]
    print(f"compare {scenario.name}: {', '.join(names)} ({scenario.n_steps(args.dt)} steps "
          f"of {args.dt:g} s each) -> {out}", flush=True)
    try:
        runs = run_compare(scenario, names, out, args.dt,
                           say=lambda line: print(line, flush=True), robot=sim.description)
        rows = [row for run in runs for row in run.rows]
        title = (f"Controllers compared on the {scenario.name} scenario, "
                 f"{sim.description.name} (dt = {args.dt:g} s)")
        paths = [write_markdown(rows, out / "compare.md", title),
                 write_csv(rows, out / "compare.csv"),
                 write_figure(runs, out / "compare.png",
                              [seg.t_start for seg in scenario.segments[1:]])]
    except BaseException:
        for path in written:
            path.unlink(missing_ok=True)
        if created:
            with contextlib.suppress(OSError):
                out.rmdir()
        raise
    print(f"  wrote {', '.join(str(p) for p in paths)}")
    return 0
