"""Export of recordings: CSV tables and PNG figures in the style of the paper's Figs. 4-7.

matplotlib is imported inside :func:`export_plots` only, so importing this module is cheap.
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from mmteleop.exceptions import RecordingError
from mmteleop.io.atomic import atomic_output
from mmteleop.io.recording import Recording
from mmteleop.state import StepState
from mmteleop.state_fields import StateColumns, columns_of, layout

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

def csv_columns(n_joints: int = 8, state_class: type[StepState] = StepState
                ) -> tuple[str, ...]:
    """The CSV header for a robot of ``n_joints`` section joints (8: :data:`CSV_COLUMNS`):
    the CSV columns of the state's field table (:mod:`mmteleop.state_fields`)."""
    return layout(state_class).csv_columns(n_joints)


CSV_COLUMNS: tuple[str, ...] = csv_columns(8)
"""Header of :func:`export_csv` for the embedded robot (8 joints); quaternions are
``(w, x, y, z)`` as in :class:`StepState`."""

PLOT_FILES: tuple[str, ...] = (
    "position_errors.png",
    "platform_velocities.png",
    "arm_joint_velocities.png",
    "orientation_errors.png",
    "overview.png",
)
"""File names written by :func:`export_plots`, in order."""


def export_csv(recording: Recording, out: str | Path) -> Path:
    """Write the states of ``recording`` as a CSV table, one row per step.

    Numbers are written with full precision (``repr``), so they parse back to the same floats.

    Args:
        recording: The recording to export.
        out: The CSV file to write (replaced, a symbolic link too: never written
            through; :func:`~mmteleop.io.atomic.atomic_output`); its folder must exist.

    Returns:
        The path written.

    Raises:
        RecordingError: the file cannot be written (no partial file is left).
    """
    out = Path(out)
    try:
        with atomic_output(out, "CSV", error=RecordingError) as tmp, \
                open(tmp, "w", newline="", encoding="utf-8") as f:
            writer = csv.writer(f)
            states = recording.states
            table = layout(type(states[0]) if states else StepState)
            writer.writerow(csv_columns(len(states[0].q), type(states[0])) if states
                            else CSV_COLUMNS)
            for state in states:
                writer.writerow([repr(float(v)) for v in table.csv_row(state)])
    except OSError as exc:
        raise RecordingError(f"cannot write {out}: {exc.strerror or exc}") from None
    return out


# ---------------------------------------------------------------------- plots

_DPI = 120
_SINGLE_SIZE = (9.0, 5.0)
"""Size [in] of the single figures: 1080 x 600 px at the default dpi."""
_OVERVIEW_SIZE = (10.0, 12.5)
"""Size [in] of the overview figure: 1200 x 1500 px at the default dpi."""
_EPS_LEVELS = 20
"""The ε background shading is quantised to this many grey levels."""
_EPS_SHADE = "0.35"
_EPS_MAX_ALPHA = 0.35
_EPS_SHADE_LABEL = "shade: ε (dark = 1)"
_AXIS_COLORS = ("tab:red", "tab:green", "tab:blue")


class _Series(StateColumns):
    """The recorded signals as arrays, one row per step: every number and vector field
    of the state's table (``s.e_p``: (n, 3))."""

    @classmethod
    def of(cls, states: Sequence[StepState]) -> _Series:
        return cls(columns_of(states, layout(type(states[0])).numeric()))


def _shade_eps(ax: Axes, t: np.ndarray, eps: np.ndarray) -> None:
    """Grey background whose darkness follows ε (white: ε = 0, darkest: ε = 1)."""
    from matplotlib.collections import PolyCollection

    if len(t) < 2:
        return
    level = np.rint(np.clip(np.nan_to_num(eps), 0.0, 1.0) * _EPS_LEVELS).astype(int)
    starts = np.flatnonzero(np.r_[True, level[1:] != level[:-1]])
    ends = np.r_[starts[1:], len(t) - 1]
    for lvl in np.unique(level[starts]):
        if lvl == 0:
            continue
        verts = [
            [(t[a], 0.0), (t[b], 0.0), (t[b], 1.0), (t[a], 1.0)]
            for a, b in zip(starts, ends, strict=True)
            if level[a] == lvl
        ]
        coll = PolyCollection(
            verts,
            facecolors=_EPS_SHADE,
            edgecolors="none",
            alpha=_EPS_MAX_ALPHA * lvl / _EPS_LEVELS,
            transform=ax.get_xaxis_transform(),
            zorder=0,
        )
        ax.add_collection(coll, autolim=False)


def _eps_legend_handle() -> Any:
    from matplotlib.patches import Patch

    return Patch(
        facecolor=_EPS_SHADE, alpha=_EPS_MAX_ALPHA, edgecolor="none", label=_EPS_SHADE_LABEL
    )


def _finish_axes(ax: Axes, ylabel: str) -> None:
    """Grid and y label."""
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.4)


def _legend(ax: Axes, *, explain_eps: bool) -> None:
    """Legend outside on the right, optionally with an entry explaining the ε shade."""
    handles, labels = ax.get_legend_handles_labels()
    if explain_eps:
        handles.append(_eps_legend_handle())
        labels.append(_EPS_SHADE_LABEL)
    ax.legend(handles, labels, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=9)


def _plot_eps_strip(ax: Axes, s: _Series) -> None:
    """The ε(t) trace on its own small axis, 0 = platform only, 1 = arm only.

    The velocity-limit scale (1 = unscaled, see docs/beyond-the-paper.md) shares the axis.
    """
    _shade_eps(ax, s.t, s.eps)
    ax.plot(s.t, s.eps, color="black", lw=1.4, label="ε")
    ax.plot(s.t, s.velocity_scale, color="tab:purple", lw=1.2, ls="--",
            label="velocity scale")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8.5)
    ax.set_ylim(-0.1, 1.1)
    ax.set_yticks([0.0, 0.5, 1.0])
    ax.set_ylabel("ε [–]")
    ax.set_xlabel("time t [s]")
    ax.grid(True, alpha=0.4)
    ax.text(
        1.01,
        0.0,
        "ε = 0: platform only\nε = 1: arm only",
        transform=ax.transAxes,
        fontsize=8.5,
        va="bottom",
        ha="left",
    )


def _plot_position_errors(ax: Axes, s: _Series) -> None:
    _shade_eps(ax, s.t, s.eps)
    for i, axis in enumerate("xyz"):
        ax.plot(s.t, s.e_p[:, i], color=_AXIS_COLORS[i], lw=1.3, label=f"$e_{{p,{axis}}}$")
    _finish_axes(ax, "position error [m]")


def _plot_platform_velocities(ax: Axes, s: _Series) -> None:
    _shade_eps(ax, s.t, s.eps)
    ax.plot(s.t, s.v_x, color="tab:blue", lw=1.3, label="$v_x$ [m/s]")
    ax.plot(s.t, s.omega, color="tab:orange", lw=1.3, label="$\\omega$ [rad/s]")
    if np.any(s.v_y != 0.0):
        ax.plot(s.t, s.v_y, color="tab:purple", lw=1.0, ls="--", label="$v_y$ slip [m/s]")
    _finish_axes(ax, "velocity [m/s], [rad/s]")


def _plot_arm_joint_velocities(ax: Axes, s: _Series) -> None:
    _shade_eps(ax, s.t, s.eps)
    colors = ("tab:blue", "tab:orange", "tab:green", "tab:red")
    for j in range(s.dq.shape[1]):
        ax.plot(
            s.t,
            s.dq[:, j],
            color=colors[j % 4],
            ls="-" if j < 4 else "--",
            lw=1.2,
            label=f"$\\dot q_{{{j + 1}}}$",
        )
    _finish_axes(ax, "joint velocity [rad/s]")


def _plot_orientation_errors(ax: Axes, s: _Series) -> None:
    _shade_eps(ax, s.t, s.eps)
    for i, axis in enumerate("xyz"):
        ax.plot(s.t, s.e_o[:, i], color=_AXIS_COLORS[i], lw=1.3, label=f"$e_{{o,{axis}}}$")
    norm = np.linalg.norm(s.e_o, axis=1)
    ax.plot(s.t, norm, color="black", lw=1.3, ls="--", label="$\\|e_v\\|$")
    _finish_axes(ax, "quaternion error $e_v$ [–]")


_PANELS = (
    ("position_errors.png", "Position errors $e_p = x_{rd} - x_r$", _plot_position_errors),
    ("platform_velocities.png", "Platform velocities", _plot_platform_velocities),
    ("arm_joint_velocities.png", "Arm joint velocities", _plot_arm_joint_velocities),
    (
        "orientation_errors.png",
        "Orientation errors (quaternion vector part $e_v$)",
        _plot_orientation_errors,
    ),
)


def _new_figure(size: tuple[float, float], dpi: int) -> Figure:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, dpi=dpi, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _mark_single_step(fig: Figure, s: _Series) -> None:
    """With a single step there are no line segments: draw markers instead."""
    if len(s.t) == 1:
        for ax in fig.axes:
            for line in ax.get_lines():
                line.set_marker("o")


def _time_limits(ax: Axes, s: _Series) -> None:
    """Time axis from the first step to the end of the last one (one median step after it)."""
    if len(s.t) >= 2 and s.t[-1] > s.t[0]:
        dt = float(np.median(np.diff(s.t)))
        ax.set_xlim(s.t[0], s.t[-1] + max(dt, 0.0))


def _save_png(fig: Any, path: Path, dpi: int) -> None:
    """``fig`` as a PNG at ``path``, written to a temporary name and renamed over it."""
    with atomic_output(path, "plot", error=RecordingError) as tmp:
        fig.savefig(tmp, dpi=dpi, format="png")


def export_plots(recording: Recording, out_dir: str | Path, *, dpi: int = _DPI) -> list[Path]:
    """Draw the recording as PNG figures like the paper's Figs. 4-7, plus an overview.

    Writes :data:`PLOT_FILES` into ``out_dir``: position errors, platform velocities, arm joint
    velocities, orientation errors (each with an ε(t) strip below and the ε timeline as grey
    background, darker for larger ε) and ``overview.png`` with the four panels and ε stacked
    on a shared time axis.

    Args:
        recording: The recording to draw; needs at least one state.
        out_dir: Folder for the PNG files; created if needed. Existing files (and
            symbolic links) are replaced, never written through.
        dpi: Resolution; single figures are 9 x 5 in, the overview 10 x 12.5 in.

    Returns:
        The paths written, in :data:`PLOT_FILES` order.

    Raises:
        RecordingError: the recording has no states, or the files cannot be written.
    """
    if not recording.states:
        raise RecordingError(f"nothing to plot: {recording.path} has no steps")
    out_dir = Path(out_dir)
    series = _Series.of(recording.states)
    name = recording.path.name
    written: list[Path] = []
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        for filename, title, draw in _PANELS:
            fig = _new_figure(_SINGLE_SIZE, dpi)
            main, strip = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [4.0, 1.0]})
            draw(main, series)
            _legend(main, explain_eps=True)
            main.set_title(f"{title} — {name}", loc="left", fontsize=11)
            main.tick_params(labelbottom=False)
            _plot_eps_strip(strip, series)
            _time_limits(strip, series)
            _mark_single_step(fig, series)
            path = out_dir / filename
            _save_png(fig, path, dpi)
            written.append(path)

        fig = _new_figure(_OVERVIEW_SIZE, dpi)
        axes = fig.subplots(
            5, 1, sharex=True, gridspec_kw={"height_ratios": [3.0, 3.0, 3.0, 3.0, 1.3]}
        )
        for k, (ax, (_, title, draw)) in enumerate(zip(axes[:4], _PANELS, strict=True)):
            draw(ax, series)
            _legend(ax, explain_eps=k == 0)
            ax.set_title(title, loc="left", fontsize=11)
            ax.tick_params(labelbottom=False)
        _plot_eps_strip(axes[4], series)
        _time_limits(axes[4], series)
        _mark_single_step(fig, series)
        fig.suptitle(f"mmteleop run — {name}", fontsize=13)
        path = out_dir / PLOT_FILES[-1]
        _save_png(fig, path, dpi)
        written.append(path)
    except OSError as exc:
        raise RecordingError(f"cannot write plots to {out_dir}: {exc.strerror or exc}") from None
    return written
