"""DEM run-time flags: a contact table overflow and a time step too coarse for the contacts the current speeds
can make are raised as ``SimulationError`` naming step, time, particle and cause; the same scenes within their
limits run clean.  float64 through a per-test ``jax.enable_x64`` context."""

import math
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsph.dem import contact as cl
from jaxsph.dem import step as ds
from jaxsph.flags import Flag, SimulationError
from jaxsph.neighbors import NeighborSpec
from jaxsph.run import simulate
from jaxsph.scenes.common import Setup

R = 0.005
E, NU, RHO = 1e7, 0.3, 2500.0


def _simulate(model, p, s0, c, n):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return simulate(Setup(model, p, s0, c, n, {}), progress=False, chunk=25)


def star(max_contacts):
    """A 2-D particle with four overlapping neighbours (4 contacts), the neighbours sliding tangentially."""
    ph = ds.DEMPhysics(dim=2, friction=True, gravity=False, max_contacts=max_contacts)
    spec = NeighborSpec(box=(12 * R, 12 * R), cutoff=2 * R, skin=0.5 * R)
    d = 1.99 * R
    pos = np.array([[6 * R, 6 * R], [6 * R + d, 6 * R], [6 * R - d, 6 * R], [6 * R, 6 * R + d], [6 * R, 6 * R - d]])
    vel = np.array([[0.0, 0.0], [0.0, 0.01], [0.0, -0.01], [0.01, 0.0], [-0.01, 0.0]])
    tc = ds.contact_duration("hertz", E, NU, E, NU, RHO, R, 0.1, walls=False)
    p = ds.DEMParams(dt=0.02 * tc, g=0.0, density=RHO, youngs=E, poisson=NU, restitution=0.5, friction=0.5,
                     dt_max=0.05 * tc)
    p = ds.DEMParams(*(jnp.asarray(x, jnp.float64) for x in p))
    s0 = ds.initial_state(ph, pos, vel, dtype=jnp.float64, g=0.0)
    c = ds.Consts(jnp.full((5,), R), jnp.zeros(5, bool))
    return ds.make_model(ph, spec), p, s0, c


def test_contact_overflow_raises_naming_the_particle():
    with jax.enable_x64(True):
        model, p, s0, c = star(max_contacts=3)
        with pytest.raises(SimulationError) as err:
            _simulate(model, p, s0, c, 20)
        e = err.value
        assert e.flags == Flag.CONTACT_OVERFLOW and e.particle == 0 and e.step == 0
        assert math.isclose(e.time, float(p.dt)) and "max_contacts" in str(e)


def test_contact_table_that_fits_keeps_every_history():
    with jax.enable_x64(True):
        model, p, s0, c = star(max_contacts=4)
        res = _simulate(model, p, s0, c, 20)
        assert int(res.health.flags) == 0
        st = res.state
        assert np.array_equal(np.asarray(st.n_contacts), [4, 1, 1, 1, 1])
        hj = np.asarray(st.hist_j)
        assert sorted(hj[0].tolist()) == [1, 2, 3, 4]  # all four partners of the centre keep a history
        assert np.all(np.linalg.norm(np.asarray(st.hist)[0], axis=-1) > 0)


def falling(g, n_steps=200):
    """A free sphere accelerating under gravity ``g`` from v0 (two spheres far apart: the pair criterion)."""
    ph = ds.DEMPhysics(dim=3, friction=False, gravity=True)
    spec = NeighborSpec(box=(0.02, 0.02, 2.0), cutoff=2 * R, skin=0.5 * R)
    dt = 5e-5
    m = RHO * 4 / 3 * math.pi * R ** 3
    es = cl.e_star(E, NU, E, NU)
    # t_c(v) = 2.87 (m*^2 / (R* E*^2 v))^(1/5) = 10 dt at the relative speed v = 2 |v_i| = 2 v_star
    v_star = 0.5 * (0.5 * m) ** 2 / (0.5 * R * es ** 2 * (10 * dt / 2.87) ** 5)
    v0 = 0.8 * v_star
    pos = np.array([[0.005, 0.01, 1.9], [0.015, 0.01, 1.9]])
    vel = np.array([[0.0, 0.0, -v0], [0.0, 0.0, 0.0]])
    p = ds.DEMParams(dt=dt, g=g, density=RHO, youngs=E, poisson=NU, restitution=0.5, dt_max=1.0)
    p = ds.DEMParams(*(jnp.asarray(x, jnp.float64) for x in p))
    s0 = ds.initial_state(ph, pos, vel, dtype=jnp.float64, g=g)
    c = ds.Consts(jnp.full((2,), R), jnp.zeros(2, bool))
    return ds.make_model(ph, spec), p, s0, c, v0, v_star


def test_time_step_flag_fires_when_the_speed_makes_contacts_too_short():
    """Velocity Verlet is exact under constant gravity: after k steps |v| = v0 + g k dt (the second sphere starts at
    rest and accelerates with it, so the faster one is the first).  The flag must fire at the first step whose
    speed puts t_c(2 |v|) below 10 dt, not before."""
    with jax.enable_x64(True):
        dt = 5e-5
        _, _, _, _, v0, v_star = falling(0.0)
        g = 0.2 * v_star / (100.5 * dt)  # v_star reached after 100.5 steps
        model, p, s0, c, v0, v_star = falling(g)
        with pytest.raises(SimulationError) as err:
            _simulate(model, p, s0, c, 200)
        e = err.value
        k = math.ceil((v_star - v0) / (g * dt))  # first state (after k steps) at or above v_star
        assert k == 101 and e.flags == Flag.TIME_STEP and e.particle == 0
        assert e.step == k - 1 and math.isclose(e.time, k * dt)


def test_time_step_flag_silent_below_the_limit():
    with jax.enable_x64(True):
        dt = 5e-5
        _, _, _, _, v0, v_star = falling(0.0)
        g = 0.2 * v_star / (300 * dt)  # 200 steps end below v_star
        model, p, s0, c, *_ = falling(g)
        res = _simulate(model, p, s0, c, 200)
        assert int(res.health.flags) == 0
        speed = float(jnp.max(jnp.linalg.norm(res.state.vel, axis=-1)))
        assert 0.9 * v_star < speed < v_star
