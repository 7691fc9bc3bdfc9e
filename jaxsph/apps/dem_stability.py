"""DEM stability cases for ``jaxsph study stability`` (issue 6): restitution extremes, stiffness x1000, mass ratio
1:1000, particles that start overlapping, and the time step at 0.5x / 1x / 2x its limit, automatic and forced.

Every case runs through the generic host driver (``jaxsph.run.simulate``: chunks, overflow regrowth, flags) and
returns a row ``{name, settings, completed, nan_step, max_density_error, energy_drift, wall_crossings, dt,
outcome, check}``.  DEM has no density, so ``max_density_error`` is None and ``max_overlap`` (largest overlap /
radius over the run) stands in for it.  ``energy_drift`` is (E_end - E_expected) / E_0 with E_expected = E_0 for
elastic (e = 1) cases and e^2 E_0 for a single damped bounce (the rebound energy); for the overlapping start,
where dissipation is expected, it is (E_end - E_0) / E_0 and must be <= 0.  ``check`` states the physical test and
whether it passed.
"""

from __future__ import annotations

import math
import warnings

import jax.numpy as jnp
import numpy as np

from jaxsph import enable_x64
from jaxsph import neighbors as nb
from jaxsph.config import ConfigError, override
from jaxsph.dem import walls as wl
from jaxsph.dem.contact import elastic_energy, hertz_oracle
from jaxsph.dem.step import Consts, DEMParams, DEMPhysics, choose_dt, contact_duration, initial_state, make_model
from jaxsph.flags import SimulationError
from jaxsph.neighbors import NeighborSpec
from jaxsph.run import simulate
from jaxsph.scenes import dem_bounce as db
from jaxsph.scenes import dem_impact as di
from jaxsph.scenes.common import Setup


def _row(name, settings):
    return dict(name=name, settings=settings, completed=False, nan_step=None, max_density_error=None,
                energy_drift=None, wall_crossings=None, dt=None, outcome="", max_overlap=None, check=None)


def _energy(setup, state):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fn = nb.make(setup.model.spec)
        nbrs = nb.allocate(fn, state.pos, setup.model.spec)
    return float(sum(setup.model.energy(state, nbrs, setup.params, setup.consts)))


def _overlap_observer(wall_h=None):
    """Largest overlap / radius: pairs (all-pairs, small scenes only) and a floor at ``wall_h``."""
    def observe(s, p, c):
        d = s.pos[:, None, :] - s.pos[None, :, :]
        r = jnp.sqrt(jnp.sum(d * d, -1) + jnp.eye(s.pos.shape[0]))
        ov = (c.radius[:, None] + c.radius[None, :] - r) / jnp.minimum(c.radius[:, None], c.radius[None, :])
        ov = jnp.where(jnp.eye(s.pos.shape[0], dtype=bool), -1.0, ov)
        m = jnp.max(ov)
        if wall_h is not None:
            m = jnp.maximum(m, jnp.max((c.radius - (s.pos[:, -1] - wall_h)) / c.radius))
        return {"overlap": jnp.maximum(m, 0.0)}
    return observe


def _run(row, setup, observe, check_fn):
    """Run ``setup`` with ``simulate``; fill the row; ``check_fn(setup, result) -> (drift, check dict)``."""
    row["dt"] = float(setup.params.dt)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = simulate(setup, observe=observe,
                           progress=False, chunk=50)
        drift, check = check_fn(setup, res)
        row.update(completed=True, energy_drift=drift, check=check, wall_crossings=0, outcome="reached t_end",
                   max_overlap=float(np.max(res.observables["overlap"])))
    except SimulationError as e:
        row.update(nan_step=e.step if e.flags & 1 else None, outcome=f"stopped: {e}")
    return row


def _bounce(e, quick):
    sets = {"restitution": repr(e), "t_factor": "20"}  # a heavily damped bounce separates slowly
    row = _row(f"DEM bounce e = {e}", dict(scene="dem_bounce", **sets))
    try:
        s = db.build(override(db.DemBounceConfig(), sets))
    except ConfigError as err:
        row["outcome"] = f"refused before running: {err}"
        return row
    reb = db.rebound_height(s)

    def check(setup, res):
        h = float(reb(res.state, setup.params))
        ratio = h / setup.meta["h0"]
        ok = db.in_flight(setup, res.state, None) and ratio <= min(1.0, 1.05 * e ** 2)
        return ratio - e ** 2, dict(test="in flight after the bounce, rebound <= min(1, 1.05 e^2) h0 (no energy "
                                         "gained)",
                                    rebound_ratio=ratio, expected=e ** 2, measured_e_over_input=math.sqrt(ratio) / e,
                                    passed=bool(ok))
    return _run(row, s, _overlap_observer(s.meta["floor"]), check)


def _impact(name, sets):
    """Chung & Ooi impact (default test 1, two spheres, e = 1, float64) with ``sets`` applied."""
    row = _row(name, dict(scene="dem_impact", **sets))
    try:
        cfg = override(di.DemImpactConfig(), sets)
        s = di.build(cfg)
    except ConfigError as err:
        row["outcome"] = f"refused before running: {err}"
        return row
    obs_c = di.observer(s)
    obs_o = _overlap_observer(s.meta["floor"])

    def observe(st, p, c):
        return {**obs_c(st, p, c), **obs_o(st, p, c)}

    def check(setup, res):
        m = di.measure(res.observables, setup.meta["dt"], setup.meta["speed"])
        o = setup.meta["oracle"]
        err = max(abs(m["delta_max"] / o["delta_max"] - 1), abs(m["force_max"] / o["force_max"] - 1))
        drift = m["restitution"] ** 2 - cfg.restitution ** 2
        return drift, dict(test="delta_max and F_max within 1 % of Hertz, e within 1 %", hertz_error=err,
                           restitution=m["restitution"],
                           passed=bool(err < 0.01 and abs(m["restitution"] / cfg.restitution - 1) < 0.01))
    return _run(row, s, observe, check)


def _mass_ratio(ratio=1000.0):
    """Head-on elastic impact of spheres with mass ratio 1:``ratio`` (radius ratio ratio^(1/3)), test-1 glass.
    Automatic dt from the smallest particle; checked against the rigid-body result for e = 1."""
    enable_x64()  # this case runs in float64
    E, nu, rho, v = 4.8e10, 0.2, 2800.0, 1.0
    R_big = 0.01
    R_small = R_big / ratio ** (1.0 / 3.0)
    row = _row(f"DEM mass ratio 1:{ratio:g}", dict(scene="two spheres", radii=[R_small, R_big], speed=v))
    m_s = rho * 4 / 3 * math.pi * R_small ** 3
    m_b = rho * 4 / 3 * math.pi * R_big ** 3
    tc = contact_duration("hertz", E, nu, E, nu, rho, R_small, v, pairs=True, walls=False)
    dt, dt_max = choose_dt(tc, 0.02)
    side = 8.0 * R_big
    gap = 3.0 * v * dt
    pos = np.array([[0.5 * side - R_big - R_small - gap, 0.5 * side, 0.5 * side], [0.5 * side, 0.5 * side, 0.5 * side]])
    vel = np.array([[v, 0.0, 0.0], [0.0, 0.0, 0.0]])
    ph = DEMPhysics(dim=3, contact_law="hertz", friction=False, walls=(), gravity=False)
    spec = NeighborSpec(box=(side,) * 3, cutoff=2.0 * R_big, skin=0.5 * R_small)
    dtype = jnp.float64
    p = DEMParams(dt=dt, g=0.0, density=rho, youngs=E, poisson=nu, restitution=1.0, wall_restitution=1.0,
                  dt_max=dt_max)
    p = DEMParams(*(jnp.asarray(x, dtype) for x in p))
    ms = m_s * m_b / (m_s + m_b)
    rs = R_small * R_big / (R_small + R_big)
    t_real = hertz_oracle(E / (2 * (1 - nu ** 2)), rs, ms, v)[2]
    n_steps = int(math.ceil((gap / v + 3.0 * t_real) / dt))
    s = Setup(make_model(ph, spec), p, initial_state(ph, pos, vel, dtype=dtype, g=0.0),
              Consts(jnp.asarray([R_small, R_big], dtype), jnp.zeros(2, bool)), n_steps, dict(dt=dt))

    def check(setup, res):
        vel = np.asarray(res.state.vel)
        v_s = (m_s - m_b) / (m_s + m_b) * v
        v_b = 2 * m_s / (m_s + m_b) * v
        err = max(abs(vel[0, 0] / v_s - 1), abs(vel[1, 0] / v_b - 1))
        p0, p1 = m_s * v, m_s * vel[0, 0] + m_b * vel[1, 0]
        e0 = 0.5 * m_s * v ** 2
        e1 = 0.5 * m_s * np.sum(vel[0] ** 2) + 0.5 * m_b * np.sum(vel[1] ** 2)
        perr = abs(p1 - p0) / p0
        return float((e1 - e0) / e0), dict(test="each final velocity within 1 % of the elastic rigid-body result, "
                                                "momentum to 1e-9", velocity_rel_error=float(err),
                                           momentum_error=float(perr), steps_per_contact=t_real / dt,
                                           passed=bool(err < 1e-2 and perr < 1e-9))
    return _run(row, s, _overlap_observer(), check)


def _overlapping_start(n_side=20, overlap=0.1):
    """A 2-D block of n_side^2 equal particles on a square lattice of spacing 2R(1 - overlap) (every neighbour
    pair overlapping by 2 overlap R) in a closed box, e = 0.5, gravity on.  The automatic dt takes the speed the
    stored elastic energy can give a pair (sqrt(2 U(delta0) / m*)) as the approach speed."""
    R, E, nu, rho, e = 0.005, 1e7, 0.3, 2500.0, 0.5
    a = 2.0 * R * (1.0 - overlap)
    row = _row(f"DEM start overlapping by {2 * overlap:g} R", dict(scene="overlapping block", n=n_side ** 2,
                                                                  overlap_over_R=2 * overlap, restitution=e))
    m = rho * 4 / 3 * math.pi * R ** 3
    estar = E / (2 * (1 - nu ** 2))
    u0 = float(elastic_energy("hertz", jnp.asarray(2 * overlap * R), estar, 0.5 * R, 0.0))
    v_ref = max(math.sqrt(2 * u0 / (0.5 * m)), math.sqrt(2 * 9.81 * n_side * a))
    tc = contact_duration("hertz", E, nu, 1000 * E, nu, rho, R, v_ref)
    dt, dt_max = choose_dt(tc, 0.02)
    L = n_side * a * 3.0
    margin = 2 * R
    g = np.stack(np.meshgrid(np.arange(n_side), np.arange(n_side), indexing="ij"), -1).reshape(-1, 2)
    pos = (g + 0.5) * a + margin + np.array([n_side * a, R])
    planes = wl.box_planes([margin, margin], [margin + L, margin + L], top=True)
    ph = DEMPhysics(dim=2, contact_law="hertz", friction=False, walls=planes, gravity=True)
    spec = NeighborSpec(box=(L + 2 * margin + 4 * R,) * 2, cutoff=2.0 * R, skin=0.5 * R)
    dtype = jnp.float32
    p = DEMParams(dt=dt, g=9.81, density=rho, youngs=E, poisson=nu, wall_youngs=1000 * E, wall_poisson=nu,
                  restitution=e, wall_restitution=e, dt_max=dt_max)
    p = DEMParams(*(jnp.asarray(x, dtype) for x in p))
    n_steps = int(math.ceil(0.1 / dt))
    s = Setup(make_model(ph, spec), p, initial_state(ph, pos, np.zeros_like(pos), dtype=dtype),
              Consts(jnp.full(len(pos), R, dtype), jnp.zeros(len(pos), bool)), n_steps, dict(dt=dt))
    e0 = _energy(s, s.state0)

    def check(setup, res):
        e1 = _energy(setup, res.state)
        vmax = float(np.max(np.linalg.norm(np.asarray(res.state.vel), axis=-1)))
        return (e1 - e0) / abs(e0), dict(test="total energy does not grow (dissipative contacts)", E0=e0, E_end=e1,
                                         max_speed_end=vmax, v_ref=v_ref, passed=bool(e1 <= e0 * (1 + 1e-6)))
    return _run(row, s, _overlap_observer(margin), check)


def stability_rows(quick: bool = False, log=print) -> list:
    """All DEM stability rows (reduced set when ``quick``)."""
    rows = []
    for e in ((0.01, 0.99) if quick else (0.01, 0.1, 0.5, 0.9, 0.99)):
        rows.append(_bounce(e, quick))
    rows.append(_impact("DEM stiffness x1000 (E = 4.8e13 Pa)", {"youngs_modulus": "4.8e13"}))
    rows.append(_mass_ratio(1000.0))
    rows.append(_overlapping_start(12 if quick else 20))
    base = di.build(di.DemImpactConfig())
    dt_max = float(base.params.dt_max)
    for f in (0.5, 1.0, 2.0):
        rows.append(_impact(f"DEM forced dt = {f} x limit (t_c/20)", {"dt": repr(f * dt_max)}))
        rows.append(_impact(f"DEM automatic dt, dt_factor = {0.02 * f:g}", {"dt_factor": repr(0.02 * f)}))
    for r in rows:
        log(f"{r['name']}: {r['outcome']}" + (f" ({'passed' if r['check']['passed'] else 'FAILED'}: "
                                              f"{r['check']['test']})" if r.get("check") else ""))
    return rows

