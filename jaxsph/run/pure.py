"""``rollout``: ``n_steps`` of a model as one pure, differentiable ``lax.scan`` (jit, vmap, grad and jvp go
through it).  The neighbour list is sized by the caller on the host (jax-md cannot allocate under a trace) and
its overflow flag returned: the caller checks it (``simulate_fixed`` and ``neighbors.until_fits`` do)."""

from __future__ import annotations

import math
from typing import Callable, Optional

import jax
import jax.numpy as jnp
from jax import lax

from jaxsph.run.body import body_fn, compact_ok, initial_carry, pack, remat_body_fn, unpack
from jaxsph.run.health import FATAL_DEFAULT
from jaxsph.run.remat import Remat, resolve


def rollout(model, params, state0, consts, nbrs0, n_steps: int, observe: Optional[Callable] = None, *,
            remat: Remat | str = "none", fatal: int = FATAL_DEFAULT):
    """Run ``n_steps`` (static) and return (final state, observables stacked over steps, health, nbrs).

    ``observe(state, params, consts) -> pytree`` is recorded after every step.  ``remat``: the reverse-mode
    memory option (``jaxsph.run.remat``; a policy name or a ``Remat``).  With "step" and "nested" the neighbour
    update and the flags run once, after each step, so the returned list and its overflow flag are the final
    state's.
    """
    remat = resolve(remat, model, params, state0, consts, nbrs0, n_steps, observe)
    policy, chunk = remat.policy, remat.chunk
    compact = policy in ("step", "block", "nested") and compact_ok(nbrs0)
    if policy in ("step", "nested"):  # the list is updated after each step, outside the recomputed part
        nbrs0 = nbrs0.update(lax.stop_gradient(state0.pos))
        body = remat_body_fn(model, params, consts, observe, fatal, compact)
    else:  # a plain forward measured 5 % faster with the update first (10 k particles, 2 000 steps)
        body = body_fn(model, params, consts, observe, fatal, compact=compact)
    carry = initial_carry(state0, pack(nbrs0) if compact else nbrs0)
    if policy in ("block", "nested"):
        chunk = chunk or (8 if policy == "block" else max(1, int(round(math.sqrt(n_steps)))))
        n_chunks, rest = divmod(n_steps, chunk)

        @jax.checkpoint
        def chunk_fn(c, _):
            return lax.scan(body, c, None, length=chunk)

        carry, obs = lax.scan(chunk_fn, carry, None, length=n_chunks)
        obs = jax.tree_util.tree_map(lambda x: x.reshape((-1,) + x.shape[2:]), obs)
        if rest:
            carry, obs2 = lax.scan(body, carry, None, length=rest)
            obs = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b]), obs, obs2)
    else:
        carry, obs = lax.scan(body, carry, None, length=n_steps)
    return carry.state, obs, carry.health, unpack(carry.nbrs) if compact else carry.nbrs
