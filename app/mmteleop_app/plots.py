"""The live charts shared by the live and the replay page: errors (eqs. 18-21),
platform and arm velocities and ε over a sliding window of simulated time."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import viser
import viser.uplot

from mmteleop.runtime import HistorySnapshot

from ._viser_private import set_uplot_data
from .decimate import bucket_starts, envelope
from .scene import Pace, no_pace

BUCKET_SECONDS = 0.5
"""Decimation bucket of the charts [s]: 40 buckets, 80 points per series over the
20-s window, 9 px per bucket on a 360-px chart (min and max of each bucket kept)."""

_AXIS_RGB = ("#d62728", "#2ca02c", "#1f77b4")
_JOINT_RGB = (
    "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#17becf",
)


@dataclass(frozen=True)
class _PlotSpec:
    title: str
    labels: tuple[str, ...]
    colors: tuple[str, ...]
    extract: Callable[[HistorySnapshot], tuple[np.ndarray, ...]]
    floor: float  # smallest half-range of the y axis
    fixed: tuple[float, float] | None = None


def _nice_ceil(x: float) -> float:
    """The smallest of 1, 2, 2.5, 5 times a power of ten that is >= ``x`` (0 for x <= 0,
    so that an idle plot keeps its floor range)."""
    if not math.isfinite(x):
        return 1.0
    if x <= 0.0:
        return 0.0
    e = 10.0 ** math.floor(math.log10(x))
    for m in (1.0, 2.0, 2.5, 5.0, 10.0):
        if x <= m * e:
            return m * e
    return 10.0 * e  # pragma: no cover


PLOTS: tuple[_PlotSpec, ...] = (
    _PlotSpec(
        "Position error e_p [m]", ("e_x", "e_y", "e_z"), _AXIS_RGB,
        lambda s: (s.e_p[:, 0], s.e_p[:, 1], s.e_p[:, 2]), 0.05,
    ),
    _PlotSpec(
        "Orientation error e_v", ("e_vx", "e_vy", "e_vz"), _AXIS_RGB,
        lambda s: (s.e_o[:, 0], s.e_o[:, 1], s.e_o[:, 2]), 0.05,
    ),
    _PlotSpec(
        "Platform: v_x [m/s], ω [rad/s], slip v_y [m/s]", ("v_x", "ω", "v_y"),
        ("#1f77b4", "#9467bd", "#7f7f7f"), lambda s: (s.v_x, s.omega, s.v_y), 0.1,
    ),
    _PlotSpec(
        "Arm joint velocities [rad/s]", tuple(f"q̇{k}" for k in range(1, 9)), _JOINT_RGB,
        lambda s: tuple(s.dq[:, k] for k in range(8)), 0.1,
    ),
    _PlotSpec("Weighting ε", ("ε",), ("#444444",), lambda s: (s.eps,), 1.0, (-0.02, 1.02)),
)


def _plots(n_joints: int) -> tuple[_PlotSpec, ...]:
    """:data:`PLOTS` with the joint-velocity chart sized to ``n_joints`` joints."""
    if n_joints == 8:
        return PLOTS
    colors = tuple(_JOINT_RGB[k % len(_JOINT_RGB)] for k in range(n_joints))
    joints = _PlotSpec(
        "Joint velocities [rad/s or m/s]", tuple(f"q̇{k}" for k in range(1, n_joints + 1)),
        colors, lambda s: tuple(s.dq[:, k] for k in range(n_joints)), 0.1,
    )
    return (*PLOTS[:3], joints, *PLOTS[4:])


Overlay = Callable[[HistorySnapshot], Sequence[Sequence[tuple["viser.uplot.Series", np.ndarray]]]]
"""Extra series per chart (in the order of the panel's charts) for a snapshot: each a uPlot
series and its values at the snapshot's times (the ghosts' dashed lines)."""


class PlotPanel:
    """Live uPlot charts of the windowed history (numeric x axis: simulated time [s]).

    Args:
        gui: Where to add the charts (``server.gui``: shared by all clients).
        height: Height of each chart [px].
        window: Width of the time axis [s].
        bucket: Width of a decimation bucket [s] (:func:`~mmteleop_app.decimate.envelope`;
            0: every sample).
        n_joints: Series of the joint-velocity chart (8 for the embedded robot).
    """

    def __init__(self, gui: viser.GuiApi, height: int = 150, window: float = 20.0,
                 bucket: float = BUCKET_SECONDS, n_joints: int = 8) -> None:
        self.window = float(window)
        self.bucket = float(bucket)
        self.specs = _plots(n_joints)
        self._shown: tuple[int, float, float] | None = None  # the window sent last
        self._y_ranges: list[tuple[float, float]] = []  # each chart's, as last sent
        self.pace: Pace = no_pace
        """Called before each chart's update (the live app yields to the loop)."""
        self._handles: list[viser.GuiUplotHandle] = []
        self.overlay: Overlay | None = None
        """Extra series drawn over the charts (None: none)."""
        self._series: list[tuple[viser.uplot.Series, ...]] = []
        self._extra_labels: list[tuple[str, ...]] = [() for _ in self.specs]
        empty = np.zeros(1)
        for spec in self.specs:
            series: list[viser.uplot.Series] = [
                viser.uplot.Series(label=f"t [s], 0 = now, last {self.window:g} s")]
            series += [
                viser.uplot.Series(label=lab, stroke=col, width=1.5)
                for lab, col in zip(spec.labels, spec.colors)
            ]
            rng = spec.fixed or (-spec.floor, spec.floor)
            handle = gui.add_uplot(
                data=(empty, *[empty for _ in spec.labels]),
                series=tuple(series),
                title=spec.title,
                scales={
                    "x": viser.uplot.Scale(time=False, auto=False, range=(-self.window, 0.0)),
                    "y": viser.uplot.Scale(auto=False, range=rng),
                },
                # Short charts: ticks closer together than uPlot's default 30 px (else
                # the y axis shows a lone 0), a slimmer time axis.
                axes=(viser.uplot.Axis(size=34), viser.uplot.Axis(space=16, size=56)),
                legend=viser.uplot.Legend(show=True),
                cursor=viser.uplot.Cursor(show=True),
                height=height,
                padding=(12, 12, 0, 0),
            )
            self._handles.append(handle)
            self._series.append(tuple(series))
            self._y_ranges.append(rng)

    def update(self, snap: HistorySnapshot) -> None:
        """Show ``snap`` (oldest first), decimated to :data:`BUCKET_SECONDS` buckets
        (:func:`~mmteleop_app.decimate.envelope`).

        The x axis is the time before the newest sample (``t - t_end`` [s]), on a fixed
        range ``[-window, 0]``: the chart scrolls with no change of its scales. Not the
        absolute time on uPlot's automatic x range: on viser 1.1.1 a chart whose x scale
        is automatic loses it for good at the next change of its scales (a new y range):
        the axis froze on a second of past time, every line out of view (seen in
        Chromium); and an explicit absolute range in every update rebuilds the chart
        each time (the cursor's legend is lost).

        Each chart gets one message: its data (float32), with its scales when its y
        range changed and its series when they changed (a ghost added or removed).
        """
        if len(snap) == 0:
            return
        t_end = float(snap.t[-1])
        shown = (len(snap), float(snap.t[0]), t_end)
        if shown == self._shown:
            return  # paused or idle: the same window, nothing to send
        self._shown = shown
        x_scale = viser.uplot.Scale(time=False, auto=False, range=(-self.window, 0.0))
        starts = bucket_starts(snap.t, self.bucket)
        extras = self.overlay(snap) if self.overlay is not None else [()] * len(self.specs)
        for k, (spec, handle) in enumerate(zip(self.specs, self._handles)):
            self.pace()
            ys = (*spec.extract(snap), *(y for _, y in extras[k]))
            labels = tuple(str(s.get("label", "")) for s, _ in extras[k])
            series = None  # unchanged: not sent
            if labels != self._extra_labels[k]:
                self._extra_labels[k] = labels
                series = (*self._series[k], *(s for s, _ in extras[k]))
            if spec.fixed is None:
                peak = max(float(np.max(np.abs(y))) for y in ys)
                half = max(spec.floor, _nice_ceil(1.1 * peak))
                y_range = (-half, half)
            else:
                y_range = spec.fixed
            scales = None  # unchanged: not sent (new scales rebuild the chart)
            if y_range != self._y_ranges[k]:
                self._y_ranges[k] = y_range
                scales = {"x": x_scale, "y": viser.uplot.Scale(auto=False, range=y_range)}
            # buckets of the absolute time (no shimmer as the window scrolls), drawn at
            # the time before the newest sample
            x_ago, ys_out = envelope(snap.t - t_end, ys, self.bucket, starts=starts)
            set_uplot_data(handle, (x_ago, *ys_out), series, scales)

    @property
    def handles(self) -> list[viser.GuiUplotHandle]:
        """The chart handles."""
        return list(self._handles)


PANEL_WIDTH = 400
"""Width of the plot panel [CSS px]: with the control panel (384 px) it leaves a
canvas of about 490 px at 1280 px (the narrowest window the page is made for)."""
PLOT_HEIGHT = 105
"""Height of each chart [px]: the five charts, titles and legends fit a 900-px-high
window; in a 720-px one the panel scrolls."""


def add_plot_panel(server: viser.ViserServer, title: str, window: float = 20.0,
                   n_joints: int = 8) -> PlotPanel:
    """The charts in a tab ``title`` (short: a tab shows about 18 characters) of a
    panel docked left, :data:`PANEL_WIDTH` wide; the time window is in the x axis's
    label; the joint chart has ``n_joints`` series."""
    panel = server.gui.add_panel()
    with panel.add_tab(title, viser.Icon.CHART_LINE):
        plots = PlotPanel(server.gui, height=PLOT_HEIGHT, window=window, n_joints=n_joints)
    panel.dock_left()
    panel.set_width(PANEL_WIDTH)
    return plots
