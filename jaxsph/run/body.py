"""The scanned step bodies shared by ``rollout``, ``batched_rollout`` and the host driver ``simulate``.

A body advances a ``Carry`` (state, neighbour list, ``Health``, step count, overflow flag) by one step: the
neighbour update (jax-md rebuilds only when a particle moved past half the skin), the physics step, the flags
and the observables.  ``remat_body`` is the form the rematerialising options use: only the physics step and the
observables sit under ``jax.checkpoint``.
"""

from __future__ import annotations

import dataclasses
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from jaxsph.run.health import Health, healthy, merge_flags


class Carry(NamedTuple):
    state: object
    nbrs: object
    health: Health
    k: jax.Array  # steps done
    overflow: jax.Array  # bool: the neighbour list overflowed in a chunk that was then not applied


def compact_ok(nbrs) -> bool:
    """Neighbour ids (and the padding id N) fit in int16."""
    return nbrs.reference_position.shape[-2] < 32767


def pack(nbrs):
    return dataclasses.replace(nbrs, idx=nbrs.idx.astype(jnp.int16))


def unpack(nbrs):
    """The int32 ids of a packed list."""
    return dataclasses.replace(nbrs, idx=nbrs.idx.astype(jnp.int32))


def body_fn(model, params, consts, observe, fatal, k_end=None, compact=False):
    """One step: neighbour update, physics step, flags, observables.  ``compact``: the carried neighbour ids are
    int16 (reverse mode stores one carry per step or block: the ids are most of it)."""

    def advance(carry: Carry):
        nbrs = (unpack(carry.nbrs) if compact else carry.nbrs).update(
            lax.stop_gradient(carry.state.pos))
        state = model.step(carry.state, nbrs, params, consts)
        health = valid_flags(nbrs, carry.health, merge_flags(carry.health, *model.check(state, params, consts),
                                                             carry.k, fatal))
        return Carry(state, pack(nbrs) if compact else nbrs, health, carry.k + 1, carry.overflow)

    def body(carry: Carry, _):
        if k_end is None:
            new = advance(carry)
        else:
            new = lax.cond(carry.k < k_end, advance, lambda c: c, carry)
        obs = observe(new.state, params, consts) if observe is not None else ()
        return new, obs

    return body


def remat_body_fn(model, params, consts, observe, fatal, compact=False):
    """One step for the rematerialising options: the physics step and the observables under
    ``jax.checkpoint``, then flags and the neighbour update for the new positions (the carried list is the
    one of the carried state).  The update (a jax-md rebuild costs ~10 ms at 10 k particles; the dam break
    rebuilds ~110 times in 2 000 steps) and the flags take no part in the derivative and so are not recomputed
    in the backward pass, as they are when the whole step is rematerialised."""

    @partial(jax.checkpoint, prevent_cse=False)
    def physics(state, nbrs):
        new = model.step(state, unpack(nbrs) if compact else nbrs, params, consts)
        return new, (observe(new, params, consts) if observe is not None else ())

    def body(carry: Carry, _):
        # physics gets the packed ids (the residual it keeps per step stays int16) and unpacks its own copy
        state, obs = physics(carry.state, carry.nbrs)
        nbrs = (unpack(carry.nbrs) if compact else carry.nbrs).update(lax.stop_gradient(state.pos))
        health = valid_flags(carry.nbrs, carry.health, merge_flags(carry.health, *model.check(state, params, consts),
                                                                   carry.k, fatal))
        return Carry(state, pack(nbrs) if compact else nbrs, health, carry.k + 1, carry.overflow), obs

    return body


def overflowed(nbrs):
    return jnp.any(nbrs.did_buffer_overflow)


def valid_flags(nbrs, before: Health, after: Health) -> Health:
    """The flags of a step computed with ``nbrs``: ``after`` if the list held every neighbour, else ``before``
    (a step with dropped neighbours is invalid, and so are its flags; jax-md's overflow flag is sticky, so no
    later step of the run adds any).  The flags of the steps before an overflow are kept: a run that blows up
    (a time step far above its limit, a NaN) is reported at its step even when its list also overflowed."""
    return jax.tree_util.tree_map(lambda b, a: jnp.where(overflowed(nbrs), b, a), before, after)


def initial_carry(state0, nbrs0) -> Carry:
    """The carry at step 0: no flags, no steps done, no overflow."""
    return Carry(state0, nbrs0, healthy(), jnp.zeros((), jnp.int32), jnp.zeros((), bool))
