"""Particle placement on square lattices (positions in m, particle centres at half-spacing offsets)."""

from __future__ import annotations

import numpy as np


def lattice(lo, hi, dp):
    """Centres of the cells of size dp filling the box [lo, hi) (any dimension)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    n = np.maximum(np.floor((hi - lo) / dp + 1e-6).astype(int), 0)  # never past hi (walls sit there)
    axes = [lo[d] + dp * (0.5 + np.arange(n[d])) for d in range(len(lo))]
    grid = np.meshgrid(*axes, indexing="ij")
    return np.stack([g.ravel() for g in grid], -1)


def box_walls(lo, hi, dp, layers, open_top=True, sides=(0,)):
    """Wall particles in ``layers`` rows around the fluid box [lo, hi): floor always, side walls on ``sides``
    axes (both ends), a lid when ``open_top`` is False.  Returns (positions, inward normals)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    dim = len(lo)
    t = layers * dp
    outer_lo = lo.copy()
    outer_hi = hi.copy()
    for a in sides:
        outer_lo[a] -= t
        outer_hi[a] += t
    outer_lo[-1] -= t
    if not open_top:
        outer_hi[-1] += t
    pts = lattice(outer_lo, outer_hi, dp)
    inside = np.all((pts > lo) & (pts < hi), axis=1)
    # keep points outside the fluid box only
    keep = ~inside
    if open_top:
        keep &= pts[:, -1] < hi[-1]
    for a in range(dim - 1):
        if a not in sides:
            keep &= (pts[:, a] > lo[a]) & (pts[:, a] < hi[a])
    pts = pts[keep]
    normals = np.zeros_like(pts)
    for a in list(sides) + [dim - 1]:
        normals[pts[:, a] < lo[a], a] += 1.0
        if a != dim - 1 or not open_top:
            normals[pts[:, a] > hi[a], a] -= 1.0
    nrm = np.linalg.norm(normals, axis=1, keepdims=True)
    normals = np.where(nrm > 0, normals / np.maximum(nrm, 1e-12), 0.0)
    return pts, normals
