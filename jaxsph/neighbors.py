"""Dense neighbour lists: in 3-D on jax-md's cell list with their own per-row compaction (``cell_neighbor_list``:
jax-md's ids, order and overflow codes); ``jax_md.partition.neighbor_list`` in 2-D and where the box is too small
for cells:
allocation (single and batched), growth on overflow.

In 3-D with a fluid/wall split (``NeighborSpec.wall_from``) the list is a ``SplitNeighborList``: ``idx`` holds the
fluid rows only, and the wall rows that can see fluid get a narrow list of their own (``wall_rows``, ``wall_idx``),
each part with its own capacity and overflow bit.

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
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from jaxsph._jax_md import dataclasses as jmd_dataclasses
from jaxsph._jax_md import partition, space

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
    wall_rows: bool = True  # with wall_from, in 3-D: the wall rows that see fluid carry a list of that fluid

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
    # 3-D: the bit-packed compaction (27 cells x their capacity candidates per particle; a forced rebuild of
    # 21 832 particles 1 254 -> 416 ms).  2-D (9 cells): jax-md's own list, which compiles and runs a small scene
    # cheaper (a 416-particle dam break, 355 steps with compile: 3.7 against 5.5 CPU s)
    if len(box) == 3 and np.all(spec.cutoff + spec.skin < box / 3.0):
        if spec.wall_from is not None:
            return cell_neighbor_list(displacement_fn(spec), box, spec.cutoff, spec.skin, spec.capacity_multiplier,
                                      wall_from=spec.wall_from, wall_rows=spec.wall_rows)
        return cell_neighbor_list(displacement_fn(spec), box, spec.cutoff, spec.skin, spec.capacity_multiplier)
    return partition.neighbor_list(displacement_fn(spec), jnp.asarray(box), spec.cutoff,
                                   dr_threshold=spec.skin, capacity_multiplier=spec.capacity_multiplier,
                                   format=partition.Dense, custom_mask_function=_wall_mask(spec.wall_from))


def _row_bits(mask):
    """Each row of a boolean (rows, K) mask packed into ceil(K/32) uint32 words (bit b of word w = column 32w + b)."""
    k = mask.shape[1]
    words = -(-k // 32)
    m = jnp.pad(mask, ((0, 0), (0, 32 * words - k))).reshape(mask.shape[0], words, 32).astype(jnp.uint32)
    return jnp.sum(m << jnp.arange(32, dtype=jnp.uint32), axis=2, dtype=jnp.uint32)


def _nth_set_bit(x, r):
    """Index of the (r+1)-th set bit (from bit 0) of uint32 ``x``, for 0 <= r < popcount(x): a binary search
    on the popcount of the low half."""
    pos = jnp.zeros(x.shape, jnp.int32)
    for width in (16, 8, 4, 2, 1):
        low = jax.lax.population_count(x & jnp.uint32((1 << width) - 1)).astype(jnp.int32)
        up = r >= low
        r = jnp.where(up, r - low, r)
        x = jnp.where(up, x >> jnp.uint32(width), x)
        pos = pos + jnp.where(up, width, 0)
    return pos


@partial(jax.jit, static_argnums=(1, 2))
def _compact_rows(idx, n, width=None):
    """Stable per-row compaction of a candidate array: the entries ``< n`` of each row in their order, in
    ``width`` columns (default all K), then ``n``; returns (compacted (rows, width), count per row).

    The mask is packed into 32-bit words, so only the packing touches all K columns; slot j of a row reads the
    word holding its (j+1)-th entry (``searchsorted`` on the words' running popcount) and the bit within it
    (``_nth_set_bit``).  This replaces jax-md's ``cumsum`` + scatter over all K columns, which dominated a 3-D
    rebuild on CPU, and gives the same array."""
    rows, k = idx.shape
    width = k if width is None else int(width)
    bits = _row_bits(idx < n)
    pop = jax.lax.population_count(bits).astype(jnp.int32)
    cum = jnp.cumsum(pop, axis=1)
    count = cum[:, -1]
    slot = jnp.arange(width, dtype=jnp.int32)
    w = jax.vmap(lambda c: jnp.searchsorted(c, slot + 1, side="left", method="scan"))(cum).astype(jnp.int32)
    valid = slot[None, :] < count[:, None]
    w = jnp.minimum(w, bits.shape[1] - 1)
    before = jnp.take_along_axis(cum - pop, w, axis=1)
    bit = _nth_set_bit(jnp.take_along_axis(bits, w, axis=1), slot[None, :] - before)
    col = jnp.minimum(32 * w + bit, k - 1)
    return jnp.where(valid, jnp.take_along_axis(idx, col, axis=1), n), count


# Overflow bits of the wall part of a ``SplitNeighborList`` (jax-md's codes use bits 0-3 of the uint8 code)
WALL_ROWS_OVERFLOW = 32  # more wall particles see fluid than the list has wall rows (``wall_capacity``)
WALL_SLOTS_OVERFLOW = 64  # a wall row has more fluid neighbours than its slots (``wall_occupancy``)


@jmd_dataclasses.dataclass
class SplitNeighborList(partition.NeighborList):
    """A jax-md Dense list whose ``idx`` (n_fluid, max_occupancy) holds the fluid rows (particles
    0 .. n_fluid - 1: fluid and wall neighbours), plus the wall rows that have fluid within r_cutoff + skin at
    the build: ``wall_rows`` (wall_capacity,) their particle ids in increasing order, N for an unused row, and
    ``wall_idx`` (wall_capacity, wall_occupancy) their fluid neighbours (N padding).  A wall particle without
    a row has no fluid within r_cutoff + skin at the build and so none within r_cutoff until the next one (each
    particle moves less than skin/2 in between): every sum over its fluid neighbours is zero.
    ``did_buffer_overflow`` also reports the wall part's bits (``WALL_ROWS_OVERFLOW``, ``WALL_SLOTS_OVERFLOW``)."""
    wall_rows: jax.Array
    wall_idx: jax.Array
    wall_capacity: int = jmd_dataclasses.static_field()
    wall_occupancy: int = jmd_dataclasses.static_field()

    @property
    def did_buffer_overflow(self):
        return self.error.code & (partition.PEC.NEIGHBOR_LIST_OVERFLOW | partition.PEC.CELL_LIST_OVERFLOW
                                  | WALL_ROWS_OVERFLOW | WALL_SLOTS_OVERFLOW)


def cell_neighbor_list(displacement, box, r_cutoff, skin, capacity_multiplier, custom_mask=None, wall_from=None,
                       wall_rows=True):
    """Dense neighbour lists on jax-md's cell list, the same set and order as ``partition.neighbor_list``
    (format Dense, self excluded, ``custom_mask`` applied, pairs within ``r_cutoff + skin``; rebuilt when a
    particle moved more than skin/2 since the last build), with the compaction done by ``_compact_rows``.

    The candidates are the particles of the 3^dim cells around each particle's cell (cell side r_cutoff + skin,
    jax-md ``cell_list``), dropped where the squared distance is not below (r_cutoff + skin)^2, as in jax-md 0.2.29
    ``cell_list_candidate_fn``.  Overflow flags are jax-md's: ``NEIGHBOR_LIST_OVERFLOW`` when a row has more
    neighbours than ``max_occupancy`` slots, ``CELL_LIST_OVERFLOW`` when a cell overflowed.

    ``wall_from`` (particles >= wall_from are walls; ``custom_mask`` is then not used): a ``SplitNeighborList``.
    Its fluid rows are the rows 0 .. wall_from - 1 of the list above with jax-md's wall mask (``_wall_mask``);
    with ``wall_rows``, the wall particles named in some fluid row (those with fluid within r_cutoff + skin)
    get rows holding their fluid neighbours only, in the order of those rows of the list above.  Each part is
    sized at allocation from its own fullest row (and the wall-row count from the walls that see fluid), times
    ``capacity_multiplier``."""
    # jax-md's arithmetic: the box in float32, cutoff = r_cutoff + skin and its square in the default float
    # (float64 under x64), weakly typed; numpy, since ``make`` may run under a trace
    box = np.asarray(box, dtype=np.float32)
    ft = np.float64 if jax.config.jax_enable_x64 else np.float32
    cutoff_a = np.asarray(ft(r_cutoff) + ft(skin), ft)
    cutoff = float(cutoff_a)
    cutoff_sq = float(cutoff_a * cutoff_a)
    threshold_sq = np.float32((np.float32(skin) / np.float32(2)) ** 2)  # numpy: ``make`` may run under a trace
    metric_sq = partition._displacement_or_metric_to_metric_sq(displacement)
    cl_fn = partition.cell_list(box, cutoff_a, capacity_multiplier)
    split = wall_from is not None
    nf = wall_from

    def candidates(position, cl, rows=None):
        """(rows, 27 cap) candidate ids of the particles ``rows`` (all: None; a static slice; or an id array,
        N marking an unused row, whose candidates are all N)."""
        n, dim = position.shape
        cap = cl.id_buffer.shape[dim]
        buf_shape = cl.id_buffer.shape[:dim]
        cells_per_side = jnp.array(buf_shape[::-1], jnp.int32)
        shifts = partition._neighboring_cells_arr(dim)
        if rows is None:
            own, pos_r, row_id = cl.particle_cell_id, position, jnp.arange(n, dtype=jnp.int32)
        elif isinstance(rows, slice):
            own, pos_r, row_id = cl.particle_cell_id[rows], position[rows], jnp.arange(n, dtype=jnp.int32)[rows]
        else:
            safe = jnp.minimum(rows, n - 1)
            own, pos_r, row_id = cl.particle_cell_id[safe], position[safe], rows
        m = pos_r.shape[0]
        shifted = jnp.mod(own[:, None, :] + shifts[None, :, :], cells_per_side[None, None, :])
        mult = [1]
        for i in range(1, dim):
            mult.append(mult[-1] * buf_shape[dim - i])
        cell_1d = jnp.sum(shifted * jnp.array(mult, jnp.int32), axis=2).reshape(-1)
        ids = cl.id_buffer.reshape((-1, cap))[cell_1d].reshape(m, -1)
        nbr_pos = cl.position_buffer.reshape((-1, cap, dim))[cell_1d].reshape(m, -1, dim)
        d = space.map_bond(metric_sq)
        pos_b = jnp.broadcast_to(pos_r[:, None, :], nbr_pos.shape)
        d2 = d(pos_b.reshape(-1, dim), nbr_pos.reshape(-1, dim)).reshape(ids.shape)
        idx = jnp.where(d2 < cutoff_sq, ids, n)
        idx = jnp.where((idx == row_id[:, None]) | (row_id[:, None] >= n), n, idx)
        return idx

    # jitted (one program each, also when the list is allocated on the host, op by op otherwise)
    all_candidates = jax.jit(lambda position, cl: candidates(position, cl))
    fluid_candidates = jax.jit(lambda position, cl: candidates(position, cl, slice(0, nf)))

    def near(idx, n):
        """(n - nf,) bool: the walls named in the fluid rows ``idx``."""
        return jnp.zeros((n + 1,), bool).at[idx].set(True)[nf:n]

    near_count = jax.jit(lambda idx, n: jnp.sum(near(idx, n), dtype=jnp.int32), static_argnums=1)

    @partial(jax.jit, static_argnums=2)
    def wall_candidates(position, idx, size, cl):
        """(rows, their candidates that are fluid, number of walls named in ``idx``) for ``size`` rows."""
        n = position.shape[0]
        seen = near(idx, n)
        rows = jnp.nonzero(seen, size=size, fill_value=n - nf)[0].astype(jnp.int32) + nf
        cand = candidates(position, cl, rows)
        return rows, jnp.where(cand < nf, cand, n), jnp.sum(seen, dtype=jnp.int32)

    def sized(count, width, extra_capacity, limit):
        """Host-side slot count of a part from its fullest row (allocation)."""
        return max(0, min(int(int(count) * capacity_multiplier + extra_capacity), width, limit))

    def build(position, err, cl, max_occupancy, extra_capacity=0, like=None, wall_capacity=None,
              wall_occupancy=None):
        """The list from cell list ``cl``; its static functions are those of ``like`` (the list updated, as in
        jax-md: a list from another ``make`` of the same spec updates with the same pytree structure)."""
        n = position.shape[0]
        err = err.update(partition.PEC.CELL_LIST_OVERFLOW, cl.did_buffer_overflow)
        if split:
            cand = fluid_candidates(position, cl)
        else:
            cand = all_candidates(position, cl)
            cand = cand if custom_mask is None else custom_mask(cand)
        if max_occupancy is None:
            occupancy = int(jnp.max(jnp.sum(cand < n, axis=1))) if cand.shape[0] else 0
            max_occupancy = sized(occupancy, cand.shape[-1], extra_capacity, n - 1)
        idx, count = _compact_rows(cand, n, max_occupancy)
        occupancy = jnp.max(count) if count.size else jnp.zeros((), jnp.int32)
        err = err.update(partition.PEC.NEIGHBOR_LIST_OVERFLOW, occupancy > max_occupancy)
        cell_size = cutoff if like is None else like.cell_size
        cell_fn = cl_fn if like is None else like.cell_list_fn
        upd = update_fn if like is None else like.update_fn
        if not split:
            return partition.NeighborList(idx, position, err, cl.cell_capacity, max_occupancy, partition.Dense,
                                          cell_size, cell_fn, upd)
        n_wall = n - nf
        if wall_capacity is None:
            wall_capacity = sized(near_count(idx, n), n_wall, extra_capacity, n_wall) if wall_rows else 0
        if wall_capacity == 0:  # no wall rows (none asked for, or no wall sees fluid)
            wall_occupancy = 0 if wall_occupancy is None else wall_occupancy
            rows, idx_w = jnp.zeros((0,), jnp.int32), jnp.zeros((0, wall_occupancy), jnp.int32)
            occ_w = jnp.zeros((), jnp.int32)
            n_near = near_count(idx, n) if wall_rows else jnp.zeros((), jnp.int32)
        else:
            rows, cand_w, n_near = wall_candidates(position, idx, wall_capacity, cl)
            if wall_occupancy is None:
                wall_occupancy = sized(jnp.max(jnp.sum(cand_w < n, axis=1)), cand_w.shape[-1], extra_capacity, nf)
            idx_w, count_w = _compact_rows(cand_w, n, wall_occupancy)
            occ_w = jnp.max(count_w)
        err = err.update(WALL_ROWS_OVERFLOW, n_near > wall_capacity)
        err = err.update(WALL_SLOTS_OVERFLOW, occ_w > wall_occupancy)
        return SplitNeighborList(idx, position, err, cl.cell_capacity, max_occupancy, partition.Dense, cell_size,
                                 cell_fn, upd, rows, idx_w, wall_capacity, wall_occupancy)

    def allocate_fn(position, extra_capacity: int = 0):
        cl = cl_fn.allocate(position, extra_capacity=extra_capacity)
        return build(position, partition.PartitionError(jnp.zeros((), jnp.uint8)), cl, None, extra_capacity)

    def update_fn(position, nbrs):
        def rebuild(args):
            pos, err = args
            walls = dict(wall_capacity=nbrs.wall_capacity, wall_occupancy=nbrs.wall_occupancy) if split else {}
            return build(pos, err, nbrs.cell_list_fn.update(pos, nbrs.cell_list_capacity), nbrs.max_occupancy,
                         like=nbrs, **walls)
        moved = jax.vmap(metric_sq)(position, nbrs.reference_position)
        return jax.lax.cond(jnp.any(moved > threshold_sq), rebuild, lambda _: nbrs, (position, nbrs.error))

    return partition.NeighborListFns(allocate_fn, update_fn)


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


def capacities(nbrs) -> dict:
    """The static capacities of a list (they fix the shapes of a compiled step): ``max_occupancy``,
    ``cell_capacity`` and, for a ``SplitNeighborList``, ``wall_capacity`` and ``wall_occupancy``."""
    out = dict(max_occupancy=int(nbrs.max_occupancy), cell_capacity=nbrs.cell_list_capacity)
    if isinstance(nbrs, SplitNeighborList):
        out.update(wall_capacity=int(nbrs.wall_capacity), wall_occupancy=int(nbrs.wall_occupancy))
    return out


def capacity_key(nbrs) -> tuple:
    """``capacities`` as a hashable key (one compiled program per key)."""
    return tuple(capacities(nbrs).values())


def rebuild_with(fn, pos, template, spec: NeighborSpec, max_occupancy=None, cell_capacity=None, wall_capacity=None,
                 wall_occupancy=None):
    """A full rebuild of ``template`` at ``pos`` with the given static capacities (forced past the skin test)."""
    occ = template.max_occupancy if max_occupancy is None else int(max_occupancy)
    n = pos.shape[0]
    repl = dict(
        idx=jnp.full((template.idx.shape[0], occ), n, jnp.int32),
        max_occupancy=occ,
        cell_list_capacity=template.cell_list_capacity if cell_capacity is None else int(cell_capacity),
        reference_position=pos + jnp.asarray([0.5 * spec.box[0]] + [0.0] * (pos.shape[1] - 1), pos.dtype),
    )
    if isinstance(template, SplitNeighborList):
        wc = template.wall_capacity if wall_capacity is None else int(wall_capacity)
        wo = template.wall_occupancy if wall_occupancy is None else int(wall_occupancy)
        repl.update(wall_rows=jnp.full((wc,), n, jnp.int32), wall_idx=jnp.full((wc, wo), n, jnp.int32),
                    wall_capacity=wc, wall_occupancy=wo)
    return fn.update(pos, dataclasses.replace(template, **repl))


def allocate(fn, pos, spec: NeighborSpec, extra_capacity: int = 0, capacity: int | None = None):
    """Allocate on the host; ``capacity`` forces the per-particle slot count (used to test overflow)."""
    nbrs = fn.allocate(pos, extra_capacity=extra_capacity)
    if capacity is not None:
        nbrs = rebuild_with(fn, pos, nbrs, spec, max_occupancy=capacity)
    return nbrs


def overflowed(nbrs) -> bool:
    return bool(np.any(np.asarray(nbrs.did_buffer_overflow)))


def _grown(fresh: dict, old: dict, code: int, factor: float, n: int, n_fluid: int | None) -> dict:
    """Capacities after an overflow with error bits ``code``: the fluid (or only) list and the cell list grow
    to at least ``factor`` x their old capacity (or the fresh allocation's, if larger); a wall part grows
    likewise when its own bit is set and keeps max(fresh, old) otherwise; with no bit set (room asked for up
    front) every part grows."""
    any_bit = bool(code & (int(partition.PEC.NEIGHBOR_LIST_OVERFLOW) | int(partition.PEC.CELL_LIST_OVERFLOW)
                           | WALL_ROWS_OVERFLOW | WALL_SLOTS_OVERFLOW))
    main = not any_bit or bool(code & (int(partition.PEC.NEIGHBOR_LIST_OVERFLOW)
                                       | int(partition.PEC.CELL_LIST_OVERFLOW)))

    def up(key, grow_it, at_least_one=False):
        f, o = fresh[key], old[key]
        if f is None or o is None:
            return f
        return max(f, int(np.ceil(factor * o)), o + at_least_one) if grow_it else max(f, o)

    split = "wall_capacity" in fresh
    out = dict(max_occupancy=up("max_occupancy", main or not split), cell_capacity=up("cell_capacity", main or not split))
    if n > 1:
        out["max_occupancy"] = min(out["max_occupancy"], n - 1)
    if "wall_capacity" in fresh:
        # a wall part sized 0 at the allocation (no wall saw fluid) grows by one at least
        out["wall_capacity"] = min(up("wall_capacity", not any_bit or bool(code & WALL_ROWS_OVERFLOW), True),
                                   n - n_fluid)
        out["wall_occupancy"] = min(up("wall_occupancy", not any_bit or bool(code & WALL_SLOTS_OVERFLOW), True),
                                    n_fluid)
    return out


def grow(fn, pos, spec: NeighborSpec, old, factor: float = GROWTH, code: int | None = None):
    """Re-allocate at ``pos`` with at least ``factor`` times the old capacity (geometric growth); for a
    ``SplitNeighborList`` only the parts whose overflow bit ``code`` (default: ``old``'s) names (``_grown``)."""
    fresh = fn.allocate(pos)
    code = int(np.bitwise_or.reduce(np.ravel(np.asarray(old.error.code)))) if code is None else int(code)
    caps = _grown(capacities(fresh), capacities(old), code, factor, pos.shape[0], spec.wall_from)
    return rebuild_with(fn, pos, fresh, spec, **caps)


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


def worst_capacities(lists) -> dict:
    """The largest of each static capacity over ``lists`` (``capacities``; a cell capacity of None stays None)."""
    caps = [capacities(x) for x in lists]
    out = {}
    for key in caps[0]:
        vals = [c[key] for c in caps if c[key] is not None]
        out[key] = max(vals) if vals else None
    return out


def allocate_batch(fn, pos_batch, spec: NeighborSpec, extra_capacity: int = 0, capacity: int | None = None):
    """One neighbour list per batch member, all with the worst-case capacities (or ``capacity`` slots per
    particle), stacked along axis 0."""
    pos_batch = jnp.asarray(pos_batch)
    first = _same_start(pos_batch)
    uniq = sorted(set(first))
    singles = {b: fn.allocate(pos_batch[b], extra_capacity=extra_capacity) for b in uniq}
    caps = worst_capacities(singles.values())
    if capacity is not None:
        caps["max_occupancy"] = int(capacity)
    members = {b: rebuild_with(fn, pos_batch[b], singles[uniq[0]], spec, **caps) for b in uniq}
    return _stack_members(members, first)


def grow_batch(fn, pos_batch, spec: NeighborSpec, old, factor: float = GROWTH):
    """``grow`` for every member of a stacked batch (the parts named by any member's overflow bits), then all
    rebuilt with the worst-case capacities."""
    first = _same_start(pos_batch)
    uniq = sorted(set(first))
    code = int(np.bitwise_or.reduce(np.ravel(np.asarray(old.error.code))))
    members = {b: grow(fn, pos_batch[b], spec, jax.tree_util.tree_map(lambda x: x[b], old), factor, code=code)
               for b in uniq}
    caps = worst_capacities(members.values())
    members = {b: rebuild_with(fn, pos_batch[b], members[uniq[0]], spec, **caps) for b in uniq}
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
