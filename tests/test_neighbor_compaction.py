"""The 3-D cell-list neighbour lists of ``jaxsph.neighbors.make`` against jax-md's ``partition.neighbor_list``
(Dense): the same array (set and order per row, so every SPH sum is bit-identical), the same overflow flags;
2-D scenes get jax-md's list itself; the bit compaction against a plain per-row reference; in 3-D the split list
(fluid rows, narrow wall rows) against jax-md's rows and the step's rates with every row at the full width."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax_md import partition

from jaxsph import neighbors as nb
from jaxsph.config import override
from jaxsph.scenes import dam_break as db
from jaxsph.scenes import spheric2 as s2


def _jaxmd(spec):
    return partition.neighbor_list(nb.displacement_fn(spec), jnp.asarray(spec.box), spec.cutoff,
                                   dr_threshold=spec.skin, capacity_multiplier=spec.capacity_multiplier,
                                   format=partition.Dense, custom_mask_function=nb._wall_mask(spec.wall_from))


def _check(setup):
    spec, pos = setup.model.spec, setup.state0.pos
    ref, ours = _jaxmd(spec), nb.make(spec)
    a, b = ref.allocate(pos), ours.allocate(pos)
    assert (a.max_occupancy, a.cell_list_capacity) == (b.max_occupancy, b.cell_list_capacity)
    _same_rows(a, b, spec)
    moved = pos + 0.3 * spec.skin * jax.random.normal(jax.random.PRNGKey(0), pos.shape, pos.dtype)
    rebuild = jax.jit(lambda p, n: nb.rebuild_with(ours, p, n, spec))
    xa, xb = nb.rebuild_with(ref, moved, a, spec), rebuild(moved, b)
    # the moved walls' fullest row against the wall slots sized at the start: flagged exactly when it is over
    n, nf = pos.shape[0], spec.wall_from
    over = int(np.max(np.sum(np.asarray(xa.idx)[nf:] < n, axis=1))) > b.wall_occupancy
    assert int(xb.error.code) == (nb.WALL_SLOTS_OVERFLOW if over else 0) and int(xa.error.code) == 0
    roomy = nb.rebuild_with(ours, pos, b, spec, wall_occupancy=b.max_occupancy)
    _same_rows(xa, rebuild(moved, roomy), spec)
    # update below the skin keeps the list; past it rebuilds to the same array as jax-md
    ua, ub = ref.update(moved, a), jax.jit(ours.update)(moved, roomy)
    _same_rows(ua, ub, spec)
    # overflow: exact fit does not fire, one slot fewer does (the fullest row lost a neighbour)
    full = int(np.max(np.sum(np.asarray(a.idx) < pos.shape[0], axis=1)))
    assert not nb.overflowed(nb.allocate(ours, pos, spec, capacity=full))
    small = nb.allocate(ours, pos, spec, capacity=full - 1)
    assert nb.overflowed(small)
    np.testing.assert_array_equal(np.asarray(nb.allocate(ref, pos, spec, capacity=full - 1).idx)[:nf],
                                  np.asarray(small.idx))


def _same_rows(a, b, spec):
    """``b`` (a ``SplitNeighborList``) holds the rows of jax-md's list ``a``: its fluid rows bit for bit, and a
    row for exactly the wall particles whose row in ``a`` is not empty, in increasing order, with that row's
    entries in its order."""
    n, nf = a.idx.shape[0], spec.wall_from
    A = np.asarray(a.idx)
    np.testing.assert_array_equal(A[:nf], np.asarray(b.idx))
    rows, W = np.asarray(b.wall_rows), np.asarray(b.wall_idx)
    np.testing.assert_array_equal(rows[rows < n], nf + np.nonzero(np.any(A[nf:] < n, axis=1))[0])
    assert np.all(W[rows == n] == n)
    for r, w in zip(rows[rows < n], W[rows < n]):
        kept = A[r][A[r] < n]
        np.testing.assert_array_equal(w[:kept.size], kept)
        assert np.all(w[kept.size:] == n) and np.all(kept < nf)


@pytest.fixture(scope="module")
def coarse_split():
    """SPHERIC Test 2 at its coarsest spacing (2 708 particles, 224 fluid), its list functions and its split
    list at the start."""
    s = s2.build(override(s2.Spheric2Config(), {"dp": 0.15}))
    fn = nb.make(s.model.spec)
    return s, fn, fn.allocate(s.state0.pos)


def test_wall_rows_overflow_and_grow(coarse_split):
    """Each part of the split list is sized from its own fullest row; one row or one slot too few sets that
    part's bit (nothing dropped silently), and ``grow`` grows the flagged part x GROWTH, keeping the others."""
    s, fn, b = coarse_split
    spec, pos = s.model.spec, s.state0.pos
    n = pos.shape[0]
    counts = np.sum(np.asarray(b.wall_idx) < n, axis=1)
    used, fullest = int(np.sum(np.asarray(b.wall_rows) < n)), int(counts.max())
    assert b.wall_capacity == int(used * spec.capacity_multiplier) and b.wall_occupancy == int(fullest * 1.25)
    assert fullest < b.max_occupancy / 2  # wall rows see fluid on one side only
    assert not nb.overflowed(nb.rebuild_with(fn, pos, b, spec, wall_capacity=used, wall_occupancy=fullest))
    # one row too few (the last wall that sees fluid is left out) and one slot too few
    short = nb.rebuild_with(fn, pos, b, spec, wall_capacity=used - 1, wall_occupancy=fullest - 1)
    slots_over = counts[:used - 1].max() == fullest
    assert int(short.error.code) == nb.WALL_ROWS_OVERFLOW | (nb.WALL_SLOTS_OVERFLOW if slots_over else 0)
    assert nb.overflowed(short)
    grown = nb.capacities(nb.grow(fn, pos, spec, short))
    up = lambda old, c: max(c, int(np.ceil(nb.GROWTH * old)))
    assert grown == dict(nb.capacities(b), wall_capacity=up(used - 1, b.wall_capacity),
                         wall_occupancy=up(fullest - 1, b.wall_occupancy) if slots_over else b.wall_occupancy)
    # the rule on the capacities alone: each bit grows its own part; no bit (room asked for) grows all
    old = dict(max_occupancy=100, cell_capacity=40, wall_capacity=50, wall_occupancy=30)
    fresh = dict(max_occupancy=90, cell_capacity=41, wall_capacity=40, wall_occupancy=31)
    g = lambda code: nb._grown(fresh, old, code, 1.5, 10_000, 5_000)
    assert g(nb.WALL_SLOTS_OVERFLOW) == dict(max_occupancy=100, cell_capacity=41, wall_capacity=50, wall_occupancy=45)
    assert g(1) == dict(max_occupancy=150, cell_capacity=60, wall_capacity=50, wall_occupancy=31)
    assert g(0) == dict(max_occupancy=150, cell_capacity=60, wall_capacity=75, wall_occupancy=45)


def test_split_list_gives_the_full_width_rates(coarse_split):
    """The step's rates (accelerations, density rates, pressures of fluid and dummy walls) with the split list
    equal those with every wall row at the full width (the list of ``cell_neighbor_list`` with jax-md's wall
    mask) to float32 round-off, at a state moved off the lattice (fluid moved by at most 0.4 skin, so both
    lists, built at the start, hold every pair within the cutoff)."""
    s, _, split = coarse_split
    spec, m = s.model.spec, s.model
    fluid = np.asarray(s.consts.is_fluid)
    move = jnp.clip(0.1 * jax.random.normal(jax.random.PRNGKey(1), s.state0.pos.shape), -0.4, 0.4) * spec.skin
    pos = s.state0.pos + jnp.where(fluid[:, None], move, 0.0)
    vel = jnp.where(fluid[:, None], jax.random.normal(jax.random.PRNGKey(2), pos.shape), 0.0)
    st = s.state0._replace(pos=pos, vel=vel)
    full = nb.cell_neighbor_list(nb.displacement_fn(spec), np.asarray(spec.box), spec.cutoff, spec.skin,
                                 spec.capacity_multiplier, nb._wall_mask(spec.wall_from))
    assert isinstance(split, nb.SplitNeighborList) and split.idx.shape[0] == spec.wall_from
    rates = jax.jit(lambda n_: m.rates(st, n_, s.params, s.consts))
    ra, rb = rates(full.allocate(s.state0.pos)), rates(split)
    for x, y in zip(ra, rb):
        x, y = np.asarray(x), np.asarray(y)
        np.testing.assert_allclose(y, x, rtol=0, atol=2e-6 * np.max(np.abs(x)))
    p_wall = np.asarray(ra[2])[~fluid]
    assert np.sum(p_wall != float(s.params.p_atm)) > 300  # the wall pressures compared are extrapolated ones


def test_2d_lists_are_jax_mds():
    spec = db.build(db.DamBreakConfig(dp=0.05715 / 12)).model.spec
    assert nb.make(spec).allocate.__module__.startswith("jax_md")


def test_same_lists_as_jaxmd_3d():
    _check(s2.build(override(s2.Spheric2Config(), {"dp": 0.1})))


def test_compact_rows_matches_reference():
    rng = np.random.default_rng(3)
    n, k = 50, 77
    idx = np.where(rng.random((40, k)) < 0.3, rng.integers(0, n, (40, k)), n).astype(np.int32)
    idx[0] = n  # an empty row
    out, count = nb._compact_rows(jnp.asarray(idx), n, 20)
    for row, o, c in zip(idx, np.asarray(out), np.asarray(count)):
        kept = row[row < n]
        assert c == kept.size
        np.testing.assert_array_equal(o[:min(20, c)], kept[:20])
        assert np.all(o[min(20, c):] == n)
