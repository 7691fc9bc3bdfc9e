"""PNG plots for studies: time series, particle snapshots, sweeps / Pareto fronts.

Figures are built on matplotlib's Agg canvas directly (no pyplot, so nothing is ever shown and no global
figure state leaks); every file is saved to a temporary file in the target directory, then
``os.replace``d.  All functions return the written path.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from jaxsph.io.atomic import atomic_path

WALL_COLOR = "0.6"
BODY_COLOR = "#8b4513"  # rigid bodies (rocks, blocks): brown
FIGSIZE = (6.4, 4.8)   # inches
DPI = 120


def new_figure(figsize=FIGSIZE) -> tuple[Figure, object]:
    """A fresh (figure, axes) on an Agg canvas."""
    fig = Figure(figsize=figsize)
    FigureCanvasAgg(fig)
    return fig, fig.add_subplot()


def save_figure(fig: Figure, path, dpi: int = DPI) -> Path:
    """Save ``fig`` atomically; the format follows ``path``'s suffix (default png)."""
    path = Path(path)
    fmt = path.suffix.lstrip(".").lower() or "png"
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format=fmt, dpi=dpi, bbox_inches="tight")
    return path


def _np(x):
    return np.asarray(x, dtype=float)


def plot_series(path, t, series: dict, xlabel: str = "time (s)", ylabel: str = "", title: str = "",
                hlines: dict | None = None, logy: bool = False, figsize=FIGSIZE, dpi: int = DPI) -> Path:
    """Line plot of ``series`` = {label: y} against ``t``; ``hlines`` = {label: y value} as dashed
    reference lines (e.g. the analytic hydrostatic pressure)."""
    fig, ax = new_figure(figsize)
    t = _np(t)
    for label, y in series.items():
        ax.plot(t, _np(y), label=label)
    for i, (label, y) in enumerate((hlines or {}).items()):
        ax.axhline(float(y), ls="--", lw=1.0, color=f"C{(len(series) + i) % 10}", label=label)
    if logy:
        ax.set_yscale("log")
    _finish(ax, xlabel, ylabel, title, legend=bool(series or hlines))
    return save_figure(fig, path, dpi)


def plot_particles(path, pos, color=None, title: str = "", cmap: str = "viridis", clabel: str = "speed (m/s)",
                   is_fluid=None, xlim=None, ylim=None, rect=None, axes: tuple[int, int] | None = None,
                   vmin=None, vmax=None, size: float | None = None, figsize=FIGSIZE, dpi: int = DPI,
                   body_id=None) -> Path:
    """Scatter snapshot of particles with equal aspect.

    ``pos`` (N, dim) in m; ``color`` (N,) values for the fluid (colorbar ``clabel``) or None; wall
    particles (``is_fluid`` False) drawn grey; ``rect`` = (x0, x1, y0, y1) zone outlined in m;
    ``axes`` picks the plotted pair of coordinates (default (0, dim-1): the vertical is the last axis);
    ``body_id`` (N,) int (-1 off the bodies, as the frames of a body scene carry it): the rigid bodies'
    particles drawn in BODY_COLOR over the walls.  In 3-D the particles are projected on that plane and only the
    walls within the fluid's extent along the hidden axis are drawn (the floor and end walls, not the side walls
    in front of and behind the fluid).
    """
    fig, ax = new_figure(figsize)
    draw_particles(ax, pos, color, cmap=cmap, clabel=clabel, is_fluid=is_fluid, axes=axes, vmin=vmin,
                   vmax=vmax, size=size, colorbar=True, body_id=body_id)
    if xlim is not None:
        ax.set_xlim(*xlim)
    if ylim is not None:
        ax.set_ylim(*ylim)
    if rect is not None:
        draw_rect(ax, rect)
    ax.set_title(title)
    return save_figure(fig, path, dpi)


def marker_size(n: int, figsize=FIGSIZE) -> float:
    """Scatter marker area (pt^2) giving a readable packing for ``n`` particles on ``figsize``."""
    area_pt2 = figsize[0] * figsize[1] * 72.0 ** 2 * 0.4
    return float(np.clip(area_pt2 / max(n, 1), 0.2, 40.0))


def _axes_pair(pos, axes):
    dim = pos.shape[1]
    if axes is None:
        axes = (0, dim - 1) if dim > 1 else (0, 0)
    return axes


def shown_walls(pos, is_fluid, is_body, axes) -> np.ndarray:
    """(N,) bool: the wall particles a view on the coordinate pair ``axes`` draws: every wall particle in 2-D; in
    3-D those within the fluid's extent along the hidden axis (the side walls in front of and behind the fluid
    would cover it)."""
    wall = ~np.asarray(is_fluid, bool) & ~np.asarray(is_body, bool)
    fluid = np.asarray(is_fluid, bool)
    if pos.shape[1] == 3 and fluid.any():
        k = 3 - axes[0] - axes[1]
        lo, hi = pos[fluid, k].min(), pos[fluid, k].max()
        wall &= (pos[:, k] >= lo) & (pos[:, k] <= hi)
    return wall


def draw_particles(ax, pos, color=None, cmap="viridis", clabel="", is_fluid=None, axes=None, vmin=None,
                   vmax=None, size=None, colorbar=True, body_id=None):
    """Draw particles on ``ax``; returns (fluid scatter, wall scatter or None).  See plot_particles."""
    pos = _np(pos)
    if pos.ndim != 2:
        raise ValueError(f"pos must be (N, dim), got shape {pos.shape}")
    i, j = _axes_pair(pos, axes)
    n = len(pos)
    fluid = np.ones(n, bool) if is_fluid is None else np.asarray(is_fluid, bool)
    s = marker_size(n, tuple(ax.figure.get_size_inches())) if size is None else size
    walls = None
    body = np.zeros(n, bool) if body_id is None else np.asarray(body_id) >= 0
    wall = shown_walls(pos, fluid, body, (i, j))
    if wall.any():
        walls = ax.scatter(pos[wall, i], pos[wall, j], s=s, c=WALL_COLOR, marker="s", linewidths=0,
                           label="wall")
    if body.any():
        ax.scatter(pos[body, i], pos[body, j], s=max(s, 4.0), c=BODY_COLOR, marker="o", linewidths=0,
                   label="body", zorder=3)
    if color is None:
        sc = ax.scatter(pos[fluid, i], pos[fluid, j], s=s, c="C0", linewidths=0)
    else:
        c = _np(color)[fluid]
        sc = ax.scatter(pos[fluid, i], pos[fluid, j], s=s, c=c, cmap=cmap, vmin=vmin, vmax=vmax, linewidths=0)
        if colorbar:
            ax.figure.colorbar(sc, ax=ax, label=clabel, shrink=0.8)
    names = "xyz"
    ax.set_xlabel(f"{names[i]} (m)")
    ax.set_ylabel(f"{names[j]} (m)")
    ax.set_aspect("equal")
    return sc, walls


def draw_rect(ax, rect, color="red"):
    """Outline the zone ``rect`` = (x0, x1, y0, y1) in data units (m)."""
    x0, x1, y0, y1 = map(float, rect)
    ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, ec=color, lw=1.2, ls="--", zorder=5))


def plot_xy(path, x, ys: dict, xlabel: str = "", ylabel: str = "", title: str = "", markers: bool = True,
            extra_points: dict | None = None, loglog: bool = False, logx: bool = False, logy: bool = False,
            figsize=FIGSIZE, dpi: int = DPI) -> Path:
    """Sweep / Pareto plot: ``ys`` = {label: y over ``x``} (a value may also be its own ``(x, y)`` pair);
    ``extra_points`` = {label: (x, y)} scattered as unconnected markers (e.g. a paper's data points)."""
    fig, ax = new_figure(figsize)
    style = {"marker": "o", "ms": 4} if markers else {}
    for label, y in ys.items():
        xi, yi = (y if isinstance(y, tuple) and len(y) == 2 else (x, y))
        xi, yi = _np(xi), _np(yi)
        if xi.shape != yi.shape:
            raise ValueError(f"plot_xy {label!r}: x shape {xi.shape} != y shape {yi.shape}")
        ax.plot(xi, yi, label=label, **style)
    markers_cycle = "s^vD*Pxh"
    for k, (label, (px, py)) in enumerate((extra_points or {}).items()):
        ax.plot(_np(px), _np(py), ls="none", marker=markers_cycle[k % len(markers_cycle)], ms=7, mfc="none",
                mew=1.5, color=f"C{(len(ys) + k) % 10}", label=label)
    if loglog or logx:
        ax.set_xscale("log")
    if loglog or logy:
        ax.set_yscale("log")
    _finish(ax, xlabel, ylabel, title, legend=bool(ys or extra_points))
    return save_figure(fig, path, dpi)


def _finish(ax, xlabel, ylabel, title, legend):
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    if legend:
        ax.legend(fontsize="small")


__all__ = [
    "draw_particles",
    "draw_rect",
    "marker_size",
    "new_figure",
    "plot_particles",
    "plot_series",
    "plot_xy",
    "save_figure",
]
