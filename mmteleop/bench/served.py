"""The bench's phases that serve a page: the app's, handed in by the command line.

They need viser (a :class:`~mmteleop_app.teleop.TeleopApp` with headless viewers, a
throttled Chromium), which the library never imports: ``mmteleop bench`` gets them from
``mmteleop_app.entries.served_phases`` (issue 23, item 7) as a :class:`ServedPhases`
and hands them to :func:`mmteleop.bench.report.run_bench`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from mmteleop.bench.scale import THREAD_COUNTS, thread_section

__all__ = ["ServedPhases", "browser_section", "drag_lines", "drag_section", "drag_targets",
           "served_section", "sweep"]


@dataclass(frozen=True)
class ServedPhases:
    """The bench's phases that serve a page (viser: the app's, handed in by the command
    line, ``mmteleop_app.entries.served_phases``, so that the library never imports it).

    Attributes:
        served_loop: ``mmteleop_app.served_bench.served_loop`` (section 6).
        throttled_browser: ``mmteleop_app.browser_bench.throttled_browser`` (section 7).
        drag_lag: ``mmteleop_app.drag_bench.drag_lag`` (section 8; None: skipped).
    """

    served_loop: Callable[..., list[dict[str, Any]]]
    throttled_browser: Callable[..., dict[str, Any]]
    drag_lag: Callable[..., list[dict[str, Any]]] | None = None


def served_section(cfg: Any, floor: dict[str, float],
                    say: Callable[[str], None], app: ServedPhases) -> list[dict[str, Any]]:
    """Section 6 (``cfg``: a :class:`~mmteleop.bench.report.BenchConfig`): the served
    phases, with their step times as ratios to the floor median."""
    served_loop = app.served_loop
    say(f"served loop at {cfg.served_rate:g} Hz in its own process with "
        f"{list(cfg.viewer_counts)} viewers and {list(cfg.recording_counts)} recording, "
        f"{cfg.served_seconds:g} s each"
        + (" after 20 s to fill the plots (several minutes)" if cfg.served_fill else ""))
    from mmteleop.control.controllers import pink_available

    ghost_sets = [tuple(n if n != "pink" or pink_available() else "unweighted" for n in s)
                  for s in cfg.ghost_sets]
    phases = served_loop(cfg.served_rate, cfg.viewer_counts, cfg.served_seconds,
                         recording_phase=True, fill_history=cfg.served_fill,
                         ghost_sets=ghost_sets, recording_counts=cfg.recording_counts,
                         slow_phase=cfg.slow_phase)
    if cfg.thread_baseline:
        say(f"the same with the loop on the page's thread: {list(THREAD_COUNTS)} viewers")
        phases += thread_section(cfg.served_rate, cfg.served_seconds, cfg.served_fill,
                                 served_loop)
    for p in phases:
        p["ratio_median"] = p["step_median_us"] / floor["median_us"]
        p["ratio_p99"] = p["step_p99_us"] / floor["median_us"]
    return phases


def browser_section(cfg: Any, say: Callable[[str], None],
                     phases: ServedPhases) -> list[dict[str, Any]]:
    """Section 7 (``cfg`` as :func:`served_section`): one throttled browser with and
    without display flow control."""
    if cfg.browser_seconds <= 0:
        return []
    throttled_browser = phases.throttled_browser

    out = []
    for flow in (True, False):
        say(f"throttled browser ({cfg.browser_throttle:g}x CPU), flow control "
            f"{'on' if flow else 'off'}, {cfg.browser_seconds:g} s after it settles")
        out.append(throttled_browser(cfg.browser_seconds, cfg.browser_throttle,
                                     flow_control=flow, rate=cfg.served_rate))
    return out

def sweep(rates: Sequence[float], viewer_counts: Sequence[int], seconds: float,
          progress: Callable[[str], None] | None = None, *,
          phases: ServedPhases) -> list[dict[str, Any]]:
    """Served-loop phases at several control rates (for the plot of docs/performance.md)."""
    served_loop = phases.served_loop
    out: list[dict[str, Any]] = []
    for rate in rates:
        if progress is not None:
            progress(f"sweep: {rate:g} Hz")
        out.extend(served_loop(rate, viewer_counts, seconds, fill_history=False))
    return out


def drag_section(cfg: Any, say: Callable[[str], None], app: ServedPhases
                 ) -> list[dict[str, Any]]:
    """Section 8 (``cfg`` as :func:`served_section`): viser's event-loop lag while the
    operator drags the gizmo at 60 Hz over the websocket, with ``cfg.drag_counts``
    viewers, and the viewers' updates, against the same motion set by the page's own
    thread (issue 23, item 2)."""
    if cfg.drag_seconds <= 0 or app.drag_lag is None:
        return []
    say(f"event-loop lag during a 60-Hz gizmo drag: {list(cfg.drag_counts)} viewers, "
        f"{cfg.drag_seconds:g} s moved by the page, then dragged")
    return app.drag_lag(cfg.served_rate, cfg.drag_counts, cfg.drag_seconds)


def drag_lines(drag: Sequence[dict[str, Any]]) -> list[str]:
    """The drag section's rows for the text report."""
    if not drag:
        return []
    lines = ["", f"{'event loop during a 60-Hz drag':<34} {'lag p50':>8} {'p99':>8} "
             f"{'max':>8} {'updates/viewer/s':>17} {'drag sent':>10} {'on time':>8}",
             f"{'':<34} {'[ms]':>8} {'[ms]':>8} {'[ms]':>8} {'min / median':>17}"]
    for p in drag:
        name = f"{p['viewers']} viewers, " + ("operator drags" if p["drag"]
                                              else "page moves target")
        lines.append(f"{name:<34} {p['lag_p50_ms']:8.2f} {p['lag_p99_ms']:8.2f} "
                     f"{p['lag_max_ms']:8.2f} {p['updates_per_s_min']:8.1f} / "
                     f"{p['updates_per_s_median']:6.1f} {p['drag_updates_sent']:10d} "
                     f"{100 * p['on_time_fraction']:7.2f}%")
    return lines


def drag_targets(drag: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Issue 23's targets: event-loop lag p99 < 2 ms while dragging, and with the most
    viewers the drag costs them < 10 % of their updates (min over viewers)."""
    out: list[dict[str, Any]] = []
    for p in drag:
        if p["drag"]:
            out.append({"name": f"event-loop lag p99, drag, {p['viewers']} viewers [ms]",
                        "target": "< 2 ms", "value": p["lag_p99_ms"],
                        "met": p["lag_p99_ms"] < 2.0})
    most = max((p["viewers"] for p in drag), default=0)
    pair = {p["drag"]: p for p in drag if p["viewers"] == most}
    if len(pair) == 2 and pair[False]["updates_per_s_min"] > 0:
        kept = pair[True]["updates_per_s_min"] / pair[False]["updates_per_s_min"]
        out.append({"name": f"updates kept during a drag, {most} viewers", "target": ">= 90 %",
                    "value": kept, "met": kept >= 0.9})
    return out
