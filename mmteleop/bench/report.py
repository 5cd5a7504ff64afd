"""``mmteleop bench``: how fast the controller, the loop and the served app run.

Every figure is a median and a 99th percentile over many repetitions (after a warm-up,
in several interleaved rounds so that machine noise hits all figures alike) and is
shown beside its ratio to the *floor*: the Pinocchio calls the model needs per step
(``computeJointJacobians`` + ``updateFramePlacement`` + ``getFrameJacobian``) called
from Python. All ratios come from the same run.

Sections of the report (:func:`run_bench`):

1. ``floor``: the Pinocchio calls alone;
2. one controller step (``model.kinematics`` + ``controller.compute``), and its parts;
3. one full loop step (:meth:`Simulation.step`), with and without ``Recorder.write``;
4. the headless paper scenario at 1 kHz, with and without recording (real-time factor);
5. pink (``[bench]`` extra) solving the same step on the same robot, if installed;
6. the served loop: the app's control loop at 1 kHz with 0, 1 and 8 headless viewers
   connected over viser's websocket (from a separate process, like browsers), and the
   bytes each viewer receives, split into scene, plots and other; and with one viewer
   and one or two ghost robots (:mod:`mmteleop.runtime.ghosts`);
7. a throttled browser: how old what a headless Chromium slowed 6x shows is, with and
   without display flow control (needs Playwright and a Chromium; not in ``--quick``);
8. viser's event-loop lag while the operator drags the gizmo at 60 Hz over the
   websocket, with 8 and 50 viewers, and their updates with and without the drag.

The targets of issue 5 are shown next to the figures, never asserted.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import platform
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mmteleop.bench.cases import MICRO_LABELS, PINK_LABELS, micro_cases, pink_cases, scenario_run
from mmteleop.bench.scale import (
    SCALE_COUNTS,
    SCALE_RECORDING,
    plot_scale,
    scale_lines,
    scale_targets,
)
from mmteleop.bench.served import (
    ServedPhases,
    browser_section,
    drag_lines,
    drag_section,
    drag_targets,
    served_section,
    sweep,
)
from mmteleop.bench.timing import Factory, interleaved, summarise_ns, timer_overhead_ns
from mmteleop.exceptions import UsageError

RATE_SERVED = 1000.0
"""Control rate of the served-loop measurement [Hz]."""
VIEWER_COUNTS = (0, 1, 8)
"""Numbers of headless viewers of the served-loop measurement."""
GHOST_SETS = (("exact-pinv",), ("exact-pinv", "pink"))
"""Ghost robots of the served-loop phases with ghosts (one viewer each); ``pink`` is
replaced by ``unweighted`` where the ``[bench]`` extra is missing."""


@dataclass(frozen=True)
class BenchConfig:
    """Repetition counts and durations of one bench run.

    Attributes:
        reps: Timed calls per figure and round (micro-benchmarks).
        rounds: Interleaved rounds of the micro-benchmarks.
        warmup: Untimed calls per figure before the first round.
        scenario_seconds: Simulated length of the scenario run [s] (None: the whole
            paper scenario, 30 s).
        pink_reps: Timed pink solves per round (slower than the rest).
        served_seconds: Length of each served-loop phase [s].
        viewer_counts: Viewer counts of the served-loop phases.
        served_rate: Control rate of the served loop [Hz].
        served_fill: Let the plots' history window fill before each served phase.
        browser_seconds: Length of each throttled-browser phase [s] (0: skipped).
        browser_throttle: CPU slow-down of the throttled browser (DevTools protocol).
        ghost_sets: The ghosts of the served phases with ghosts (one viewer each).
        recording_counts: Viewer counts of the served phases that also record.
        slow_phase: One served phase with a slow viewer among 8 (issue 17).
        thread_baseline: Also the served phases of :data:`~mmteleop.bench.scale.THREAD_COUNTS`
            viewers with the loop on the page's thread (``serve --loop-thread``).
        drag_seconds: Length of each drag phase [s] (0: skipped; issue 23).
        drag_counts: Viewer counts of the drag phases.
    """

    reps: int = 2000
    rounds: int = 5
    warmup: int = 300
    scenario_seconds: float | None = None
    pink_reps: int = 400
    served_seconds: float = 8.0
    viewer_counts: tuple[int, ...] = SCALE_COUNTS
    served_rate: float = RATE_SERVED
    served_fill: bool = True
    browser_seconds: float = 30.0
    browser_throttle: float = 6.0
    ghost_sets: tuple[tuple[str, ...], ...] = GHOST_SETS
    recording_counts: tuple[int, ...] = SCALE_RECORDING
    slow_phase: bool = True
    thread_baseline: bool = True
    drag_seconds: float = 10.0
    drag_counts: tuple[int, ...] = (8, 50)

    @classmethod
    def quick(cls) -> BenchConfig:
        """Tiny counts for tests and smoke runs (the figures are noisy)."""
        return cls(reps=60, rounds=2, warmup=20, scenario_seconds=0.3, pink_reps=20,
                   served_seconds=0.4, served_fill=False, browser_seconds=0.0,
                   viewer_counts=VIEWER_COUNTS, recording_counts=(max(VIEWER_COUNTS),),
                   slow_phase=False, thread_baseline=False, drag_seconds=0.5,
                   drag_counts=(1,))


# ------------------------------------------------------------------------------- driver


def _targets(report: dict[str, Any]) -> list[dict[str, Any]]:
    """The targets (issues 5, 17, 23, 24) against the measured figures (medians)."""
    rows = report["rows"]
    out: list[dict[str, Any]] = []

    def add(name: str, target: str, value: float | None, met: bool | None) -> None:
        out.append({"name": name, "target": target, "value": value, "met": met})

    ctrl = rows["controller_step"]["ratio_median"]
    add("controller step / floor", "<= 10x (stretch 3x)", ctrl, ctrl <= 10.0)
    if "pink" in rows:
        speedup = rows["pink"]["median_us"] / rows["controller_step"]["median_us"]
        add("pink / controller step", ">= 20x", speedup, speedup >= 20.0)
    else:
        add("pink / controller step", ">= 20x", None, None)
    rec = rows["loop_step_recording"]["ratio_median"]
    add("loop step with recording / floor", "<= 25x", rec, rec <= 25.0)
    sc = next(s for s in report["scenario"] if s["recording"])
    add("scenario 1 kHz with recording, x real time", ">= 30x", sc["realtime_factor"],
        sc["realtime_factor"] >= 30.0)
    bare = next(s for s in report["scenario"] if not s["recording"])
    cost = sc["wall_seconds"] / bare["wall_seconds"]  # issue 24: recording costs the loop little
    add("scenario 1 kHz, recording / not, wall time", "<= 1.3x", cost, cost <= 1.3)
    served = [p for p in report["served"] if p["viewers"] == max(VIEWER_COUNTS)
              and p.get("loop_process", True) and not p.get("slow_viewers")
              and not p.get("ghosts")]
    for p in served:
        what = f"served {p['rate_target']:.0f} Hz, {p['viewers']} viewers" + (
            ", recording" if p.get("recording") else "")
        add(f"{what}: on time", ">= 99 %",
            p["on_time_fraction"], p["on_time_fraction"] >= 0.99)
        add(f"{what}: period error p99",
            "< 1 ms", p["period_error_p99_ms"], p["period_error_p99_ms"] < 1.0)
    return out + scale_targets(report["served"]) + drag_targets(report.get("drag", []))


def _machine() -> dict[str, Any]:
    """What the report says of the machine and the versions."""
    import pinocchio as pin

    from mmteleop._version import __version__

    return {"python": platform.python_version(), "platform": platform.platform(),
            "cpus": os.cpu_count(), "numpy": np.__version__, "pinocchio": pin.__version__,
            "mmteleop": __version__, "timer_overhead_ns": timer_overhead_ns()}


def run_bench(config: BenchConfig | None = None, *, served: bool = True,
              progress: Callable[[str], None] | None = None,
              phases: ServedPhases | None = None) -> dict[str, Any]:
    """Run every measurement once and return the report (JSON-serialisable).

    Args:
        config: Repetition counts; defaults to the full run.
        served: Include the served-loop measurement (section 6).
        progress: Called with a short line before each section (e.g. ``print``).
        phases: The served phases (needed with ``served``).

    Returns:
        ``{"machine", "config", "rows", "scenario", "pink", "served", "browser", "targets"}``;
        every row has ``median_us``, ``p99_us`` and ``ratio_median`` / ``ratio_p99``
        (figure / floor median).
    """
    from mmteleop.io import open_recorder
    from mmteleop.sim.simulation import Simulation

    if served and phases is None:
        raise UsageError("served phases need phases=mmteleop_app.entries.served_phases()")
    cfg = config or BenchConfig()
    say = progress or (lambda _line: None)
    report: dict[str, Any] = {
        "machine": _machine(),
        "config": dataclasses.asdict(cfg),
    }
    with tempfile.TemporaryDirectory(prefix="mmteleop-bench-") as tmp:
        folder = Path(tmp)
        say("micro-benchmarks (floor, controller, loop step)")
        with open_recorder(folder / "micro.mcap", Simulation().metadata()) as rec:
            cases: dict[str, Factory] = micro_cases(rec)
            pink, pink_note = pink_cases()
            if pink is not None:
                say(f"  with {pink_note}")
            samples = interleaved(cases, cfg.reps, cfg.rounds, cfg.warmup)
            if pink is not None:
                samples.update(interleaved(
                    {"floor_pink": cases["floor"], **pink},
                    cfg.pink_reps, cfg.rounds, max(5, cfg.warmup // 10)))
        report["recorder_throttled_writes"] = rec.n_throttled
        floor = summarise_ns(samples["floor"])
        rows: dict[str, dict[str, Any]] = {}
        labels = {**MICRO_LABELS, **PINK_LABELS}
        for name, label in labels.items():
            if name not in samples:
                continue
            row: dict[str, Any] = dict(summarise_ns(samples[name]))
            row["label"] = label
            row["ratio_median"] = row["median_us"] / floor["median_us"]
            row["ratio_p99"] = row["p99_us"] / floor["median_us"]
            rows[name] = row
        if "floor_pink" in samples:
            # The floor measured again interleaved with pink, to check the run was steady.
            report["floor_during_pink_us"] = summarise_ns(samples["floor_pink"])["median_us"]
        report["rows"] = rows
        report["pink"] = {"available": pink is not None, "note": pink_note}
        if pink is not None:
            report["pink"]["speedup_vs_controller_step"] = (
                rows["pink"]["median_us"] / rows["controller_step"]["median_us"])
            report["pink"]["speedup_nolimits_vs_controller_step"] = (
                rows["pink_nolimits"]["median_us"] / rows["controller_step"]["median_us"])
        say("headless paper scenario at 1 kHz (without, with recording)")
        scen = [scenario_run(cfg.scenario_seconds, rec_on, folder) for rec_on in (False, True)]
        for s in scen:
            s["ratio_median"] = s["median_us"] / floor["median_us"]
            s["ratio_p99"] = s["p99_us"] / floor["median_us"]
        report["scenario"] = scen

    report["served"] = served_section(cfg, floor, say, phases) if phases and served else []
    report["browser"] = browser_section(cfg, say, phases) if phases and served else []
    report["drag"] = drag_section(cfg, say, phases) if phases and served else []
    report["targets"] = _targets(report) if served else []
    return report


def _ghost_line(p: dict[str, Any]) -> str:
    """What a served phase with ghosts did with them, and its whole tick's time."""
    steps = ", ".join(f"{u:.0f}" for u in p["ghost_step_us"])
    return (f"  {', '.join(p['ghosts'])}: ghosts at {p['ghost_rate']:.0f} Hz (every "
            f"{p['ghost_stride']} steps), a ghost step {steps} us; whole tick median "
            f"{p['tick_median_us']:.1f} us, p99 {p['tick_p99_us']:.1f} us")


def format_report(report: dict[str, Any]) -> str:
    """The report as plain-text tables (what ``mmteleop bench`` prints)."""
    m = report["machine"]
    lines = [
        f"mmteleop {m['mmteleop']} bench: Python {m['python']}, numpy {m['numpy']}, "
        f"Pinocchio {m['pinocchio']}, {m['cpus']} CPUs, timer overhead "
        f"{m['timer_overhead_ns']:.0f} ns",
        "",
        f"{'figure':<66} {'median':>9} {'p99':>9} {'x floor':>8} {'p99/fl':>7}",
        f"{'':<66} {'[us]':>9} {'[us]':>9} {'median':>8} {'':>7}",
    ]
    rows = report["rows"]
    for r in rows.values():
        lines.append(f"{r['label']:<66} {r['median_us']:9.1f} {r['p99_us']:9.1f} "
                     f"{r['ratio_median']:8.1f} {r['ratio_p99']:7.1f}")
    pink = report["pink"]
    if pink["available"]:
        lines.append(f"  pink is {pink['speedup_vs_controller_step']:.1f}x slower than the "
                     f"controller step ({pink['speedup_nolimits_vs_controller_step']:.1f}x "
                     f"without limits); {pink['note']}")
    else:
        lines.append(f"  pink row skipped: {pink['note']}")
    lines += ["", f"{'scenario (paper, 1 kHz)':<32} {'x real time':>11} {'1-s chunks':>16} "
              f"{'step med':>9} {'p99':>8} {'x floor':>8} {'p99/fl':>7}",
              f"{'':<32} {'overall':>11} {'median / p1':>16} {'[us]':>9} {'[us]':>8}"]
    for s in report["scenario"]:
        name = f"{s['sim_seconds']:g} s simulated, " + ("recording" if s["recording"]
                                                       else "no recording")
        chunks = ("-" if s["realtime_factor_chunk_median"] is None else
                  f"{s['realtime_factor_chunk_median']:.1f} / {s['realtime_factor_chunk_p1']:.1f}")
        lines.append(f"{name:<32} {s['realtime_factor']:11.1f} {chunks:>16} "
                     f"{s['median_us']:9.1f} {s['p99_us']:8.1f} {s['ratio_median']:8.1f} "
                     f"{s['ratio_p99']:7.1f}")
    if report["served"]:
        lines += ["", f"{'served loop':<34} {'rate':>8} {'on time':>8} {'period err':>11} "
                  f"{'step med':>9} {'p99':>8} {'x floor':>8} {'RSS before':>11} {'after':>7}",
                  f"{'':<34} {'[Hz]':>8} {'':>8} {'p99 [ms]':>11} {'[us]':>9} {'[us]':>8} "
                  f"{'median':>8} {'[MB]':>11} {'[MB]':>7}"]
        for p in report["served"]:
            name = _served_name(p)
            lines.append(f"{name:<34} {p['rate_achieved']:8.1f} "
                         f"{100 * p['on_time_fraction']:7.2f}% {p['period_error_p99_ms']:11.3f} "
                         f"{p['step_median_us']:9.1f} {p['step_p99_us']:8.1f} "
                         f"{p['ratio_median']:8.1f} {p['rss_before_mb']:11.1f} "
                         f"{p['rss_after_mb']:7.1f}")
        lines += _bytes_lines(report["served"])
        lines += scale_lines(report["served"])
        lines += [_ghost_line(p) for p in report["served"] if p.get("ghosts")]
    lines += _browser_lines(report.get("browser", []))
    lines += drag_lines(report.get("drag", []))
    if report["targets"]:
        lines += ["", f"{'target (issues 5, 17, 23, 24)':<52} {'goal':>20} "
                  f"{'measured':>10}  status"]
        for t in report["targets"]:
            value = "-" if t["value"] is None else f"{t['value']:.3g}"
            status = {True: "met", False: "MISSED", None: "n/a"}[t["met"]]
            lines.append(f"{t['name']:<52} {t['target']:>20} {value:>10}  {status}")
    return "\n".join(lines)


def _served_name(p: dict[str, Any]) -> str:
    """A served phase's row name: rate, viewers (counted), recording, ghosts, a slow
    viewer, the loop on the page's thread."""
    name = f"{p['rate_target']:.0f} Hz, {p['viewers']} viewers"
    if p["viewers"]:
        name += f" ({p['viewers_counted']})"
    if p.get("recording"):
        name += ", rec"
    if p.get("ghosts"):
        name += f", {len(p['ghosts'])} ghost" + ("s" if len(p["ghosts"]) > 1 else "")
    if p.get("slow_viewers"):
        name += ", 1 slow"
    if not p.get("loop_process", True):
        name += ", thread"
    return name


def _bytes_lines(served: Sequence[dict[str, Any]]) -> list[str]:
    lines = ["", f"{'bytes per viewer':<34} {'total':>8} {'scene':>8} {'plots':>8} "
             f"{'other':>8} {'display':>8}", f"{'':<34} {'[kB/s]':>8} {'[kB/s]':>8} "
             f"{'[kB/s]':>8} {'[kB/s]':>8} {'[fps]':>8}"]
    for p in served:
        if not p["viewers"]:
            continue
        kinds = p.get("bytes_per_viewer_per_s_by_kind", {})
        name = _served_name(p).replace(f" ({p['viewers_counted']})", "")
        lines.append(f"{name:<34} {p['bytes_received_per_viewer_per_s'] / 1e3:8.1f} "
                     + " ".join(f"{kinds.get(k, 0.0) / 1e3:8.1f}"
                                for k in ("scene", "plots", "other"))
                     + f" {p.get('display_frames_per_s', 0.0):8.1f}")
    return lines


def _browser_lines(browser: Sequence[dict[str, Any]]) -> list[str]:
    if not browser:
        return []
    lines = ["", f"{'throttled browser':<27} {'delay':>8} {'p95':>8} {'max':>8} "
             f"{'1st half':>9} {'2nd half':>9} {'frame':>8} {'max':>8} {'held':>6}",
             f"{'':<27} {'med [s]':>8} {'[s]':>8} {'[s]':>8} {'med [s]':>9} {'med [s]':>9} "
             f"{'med [s]':>8} {'[s]':>8} {'':>6}"]

    def f(x: Any) -> str:
        return "-" if x is None else f"{x:.2f}"

    for b in browser:
        name = f"flow control {'on' if b['flow_control'] else 'off'}"
        if not b.get("available"):
            lines.append(f"{name:<27} skipped: {b.get('note', '')}")
            continue
        name += f", {b['throttle']:g}x CPU"
        lines.append(
            f"{name:<27} {f(b['delay_median_s']):>8} {f(b['delay_p95_s']):>8} "
            f"{f(b['delay_max_s']):>8} {f(b['delay_median_first_half_s']):>9} "
            f"{f(b['delay_median_second_half_s']):>9} {f(b['frame_interval_median_s']):>8} "
            f"{f(b['frame_interval_max_s']):>8} {b['held_windows']:>6}")
    return lines


# ------------------------------------------------------------------------ rate sweep


def plot_sweep(phases: Sequence[dict[str, Any]], path: Path) -> Path:
    """Step time and deadlines met vs. control rate, one line per viewer count (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    counts = sorted({p["viewers"] for p in phases})
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4))
    for n in counts:
        ps = sorted((p for p in phases if p["viewers"] == n), key=lambda p: p["rate_target"])
        r = [p["rate_target"] for p in ps]
        (line,) = ax1.plot(r, [p["step_median_us"] for p in ps], "o-",
                           label=f"{n} viewers, median")
        ax1.plot(r, [p["step_p99_us"] for p in ps], "s--", color=line.get_color(),
                 label=f"{n} viewers, p99")
        ax2.plot(r, [100 * p["on_time_fraction"] for p in ps], "o-", color=line.get_color(),
                 label=f"{n} viewers")
    ax1.set_xlabel("control rate [Hz]")
    ax1.set_ylabel("Simulation.step time [us]")
    ax1.set_yscale("log")
    ax1.set_title("step time in the served loop")
    ax1.legend(fontsize=7)
    ax2.set_xlabel("control rate [Hz]")
    ax2.set_ylabel("steps on time [%]")
    ax2.axhline(99.0, color="grey", lw=0.8, ls=":")
    ax2.set_ylim(0, 101)
    ax2.set_title("deadlines met (start within period/4)")
    ax2.legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(json_out: bool = False, quick: bool = False, plot: Path | None = None,
         served: bool = True, phases: ServedPhases | None = None) -> int:
    """What ``mmteleop bench`` does; returns the exit status (``phases``: needed with
    ``served`` or ``plot``)."""
    cfg = BenchConfig.quick() if quick else BenchConfig()
    progress = None if json_out else (lambda line: print(f"... {line}", flush=True))
    report = run_bench(cfg, served=served, progress=progress, phases=phases)
    if plot is not None:
        if phases is None:
            raise UsageError("the sweep of --plot needs the served phases")
        rates = (250.0, 500.0, 1000.0) if quick else (250.0, 500.0, 1000.0, 2000.0)
        report["sweep"] = sweep(rates, cfg.viewer_counts, min(cfg.served_seconds, 2.0),
                                progress, phases=phases)
        plot_sweep(report["sweep"], plot)
        if report["served"]:
            report["scale_plot"] = str(plot_scale(
                report["served"], plot.with_name(f"{plot.stem}-scale{plot.suffix}")))
    if json_out:
        print(json.dumps(report, indent=1, default=_json_default))
    else:
        print(format_report(report))
        if plot is not None:
            print(f"\nplot: {plot}" + (f", {report['scale_plot']}"
                                        if "scale_plot" in report else ""))
    return 0


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, float) and not math.isfinite(value):  # pragma: no cover
        return None
    raise TypeError(f"{type(value).__name__} is not JSON-serializable")
