"""Flags carried through the scan: the ``Health`` record of a run and its conversion to ``SimulationError``.

Each step's ``model.check`` returns (flags, first offending particle, wall crossings); ``merge_flags`` folds them
into the carried ``Health`` (elementwise, so a batch of runs carries a batch of records), and the host raises
the first fatal flag with ``raise_on``, naming the step, the time (s) and the particle.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxsph.flags import Flag, SimulationError

FATAL_DEFAULT = int(Flag.NAN | Flag.DENSITY | Flag.TIME_STEP | Flag.LEFT_BOX | Flag.WALL_CROSSING | Flag.PENETRATION
                    | Flag.INFLOW | Flag.CONTACT_OVERFLOW)


class Health(NamedTuple):
    flags: jax.Array  # int32 bitmask of every flag raised so far
    step: jax.Array  # first step at which a fatal flag was raised (-1: none)
    particle: jax.Array  # the offending particle at that step
    first_flags: jax.Array  # the fatal flags raised at that step
    crossings: jax.Array  # largest number of fluid particles inside walls at any step


def healthy() -> Health:
    z = jnp.zeros((), jnp.int32)
    return Health(z, z - 1, z - 1, z, z)


def merge_flags(h: Health, flags, part, cross, k, fatal) -> Health:
    """``h`` with the flags of step ``k`` (``model.check``'s flags, first particle, wall crossings) merged in;
    the first step with a fatal flag is kept with its particle.  Elementwise, so batched health works too."""
    first = (h.step < 0) & ((flags & fatal) != 0)
    return Health(h.flags | flags, jnp.where(first, k, h.step), jnp.where(first, part, h.particle),
                  jnp.where(first, flags & fatal, h.first_flags), jnp.maximum(h.crossings, cross))


def merge_health(a: Health, b: Health) -> Health:
    """Two records of consecutive runs (``b`` after ``a``, steps already global): the first fatal step wins."""
    first = (a.step < 0) & (b.step >= 0)
    return Health(a.flags | b.flags, jnp.where(first, b.step, a.step), jnp.where(first, b.particle, a.particle),
                  jnp.where(first, b.first_flags, a.first_flags), jnp.maximum(a.crossings, b.crossings))


def raise_on(health: Health, dt: float, fatal: int = FATAL_DEFAULT):
    """Turn a fatal flag into a ``SimulationError`` naming step, time and particle (and the batch member)."""
    h = jax.device_get(health)
    step = int(np.asarray(h.step).max()) if np.ndim(h.step) else int(h.step)
    if step >= 0:
        if np.ndim(h.step):
            b = int(np.argmax(np.asarray(h.step) >= 0))
            dt_b = np.ravel(np.asarray(dt))
            err = SimulationError(int(h.first_flags[b]), int(h.step[b]), (int(h.step[b]) + 1) * float(dt_b[b % dt_b.size]),
                                  int(h.particle[b]), f"batch member {b}")
            err.member = b
            raise err
        raise SimulationError(int(h.first_flags), step, (step + 1) * float(dt), int(h.particle))
