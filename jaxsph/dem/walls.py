"""Analytic plane walls for DEM, with the same contact laws as particle pairs.

A wall is a static ``Plane(normal, offset)``: the allowed region is ``normal . x >= offset`` (normal a unit vector
pointing into the domain).  The overlap with a particle of radius R at x is ``delta = R - (normal . x - offset)``;
the wall has infinite mass and radius (m* = m_i, R* = R_i) and its own Young's modulus / Poisson ratio.
Fixed wall *particles* are ordinary particles with ``consts.fixed = True`` (infinite mass, never moved).
"""

from __future__ import annotations

from dataclasses import dataclass

import jax.numpy as jnp


@dataclass(frozen=True)
class Plane:
    """A static (hashable) plane wall."""
    normal: tuple  # unit normal into the domain
    offset: float  # plane at normal . x = offset


def box_planes(lo, hi, axes=None, top=False):
    """Planes bounding [lo, hi] on ``axes`` (default all); the top (last axis, hi side) only if ``top``."""
    dim = len(lo)
    axes = range(dim) if axes is None else axes
    out = []
    for a in axes:
        n = [0.0] * dim
        n[a] = 1.0
        out.append(Plane(tuple(n), float(lo[a])))
        if a != dim - 1 or top:
            n = [0.0] * dim
            n[a] = -1.0
            out.append(Plane(tuple(n), -float(hi[a])))
    return tuple(out)


def floor(dim, height=0.0):
    n = [0.0] * dim
    n[-1] = 1.0
    return Plane(tuple(n), float(height))


def plane_arrays(planes, dtype):
    """(W, dim) normals and (W,) offsets."""
    return (jnp.asarray([p.normal for p in planes], dtype), jnp.asarray([p.offset for p in planes], dtype))


def wall_geometry(planes, pos, radius):
    """Overlap (N, W) and normals (W, dim) of every particle with every plane."""
    nrm, off = plane_arrays(planes, pos.dtype)
    dist = pos @ nrm.T - off[None, :]
    return radius[:, None] - dist, nrm, dist


@dataclass(frozen=True)
class Segment:
    """A static (hashable) 2-D wall segment from ``a`` to ``b`` (m), for walls that are not whole planes (the
    waterfall's ledge).  A particle of radius R at x touches it where its distance d to the segment's closest
    point c is under R: overlap delta = R - d, normal (x - c) / d (from the wall to the particle; at an end
    point the segment is rounded).  ``cap_a`` / ``cap_b``: the end point belongs to this segment; a corner
    shared by two segments of a polyline is given to one of them, so that a particle off a convex corner
    touches it once."""
    a: tuple
    b: tuple
    cap_a: bool = True
    cap_b: bool = True


def segment_geometry(segments, pos, radius):
    """Overlap (N, W), normals (N, W, 2) and closest-point parameters t in [0, 1] (N, W) of every particle
    (``pos`` (N, 2), ``radius`` (N,)) with every segment (``Segment``); an end point not capped gives no
    contact (overlap -1)."""
    dtype = pos.dtype
    a = jnp.asarray([s.a for s in segments], dtype)
    b = jnp.asarray([s.b for s in segments], dtype)
    ab = b - a
    t = jnp.clip((((pos[:, None, :] - a[None]) * ab[None]).sum(-1)) / (ab * ab).sum(-1)[None], 0.0, 1.0)
    c = a[None] + t[..., None] * ab[None]
    d = pos[:, None, :] - c
    dist2 = (d * d).sum(-1)
    ok = dist2 > 0.0
    dist = jnp.sqrt(jnp.where(ok, dist2, 1.0))
    nrm = jnp.where(ok[..., None], d / dist[..., None], 0.0)
    cap_a = jnp.asarray([s.cap_a for s in segments])
    cap_b = jnp.asarray([s.cap_b for s in segments])
    keep = ok & ((t > 0.0) | cap_a[None]) & ((t < 1.0) | cap_b[None])
    delta = jnp.where(keep, radius[:, None] - dist, -1.0)
    return delta, nrm, t
