"""Rematerialisation (gradient checkpointing) for reverse mode through a whole run.

Reverse mode stores what each step's backward pass needs.  The policies trade that memory for recomputation:

- ``"none"``: every step's residuals are stored (fastest, most memory);
- ``"step"``: each step's physics and observables are recomputed in the backward pass; one carry is stored per
  step (the neighbour update and the flags run once, after the step);
- ``"block"``: blocks of ``chunk`` steps are recomputed; one carry per block and one block's residuals
  (memory ~ 2 sqrt(n carry residual));
- ``"nested"``: chunks of ~sqrt(n) steps and each step inside (two recomputations, least memory);
- ``"auto"``: the fastest policy whose estimated memory fits ``memory_budget_gb`` (``choose_remat``).

The checkpointed policies carry the neighbour ids as int16 (N < 32767): they are most of a stored carry.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Optional

import jax
import numpy as np

from jaxsph.run.body import body_fn, compact_ok, initial_carry, pack
from jaxsph.run.health import FATAL_DEFAULT

REMAT_POLICIES = ("auto", "none", "step", "block", "nested")


@dataclass(frozen=True, kw_only=True)
class Remat:
    """Reverse-mode memory option of ``rollout`` (see the module doc): ``policy`` one of ``REMAT_POLICIES``;
    ``chunk`` steps per block ("block", "nested"; None: 8 for "block", ~sqrt(n) for "nested"); ``memory_budget_gb``
    the budget "auto" fits (None: ``default_memory_budget_gb()``; under ``vmap`` pass budget / batch size)."""
    policy: str = "none"
    chunk: Optional[int] = None
    memory_budget_gb: Optional[float] = None

    def __post_init__(self):
        if self.policy not in REMAT_POLICIES:
            raise ValueError(f"remat: unknown policy '{self.policy}', allowed: {', '.join(REMAT_POLICIES)}")


def as_remat(remat) -> Remat:
    """A ``Remat`` from a ``Remat`` or a policy name."""
    return remat if isinstance(remat, Remat) else Remat(policy=str(remat))


def _nbytes(tree) -> int:
    return int(sum(np.prod(x.shape, dtype=np.int64) * np.dtype(x.dtype).itemsize
                   for x in jax.tree_util.tree_leaves(tree) if hasattr(x, "shape")))


def reverse_memory(model, params, state0, consts, nbrs0, observe=None) -> tuple:
    """(bytes of the scan carry as the checkpointed options store it, bytes reverse mode saves per step without
    checkpointing), from shapes only (``jax.eval_shape`` of ``jax.vjp`` of one step: its closure holds the
    residuals)."""
    carry = initial_carry(state0, nbrs0)
    stored = carry._replace(nbrs=pack(nbrs0)) if compact_ok(nbrs0) else carry

    def one(c, p):
        return body_fn(model, p, consts, observe, FATAL_DEFAULT)(c, None)

    res = jax.eval_shape(lambda c, p: jax.vjp(one, c, p)[1], carry, params)
    return _nbytes(stored), _nbytes(res)


def remat_costs(n_steps: int, carry_bytes: int, step_bytes: int) -> dict:
    """Estimated reverse-mode memory (bytes) and forward recomputations of each policy, with the best block size."""
    k = int(min(n_steps, max(1, round(math.sqrt(n_steps * carry_bytes / max(step_bytes, 1))))))
    c = int(max(1, round(math.sqrt(n_steps))))
    return {
        "none": dict(bytes=n_steps * step_bytes, recomputations=0, chunk=None),
        "block": dict(bytes=math.ceil(n_steps / k) * carry_bytes + k * step_bytes, recomputations=1, chunk=k),
        "step": dict(bytes=n_steps * carry_bytes + step_bytes, recomputations=1, chunk=None),
        "nested": dict(bytes=(math.ceil(n_steps / c) + c) * carry_bytes + step_bytes, recomputations=2, chunk=c),
    }


def default_memory_budget_gb() -> float:
    """$JAXSPH_GRAD_MEMORY_GB, else half the accelerator's memory, else a quarter of the host's RAM."""
    if "JAXSPH_GRAD_MEMORY_GB" in os.environ:
        return float(os.environ["JAXSPH_GRAD_MEMORY_GB"])
    dev = jax.devices()[0]
    if dev.platform != "cpu":
        try:
            return 0.5 * dev.memory_stats()["bytes_limit"] / 2 ** 30
        except Exception:  # pragma: no cover - backend without memory stats
            pass
    return 0.25 * os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2 ** 30


def choose_remat(model, params, state0, consts, nbrs0, n_steps, observe=None, memory_budget_gb=None):
    """(policy, chunk, costs): the fastest policy whose estimated memory fits the budget, in the order measured
    on a 10 k-particle, 2 000-step dam break (docs, gradients page): "none", then "step", then "nested"
    ("block" stores a whole block's residuals and measured slower than "nested").  Budget: ``memory_budget_gb``
    or ``default_memory_budget_gb()``."""
    budget = memory_budget_gb if memory_budget_gb is not None else default_memory_budget_gb()
    costs = remat_costs(n_steps, *reverse_memory(model, params, state0, consts, nbrs0, observe))
    for name in ("none", "step"):
        if costs[name]["bytes"] <= budget * 2 ** 30:
            return name, costs[name]["chunk"], costs
    return "nested", costs["nested"]["chunk"], costs


def resolve(remat, model, params, state0, consts, nbrs0, n_steps, observe=None) -> Remat:
    """``remat`` with "auto" replaced by the chosen policy and its chunk."""
    remat = as_remat(remat)
    if remat.policy != "auto":
        return remat
    policy, chunk, _ = choose_remat(model, params, state0, consts, nbrs0, n_steps, observe, remat.memory_budget_gb)
    return Remat(policy=policy, chunk=remat.chunk or chunk, memory_budget_gb=remat.memory_budget_gb)
