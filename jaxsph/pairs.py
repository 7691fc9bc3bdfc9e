"""Lift scalar pair physics over a jax-md neighbour list.

A pair function is written once for one pair, f(dr, r, i, j), where dr = x_i - x_j (m, the minimum image in
periodic boxes), r = |dr| and i, j are pytrees of per-particle fields of the two particles.  ``pair_sum``
evaluates it for all pairs of a Dense neighbour list at once (numpy broadcasting does the lifting) and sums
over each particle's neighbours, masking the padding.  Distances are made safe: padded slots and coincident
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


def neighbor_pairs(displacement: Callable, pos: jax.Array, idx: jax.Array) -> Pairs:
    """Pair geometry of a Dense neighbour list ``idx`` (N, K) at positions ``pos`` (N, dim)."""
    n = pos.shape[0]
    pos_j = pos[jnp.minimum(idx, n - 1)]
    dr = jax.vmap(jax.vmap(displacement, (None, 0)), (0, 0))(pos, pos_j).astype(pos.dtype)  # box may be f64
    r2 = jnp.sum(dr * dr, axis=-1)
    mask = (idx < n) & (r2 > 0.0)
    r = jnp.sqrt(jnp.where(mask, r2, 1.0))
    return Pairs(idx, mask, jnp.where(mask[..., None], dr, 0.0), r)


def gather_i(tree):
    """Per-particle fields of particle i, broadcastable against (N, K, ...)."""
    return jax.tree_util.tree_map(lambda x: x[:, None], tree)


def gather_j(tree, pairs: Pairs):
    """Per-particle fields of each neighbour j, shape (N, K, ...)."""
    def take(x):
        return x[jnp.minimum(pairs.j, x.shape[0] - 1)]
    return jax.tree_util.tree_map(take, tree)


def pair_sum(fn: Callable, pairs: Pairs, fields, mask=None):
    """sum_j fn(dr_ij, r_ij, fields_i, fields_j) over the neighbours of every particle.

    ``fn`` may return an array or a pytree of arrays of shape (N, K) or (N, K, dim); ``mask`` (N, K) further
    restricts which pairs count (e.g. fluid-fluid only).
    """
    m = pairs.mask if mask is None else pairs.mask & mask
    out = fn(pairs.dr, pairs.r[..., None], gather_i(fields), gather_j(fields, pairs))

    def reduce(v):
        mm = m if v.ndim == 2 else m[..., None]
        if v.ndim == 3 and v.shape[-1] == 1:
            v = v[..., 0]
            mm = m
        return jnp.sum(jnp.where(mm, v, 0.0), axis=1)

    return jax.tree_util.tree_map(reduce, out)


def safe_norm(x, axis=-1, eps=1e-30):
    """|x| with a finite gradient at x = 0."""
    s = jnp.sum(x * x, axis=axis)
    ok = s > eps
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, s, 1.0)), 0.0)
