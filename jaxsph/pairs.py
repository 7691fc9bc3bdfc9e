"""Lift scalar pair physics over a jax-md neighbour list.

Scalar pair physics (``sph/*_pair`` functions) is written once for one pair in terms of dr = x_i - x_j (m, the
minimum image in periodic boxes), r = |dr| and the fields of i and j; evaluated on the (N, K) arrays of a Dense
neighbour list (``neighbor_pairs``, ``gather_j``), numpy broadcasting does the lifting, and ``neighbor_sum``
sums over each particle's neighbours, masking the padding.  Distances are made safe: padded slots and coincident
particles get r = 1 and a zero mask, so neither the value nor its gradient can become NaN.  Every gathered
field is computed into memory first (``materialize``).
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
from jax import lax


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
    pos_j = _take(pos, idx)
    dr = jax.vmap(jax.vmap(displacement, (None, 0)), (0, 0))(pos[rows], pos_j).astype(pos.dtype)  # box may be f64
    r2 = jnp.sum(dr * dr, axis=-1)
    mask = (idx < n) & (r2 > 0.0)
    r = jnp.sqrt(jnp.where(mask, r2, 1.0))
    return Pairs(idx, mask, jnp.where(mask[..., None], dr, 0.0), r)


def row_pairs(displacement: Callable, pos: jax.Array, rows: jax.Array, idx: jax.Array) -> Pairs:
    """Pair geometry of the lists ``idx`` (M, K) of the particles ``rows`` (M,) (particle ids, N marking an
    unused row, whose entries are all N): ``neighbor_pairs`` for rows given by id."""
    n = pos.shape[0]
    pos_j = _take(pos, idx)
    dr = jax.vmap(jax.vmap(displacement, (None, 0)), (0, 0))(pos[jnp.minimum(rows, n - 1)], pos_j).astype(pos.dtype)
    r2 = jnp.sum(dr * dr, axis=-1)
    mask = (idx < n) & (r2 > 0.0)
    r = jnp.sqrt(jnp.where(mask, r2, 1.0))
    return Pairs(idx, mask, jnp.where(mask[..., None], dr, 0.0), r)


def materialize(x):
    """``x``, computed into memory before it is used.  XLA on CPU fuses an elementwise producer into the operand
    of a gather and evaluates it once per gathered element: a Tait pressure, gathered for 45 neighbour slots,
    raised rho to the power gamma 45 times per particle.  An optimisation barrier does not prevent this on CPU
    (it is removed before fusion); a conditional is not fused through.  Its predicate is data-dependent so it
    is not folded.  The first branch returns ``x``; the second, taken only when the first element is NaN,
    returns ``x + 0.0`` (the same values, except that -0.0 becomes 0.0).  An empty array is returned as it is."""
    if x.size == 0:
        return x
    return lax.cond(jnp.isnan(x.ravel()[0]), lambda a: a + 0.0, lambda a: a, x)


def _take(x, j):
    if jnp.issubdtype(x.dtype, jnp.inexact) and x.size:
        x = materialize(x)
    return x[jnp.minimum(j, x.shape[0] - 1)]


def gather_j(tree, pairs: Pairs):
    """Per-particle fields of each neighbour j, shape (N, K, ...)."""
    return jax.tree_util.tree_map(lambda x: _take(x, pairs.j), tree)


def neighbor_sum(values, mask):
    """sum_j values[i, j] over each particle's neighbours where ``mask`` (N, K) holds; values (N, K) or (N, K, d)."""
    mm = mask if values.ndim == 2 else mask[..., None]
    return jnp.sum(jnp.where(mm, values, 0.0), axis=1)


def neighbor_sums(*terms):
    """sum_j sum_t values_t[i, j] over each particle's neighbours, for terms (values_t, mask_t): the terms of one
    rate go through one reduction.  With separate sums (one per term, then added) the dam break's plain forward
    run took 1.18x as long on CPU, its gradients 1.04-1.07x (200 steps at 10 k particles, in one process)."""
    total = sum(jnp.where(m if v.ndim == 2 else m[..., None], v, 0.0) for v, m in terms)
    return jnp.sum(total, axis=1)


def safe_norm(x, axis=-1, eps=1e-30):
    """|x| with a finite gradient at x = 0."""
    s = jnp.sum(x * x, axis=axis)
    ok = s > eps
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, s, 1.0)), 0.0)
