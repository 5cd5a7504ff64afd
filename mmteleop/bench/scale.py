"""The lecture-hall figures of ``mmteleop bench`` (issues 17, 24): the served loop with 0
to 100 viewers, the loop in a process of its own as ``mmteleop serve`` runs it, against the
loop on a thread of the page's process, in one run.

Adds to section 6 of :mod:`mmteleop.bench.report`: the CPU of each process (page, loop,
viewers), the loop process's memory, the scene updates each viewer got per second,
one phase with a slow viewer among 8, the targets of issue 17 and a plot against the
number of viewers. Imports neither viser nor the app (:mod:`mmteleop_app.served_bench`
is imported where it runs).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

SCALE_COUNTS = (0, 1, 8, 25, 50, 100)
"""Viewer counts of the full run's served phases."""
UPDATE_TARGETS = {50: 15.0, 100: 8.0}
"""Issue 24's scene updates per viewer and second (min over viewers), by viewer count
(issue 17 asked 10 of 50 viewers)."""
SCALE_RECORDING = (8, 50)
"""Viewer counts repeated with the session recorded (full run)."""
THREAD_COUNTS = (8,)
"""Viewer counts of the comparison with the loop on the page's thread (full run)."""


def thread_section(rate: float, seconds: float, fill: bool,
                   served_loop: Callable[..., list[dict[str, Any]]]) -> list[dict[str, Any]]:
    """The comparison phases: the loop on a thread of the page's process (``mmteleop
    serve --loop-thread``), :data:`THREAD_COUNTS` viewers, with and without recording
    (``served_loop``: the app's, :class:`~mmteleop.bench.served.ServedPhases`)."""
    return served_loop(rate, THREAD_COUNTS, seconds, recording_phase=True,
                       fill_history=fill, process=False, recording_counts=THREAD_COUNTS)


def _name(p: dict[str, Any]) -> str:
    name = f"{p['viewers']} viewers"
    if p.get("slow_viewers"):
        name += f" ({p['slow_viewers']} slow)"
    if p.get("recording"):
        name += ", rec"
    if p.get("ghosts"):
        name += f", {len(p['ghosts'])} ghost" + ("s" if len(p["ghosts"]) > 1 else "")
    return name + ("" if p.get("loop_process", False) else ", loop thread")


def cpu_per_update_ms(p: dict[str, Any]) -> float:
    """The page's CPU per viewer per scene update of a served phase [ms of a core]:
    its CPU over the updates all its (fast) viewers got (0 without viewers); the
    figure issue 24 halves, less dependent on what else the machine runs than the
    updates themselves."""
    fast = p["viewers"] - p.get("slow_viewers", 0)
    updates = fast * p.get("updates_per_s_median", 0.0)
    return 1e3 * p.get("cpu_page", 0.0) / updates if updates > 0 else 0.0


def scale_lines(served: Sequence[dict[str, Any]]) -> list[str]:
    """The processes' table: on time, period error, CPU of each process [% of a core],
    the loop process's RSS, the scene updates per viewer and second and the page's CPU
    per viewer update (:func:`cpu_per_update_ms`)."""
    lines = ["", f"{'processes (1 kHz)':<32} {'on time':>8} {'p99 err':>8} {'CPU page':>9} "
             f"{'loop':>6} {'viewers':>8} {'loop RSS':>9} {'updates/s':>10} {'':>6} "
             f"{'page CPU':>9}",
             f"{'':<32} {'':>8} {'[ms]':>8} {'[%]':>9} {'[%]':>6} {'[%]':>8} {'[MB]':>9} "
             f"{'min':>10} {'median':>6} {'/update':>9}",
             f"{'':<32} {'':>8} {'':>8} {'':>9} {'':>6} {'':>8} {'':>9} {'':>10} {'':>6} "
             f"{'[ms]':>9}"]
    for p in served:
        if p.get("ghosts"):
            continue
        lines.append(
            f"{_name(p):<32} {100 * p['on_time_fraction']:7.2f}% "
            f"{p['period_error_p99_ms']:8.3f} {100 * p.get('cpu_page', 0.0):9.0f} "
            f"{100 * p.get('cpu_loop', 0.0):6.0f} {100 * p.get('cpu_viewers', 0.0):8.0f} "
            f"{p.get('loop_rss_mb', 0.0):9.1f} {p.get('updates_per_s_min', 0.0):10.1f} "
            f"{p.get('updates_per_s_median', 0.0):6.1f} {cpu_per_update_ms(p):9.3f}")
    return lines


def scale_targets(served: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Issue 17's targets against the served phases of the loop in its own process."""
    out: list[dict[str, Any]] = []

    def phase(n: int, recording: bool = False) -> dict[str, Any] | None:
        return next((p for p in served if p["viewers"] == n and not p.get("ghosts")
                     and not p.get("slow_viewers") and p.get("loop_process")
                     and bool(p.get("recording")) == recording), None)

    def add(name: str, target: str, value: float | None, met: bool | None) -> None:
        out.append({"name": name, "target": target, "value": value, "met": met})

    for n, on_time, p99 in ((8, 0.999, 0.1), (50, 0.995, None), (100, 0.995, None)):
        for rec in (False, True):
            p = phase(n, rec)
            if p is None:
                continue
            what = f"loop process, {n} viewers" + (", recording" if rec else "")
            add(f"{what}: on time", f">= {100 * on_time:g} %", p["on_time_fraction"],
                p["on_time_fraction"] >= on_time)
            if p99 is not None:
                add(f"{what}: period error p99", f"< {p99:g} ms", p["period_error_p99_ms"],
                    p["period_error_p99_ms"] < p99)
            if n in UPDATE_TARGETS:
                goal = UPDATE_TARGETS[n]
                add(f"{what}: updates per viewer", f">= {goal:g} /s", p["updates_per_s_min"],
                    p["updates_per_s_min"] >= goal)
    for p in served:
        if p["viewers"] and not p.get("ghosts"):
            add(f"{_name(p)}: bytes per viewer", "<= 100 kB/s",
                p["bytes_received_per_viewer_per_s"] / 1e3,
                p["bytes_received_per_viewer_per_s"] <= 100e3)
    return out


def plot_scale(served: Sequence[dict[str, Any]], path: Path) -> Path:
    """On time, period error, CPU of each process and bytes per viewer against the
    number of viewers (PNG), the loop process and the loop thread side by side."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 4, figsize=(16, 3.8))
    groups = (("loop process", True, False, "o-"), ("loop process, rec", True, True, "s--"),
              ("loop thread", False, False, "^:"), ("loop thread, rec", False, True, "v:"))
    for label, process, rec, style in groups:
        ps = sorted((p for p in served if bool(p.get("loop_process")) == process
                     and bool(p.get("recording")) == rec and not p.get("ghosts")
                     and not p.get("slow_viewers")), key=lambda p: p["viewers"])
        if not ps:
            continue
        n = [p["viewers"] for p in ps]
        axes[0].plot(n, [100 * p["on_time_fraction"] for p in ps], style, label=label)
        axes[1].plot(n, [p["period_error_p99_ms"] for p in ps], style, label=label)
        if process and not rec:
            for key, what in (("cpu_page", "page"), ("cpu_loop", "loop"),
                              ("cpu_viewers", "viewers")):
                axes[2].plot(n, [100 * p.get(key, 0.0) for p in ps], "o-", label=what)
            axes[3].plot(n, [p["bytes_received_per_viewer_per_s"] / 1e3 for p in ps], "o-",
                         label="total")
            axes[3].plot(n, [p["bytes_per_viewer_per_s_by_kind"]["scene"] / 1e3 for p in ps],
                         "s--", label="scene")
            axes[3].plot(n, [p["bytes_per_viewer_per_s_by_kind"]["plots"] / 1e3 for p in ps],
                         "^:", label="plots")
    titles = ("steps on time [%]", "period error p99 [ms]",
              "CPU per process [% of a core] (loop process)", "bytes per viewer [kB/s]")
    for ax, title in zip(axes, titles, strict=True):
        ax.set_xlabel("viewers")
        ax.set_title(title, fontsize=9)
        ax.legend(fontsize=7)
    axes[0].axhline(99.9, color="grey", lw=0.8, ls=":")
    axes[1].axhline(0.1, color="grey", lw=0.8, ls=":")
    axes[3].axhline(100.0, color="grey", lw=0.8, ls=":")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
