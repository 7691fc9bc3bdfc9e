"""``sweep(setup, c0=[...], ...)``: one batched run of a scene over any traced parameters.

Every keyword names a field of the scene's traced parameters (``SPHParams`` or ``DEMParams``) and gives one value
per member; all members run in ONE jit of ``batched_rollout`` (``simulate_fixed(batched=True)``: the neighbour
list sized on the host and regrown on overflow, the batch sharded over devices when more than one is present).
Geometry numbers that are not parameters (a waterfall's fall height) are swept by the scene's own study
(``jaxsph sweep waterfall``).
"""

from __future__ import annotations

from typing import Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np

from jaxsph.run.driver import simulate_fixed
from jaxsph.run.health import Health, raise_on


class SweepResult(NamedTuple):
    values: dict  # name -> (B,) numpy array: the swept values, member by member
    state: object  # final states, leading axis B
    observables: dict  # name -> (B, n_steps, ...) numpy array
    health: Health  # (B,) flags


def sweep(setup, *, observe: Optional[Callable] = None, shard: Optional[bool] = None, **values) -> SweepResult:
    """Run ``setup`` once per member of ``values`` (``c0=[20, 25, 30]``; several names zip member by member) in
    one batched program; raises ``SimulationError`` naming the first member with a fatal flag."""
    if not values:
        raise ValueError("sweep: name at least one parameter, e.g. sweep(setup, c0=[20.0, 25.0])")
    fields = type(setup.params)._fields
    unknown = [k for k in values if k not in fields]
    if unknown:
        raise ValueError(f"sweep: {', '.join(unknown)} is not a traced parameter; allowed: {', '.join(fields)}")
    arrays = {k: np.atleast_1d(np.asarray(v, float)) for k, v in values.items()}
    sizes = {k: a.shape[0] for k, a in arrays.items()}
    if len(set(sizes.values())) != 1 or 0 in sizes.values():
        raise ValueError(f"sweep: every parameter needs the same non-zero number of values, got {sizes}")
    B = next(iter(sizes.values()))

    def stack(tree):
        return jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (B,) + jnp.shape(x)), tree)

    params = stack(setup.params)
    params = params._replace(**{k: jnp.asarray(a, jnp.asarray(getattr(setup.params, k)).dtype)
                                for k, a in arrays.items()})
    batch = setup._replace(params=params, state0=stack(setup.state0), consts=stack(setup.consts))
    state, obs, health, _ = simulate_fixed(batch, observe=observe, batched=True, shard=shard)
    raise_on(health, params.dt)
    return SweepResult(arrays, state, jax.tree_util.tree_map(np.asarray, obs), jax.device_get(health))
