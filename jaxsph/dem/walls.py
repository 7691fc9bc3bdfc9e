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
