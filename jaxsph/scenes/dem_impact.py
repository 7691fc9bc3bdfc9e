"""Chung & Ooi (2011) normal impact tests 1-3: two spheres or a sphere on a wall, no gravity, no friction.

Test 1: two glass spheres R = 10 mm at +-10 m/s; test 2: aluminium sphere R = 0.1 m on a wall at 0.2 m/s;
test 3: alumina sphere R = 2.5 mm on a wall at 3.9 m/s.  The "rigid" wall has E x ``wall_factor`` (1000) and the
sphere's Poisson ratio.  Material and set-up numbers left unset take the test's values.  The observables are
the overlap, the contact force and the relative normal velocity every step (``observe``); ``measure`` turns them
into delta_max, F_max, contact time (overlap zero crossings, linearly interpolated) and restitution.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import jax.numpy as jnp
import numpy as np

from jaxsph.config import ConfigError, setting
from jaxsph.dem import contact as cl
from jaxsph.dem import walls as wl
from jaxsph.dem.step import Consts, DEMParams, DEMPhysics, choose_dt, initial_state, make_model
from jaxsph.neighbors import NeighborSpec
from jaxsph.scenes.common import Setup, check_dtype

TESTS = {
    1: dict(youngs_modulus=4.8e10, poisson=0.20, density=2800.0, radius=0.010, speed=10.0, wall=False),
    2: dict(youngs_modulus=7.0e10, poisson=0.30, density=2699.0, radius=0.10, speed=0.2, wall=True),
    3: dict(youngs_modulus=3.8e11, poisson=0.23, density=4000.0, radius=2.5e-3, speed=3.9, wall=True),
}


@dataclass(frozen=True)
class DemImpactConfig:
    test: int = setting(1, choices=(1, 2, 3), doc="Chung & Ooi test: 1 two spheres, 2 and 3 sphere on a wall")
    dim: int = setting(3, choices=(2, 3), doc="dimension (2-D: spheres moving in a plane)")
    youngs_modulus: Optional[float] = setting(None, "Pa", 0.0, None, "particle Young's modulus (auto: the test's)")
    poisson: Optional[float] = setting(None, "-", -1.0, 0.5, "particle Poisson ratio (auto: the test's)")
    density: Optional[float] = setting(None, "kg/m^3", 0.0, None, "particle density (auto: the test's)")
    radius: Optional[float] = setting(None, "m", 0.0, None, "particle radius (auto: the test's)")
    speed: Optional[float] = setting(None, "m/s", 0.0, None, "speed of each moving particle (auto: the test's)")
    wall_factor: float = setting(1000.0, "-", 0.0, None, "wall Young's modulus / particle Young's modulus")
    restitution: float = setting(1.0, "-", 0.0, 1.0, "input coefficient of restitution")
    contact_law: str = setting("hertz", choices=("hertz", "linear"), doc="normal contact law")
    damping: str = setting("calibrated", choices=("calibrated", "formula"),
                           doc="calibrated: measured e equals the input; formula: textbook damping formulas")
    stiffness: Optional[float] = setting(None, "N/m", 0.0, None, "linear spring k (auto: same delta_max as Hertz)")
    dt_factor: float = setting(0.02, "-", 0.0, 0.05, "time step dt = dt_factor x contact duration")
    dt: Optional[float] = setting(None, "s", 0.0, None, "forced time step (refused above t_c/20)")
    t_factor: float = setting(3.0, "-", 1.5, 100.0, "simulated time after first contact, in contact durations")
    onset_phase: float = setting(0.0, "-", 0.0, 1.0, "first contact this fraction of a step after a step boundary",
                                 lo_open=False)
    dtype: str = setting("float64", choices=("float32", "float64"), doc="floating point precision")


def resolved(cfg: DemImpactConfig) -> dict:
    t = dict(TESTS[cfg.test])
    for k in ("youngs_modulus", "poisson", "density", "radius", "speed"):
        if getattr(cfg, k) is not None:
            t[k] = getattr(cfg, k)
    return t


def effective_props(cfg: DemImpactConfig):
    """(E*, R*, m*, relative speed) of the test's contact."""
    t = resolved(cfg)
    E, nu, R = t["youngs_modulus"], t["poisson"], t["radius"]
    m = t["density"] * 4.0 / 3.0 * math.pi * R ** 3
    if t["wall"]:
        return cl.e_star(E, nu, cfg.wall_factor * E, nu), R, m, t["speed"]
    return cl.e_star(E, nu, E, nu), 0.5 * R, 0.5 * m, 2.0 * t["speed"]


def oracle(cfg: DemImpactConfig):
    es, rs, ms, v = effective_props(cfg)
    return cl.hertz_oracle(es, rs, ms, v)


def build(cfg: DemImpactConfig) -> Setup:
    check_dtype(cfg)
    t = resolved(cfg)
    dim, R, v = cfg.dim, t["radius"], t["speed"]
    es, rs, ms, vrel = effective_props(cfg)
    dmax, fmax, tc = cl.hertz_oracle(es, rs, ms, vrel)
    k = cfg.stiffness if cfg.stiffness is not None else ms * vrel ** 2 / dmax ** 2
    if cfg.contact_law == "linear":
        tc = cl.contact_time("linear", es, rs, ms, vrel, k)
    dt, dt_max = choose_dt(tc, cfg.dt_factor, cfg.dt)
    gap = (3.0 + cfg.onset_phase) * vrel * dt
    side = 8.0 * R
    centre = np.full(dim, 0.5 * side)
    if t["wall"]:
        floor_h = 2.0 * R
        pos = centre.copy()
        pos[-1] = floor_h + R + gap
        pos = pos[None]
        vel = np.zeros((1, dim))
        vel[0, -1] = -v
        planes = (wl.floor(dim, floor_h),)
    else:
        pos = np.tile(centre, (2, 1))
        pos[0, 0] -= R + 0.5 * gap
        pos[1, 0] += R + 0.5 * gap
        vel = np.zeros((2, dim))
        vel[0, 0], vel[1, 0] = v, -v
        planes = ()
    ph = DEMPhysics(dim=dim, contact_law=cfg.contact_law, friction=False, damping=cfg.damping, walls=planes,
                    gravity=False)
    spec = NeighborSpec(box=(side,) * dim, cutoff=2.0 * R, skin=0.5 * R)
    cl.check_restitution(cfg.contact_law, cfg.restitution, cfg.damping)
    dtype = jnp.dtype(cfg.dtype)
    p = DEMParams(dt=dt, g=0.0, density=t["density"], youngs=t["youngs_modulus"], poisson=t["poisson"],
                  wall_youngs=cfg.wall_factor * t["youngs_modulus"], wall_poisson=t["poisson"],
                  restitution=cfg.restitution, wall_restitution=cfg.restitution, friction=0.0, wall_friction=0.0,
                  stiffness=k, dt_max=dt_max)
    p = DEMParams(*(jnp.asarray(x, dtype) for x in p))
    state = initial_state(ph, pos, vel, dtype=dtype, g=0.0)
    consts = Consts(jnp.full((len(pos),), R, dtype), jnp.zeros((len(pos),), bool))
    n_steps = int(math.ceil((gap / vrel + cfg.t_factor * tc) / dt))
    model = make_model(ph, spec)
    if n_steps > 2_000_000:
        raise ConfigError(f"dt: {dt:.3g} s needs {n_steps} steps")
    meta = dict(wall=t["wall"], oracle=dict(delta_max=dmax, force_max=fmax, contact_time=tc), dt=dt,
                stiffness=k, floor=2.0 * R if t["wall"] else None, radius=R, speed=vrel, mstar=ms)
    return Setup(model, p, state, consts, n_steps, meta)


def observer(setup: Setup):
    """observe(state, params, consts) -> dict(delta, force, vn): overlap (m), contact force (N), relative speed."""
    wall, R, floor_h = setup.meta["wall"], setup.meta["radius"], setup.meta["floor"]

    def observe(s, p, c):
        m = p.density * 4.0 / 3.0 * jnp.pi * c.radius[0] ** 3
        if wall:
            delta = R - (s.pos[0, -1] - floor_h)
            force = m * jnp.linalg.norm(s.acc[0])
            vn = s.vel[0, -1]
        else:
            delta = 2.0 * R - jnp.linalg.norm(s.pos[1] - s.pos[0])
            force = m * jnp.linalg.norm(s.acc[0])
            vn = s.vel[1, 0] - s.vel[0, 0]
        return dict(delta=delta, force=force, vn=vn)
    return observe


def measure(obs: dict, dt: float, v_in: float) -> dict:
    """delta_max, F_max, contact time (interpolated overlap sign changes), restitution from numpy observables."""
    d = np.asarray(obs["delta"], float)
    pos = d > 0
    i0 = int(np.argmax(pos))
    i1 = len(d) - 1 - int(np.argmax(pos[::-1]))
    if not pos.any() or i1 + 1 >= len(d) or i0 == 0:
        raise RuntimeError("impact: the contact did not start and end inside the run")
    t_on = (i0 - 1 + (-d[i0 - 1]) / (d[i0] - d[i0 - 1])) * dt
    t_off = (i1 + d[i1] / (d[i1] - d[i1 + 1])) * dt
    return dict(delta_max=float(d.max()), force_max=float(np.max(obs["force"])), contact_time=t_off - t_on,
                restitution=float(abs(np.asarray(obs["vn"])[-1]) / v_in))
