"""Particle animations: GIF through matplotlib's PillowWriter, MP4 through FFMpegWriter when ffmpeg exists."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
from matplotlib import animation

from jaxsph.io.atomic import atomic_path
from jaxsph.io.plots import BODY_COLOR, draw_particles, draw_rect, marker_size, new_figure, shown_walls


def _color_of(fields: dict, name: str | None):
    if name is None:
        return None
    if name in fields:
        return np.asarray(fields[name], float)
    if name == "speed" and "vel" in fields:
        return np.linalg.norm(np.asarray(fields["vel"], float), axis=-1)
    return None


_UNITS = {"speed": "speed (m/s)", "rho": "density (kg/m^3)", "pressure": "pressure (Pa)", "radius": "radius (m)"}


def _default_clabel(name):
    return _UNITS.get(name, name or "")


def animate_particles(path, frames: list, color_field: str | None = "speed", fps: int = 15,
                      is_fluid_field: str | None = "is_fluid", cmap: str = "viridis", clabel: str | None = None,
                      title: str = "", axes: tuple[int, int] | None = None, vmin=None, vmax=None, rect=None,
                      xlim=None, ylim=None, max_frames: int | None = None, figsize=None,
                      dpi: int = 100, body_id_field: str | None = "body_id") -> Path:
    """Animate ``frames`` = [(time s, fields), ...] (fields as for FrameWriter) to ``path`` atomically.

    ``.gif`` uses PillowWriter (all frames held in memory: use ``max_frames`` to subsample long runs);
    ``.mp4`` uses ffmpeg, falling back to a ``.gif`` next to it with a warning when ffmpeg is missing.
    The color range (``vmin``/``vmax``, default min/max over all frames) and axis limits are fixed
    over the animation; ``figsize`` (in) defaults to the data's aspect; ``color_field="speed"`` is derived from
    ``"vel"`` when absent.  Frames with a ``body_id_field`` (N,) int (-1 off the bodies, as the frames of a body
    scene carry it) draw the rigid bodies' particles in BODY_COLOR over the walls, as ``plot_particles`` does.
    Returns the path actually written.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise ValueError(f"animation path must end in .gif or .mp4, got {path.name!r}")
    if not frames:
        raise ValueError("animate_particles: no frames")
    if max_frames is not None and len(frames) > max_frames:
        frames = [frames[i] for i in np.linspace(0, len(frames) - 1, max_frames).round().astype(int)]
    if suffix == ".mp4" and not animation.FFMpegWriter.isAvailable():
        path = path.with_suffix(".gif")
        warnings.warn(f"ffmpeg not found: writing GIF {path} instead of MP4", RuntimeWarning, stacklevel=2)
        suffix = ".gif"
    writer = (animation.FFMpegWriter(fps=fps, codec="libx264", extra_args=["-pix_fmt", "yuv420p"])
              if suffix == ".mp4" else animation.PillowWriter(fps=fps))

    def fluid_of(f):
        n = len(f["pos"])
        if is_fluid_field and is_fluid_field in f:
            return np.asarray(f[is_fluid_field], bool)
        return np.ones(n, bool)

    def body_of(f):
        if body_id_field and body_id_field in f:
            return np.asarray(f[body_id_field]) >= 0
        return np.zeros(len(f["pos"]), bool)

    poss = [np.asarray(f["pos"], float) for _, f in frames]
    dim = poss[0].shape[1]
    i, j = axes if axes is not None else ((0, dim - 1) if dim > 1 else (0, 0))
    colors = [_color_of(f, color_field) for _, f in frames]
    has_color = all(c is not None for c in colors)
    if has_color:
        vals = np.concatenate([c[fluid_of(f)] for c, (_, f) in zip(colors, frames)])
        vals = vals[np.isfinite(vals)]
        vmin = float(vals.min()) if vmin is None and vals.size else vmin
        vmax = float(vals.max()) if vmax is None and vals.size else vmax
    allp = np.concatenate(poss)

    def lim(k, given):
        if given is not None:
            return given
        lo, hi = float(allp[:, k].min()), float(allp[:, k].max())
        pad = 0.03 * (hi - lo) if hi > lo else 0.5
        return (lo - pad, hi + pad)

    xl, yl = lim(i, xlim), lim(j, ylim)
    if figsize is None:                      # fit the figure to the data's aspect (colorbar on the right)
        aspect = float(np.clip((yl[1] - yl[0]) / (xl[1] - xl[0]), 0.25, 2.0))
        figsize = (6.4, 5.0 * aspect + 1.0)
    fig, ax = new_figure(figsize)
    s = marker_size(max(len(p) for p in poss), figsize)
    # Draw frame 0 with walls forced present so both artists exist; later frames only update them.
    fl0 = fluid_of(frames[0][1])
    sc, walls = draw_particles(ax, poss[0], colors[0] if has_color else None, cmap=cmap,
                               clabel=clabel if clabel is not None else _default_clabel(color_field),
                               is_fluid=fl0, axes=(i, j), vmin=vmin, vmax=vmax, size=s, colorbar=has_color,
                               body_id=frames[0][1].get(body_id_field) if body_id_field else None)
    if walls is None:
        walls = ax.scatter(np.empty(0), np.empty(0), s=s, c="0.6", marker="s", linewidths=0)
    bodies = [body_of(f) for _, f in frames]
    body_art = next((c for c in ax.collections if c.get_label() == "body"), None)
    if body_art is None and any(b.any() for b in bodies):  # bodies appear after frame 0
        body_art = ax.scatter(np.empty(0), np.empty(0), s=max(s, 4.0), c=BODY_COLOR, marker="o", linewidths=0,
                              label="body", zorder=3)
    ax.set_xlim(*xl)
    ax.set_ylim(*yl)
    fig.tight_layout()
    if rect is not None:
        draw_rect(ax, rect)
    head = ax.set_title("")

    with atomic_path(path) as tmp, writer.saving(fig, str(tmp), dpi):
        for k, (t, f) in enumerate(frames):
            p, fl = poss[k], fluid_of(f)
            sc.set_offsets(np.c_[p[fl, i], p[fl, j]])
            if has_color:
                sc.set_array(colors[k][fl])
            wall = shown_walls(p, fl, bodies[k], (i, j))
            walls.set_offsets(np.c_[p[wall, i], p[wall, j]])
            if body_art is not None:
                body_art.set_offsets(np.c_[p[bodies[k], i], p[bodies[k], j]])
            head.set_text(f"{title}  t = {float(t):.3f} s" if title else f"t = {float(t):.3f} s")
            writer.grab_frame()
    return path


__all__ = ["animate_particles"]
