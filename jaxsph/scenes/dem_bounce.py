"""A sphere dropped from rest at height h0 (bottom above the floor) onto a rigid floor; rebound height against the
continuous model's (``rebound_oracle``: e^2 h0 less the effect of gravity during the contact).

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
from scipy.integrate import solve_ivp

E_MIN = 0.01  # smallest restitution the sweep accepts: below it the rebound is mostly set by gravity in the contact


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
    dt_factor: float = setting(0.00125, "-", 0.0, 0.05, "time step dt = dt_factor x contact duration (t_c/800: "
                               "the rebound within 0.8 % of the continuous model at every contact-onset phase, e >= 0.01)")
    dt: Optional[float] = setting(None, "s", 0.0, None, "forced time step (refused above t_c/20)")
    t_factor: float = setting(8.0, "-", 2.0, 100.0, "simulated time after impact, in undamped contact durations "
                              "(8: the e = 0.01 sphere is off the floor)")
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


def rebound_oracle(cfg: DemBounceConfig, e: float) -> float:
    """Rebound height / h0 of the continuous model: the contact ODE of the same law and damping with gravity acting
    through the contact, solved on the host (scipy DOP853, rtol 1e-10).

    With d = overlap of the sphere's bottom (m, > 0 into the floor), m d'' = m g - F(d, d') with the clipped force of
    ``contact.normal_force`` (m* = m, R* = R against the rigid floor), from first contact (d = 0, d' = v_imp =
    sqrt(2 g h0)) until the force vanishes while separating; from there the flight is ballistic, and the rebound
    height is the invariant z + v^2 / (2 g) with z = -d.  Without gravity in the contact this is e^2 (the measured
    restitution); gravity lowers it, by more as e falls: the contact lasts about t_c while the rebound speed is
    e v_imp, so the loss is of order g t_c / (e v_imp) (-0.54 % at e = 0.1, -1.7 % at e = 0.05, -22 % at e = 0.01
    for the default sphere).  The impulse law has no contact duration: e^2 exactly."""

    if cfg.contact_law == "impulse":
        return float(e) ** 2
    R, g, h0 = cfg.radius, cfg.g, cfg.height
    m = cfg.density * 4.0 / 3.0 * math.pi * R ** 3
    es = cl.e_star(cfg.youngs_modulus, cfg.poisson, cfg.wall_factor * cfg.youngs_modulus, cfg.poisson)
    v = math.sqrt(2.0 * g * h0)
    dmax = cl.hertz_oracle(es, R, m, v)[0]
    k = cfg.stiffness if cfg.stiffness is not None else m * v ** 2 / dmax ** 2
    if cfg.damping == "calibrated":  # the table the traced run interpolates, here in float64 on the host
        ct, et = cl.calibration_table(cfg.contact_law)
        c = float(np.interp(e, et[::-1], ct[::-1]))
    else:
        le = math.log(e)
        beta = le / math.sqrt(le * le + math.pi ** 2)
        c = -beta if cfg.contact_law == "linear" else -2.0 * cl.SQRT56 * beta

    def force(d, dd):  # N
        if cfg.contact_law == "linear":
            f = k * d + 2.0 * c * math.sqrt(m * k) * dd
        else:
            dp = max(d, 0.0)
            f = 4.0 / 3.0 * es * math.sqrt(R) * dp ** 1.5 + c * math.sqrt(2.0 * es * math.sqrt(R * dp) * m) * dd
        return max(f, 0.0) if d > 0.0 else 0.0

    # scaled: x = d / dmax, u = d' / v, tau = t v / dmax
    def rhs(t, y):
        return [y[1], (g - force(y[0] * dmax, y[1] * v) / m) * dmax / v ** 2]

    def released(t, y):  # the force vanishes while separating
        return 1.0 if (t < 1e-6 or y[1] > 0.0) else force(y[0] * dmax, y[1] * v) - 1e-300
    released.terminal = True
    released.direction = -1
    sol = solve_ivp(rhs, (0.0, 1e4), [0.0, 1.0], events=released, rtol=1e-10, atol=1e-13, max_step=0.01,
                    method="DOP853")
    z, vz = -sol.y[0, -1] * dmax, -sol.y[1, -1] * v
    return float((z + vz * vz / (2.0 * g)) / h0)


def in_flight(setup: Setup, state, p) -> bool:
    """True when the final state is out of contact and moving up (the invariant is valid)."""
    z = np.asarray(state.pos)[..., 0, -1] - setup.meta["floor"] - setup.meta["radius"]
    return bool(np.all(z > 0) and np.all(np.asarray(state.vel)[..., 0, -1] > 0))
