"""The compare table (Markdown and CSV) and the overlay figure of ``mmteleop compare``.

matplotlib is imported inside :func:`write_figure` only.
"""

from __future__ import annotations

import csv
import dataclasses
import io
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from mmteleop.compare.metrics import SegmentMetrics
from mmteleop.compare.run import ControllerRun

__all__ = ["markdown_table", "write_csv", "write_figure", "write_markdown"]

_HEADER = (
    "controller", "segment [s]", "ε", "∫\\|e_p\\| [m s]", "∫\\|e_v\\| [s]",
    "final \\|e_p\\| [m]", "final e_z [m]", "final \\|e_v\\|", "platform travel [m]",
    "turning [rad]", "arm travel [rad]", "still section", "its max speed", "exactly still",
)
_COLORS = ("black", "tab:red", "tab:blue", "tab:green", "tab:purple", "tab:orange")


def _cells(r: SegmentMetrics) -> list[str]:
    still = "—" if r.still is None else r.still
    exact = "—" if r.still_exact is None else ("yes" if r.still_exact else "no")
    speed = "—" if r.still is None else f"{r.still_max_speed:.3g}"
    return [
        f"`{r.controller}`", f"{r.t_start:g}–{r.t_end:g}", f"{r.eps:g}", f"{r.int_e_p:.4f}",
        f"{r.int_e_o:.4f}", f"{r.final_e_p:.4f}", f"{r.final_e_z:+.4f}", f"{r.final_e_o:.4f}",
        f"{r.platform_travel:.3f}", f"{r.platform_turn:.3f}", f"{r.arm_travel:.3f}", still,
        speed, exact,
    ]


def markdown_table(rows: Sequence[SegmentMetrics]) -> str:
    """The rows as a Markdown table, segment by segment (controllers side by side)."""
    ordered = sorted(rows, key=lambda r: r.t_start)  # stable: controllers keep their order
    lines = ["| " + " | ".join(_HEADER) + " |", "|" + "---|" * len(_HEADER)]
    lines += ["| " + " | ".join(_cells(r)) + " |" for r in ordered]
    return "\n".join(lines) + "\n"


def write_markdown(rows: Sequence[SegmentMetrics], path: Path, title: str) -> Path:
    """Write ``# title`` and :func:`markdown_table` to ``path``."""
    path.write_text(f"# {title}\n\n{markdown_table(rows)}", encoding="utf-8")
    return path


def write_csv(rows: Sequence[SegmentMetrics], path: Path) -> Path:
    """One CSV row per controller and segment, columns the fields of :class:`SegmentMetrics`."""
    names = [f.name for f in dataclasses.fields(SegmentMetrics)]
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(names)
    for r in rows:
        writer.writerow(["" if getattr(r, n) is None else getattr(r, n) for n in names])
    path.write_text(buf.getvalue(), encoding="utf-8")
    return path


def write_figure(runs: Sequence[ControllerRun], path: Path, boundaries: Sequence[float],
                 dpi: int = 110) -> Path:
    """The runs overlaid: ``|e_p|``, ``|e_v|``, platform speeds and the arm's largest
    joint speed over time, one colour per controller, the ``eps`` segments marked."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10.0, 9.0), dpi=dpi, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(4, 1, sharex=True)
    labels = ("|e_p| [m]", "|e_v| [–]", "platform |v_x| [m/s], |ω| [rad/s] (dashed)",
              "arm max |q̇_i| [rad/s]")
    for k, run in enumerate(runs):
        color = _COLORS[k % len(_COLORS)]
        t = np.array([s.t for s in run.states])
        ax = axes
        ax[0].plot(t, [np.linalg.norm(s.e_p) for s in run.states], color=color, lw=1.3,
                   label=run.name)
        ax[1].plot(t, [np.linalg.norm(s.e_o) for s in run.states], color=color, lw=1.3)
        ax[2].plot(t, [abs(s.v_x) for s in run.states], color=color, lw=1.2)
        ax[2].plot(t, [abs(s.omega) for s in run.states], color=color, lw=1.0, ls="--")
        ax[3].plot(t, [float(np.max(np.abs(s.dq))) for s in run.states], color=color, lw=1.2)
    for ax, label in zip(axes, labels, strict=True):
        ax.set_ylabel(label, fontsize=8.5)
        ax.grid(True, alpha=0.4)
        for b in boundaries:
            ax.axvline(b, color="grey", lw=0.8, ls=":")
    axes[0].legend(loc="upper right", fontsize=9)
    axes[-1].set_xlabel("time t [s]  (dotted: ε segment boundaries)")
    fig.savefig(path)
    return path
