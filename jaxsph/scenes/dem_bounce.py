"""A sphere dropped from rest at height h0 (bottom above the floor) onto a rigid floor; rebound height vs e^2 h0.

The free fall is not integrated step by step: velocity Verlet is exact for a constant acceleration, so the run
starts ``start_gap`` radii above the floor with the free-fall speed sqrt(2 g (h0 - gap)), which is the state a
full drop would reach.  The rebound height is the ballistic invariant h = z_bottom + v_z^2 / (2 g) of the final
state (in flight after the first bounce), so the run ends a few contact durations after impact.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import jax.numpy as jnp
import numpy as np

from jaxsph.config import setting
from jaxsph.dem import contact as cl
from jaxsph.dem import walls as wl
from jaxsph.dem.step import Consts, DEMParams, DEMPhysics, choose_dt, initial_state, make_model
from jaxsph.neighbors import NeighborSpec
from jaxsph.scenes.common import Setup, check_dtype


@dataclass(frozen=True)
class DemBounceConfig:
    dim: int = setting(3, choices=(2, 3), doc="dimension")
    height: float = setting(0.1, "m", 0.0, None, "drop height h0 of the sphere's bottom above the floor")
    radius: float = setting(0.005, "m", 0.0, None, "sphere radius")
    youngs_modulus: float = setting(4.8e10, "Pa", 0.0, None, "sphere Young's modulus")
    poisson: float = setting(0.2, "-", -1.0, 0.5, "sphere Poisson ratio")
    density: float = setting(2800.0, "kg/m^3", 0.0, None, "sphere density")
    wall_factor: float = setting(1000.0, "-", 0.0, None, "floor Young's modulus / sphere Young's modulus")
    restitution: float = setting(0.5, "-", 0.0, 1.0, "input coefficient of restitution")
    contact_law: str = setting("hertz", choices=("hertz", "linear", "impulse"), doc="normal contact law")
    damping: str = setting("calibrated", choices=("calibrated", "formula"), doc="damping from e (see contact.py)")
    stiffness: Optional[float] = setting(None, "N/m", 0.0, None, "linear spring k (auto: same delta_max as Hertz)")
    g: float = setting(9.81, "m/s^2", 0.0, None, "gravity")
    start_gap: float = setting(0.01, "-", 0.0, 1.0, "initial gap in radii (the fall above it is exact)")
    dt_factor: float = setting(0.02, "-", 0.0, 0.05, "time step dt = dt_factor x contact duration")
    dt: Optional[float] = setting(None, "s", 0.0, None, "forced time step (refused above t_c/20)")
    t_factor: float = setting(4.0, "-", 2.0, 100.0, "simulated time after impact, in undamped contact durations")
    dtype: str = setting("float64", choices=("float32", "float64"), doc="floating point precision")


def build(cfg: DemBounceConfig) -> Setup:
    check_dtype(cfg)
    dim, R, h0 = cfg.dim, cfg.radius, cfg.height
    m = cfg.density * 4.0 / 3.0 * math.pi * R ** 3
    es = cl.e_star(cfg.youngs_modulus, cfg.poisson, cfg.wall_factor * cfg.youngs_modulus, cfg.poisson)
    v_imp = math.sqrt(2.0 * cfg.g * h0)
    dmax, fmax, tc = cl.hertz_oracle(es, R, m, v_imp)
    k = cfg.stiffness if cfg.stiffness is not None else m * v_imp ** 2 / dmax ** 2
    if cfg.contact_law == "linear":
        tc = cl.contact_time("linear", es, R, m, v_imp, k)
    dt, dt_max = choose_dt(tc, cfg.dt_factor, cfg.dt)
    gap = min(cfg.start_gap * R, h0)
    v0 = math.sqrt(2.0 * cfg.g * (h0 - gap))
    side = 8.0 * R
    floor_h = 2.0 * R
    pos = np.full((1, dim), 0.5 * side)
    pos[0, -1] = floor_h + R + gap
    vel = np.zeros((1, dim))
    vel[0, -1] = -v0
    ph = DEMPhysics(dim=dim, contact_law=cfg.contact_law, friction=False, damping=cfg.damping,
                    walls=(wl.floor(dim, floor_h),), gravity=True)
    spec = NeighborSpec(box=(side,) * dim, cutoff=2.0 * R, skin=0.5 * R)
    cl.check_restitution(cfg.contact_law, cfg.restitution, cfg.damping)
    dtype = jnp.dtype(cfg.dtype)
    p = DEMParams(dt=dt, g=cfg.g, density=cfg.density, youngs=cfg.youngs_modulus, poisson=cfg.poisson,
                  wall_youngs=cfg.wall_factor * cfg.youngs_modulus, wall_poisson=cfg.poisson,
                  restitution=cfg.restitution, wall_restitution=cfg.restitution, stiffness=k, dt_max=dt_max)
    p = DEMParams(*(jnp.asarray(x, dtype) for x in p))
    state = initial_state(ph, pos, vel, dtype=dtype, g=cfg.g)
    consts = Consts(jnp.full((1,), R, dtype), jnp.zeros((1,), bool))
    t_in = (math.sqrt(v0 ** 2 + 2 * cfg.g * gap) - v0) / cfg.g
    n_steps = int(math.ceil((t_in + cfg.t_factor * tc) / dt))
    meta = dict(floor=floor_h, radius=R, h0=h0, dt=dt, contact_time=tc, v_impact=v_imp)
    return Setup(make_model(ph, spec), p, state, consts, n_steps, meta)


def rebound_height(setup: Setup):
    """rebound(state, params) -> height of the bottom above the floor at the apex (ballistic invariant)."""
    floor_h, R = setup.meta["floor"], setup.meta["radius"]

    def f(state, p):
        z = state.pos[0, -1] - floor_h - R
        vz = state.vel[0, -1]
        return z + vz * vz / (2.0 * p.g)
    return f


def in_flight(setup: Setup, state, p) -> bool:
    """True when the final state is out of contact and moving up (the invariant is valid)."""
    z = np.asarray(state.pos)[..., 0, -1] - setup.meta["floor"] - setup.meta["radius"]
    return bool(np.all(z > 0) and np.all(np.asarray(state.vel)[..., 0, -1] > 0))
