"""The texts of the live page's status lines (no viser): role, reach, scenario,
recording and loop statistics, and the recording file names typed in the page."""

from __future__ import annotations

import re
import time
from collections.abc import Sequence
from pathlib import Path

from mmteleop.runtime import LoopStats, ReachCheck, RecordingStatus
from mmteleop.weighting import shares_percent

_FILE_NAME_RE = re.compile(r"[^A-Za-z0-9._-]+")
MAX_FILE_NAME = 120
"""Longest recording file name accepted from the page [characters]."""


def format_bytes(n: int) -> str:
    """``1234567`` -> ``'1.2 MB'``."""
    size = float(n)
    for unit in ("B", "kB", "MB", "GB"):
        if size < 1000.0 or unit == "GB":
            return f"{size:.0f} {unit}" if unit == "B" else f"{size:.1f} {unit}"
        size /= 1000.0
    return f"{n} B"  # pragma: no cover


def sanitize_file_name(name: str, default: str) -> str:
    """A plain ``*.mcap`` file name from browser text: no directories, safe characters."""
    base = Path(str(name).strip().replace("\\", "/")).name
    base = _FILE_NAME_RE.sub("_", base).strip("._")
    if base.endswith(".mcap"):
        base = base[: -len(".mcap")]
    base = base[: MAX_FILE_NAME - len(".mcap")].strip("._")
    if not base:
        base = default
    if not base.endswith(".mcap"):
        base += ".mcap"
    return base


def default_file_name() -> str:
    """``session-YYYYmmdd-HHMMSS.mcap`` at the current local time."""
    return time.strftime("session-%Y%m%d-%H%M%S.mcap")


def is_default_file_name(name: str) -> bool:
    """True for a name :func:`default_file_name` gives (the box was left as offered):
    a recording started then is named after the time it starts, not the time the page
    loaded (issue 25)."""
    return re.fullmatch(r"session-\d{8}-\d{6}\.mcap", name) is not None


def role_text(operator: bool, free: bool, token_required: bool, holder: int | None) -> str:
    """What the Operator folder says to a client (``holder``: the operator's id)."""
    if operator:
        return "**You are the operator.** Drag the gizmo or type a target."
    if free and token_required:
        return ("**Nobody is operating.** Type the operator token and press "
                "*Take control* to drive the robot.")
    if free:
        return "**Nobody is operating.** Press *Take control* to drive the robot."
    return "**Watching**: another browser is operating."


def watching_text(free: bool, holder: int | None) -> str:
    """What a watcher's input pops up: who operates, or how to take control."""
    if free or holder is None:
        return "Nobody is operating: press “Take control” to operate."
    return "Another browser is operating; you are watching."


def reach_text(reach: ReachCheck) -> str:
    """The out-of-reach warning (|e_p| of eq. 18 not shrinking) [m, s]."""
    return (
        f"**Target out of reach**: |e_p| = {reach.error:.3f} m has not shrunk for "
        f"{reach.window:.0f} s (beyond the arm's reach, at a joint limit, or not "
        "reachable with this ε)."
    )


def scenario_text(name: str, elapsed: float, duration: float) -> str:
    """The scenario's progress [s]."""
    return f"Playing *{name}*: {elapsed:.1f} / {duration:.0f} s"


SPLIT_NOTE = (
    "How W(ε) splits the motion between the sections: each one's activation (its "
    "inverse weight, eqs. 9-11, scaled to 0…1) as a share of both."
)
"""What the work split means (the page's tooltip and dim line, README)."""


def activation_text(shares: Sequence[float], activations: Sequence[float],
                    platform_rgb: str = "#1f77b4", arm_rgb: str = "#ff7f0e") -> str:
    """The work split line of the page (HTML): each section's share [%] summing to 100
    (:func:`mmteleop.weighting.section_shares`), a two-colour bar, and the raw
    activations (:func:`mmteleop.weighting.section_activation`) in the tooltip."""
    pp = round(100.0 * shares[0])
    pa = 100 - pp
    tip = (f"Activations: platform {activations[0]:.2f}, arm {activations[1]:.2f} "
           f"(1 = free, 0 = frozen). {SPLIT_NOTE}")
    return (
        f'<div title="{tip}" style="padding:0 0.75em 0.5em;font-size:0.875em">'
        f'Work split: <b style="color:{platform_rgb}">platform {pp} %</b> · '
        f'<b style="color:{arm_rgb}">arm {pa} %</b>'
        '<div style="display:flex;height:0.5em;border-radius:0.25em;overflow:hidden;'
        f'margin:0.25em 0"><div style="width:{pp}%;background:{platform_rgb}"></div>'
        f'<div style="width:{pa}%;background:{arm_rgb}"></div></div>'
        f'<div style="opacity:0.6;font-size:0.85em">Share of the motion each section '
        f"takes (activations {activations[0]:.2f} / {activations[1]:.2f}).</div></div>"
    )


def sections_text(names: Sequence[str], activations: Sequence[float]) -> str:
    """The work split of ``k`` sections (``mmteleop.sections``): each one's share [%]
    summing to 100 (:func:`shares_percent`), the raw activations after it."""
    shares = shares_percent(activations)
    return ("Work split: " + " · ".join(f"**{n} {p} %**" for n, p in zip(names, shares))
            + " (activations " + " / ".join(f"{a:.2f}" for a in activations) + ")")


def recording_text(st: RecordingStatus | None) -> str:
    """The Record folder's status line."""
    if st is None:
        text = "Not recording."
    elif st.active:
        m, s = divmod(st.elapsed, 60.0)
        text = (
            f"**● REC** `{st.path.name}` {int(m):02d}:{s:04.1f} · "
            f"{format_bytes(st.bytes_written)} · {st.n_written} states"
        )
    elif st.error:
        text = (
            f"**Recording stopped** `{st.path.name}`: the {st.n_written} states written "
            f"({format_bytes(st.bytes_written)}) stay readable."
        )
    else:
        text = (
            f"Saved `{st.path.name}`: {st.n_written} states, "
            f"{format_bytes(st.bytes_written)}"
        )
    if st is not None and st.error:
        text += f"\n\n**Recording failed:** {st.error}"
    return text


def loop_health_text(stats: LoopStats) -> str:
    """The loop's punctuality over the recent window, the totals since start in the
    tooltip (Markdown with an HTML ``title``)."""
    tip = (
        f"Since start: {stats.steps} steps; {stats.late_steps} late (began more than a "
        f"quarter period after their deadline); {stats.dropped_steps} deadlines dropped "
        "(the loop fell a whole period behind and skipped them, keeping its clock)."
    )
    window = f"last {stats.recent_s:.0f} s"
    return (
        f'<span title="{tip}">on time **{100.0 * stats.on_time:.1f} %** · dropped '
        f"{100.0 * stats.dropped_share:.1f} % ({window})</span>"
    )


def stats_text(stats: LoopStats, t: float, paused: bool, viewers: int, scheduling: str,
               last_error: str | None) -> str:
    """The Loop folder: simulated time ``t`` [s], achieved rate [Hz], step times [ms],
    steps on time and deadlines dropped over the recent window (totals in the tooltip),
    viewers and how the control thread is scheduled."""
    text = (
        f"t = {t:.2f} s{' (paused)' if paused else ''} · viewers {viewers}  \n"
        f"rate **{stats.rate_achieved:.1f}** / {stats.rate_target:.0f} Hz  \n"
        f"step median {stats.step_median_ms:.3f} ms · p99 {stats.step_p99_ms:.3f} ms  \n"
        f"{loop_health_text(stats)}  \n"
        f"control thread: {scheduling}"
    )
    if last_error:
        text += f"  \n**Step error:** {last_error}"
    return text
