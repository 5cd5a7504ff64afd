"""The texts of the live page's status lines (no viser): role, reach, scenario,
recording and loop statistics, and the recording file names typed in the page."""

from __future__ import annotations

import re
import time
from pathlib import Path

from mmteleop.runtime import LoopStats, ReachCheck, RecordingStatus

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


def role_text(operator: bool, free: bool, token_required: bool, holder: int | None) -> str:
    """What the Operator folder says to a client (``holder``: the operator's id)."""
    if operator:
        return "**You are the operator.** Drag the gizmo or type a target."
    if free and token_required:
        return ("**Nobody is operating.** Type the operator token and press "
                "*Take control* to drive the robot.")
    if free:
        return "**Nobody is operating.** Press *Take control* to drive the robot."
    return f"**Watching** (client {holder} is operating)."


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


def activation_text(platform_percent: int, arm_percent: int) -> str:
    """How active each section is (``section_activation``, eqs. 9-11) [%]."""
    return (f"Active: **platform {platform_percent} %** (blue) · "
            f"**arm {arm_percent} %** (orange)")


def sections_text(names: list[str], percents: list[int]) -> str:
    """How active each of ``k`` sections is (``mmteleop.sections``) [%]; for the two
    sections ``platform``, ``arm`` exactly :func:`activation_text`."""
    if names == ["platform", "arm"]:
        return activation_text(percents[0], percents[1])
    return "Active: " + " · ".join(f"**{n} {p} %**" for n, p in zip(names, percents))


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


def stats_text(stats: LoopStats, t: float, paused: bool, viewers: int, scheduling: str,
               last_error: str | None) -> str:
    """The Loop folder: simulated time ``t`` [s], achieved rate [Hz], step times [ms],
    late and dropped steps, viewers and how the control thread is scheduled."""
    text = (
        f"t = {t:.2f} s{' (paused)' if paused else ''}  \n"
        f"rate **{stats.rate_achieved:.1f}** / {stats.rate_target:.0f} Hz  \n"
        f"step median {stats.step_median_ms:.3f} ms · p99 {stats.step_p99_ms:.3f} ms  \n"
        f"late {stats.late_steps} · dropped {stats.dropped_steps} · "
        f"viewers {viewers}  \n"
        f"control thread: {scheduling}"
    )
    if last_error:
        text += f"  \n**Step error:** {last_error}"
    return text
