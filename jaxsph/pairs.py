"""Lift scalar pair physics over a jax-md neighbour list.

Scalar pair physics (``sph/*_pair`` functions) is written once for one pair in terms of dr = x_i - x_j (m, the
minimum image in periodic boxes), r = |dr| and the fields of i and j; evaluated on the (N, K) arrays of a Dense
neighbour list (``neighbor_pairs``, ``gather_j``), numpy broadcasting does the lifting, and ``neighbor_sum``
sums over each particle's neighbours, masking the padding.  Distances are made safe: padded slots and coincident
particles get r = 1 and a zero mask, so neither the value nor its gradient can become NaN.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp


class Pairs(NamedTuple):
    j: jax.Array  # (N, K) neighbour index, N marks padding
    mask: jax.Array  # (N, K) bool: real pair with r > 0
    dr: jax.Array  # (N, K, dim) x_i - x_j
    r: jax.Array  # (N, K) safe distance


def neighbor_pairs(displacement: Callable, pos: jax.Array, idx: jax.Array, rows: slice = slice(None)) -> Pairs:
    """Pair geometry of a Dense neighbour list ``idx`` (N, K) at positions ``pos`` (N, dim), for the particles
    ``rows`` (a static slice: a contiguous block of particles, e.g. the fluid ones; default all)."""
    n = pos.shape[0]
    idx = idx[rows]
    pos_j = pos[jnp.minimum(idx, n - 1)]
    dr = jax.vmap(jax.vmap(displacement, (None, 0)), (0, 0))(pos[rows], pos_j).astype(pos.dtype)  # box may be f64
    r2 = jnp.sum(dr * dr, axis=-1)
    mask = (idx < n) & (r2 > 0.0)
    r = jnp.sqrt(jnp.where(mask, r2, 1.0))
    return Pairs(idx, mask, jnp.where(mask[..., None], dr, 0.0), r)


def gather_j(tree, pairs: Pairs):
    """Per-particle fields of each neighbour j, shape (N, K, ...)."""
    def take(x):
        return x[jnp.minimum(pairs.j, x.shape[0] - 1)]
    return jax.tree_util.tree_map(take, tree)


def neighbor_sum(values, mask):
    """sum_j values[i, j] over each particle's neighbours where ``mask`` (N, K) holds; values (N, K) or (N, K, d)."""
    mm = mask if values.ndim == 2 else mask[..., None]
    return jnp.sum(jnp.where(mm, values, 0.0), axis=1)


def safe_norm(x, axis=-1, eps=1e-30):
    """|x| with a finite gradient at x = 0."""
    s = jnp.sum(x * x, axis=axis)
    ok = s > eps
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, s, 1.0)), 0.0)
