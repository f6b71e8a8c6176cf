"""Plotly figures of the interactive report (:mod:`kitempfc.analysis.interactive`).

* :func:`flight_figure`: the wind window in 3D, the quarter sphere of radius L (the
  run's median tether length) downwind of the ground station, with the reference
  path, the flown trajectory, the tether from the ground station to the kite and a
  wind arrow; animation frames (decimated to :attr:`ReportConfig.frames`) with a
  slider and a play button.
* :func:`timeseries_figure`: distance to the path and position error, u_γ, u_τ, θ and φ.
* :func:`distributions_figure`: box plots of a campaign's metrics per controller.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import plotly.graph_objects as go
from numpy.typing import NDArray
from plotly.subplots import make_subplots

from .. import _validate as v
from ..errors import ConfigurationError
from ..system.paths import Path
from .campaign_data import SERIES_COLUMNS, CampaignData
from .campaign_stats import metric_label
from .metrics import geometric_distance

__all__ = [
    "ReportConfig",
    "Series",
    "check_series",
    "distributions_figure",
    "flight_figure",
    "series_distance",
    "timeseries_figure",
]

Series = dict[str, NDArray[np.float64]]
#: Most points of the flown trail in one animation frame.
TRAIL_POINTS = 150


@dataclass(frozen=True)
class ReportConfig:
    """Settings of the interactive report.

    Parameters
    ----------
    frames : int
        Maximum number of animation frames per flight, 2 <= frames <= 2000. Default 200.
    sphere_resolution : int
        Grid points per direction of the wind-window surface, 4 <= n <= 200. Default 36.
    max_series : int
        Most time series shown for a campaign (the lowest run ids with a series), >= 1. Default 4.
    frame_duration : float
        Playback time per frame [s], > 0. Default 0.05 s.
    trail : float
        Length [s] of the flown trail drawn behind the kite in each frame, > 0
        (at most :data:`TRAIL_POINTS` points). Default 10 s.
    """

    frames: int = 200
    sphere_resolution: int = 36
    max_series: int = 4
    frame_duration: float = 0.05
    trail: float = 10.0

    def __post_init__(self) -> None:
        for name, low, high in (("frames", 2, 2000), ("sphere_resolution", 4, 200), ("max_series", 1, 1000)):
            value = v.positive_int(name, getattr(self, name))
            if not low <= value <= high:
                raise ConfigurationError(f"{name} must be a whole number {low} <= n <= {high}, got {value!r}")
        v.positive("frame_duration", self.frame_duration, unit="s")
        v.positive("trail", self.trail, unit="s")


def check_series(series: Series) -> None:
    """Refuse a time series without the columns of :data:`~.campaign_data.SERIES_COLUMNS` or with ragged columns."""
    if not isinstance(series, dict):
        raise ConfigurationError(f"a time series must be a dict of column name -> array, got {type(series).__name__}")
    missing = [c for c in SERIES_COLUMNS if c not in series]
    if missing:
        raise ConfigurationError(
            f"the time series lacks the column(s) {', '.join(missing)}; required: {', '.join(SERIES_COLUMNS)}"
        )
    sizes = {c: np.shape(series[c]) for c in SERIES_COLUMNS}
    if len(set(sizes.values())) != 1 or len(sizes["t"]) != 1 or sizes["t"][0] == 0:
        shown = ", ".join(f"{c}: {z}" for c, z in sizes.items())
        raise ConfigurationError(f"the time series' columns must be 1-D arrays of one length >= 1; got {shown}")


def _positions(theta: NDArray[np.float64], phi: NDArray[np.float64], L: NDArray[np.float64]) -> NDArray[np.float64]:
    """Ground-frame positions [m], as :func:`kitempfc.system.wind.kite_position` row by row."""
    c = np.cos(theta)
    return np.column_stack([L * c * np.cos(phi), L * c * np.sin(phi), L * np.sin(theta)])


def _decimate(n: int, most: int) -> NDArray[np.int64]:
    return np.unique(np.round(np.linspace(0, n - 1, min(n, most))).astype(np.int64))


def _polyline_distance(q: NDArray[np.float64], ref: NDArray[np.float64]) -> NDArray[np.float64]:
    """Distance in the (θ, φ) plane from each row of ``q`` to the polyline through the rows of ``ref``."""
    a, b = ref[:-1], ref[1:]
    seg = b - a
    seg2 = np.maximum(np.sum(seg**2, axis=1), 1e-300)
    out = np.empty(q.shape[0])
    for i in range(0, q.shape[0], 256):
        block = q[i : i + 256, None, :]
        t = np.clip(np.sum((block - a[None]) * seg[None], axis=2) / seg2[None], 0.0, 1.0)
        out[i : i + 256] = np.min(np.linalg.norm(block - (a[None] + t[..., None] * seg[None]), axis=2), axis=1)
    return out


def _reference_points(series: Series, paths: Sequence[Path]) -> list[NDArray[np.float64]]:
    """Reference curves, each ``(K, 2)`` of (θ, φ): one per path (one period), or the virtual point's trace."""
    if paths:
        curves = []
        for p in paths:
            g = p.grid(720).q[:, :2]
            curves.append(np.vstack([g, g[:1]]))
        return curves
    ref = np.column_stack([series["theta"] - series["e_theta"], series["phi"] - series["e_phi"]])
    return [ref[np.all(np.isfinite(ref), axis=1)]]


def series_distance(series: Series, paths: Sequence[Path] = ()) -> NDArray[np.float64]:
    """Distance [rad] of the kite to the reference path per sample (a ``distance`` column if the series has one).

    With ``paths``, the distance to the path of the sample's phase (column ``phase``,
    taken modulo the number of paths; the first path without it), computed by
    :func:`~kitempfc.analysis.metrics.geometric_distance`; without, the distance to the
    virtual point's trace.
    """
    check_series(series)
    if "distance" in series:
        return np.asarray(series["distance"], dtype=float)
    q = np.column_stack([series["theta"], series["phi"]])
    if paths:
        phase = series.get("phase", np.zeros(q.shape[0]))
        idx = np.nan_to_num(phase).astype(np.int64) % len(paths)
        out = np.full(q.shape[0], np.nan)
        for i, path in enumerate(paths):
            rows = (idx == i) & np.all(np.isfinite(q), axis=1)
            if np.any(rows):
                out[rows] = geometric_distance(q[rows], path)
        return out
    ref = _reference_points(series, ())[0]
    out = np.full(q.shape[0], np.nan)
    good = np.all(np.isfinite(q), axis=1)
    if ref.shape[0] >= 2 and np.any(good):
        out[good] = _polyline_distance(q[good], ref)
    return out


def _wind(series: Series) -> tuple[NDArray[np.float64], str]:
    if "wind_x" in series and "wind_y" in series:
        w = np.array([np.nanmean(series["wind_x"]), np.nanmean(series["wind_y"])])
        if np.all(np.isfinite(w)) and np.hypot(*w) > 0:
            return w, f"wind, mean {np.hypot(*w):.1f} m/s"
    return np.array([1.0, 0.0]), "wind direction (+x, the convention; speed not recorded)"


def flight_figure(
    series: Series, *, paths: Sequence[Path] = (), config: ReportConfig | None = None, title: str = ""
) -> go.Figure:
    """3D view of a flight, with animation frames (see the module docstring)."""
    check_series(series)
    cfg = config or ReportConfig()
    L, t = series["L"], series["t"]
    radius = float(np.median(L))
    pos = _positions(series["theta"], series["phi"], L)
    idx = _decimate(pos.shape[0], cfg.frames)
    traces = _wind_window(radius, cfg.sphere_resolution)
    traces += _references(series, paths, radius)
    full = _decimate(pos.shape[0], 2000)
    traces.append(_line(pos[full, 0], pos[full, 1], pos[full, 2], "#95a5a6", 2, "trajectory (whole run)"))
    traces += _wind_arrow(series, radius)
    first = len(traces)
    traces += _moving(series, pos, int(idx[0]), cfg)
    moving_ids = list(range(first, first + 3))
    frames = [
        go.Frame(data=_moving(series, pos, int(k), cfg), traces=moving_ids, name=str(j)) for j, k in enumerate(idx)
    ]
    steps = [
        {
            "method": "animate",
            "label": f"{t[k]:.1f}",
            "args": [
                [str(j)],
                {"mode": "immediate", "frame": {"duration": 0, "redraw": True}, "transition": {"duration": 0}},
            ],
        }
        for j, k in enumerate(idx)
    ]
    fig = go.Figure(data=traces, frames=frames)
    fig.update_layout(
        title=title or "flight in the wind window",
        height=620,
        margin={"l": 0, "r": 0, "t": 40, "b": 0},
        scene={
            "domain": {"x": [0.0, 1.0], "y": [0.14, 1.0]},
            "aspectmode": "data",
            "xaxis_title": "x downwind [m]",
            "yaxis_title": "y [m]",
            "zaxis_title": "z up [m]",
            "camera": {"eye": {"x": -1.4, "y": -1.4, "z": 0.9}},
        },
        legend={"x": 0.0, "y": 1.0},
        updatemenus=[_play_pause(round(cfg.frame_duration * 1000))],
        sliders=[
            {
                "active": 0,
                "steps": steps,
                "x": 0.2,
                "len": 0.78,
                "y": 0.02,
                "currentvalue": {"prefix": "t = ", "suffix": " s"},
            }
        ],
    )
    return fig


def _wind_window(radius: float, n: int) -> list[go.BaseTraceType]:
    """The quarter sphere of radius ``radius`` [m] above the ground, ``n`` by ``n`` points."""
    th, ph = np.meshgrid(np.linspace(0.0, math.pi / 2, n), np.linspace(-math.pi / 2, math.pi / 2, n))
    sx, sy, sz = radius * np.cos(th) * np.cos(ph), radius * np.cos(th) * np.sin(ph), radius * np.sin(th)
    return [
        go.Surface(
            x=sx,
            y=sy,
            z=sz,
            opacity=0.18,
            showscale=False,
            colorscale=[[0, "#7fb3d5"], [1, "#2e86c1"]],
            surfacecolor=sz,
            name=f"wind window (L = {radius:.0f} m)",
            hoverinfo="skip",
            showlegend=True,
        )
    ]


def _references(series: Series, paths: Sequence[Path], radius: float) -> list[go.BaseTraceType]:
    """The reference paths flown, on the sphere of radius ``radius`` [m]."""
    out: list[go.BaseTraceType] = []
    for k, ref in enumerate(_reference_points(series, paths)):
        rp = _positions(ref[:, 0], ref[:, 1], np.full(ref.shape[0], radius))
        out.append(
            _line(rp[:, 0], rp[:, 1], rp[:, 2], "#e67e22", 4, "reference path" if k == 0 else f"reference path {k + 1}")
        )
    return out


def _wind_arrow(series: Series, radius: float) -> list[go.BaseTraceType]:
    """An arrow on the ground along the wind, ``0.3 * radius`` [m] long."""
    wind, wind_label = _wind(series)
    w = 0.3 * radius * wind / np.hypot(*wind)
    return [
        _line([0.0, w[0]], [0.0, w[1]], [0.0, 0.0], "#27ae60", 6, wind_label),
        go.Cone(
            x=[w[0]],
            y=[w[1]],
            z=[0.0],
            u=[w[0]],
            v=[w[1]],
            w=[0.0],
            sizemode="absolute",
            sizeref=0.08 * radius,
            anchor="tail",
            showscale=False,
            colorscale=[[0, "#27ae60"], [1, "#27ae60"]],
            hoverinfo="skip",
        ),
    ]


def _moving(series: Series, pos: NDArray[np.float64], k: int, cfg: ReportConfig) -> list[go.BaseTraceType]:
    """The traces of one animation frame at sample ``k``: the recent trail, the tether, the kite."""
    t = series["t"]
    start = int(np.searchsorted(t, t[k] - cfg.trail - 1e-9, side="left"))
    trail = start + _decimate(k - start + 1, TRAIL_POINTS)
    return [
        _line(pos[trail, 0], pos[trail, 1], pos[trail, 2], "#1f3a93", 5, f"flown, last {cfg.trail:g} s"),
        _line([0.0, pos[k, 0]], [0.0, pos[k, 1]], [0.0, pos[k, 2]], "#34495e", 3, "tether"),
        go.Scatter3d(
            x=[pos[k, 0]],
            y=[pos[k, 1]],
            z=[pos[k, 2]],
            mode="markers",
            marker={"size": 6, "color": "#c0392b"},
            name=f"kite, t = {t[k]:.2f} s",
        ),
    ]


def _line(x: object, y: object, z: object, color: str, width: int, name: str) -> go.Scatter3d:
    """A 3D line through the points ``(x, y, z)`` [m]."""
    return go.Scatter3d(x=x, y=y, z=z, mode="lines", line={"color": color, "width": width}, name=name)


def _play_pause(ms: int) -> dict[str, object]:
    """The play and pause buttons of the animation (``ms`` [ms] per frame)."""
    return {
        "type": "buttons",
        "direction": "left",
        "x": 0.05,
        "y": 0.02,
        "xanchor": "left",
        "buttons": [
            {
                "label": "play",
                "method": "animate",
                "args": [
                    None,
                    {
                        "frame": {"duration": ms, "redraw": True},
                        "fromcurrent": True,
                        "transition": {"duration": 0},
                        "mode": "immediate",
                    },
                ],
            },
            {
                "label": "pause",
                "method": "animate",
                "args": [[None], {"frame": {"duration": 0, "redraw": False}, "mode": "immediate"}],
            },
        ],
    }


def timeseries_figure(series: Series, *, paths: Sequence[Path] = (), title: str = "") -> go.Figure:
    """Distance to the path and position error, u_γ, u_τ, θ and φ against time."""
    check_series(series)
    t = series["t"]
    fig = make_subplots(
        rows=4,
        cols=1,
        shared_xaxes=True,
        vertical_spacing=0.04,
        subplot_titles=("distance to the path [rad]", "u_γ [rad/s]", "u_τ [1/s]", "θ, φ [rad]"),
    )
    err = np.hypot(series["e_theta"], series["e_phi"])
    fig.add_trace(go.Scatter(x=t, y=series_distance(series, paths), name="distance to the path"), row=1, col=1)
    fig.add_trace(go.Scatter(x=t, y=err, name="‖(e_θ, e_φ)‖ to the virtual point", line={"dash": "dot"}), row=1, col=1)
    fig.add_trace(go.Scatter(x=t, y=series["u_gamma"], name="u_γ"), row=2, col=1)
    fig.add_trace(go.Scatter(x=t, y=series["u_tau"], name="u_τ"), row=3, col=1)
    fig.add_trace(go.Scatter(x=t, y=series["theta"], name="θ"), row=4, col=1)
    fig.add_trace(go.Scatter(x=t, y=series["phi"], name="φ"), row=4, col=1)
    fig.update_yaxes(type="log", row=1, col=1)
    fig.update_xaxes(title_text="t [s]", row=4, col=1)
    fig.update_layout(title=title or "time series", height=760, margin={"l": 60, "r": 20, "t": 60, "b": 40})
    return fig


def distributions_figure(data: CampaignData) -> go.Figure:
    """Box plots of every metric per controller (all conditions; NaN left out)."""
    metrics = list(data.metrics)
    cols = min(3, max(1, len(metrics)))
    rows = max(1, math.ceil(len(metrics) / cols))
    fig = make_subplots(rows=rows, cols=cols, subplot_titles=[metric_label(m) for m in metrics])
    labels = data.strings("controller")
    palette = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f")
    for i, metric in enumerate(metrics):
        x = data.floats(metric)
        for j, ctrl in enumerate(data.controllers):
            y = x[np.array([c == ctrl for c in labels]) & np.isfinite(x)]
            fig.add_trace(
                go.Box(
                    y=y,
                    name=ctrl,
                    legendgroup=ctrl,
                    showlegend=i == 0,
                    boxpoints="all",
                    jitter=0.4,
                    marker={"color": palette[j % len(palette)], "size": 3},
                ),
                row=i // cols + 1,
                col=i % cols + 1,
            )
    fig.update_layout(title=f"distributions per controller ({data.runs} runs)", height=330 * rows)
    return fig
