"""Neighbour lists from ``jax_md.partition.neighbor_list``: allocation (single and batched), growth on overflow.

jax-md facts this module handles (jax-md 0.2.29):
- ``allocate`` runs on the host only (not under jit/vmap); updates run inside the scanned step.
- ``did_buffer_overflow`` is a sticky bitmask; on overflow neighbours are dropped silently, so the runner checks
  it after every chunk and re-runs the chunk with a list grown geometrically (``grow``, x ``GROWTH``);
  fixed-capacity runs go through ``until_fits``.
- A box side below 3 (cutoff + skin) disables the cell list (O(N^2)); ``make`` warns.
- For vmap every member needs the same static capacities: ``allocate_batch`` sizes each member on the host
  and rebuilds all with the worst case; members with bit-identical start positions (a sweep over a material
  parameter) share one host allocation, which is the slow, op-by-op part.
"""

from __future__ import annotations

import dataclasses
import warnings

import jax
import jax.numpy as jnp
import numpy as np
from jax_md import partition, space

from jaxsph.flags import Flag, SimulationError

# The one growth rule: a list that overflowed is re-allocated with at least GROWTH x its capacity (geometric, so
# a re-run cannot loop forever), or the fresh allocation's capacity if larger.  Every slot costs ~4 % of an SPH
# step and counts past the initial 1.25 x allocation are rare (waterfall: max 31 of 32 slots to 0.75 s).
GROWTH = 1.25
MAX_REGROWS = 6  # regrows of a fixed-capacity run before it is given up (``until_fits``)

@dataclasses.dataclass(frozen=True)
class NeighborSpec:
    """Static (hashable) description of a neighbour search: box (m) per axis, cutoff and skin (m), periodicity."""
    box: tuple
    cutoff: float
    skin: float
    periodic: bool = False
    capacity_multiplier: float = 1.25
    wall_from: int | None = None  # rows >= wall_from are walls: wall-wall pairs are left out of the list

    def __post_init__(self):
        object.__setattr__(self, "box", tuple(float(b) for b in self.box))


def displacement_fn(spec: NeighborSpec):
    box = jnp.asarray(spec.box)
    disp, _ = space.periodic(box) if spec.periodic else space.free()
    return disp


def make(spec: NeighborSpec):
    """jax-md NeighborListFns for the spec (Dense format)."""
    box = np.asarray(spec.box, dtype=float)
    if np.any(box < 3.0 * (spec.cutoff + spec.skin)):
        warnings.warn(f"neighbour box {tuple(box)} is under 3*(cutoff+skin)={3 * (spec.cutoff + spec.skin):.4g} "
                      "on some axis: jax-md falls back to an O(N^2) search", stacklevel=2)
    return partition.neighbor_list(displacement_fn(spec), jnp.asarray(box), spec.cutoff,
                                   dr_threshold=spec.skin, capacity_multiplier=spec.capacity_multiplier,
                                   format=partition.Dense, custom_mask_function=_wall_mask(spec.wall_from))


def _wall_mask(wall_from):
    """jax-md custom mask dropping wall-wall candidates (row and neighbour both >= ``wall_from``): no SPH term
    uses them (wall rows only extrapolate from fluid neighbours), and in the dense list they set the capacity
    of every row (a wall corner held 26-28 neighbours where the fluid held 25)."""
    if wall_from is None:
        return None

    def mask(idx):
        n = idx.shape[0]
        wall_row = (jnp.arange(n) >= wall_from)[:, None]
        return jnp.where(wall_row & (idx >= wall_from), n, idx)
    return mask


def rebuild_with(fn, pos, template, spec: NeighborSpec, max_occupancy=None, cell_capacity=None):
    """A full rebuild of ``template`` at ``pos`` with the given static capacities (forced past the skin test)."""
    occ = template.max_occupancy if max_occupancy is None else int(max_occupancy)
    n = pos.shape[0]
    t = dataclasses.replace(
        template,
        idx=jnp.full((n, occ), n, jnp.int32),
        max_occupancy=occ,
        cell_list_capacity=template.cell_list_capacity if cell_capacity is None else int(cell_capacity),
        reference_position=pos + jnp.asarray([0.5 * spec.box[0]] + [0.0] * (pos.shape[1] - 1), pos.dtype),
    )
    return fn.update(pos, t)


def allocate(fn, pos, spec: NeighborSpec, extra_capacity: int = 0, capacity: int | None = None):
    """Allocate on the host; ``capacity`` forces the per-particle slot count (used to test overflow)."""
    nbrs = fn.allocate(pos, extra_capacity=extra_capacity)
    if capacity is not None:
        nbrs = rebuild_with(fn, pos, nbrs, spec, max_occupancy=capacity)
    return nbrs


def overflowed(nbrs) -> bool:
    return bool(np.any(np.asarray(nbrs.did_buffer_overflow)))


def grow(fn, pos, spec: NeighborSpec, old, factor: float = GROWTH):
    """Re-allocate at ``pos`` with at least ``factor`` times the old capacity (geometric growth)."""
    fresh = fn.allocate(pos)
    occ = max(fresh.max_occupancy, int(np.ceil(factor * old.max_occupancy)))
    cell = fresh.cell_list_capacity
    if cell is not None and old.cell_list_capacity is not None:
        cell = max(cell, int(np.ceil(factor * old.cell_list_capacity)))
    occ = min(occ, pos.shape[0] - 1) if pos.shape[0] > 1 else occ
    return rebuild_with(fn, pos, fresh, spec, max_occupancy=occ, cell_capacity=cell)


def _same_start(pos_batch):
    """For each member, the first member with bit-identical positions (members sharing a start, e.g. a sweep
    over a material parameter, share one host-side allocation: the lists depend on the positions only)."""
    host = np.asarray(pos_batch)
    first = []
    for b in range(host.shape[0]):
        first.append(next((a for a in sorted(set(first)) if np.array_equal(host[a], host[b])), b))
    return first


def _stack_members(members: dict, first):
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *[members[a] for a in first])


def allocate_batch(fn, pos_batch, spec: NeighborSpec, extra_capacity: int = 0, capacity: int | None = None):
    """One neighbour list per batch member, all with the worst-case capacities (or ``capacity`` slots per
    particle), stacked along axis 0."""
    pos_batch = jnp.asarray(pos_batch)
    first = _same_start(pos_batch)
    uniq = sorted(set(first))
    singles = {b: fn.allocate(pos_batch[b], extra_capacity=extra_capacity) for b in uniq}
    occ = max(s.max_occupancy for s in singles.values()) if capacity is None else int(capacity)
    cells = [s.cell_list_capacity for s in singles.values() if s.cell_list_capacity is not None]
    cell = max(cells) if cells else None
    members = {b: rebuild_with(fn, pos_batch[b], singles[uniq[0]], spec, max_occupancy=occ, cell_capacity=cell)
               for b in uniq}
    return _stack_members(members, first)


def grow_batch(fn, pos_batch, spec: NeighborSpec, old, factor: float = GROWTH):
    """``grow`` for every member of a stacked batch, then all rebuilt with the worst-case capacities."""
    first = _same_start(pos_batch)
    uniq = sorted(set(first))
    members = {b: grow(fn, pos_batch[b], spec, jax.tree_util.tree_map(lambda x: x[b], old), factor) for b in uniq}
    occ = max(m.max_occupancy for m in members.values())
    cells = [m.cell_list_capacity for m in members.values() if m.cell_list_capacity is not None]
    cell = max(cells) if cells else None
    members = {b: rebuild_with(fn, pos_batch[b], members[uniq[0]], spec, max_occupancy=occ, cell_capacity=cell)
               for b in uniq}
    return _stack_members(members, first)


def until_fits(attempt, nbrs, regrow, *, max_regrows: int = MAX_REGROWS, on_regrow=None, n_steps: int = -1):
    """The one overflow-and-regrow loop of every fixed-capacity run (a jitted ``rollout``, a batched sweep, a
    calibration gradient): ``out, overflowed = attempt(nbrs)``; while it overflowed (jax-md dropped neighbours,
    so ``out`` is invalid) ``nbrs = regrow(nbrs)`` (``grow`` / ``grow_batch``: x ``GROWTH``) and try again.

    Returns (out, nbrs, regrows).  After ``max_regrows`` regrows that still overflow, raises
    ``SimulationError(NEIGHBOR_OVERFLOW)`` at step ``n_steps``.  ``on_regrow(nbrs)`` is called after each regrow (e.g. to log)."""
    for k in range(max_regrows + 1):
        out, over = attempt(nbrs)
        if not bool(np.any(np.asarray(over))):
            return out, nbrs, k
        if k == max_regrows:
            break
        nbrs = regrow(nbrs)
        if on_regrow is not None:
            on_regrow(nbrs)
    raise SimulationError(int(Flag.NEIGHBOR_OVERFLOW), n_steps, float("nan"), -1)
