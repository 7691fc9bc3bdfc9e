"""The tangential law on a global contact list (``DEMPhysics.contact_list``) gives the trajectories, tangential
histories and gradients of the every-slot evaluation, in float64 to 1e-12 relative; a list too short for the step's
contacts falls back to every slot; the contact-table overflow flag still fires; ``compact`` / ``to_table`` /
``lookup`` equal their definitions and ``step._store`` / ``step._lookup``."""

import dataclasses
import math
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsph import neighbors as nbm
from jaxsph.config import ConfigError
from jaxsph.dem import contact_list as clist
from jaxsph.dem import step as ds
from jaxsph.dem import walls as wl
from jaxsph.flags import Flag, SimulationError
from jaxsph.neighbors import NeighborSpec
from jaxsph.run import rollout

R = 0.005


def box_scene(dim, contact_list, rolling=True, n_side=5):
    """Particles on a lattice of spacing 1.95 R (most neighbours overlap) in a walled box under gravity
    (friction, wall friction, rolling resistance) with random velocities: the packing expands, contacts slide,
    break and form again."""
    a = 1.95 * R
    g = np.stack(np.meshgrid(*[np.arange(n_side)] * dim, indexing="ij"), -1).reshape(-1, dim)
    rng = np.random.default_rng(3)
    pos = (g + 0.5) * a  # the outer rows overlap the walls
    vel = rng.normal(0, 0.5, pos.shape)
    rad = R * rng.uniform(0.85, 1.0, len(pos))
    hi = n_side * a
    planes = wl.box_planes((0.0,) * dim, (hi,) * dim)
    ph = ds.DEMPhysics(dim=dim, friction=True, gravity=True, walls=planes, max_contacts=8, rolling=rolling,
                       contact_list=contact_list)
    spec = NeighborSpec(box=(hi + 2 * a,) * dim, cutoff=2 * R, skin=0.5 * R)
    tc = ds.contact_duration("hertz", 1e7, 0.3, 1e9, 0.3, 2500.0, 0.85 * R, 3.0)
    p = ds.DEMParams(dt=0.02 * tc, g=9.81, density=2500.0, youngs=1e7, poisson=0.3, wall_youngs=1e9,
                     restitution=0.5, wall_restitution=0.5, friction=0.5, wall_friction=0.3, dt_max=0.05 * tc,
                     rolling_friction=0.05)
    p = ds.DEMParams(*(jnp.asarray(x, jnp.float64) for x in p))
    s0 = ds.initial_state(ph, pos, vel, dtype=jnp.float64, g=9.81)
    c = ds.Consts(jnp.asarray(rad), jnp.zeros(len(pos), bool))
    return ds.make_model(ph, spec), p, s0, c


def nbrs_of(model, s0):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fn = nbm.make(model.spec)
        return nbm.allocate(fn, s0.pos, model.spec, extra_capacity=6)


def count_contacts(s, p, c):
    return jnp.sum(s.n_contacts)


def final(model, p, s0, c, nbrs, n):
    st, obs, health, nb = jax.jit(lambda p_, s_: rollout(model, p_, s_, c, nbrs, n, count_contacts))(p, s0)
    assert not bool(jnp.any(nb.did_buffer_overflow)) and int(health.flags) == 0
    return st, np.asarray(obs)


@pytest.mark.x64
@pytest.mark.parametrize("dim", [2, pytest.param(3, marks=pytest.mark.slow)])
def test_listed_contacts_equal_every_slot(dim):
    """A list sized between the fewest and the most contacts of the every-slot run holds them at some steps and
    not at others, so both branches run; positions, spins and histories equal the every-slot run."""
    n = 200
    dense, p, s0, c = box_scene(dim, 0.0)
    nbrs = nbrs_of(dense, s0)
    ref, counts = final(dense, p, s0, c, nbrs, n)
    per_particle = 0.5 * (counts.min() + counts.max()) / s0.pos.shape[0]
    listed = box_scene(dim, per_particle)[0]
    got, counts2 = final(listed, p, s0, c, nbrs, n)
    cap = math.ceil(per_particle * s0.pos.shape[0])
    assert counts.min() <= cap < counts.max()  # both the list and the every-slot branch were taken
    np.testing.assert_array_equal(counts, counts2)
    scale = {"pos": float(jnp.max(jnp.abs(ref.pos))), "vel": float(jnp.max(jnp.abs(ref.vel))),
             "omega": float(jnp.max(jnp.abs(ref.omega))), "hist": float(jnp.max(jnp.abs(ref.hist))),
             "whist": float(jnp.max(jnp.abs(ref.whist)))}
    for f, sc in scale.items():
        assert sc > 0.0
        np.testing.assert_allclose(np.asarray(getattr(got, f)), np.asarray(getattr(ref, f)), rtol=0, atol=1e-12 * sc,
                                   err_msg=f)
    np.testing.assert_array_equal(np.asarray(got.hist_j), np.asarray(ref.hist_j))
    assert int(jnp.sum(ref.hist_j < s0.pos.shape[0])) > 0


@pytest.mark.x64
@pytest.mark.slow
def test_listed_contacts_gradient_equals_every_slot():
    """d(mean final x-velocity)/d(friction) through the listed contacts equals the every-slot gradient
    (a 2-D box, 150 steps, a list that holds every contact)."""
    dense, p, s0, c = box_scene(2, 0.0, rolling=False, n_side=4)
    listed = box_scene(2, 2.0, rolling=False, n_side=4)[0]
    nbrs = nbrs_of(dense, s0)

    def loss(model):
        def f(mu):
            st = rollout(model, p._replace(friction=mu), s0, c, nbrs, 150)[0]
            return jnp.mean(st.vel[:, 0] ** 2) + jnp.mean(st.omega ** 2) * R ** 2
        return jax.jit(jax.value_and_grad(f))(p.friction)
    (v0, g0), (v1, g1) = loss(dense), loss(listed)
    assert abs(float(g0)) > 0.0
    assert abs(float(v1 - v0)) <= 1e-12 * abs(float(v0))
    assert abs(float(g1 - g0)) <= 1e-10 * abs(float(g0))


@pytest.mark.x64
def test_contact_overflow_fires_with_the_contact_list():
    """Four contacts of one particle in a table of three raise CONTACT_OVERFLOW with the list on, too."""
    from tests.test_dem_reliability import _simulate, star
    model, p, s0, c = star(max_contacts=3)
    model = ds.make_model(dataclasses.replace(model.physics, contact_list=4.0), model.spec)
    with pytest.raises(SimulationError) as err:
        _simulate(model, p, s0, c, 20)
    assert err.value.flags == Flag.CONTACT_OVERFLOW and err.value.particle == 0 and err.value.step == 0


def test_negative_contact_list_refused():
    with pytest.raises(ConfigError, match="contact_list"):
        ds.make_model(ds.DEMPhysics(dim=2, friction=True, contact_list=-1.0),
                      NeighborSpec(box=(1.0, 1.0), cutoff=0.01, skin=0.001))


@pytest.mark.parametrize("k", [14, 40])
def test_compact_table_and_lookup_equal_their_definitions(k):
    """Random rows of k slots (packed in one 32-bit word or not), contacts in 30 % of them, a table of 5 (some
    rows overflow it)."""
    rng = np.random.default_rng(7)
    n, cap, dim = 200, 5, 3
    idx = np.array([rng.permutation(n + 40)[:k] for _ in range(n)])
    idx = np.where(idx >= n, n, idx).astype(np.int32)
    contact = (idx < n) & (rng.uniform(size=idx.shape) < 0.3)
    contact[:20] = False  # empty rows first and in between
    contact[100:110] = False
    rows, slots = np.nonzero(contact)
    total = len(rows)
    lst = jax.jit(clist.compact, static_argnums=1)(jnp.asarray(contact), total + 7)
    assert int(lst.total) == total
    np.testing.assert_array_equal(np.asarray(lst.row)[:total], rows)
    np.testing.assert_array_equal(np.asarray(lst.slot)[:total], slots)
    assert np.all(np.asarray(lst.valid)[:total]) and not np.any(np.asarray(lst.valid)[total:])
    h = rng.normal(size=(n, k, dim)).astype(np.float32)
    j = jnp.asarray(idx[rows, slots])
    values = jnp.concatenate([jnp.asarray(h[rows, slots]), jnp.zeros((7, dim))])
    jj = jnp.concatenate([j, jnp.full((7,), n, jnp.int32)])
    hh, hj = clist.to_table(values, jj, lst, cap, n)
    ref_h, ref_j = ds._store(jnp.asarray(h), jnp.asarray(idx), jnp.asarray(contact), cap)
    np.testing.assert_array_equal(np.asarray(hh), np.asarray(ref_h))
    np.testing.assert_array_equal(np.asarray(hj), np.asarray(ref_j))
    back = clist.lookup(hh, hj, lst, jj)
    ref = np.asarray(ds._lookup(ref_h, ref_j, jnp.asarray(idx)))[rows, slots]
    np.testing.assert_array_equal(np.asarray(back)[:total], ref)
    assert not np.any(np.asarray(back)[total:])
    dense = clist.to_slots(values, lst, k)
    np.testing.assert_array_equal(np.asarray(dense), np.where(contact[..., None], h, 0.0))
    short = jax.jit(clist.compact, static_argnums=1)(jnp.asarray(contact), total - 1)  # too short: the caller sees total > capacity
    assert int(short.total) == total
