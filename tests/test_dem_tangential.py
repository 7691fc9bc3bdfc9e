"""Hertz-Mindlin tangential contact: the no-slip stiffness S_t = 8 G* sqrt(R* delta) from the tangential oscillation
of a sphere resting on a floor, the Coulomb cap at every step of a gross-sliding impact, energy that does not grow
over an impact, the old linear-ratio law kept as an option, rolling resistance, and derivatives by AD against
finite differences.  float64 through a per-test ``jax.enable_x64`` context."""

import math
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsph import neighbors as nbm
from jaxsph.config import ConfigError
from jaxsph.dem import contact as cl
from jaxsph.dem import step as ds
from jaxsph.dem import walls as wl
from jaxsph.neighbors import NeighborSpec
from jaxsph.run import rollout

R = 0.005
E, NU, EW, RHO = 1e9, 0.3, 1e12, 2500.0
M = RHO * 4 / 3 * math.pi * R ** 3
ES = cl.e_star(E, NU, EW, NU)
GS = cl.g_star(E, NU, EW, NU)


def test_g_star_ratio_equal_materials():
    # equal materials: S_t / S_n = 4 G* / E* = 2 (1 - nu) / (2 - nu)
    for nu in (0.2, 0.3, 0.45):
        assert math.isclose(4 * cl.g_star(E, nu, E, nu) / cl.e_star(E, nu, E, nu), 2 * (1 - nu) / (2 - nu))


def sphere_on_floor(vel, omega=None, mu=0.5, e=1.0, g=9.81, dtf=0.01, vn=None, tangential="mindlin", rolling=0.0,
                    dim=3):
    """One sphere on a floor.  ``vn`` given: it starts 2 steps above the floor moving down at vn (no gravity);
    otherwise it rests at the static Hertz overlap under gravity.  Returns (model, params, state, consts, dt)."""
    ph = ds.DEMPhysics(dim=dim, contact_law="hertz", friction=True, gravity=g > 0, walls=(wl.floor(dim, 2 * R),),
                       tangential=tangential, rolling=rolling > 0)
    spec = NeighborSpec(box=(8 * R,) * dim, cutoff=2 * R, skin=0.5 * R)
    if vn is None:
        d_s = (3 * M * g / (4 * ES * math.sqrt(R))) ** (2 / 3)
        period = 2 * math.pi * math.sqrt(M / (2 * ES * math.sqrt(R * d_s)))  # normal oscillation at the rest state
        dt = dtf * period
        z = 3 * R - d_s
    else:
        dt = dtf * cl.hertz_oracle(ES, R, M, vn)[2]
        z = 3 * R + 2 * vn * dt
    pos = np.full((1, dim), 4 * R)
    pos[0, -1] = z
    v = np.zeros((1, dim))
    v[0, :len(vel)] = vel
    if vn is not None:
        v[0, -1] = -vn
    p = ds.DEMParams(dt=dt, g=g, density=RHO, youngs=E, poisson=NU, wall_youngs=EW, wall_poisson=NU, restitution=e,
                     wall_restitution=e, friction=mu, wall_friction=mu, rolling_friction=rolling, dt_max=1.0)
    p = ds.DEMParams(*(jnp.asarray(x, jnp.float64) for x in p))
    s0 = ds.initial_state(ph, pos, v, dtype=jnp.float64, g=g if vn is None else 0.0)
    if vn is None:
        s0 = s0._replace(acc=jnp.zeros_like(s0.acc))  # at rest: gravity balanced by the contact
    if omega is not None:
        s0 = s0._replace(omega=jnp.asarray(omega, jnp.float64).reshape(s0.omega.shape))
    c = ds.Consts(jnp.full((1,), R), jnp.zeros(1, bool))
    return ds.make_model(ph, spec), p, s0, c, dt


def neighbours(model, pos):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return nbm.allocate(nbm.make(model.spec), pos, model.spec, extra_capacity=8)


def run(model, p, s0, c, n, observe=None):
    """Jitted rollout (state, observables, health, neighbour list)."""
    nbrs = neighbours(model, s0.pos)
    st, obs, health, _ = jax.jit(lambda s, nb: rollout(model, p, s, c, nb, n, observe))(s0, nbrs)
    return st, obs, health, nbrs


def test_no_slip_stiffness_is_mindlin():
    """A sphere resting under gravity (static overlap delta_s) with a small sideways speed: its contact point
    oscillates with omega_t = sqrt(S_t / m_t), m_t = m / (1 + m R^2 / I) = 2 m / 7, S_t = 8 G* sqrt(R delta_s)
    (the rest overlap is unchanged by the tangential motion), with amplitude F = v0 sqrt(S_t m_t) well inside the
    Coulomb limit.  The measured period and force amplitude match within 0.5 %."""
    with jax.enable_x64(True):
        v0 = 2e-5
        model, p, s0, c, dt = sphere_on_floor([v0], dtf=0.005)
        d_s = (3 * M * 9.81 / (4 * ES * math.sqrt(R))) ** (2 / 3)
        st_ = 8 * GS * math.sqrt(R * d_s)
        m_t = 2 * M / 7
        period = 2 * math.pi * math.sqrt(m_t / st_)
        n = int(3 * period / dt)
        st, ft, health, _ = run(model, p, s0, c, n, lambda s, p_, c_: M * s.acc[0, 0])
        assert int(health.flags) == 0
        ft = np.asarray(ft)
        assert np.max(np.abs(ft)) < 0.05 * 0.5 * M * 9.81  # no slip
        t = (np.arange(n) + 1) * dt
        up = np.nonzero((ft[:-1] < 0) & (ft[1:] >= 0))[0]
        tz = t[up] - ft[up] * dt / (ft[up + 1] - ft[up])
        assert len(tz) >= 2
        assert abs(np.mean(np.diff(tz)) / period - 1) < 5e-3
        assert abs(np.max(np.abs(ft)) / (v0 * math.sqrt(st_ * m_t)) - 1) < 5e-3


def test_linear_ratio_law_kept_and_distinct():
    """The old law (k_t = kt_ratio S_n) is selected by ``tangential="linear_ratio"``: its period follows its own
    stiffness 2/7 S_n, not Mindlin's."""
    with jax.enable_x64(True):
        v0 = 1e-4
        model, p, s0, c, dt = sphere_on_floor([v0], dtf=0.005, tangential="linear_ratio")
        d_s = (3 * M * 9.81 / (4 * ES * math.sqrt(R))) ** (2 / 3)
        k_t = 2 / 7 * 2 * ES * math.sqrt(R * d_s)
        period = 2 * math.pi * math.sqrt(2 * M / 7 / k_t)
        n = int(2.5 * period / dt)
        _, ft, _, _ = run(model, p, s0, c, n, lambda s, p_, c_: M * s.acc[0, 0])
        ft = np.asarray(ft)
        up = np.nonzero((ft[:-1] < 0) & (ft[1:] >= 0))[0]
        assert len(up) >= 2 and abs(np.mean(np.diff(up)) * dt / period - 1) < 0.01
    with pytest.raises(ConfigError, match="tangential"):
        ds.make_model(ds.DEMPhysics(contact_law="linear", friction=True), NeighborSpec(box=(1.0,) * 3, cutoff=0.1, skin=0.01))


def oblique_batch(ratios, mu, e, dim=3, dtf=0.01, observe=None):
    """Oblique impacts at tangential / normal speed ``ratios`` (vn = 1 m/s, no spin, no gravity), friction ``mu``
    and restitution ``e`` (scalars or one per member), one vmapped run."""
    vn = 1.0
    b = len(ratios)
    model, p, s0, c, dt = sphere_on_floor([0.0], g=0.0, vn=vn, dtf=dtf, dim=dim)
    s0 = jax.tree_util.tree_map(lambda x: jnp.stack([x] * b), s0)
    s0 = s0._replace(vel=s0.vel.at[:, 0, 0].set(jnp.asarray(ratios) * vn))
    mu, e = (jnp.broadcast_to(jnp.asarray(x, jnp.float64), (b,)) for x in (mu, e))
    p = jax.tree_util.tree_map(lambda x: jnp.stack([x] * b), p)
    p = p._replace(friction=mu, wall_friction=mu, restitution=e, wall_restitution=e)
    n = int(3 * cl.hertz_oracle(ES, R, M, vn)[2] / dt)
    nb1 = neighbours(model, s0.pos[0])
    nbrs = jax.tree_util.tree_map(lambda x: jnp.stack([x] * b), nb1)

    def one(pp, s, nb):
        st, obs, health, _ = rollout(model, pp, s, c, nb, n, observe)
        return st, obs, health, nb
    return jax.jit(jax.vmap(one))(p, s0, nbrs), model, p, s0, c


def test_coulomb_cap_in_gross_sliding():
    """Gross sliding (vt/vn = 2 > 7/2 mu (1 + e)): |F_t| = mu F_n at every step in contact, and the rigid-body
    result v_t' = v_t - mu (1 + e) v_n, omega R = 5/2 mu (1 + e) v_n within 1e-3 (3-D) ."""
    with jax.enable_x64(True):
        mu, e = 0.2, 0.8
        obs = lambda s, p_, c_: (s.acc[0, 0], s.acc[0, -1])  # noqa: E731
        (st, (ax, az), health, _), *_ = oblique_batch([2.0, 3.0], mu, e, observe=obs)
        assert np.all(np.asarray(health.flags) == 0)
        ax, az = np.asarray(ax), np.asarray(az)
        on = az > 1e-6 * az.max()
        assert on.sum() > 50
        assert np.max(np.abs(np.abs(ax[on]) / az[on] - mu)) < 1e-9
        vz = np.asarray(st.vel[:, 0, -1])
        jn = 1.0 + vz  # normal impulse / m for vn = 1
        assert np.all(np.abs(vz / e - 1) < 0.01)
        assert np.allclose(np.asarray(st.vel[:, 0, 0]), np.array([2.0, 3.0]) - mu * jn, rtol=1e-3)
        assert np.allclose(np.asarray(st.omega[:, 0, 1]) * R, 2.5 * mu * jn, rtol=1e-3)


def test_energy_does_not_grow_over_an_impact():
    """Elastic normal law (e = 1, no damping) and damped (e = 0.5), from no slip (vt/vn = 0.05) to gross sliding
    (3): kinetic + elastic energy after the impact <= before (1e-6 slack for the integrator's shadow energy), and
    strictly lower with damping."""
    with jax.enable_x64(True):
        ratios = [0.05, 0.2, 0.5, 1.0, 3.0]
        (st, _, health, nbrs), model, p, s0, c = oblique_batch(ratios * 2, 0.3, [1.0] * 5 + [0.5] * 5)
        assert np.all(np.asarray(health.flags) == 0)
        en = jax.vmap(lambda s, nb, pp: sum(model.energy(s, nb, pp, c)[:2]))
        e0, e1 = np.asarray(en(s0, nbrs, p)), np.asarray(en(st, nbrs, p))
        assert np.all(e1 <= e0 * (1 + 1e-6)), e1 / e0 - 1
        elastic, damped = (e1 / e0)[:5], (e1 / e0)[5:]
        assert elastic[0] > 0.999  # no slip without damping keeps the energy (measured 0.99994)
        assert np.all(damped < elastic)


def test_rolling_resistance_decelerates_at_five_sevenths_mu_r_g():
    """Ai et al. (2011) model A on a sphere rolling without slip on a floor: the constant torque mu_r R F_n slows
    it at a = mu_r g / (1 + I / (m R^2)) = 5/7 mu_r g; without the switch the rolling speed is kept."""
    with jax.enable_x64(True):
        v0, mu_r = 0.05, 0.05
        for rolling, expect in ((0.0, 0.0), (mu_r, 5 / 7 * mu_r * 9.81)):
            model, p, s0, c, dt = sphere_on_floor([v0], omega=[0.0, v0 / R, 0.0], rolling=rolling, dtf=0.02)
            n = 400
            traced = ds.TRACE_COUNTS.get("rolling", 0)
            st, vx, health, _ = run(model, p, s0, c, n, lambda s, p_, c_: s.vel[0, 0])
            assert (ds.TRACE_COUNTS.get("rolling", 0) > traced) == (rolling > 0)  # never traced when off
            assert int(health.flags) == 0
            vx = np.asarray(vx)
            t = (np.arange(n) + 1) * dt
            slope = np.polyfit(t[n // 4:], vx[n // 4:], 1)[0]
            assert abs(-slope - expect) < 0.02 * 5 / 7 * mu_r * 9.81, (slope, expect)


def test_grad_wrt_friction_and_restitution_match_fd():
    """The Jacobian of (v_t' in gross sliding, omega' in the no-slip regime) with respect to (mu, e), by reverse-mode
    AD through the two runs, against central finite differences (float64): d v_t'/d mu is also the rigid-body
    -(1 + e) v_n."""
    with jax.enable_x64(True):
        mu0, e0 = 0.2, 0.8
        model, p, s0, c, dt = sphere_on_floor([0.0], g=0.0, vn=1.0, dtf=0.02)
        n = int(3 * cl.hertz_oracle(ES, R, M, 1.0)[2] / dt)
        nbrs = neighbours(model, s0.pos)

        def final(theta):
            mu, e = theta[0], theta[1]
            pp = p._replace(friction=mu, wall_friction=mu, restitution=e, wall_restitution=e)

            def one(vt):
                st = rollout(model, pp, s0._replace(vel=s0.vel.at[0, 0].set(vt)), c, nbrs, n)[0]
                return st.vel[0, 0], st.omega[0, 1]
            (vt_slide, _), (_, w_stick) = one(2.0), one(0.1)
            return jnp.stack([vt_slide, w_stick])

        theta = jnp.asarray([mu0, e0])
        jac = np.asarray(jax.jit(jax.jacrev(final))(theta))
        f = jax.jit(final)
        h = 1e-5
        fd = np.stack([(np.asarray(f(theta.at[k].add(h))) - np.asarray(f(theta.at[k].add(-h)))) / (2 * h)
                       for k in range(2)], axis=1)
        assert abs(jac[0, 0] / -(1 + e0) - 1) < 0.01
        for i, k in ((0, 0), (0, 1), (1, 1)):  # d omega'/d mu in no slip is ~0: not a ratio test
            assert abs(fd[i, k]) > 1e-3 and abs(jac[i, k] / fd[i, k] - 1) < 1e-4, (jac, fd)
        assert abs(jac[1, 0] - fd[1, 0]) < 1e-4 * abs(fd[1, 1])
