"""A 2-D tank of water with rigid bodies (``jaxsph.sph.bodies``): the shared builder of the body scenes.

``build_tank`` places the water blocks (fluid cells whose centres lie less than dp/2 from a body are left out), the
bodies' particles (rows after the fluid), the tank walls (floor and both sides, ``layers`` rows) and the tank's
analytic planes for the contacts; the fluid starts hydrostatic under ``surface`` (m above the floor).  The time
step is the smaller of the SPH limits (``jaxsph.integrate``) and the contact limit t_c / CONTACT_STEPS
(``bodies.contact_dt_limit``); a forced ``dt`` or a linear ``stiffness`` that breaks it is refused
(ConfigError), and ``stiffness`` unset picks the linear stiffness whose contact lasts 2 CONTACT_STEPS steps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import jax.numpy as jnp
import numpy as np

from jaxsph import eos
from jaxsph.config import ConfigError, setting
from jaxsph.dem import contact as cl
from jaxsph.dem.walls import box_planes
from jaxsph.neighbors import NeighborSpec
from jaxsph.scenes import geometry
from jaxsph.scenes.common import Setup, SPHSettings, cast_state, check_dtype, n_steps_for, params_from, physics_from
from jaxsph.sph import bodies as bd
from jaxsph.sph.state import Consts, State
from jaxsph.sph.step import make_model


@dataclass(frozen=True)
class BodySettings(SPHSettings):
    contact_law: str = setting("linear", choices=bd.LAWS, doc="body contact law")
    stiffness: Optional[float] = setting(None, "N/m", 0.0, None, "linear contact stiffness per point (auto: the "
                                         "contact lasts 40 steps)")
    youngs: float = setting(1.0e8, "Pa", 0.0, None, "body Young's modulus (hertz contact)")
    poisson: float = setting(0.3, "-", 0.0, 0.5, "body Poisson ratio (hertz contact)", lo_open=False)
    restitution: float = setting(0.3, "-", 0.0, 1.0, "body restitution coefficient")
    friction: float = setting(0.0, "-", 0.0, None, "body friction coefficient mu (0: no friction traced)",
                              lo_open=False)
    alpha: float = setting(0.05, "-", 0.0, 10.0, "artificial viscosity", lo_open=False)


def build_tank(cfg: BodySettings, blocks, tank_length, wall_height, bodies, v_ref, surface, meta=None,
               body_contact=True) -> Setup:
    """The Setup of a tank [0, tank_length] wide (m) with water ``blocks`` ((lo, hi) boxes, m, tank frame: floor
    at y = 0, back wall at x = 0), ``bodies`` (``bodies.Body`` in the tank frame), walls ``wall_height`` (m)
    high, the water hydrostatic below ``surface`` (m); ``body_contact``: body-body contacts (bodies that cannot
    meet leave them out)."""
    check_dtype(cfg)
    dp = cfg.dp
    ph0 = physics_from(cfg)
    layers = int(math.ceil(ph0.cutoff / dp))
    margin = layers * dp + ph0.cutoff
    origin = np.array([margin, margin])
    bodies = [bd.Body(b.shape, tuple(np.asarray(b.centre) + origin), b.size, b.density, b.angle, b.velocity)
              for b in bodies]
    if not bodies:
        raise ConfigError("bodies: the scene places no body")
    lo_t, hi_t = origin, origin + np.array([tank_length, wall_height])
    pos_b, owner, offset, surface_idx, body0 = bd.place(bodies, dp, layers, lo_t, hi_t)
    fluid = np.concatenate([geometry.lattice(lo, hi, dp) for lo, hi in blocks]) + origin
    keep = np.ones(len(fluid), bool)
    for b in bodies:  # a cell centre dp/2 from the outline (dp from the body's particles) stays
        keep &= ~b.contains(fluid, 0.5 * dp * (1.0 - 1e-6))
    fluid = fluid[keep]
    if len(fluid) < 1:
        raise ConfigError("dp: too coarse, the tank holds no fluid particle")
    wall, _ = geometry.box_walls([0.0, 0.0], [tank_length, wall_height], dp, layers)
    wall = wall + origin
    pos = np.concatenate([fluid, pos_b, wall])
    n_f, n_b = len(fluid), len(pos_b)
    is_fluid = np.arange(len(pos)) < n_f
    planes = box_planes(lo_t, hi_t, axes=(0, 1))
    bm = bd.BodyModel(len(bodies), n_b, cfg.contact_law, cfg.friction > 0.0, planes, body_contact)
    ph = physics_from(cfg, bodies=bm)
    p = params_from(cfg, ph, v_ref)
    dt = float(p.dt)
    k, lim = contact_stiffness(bm, bodies, dp, dt, v_ref, cfg.stiffness, cfg.youngs, cfg.poisson, cfg.restitution)
    box = (tank_length + 2 * margin, wall_height + 2 * margin)
    spec = NeighborSpec(box=box, cutoff=ph.cutoff, skin=0.3 * dp)
    rho = np.full(len(pos), float(p.rho0))
    depth = np.clip(surface - (fluid[:, 1] - origin[1]), 0.0, None)
    rho[:n_f] = np.asarray(eos.density(ph.eos, p.p_atm + p.rho0 * p.g * depth, p))
    lo, hi = origin - dp, origin + np.array([tank_length + dp, np.inf])

    def outside(x):
        return (x[:, 0] < lo[0]) | (x[:, 1] < lo[1]) | (x[:, 0] > hi[0])

    model = make_model(ph, spec, outside, n_fluid=n_f)
    bc = bd.body_consts(bodies, owner, offset, surface_idx, dp, k, cfg.youngs, cfg.poisson, cfg.restitution,
                        cfg.friction, jnp.float64 if cfg.dtype == "float64" else jnp.float32)
    vel = np.zeros_like(pos)
    body_rows = slice(n_f, n_f + n_b)
    r = pos_b - body0[owner][:, bd.X]
    vel[body_rows] = body0[owner][:, bd.V] + body0[owner][:, bd.OMEGA][:, None] * np.stack([-r[:, 1], r[:, 0]], -1)
    state = State(pos, vel, rho if ph.density == "continuity" else None, bodies=body0)
    consts = Consts(is_fluid, None, bc)
    state, consts, p = cast_state(state, consts, p, cfg.dtype)
    n = n_steps_for(cfg.t_end, float(p.dt))
    info = dict(origin=origin, n_fluid=n_f, n_body_particles=n_b, n_wall=len(wall), v_ref=v_ref,
                bodies=[b.__dict__ for b in bodies], stiffness=k, contact_dt_limit=lim, layers=layers)
    info.update(meta or {})
    return Setup(model, p, state, consts, n, info)


def contact_stiffness(bm: bd.BodyModel, bodies, dp, dt, v_ref, stiffness, youngs, poisson, restitution,
                      prefix=""):
    """(linear stiffness k (N/m per point; 0 for hertz), contact time-step limit (s)) of the bodies: ``stiffness``
    None picks the k whose contact lasts 2 CONTACT_STEPS steps of ``dt``; a ``dt`` above the limit and a
    restitution outside the calibrated range are refused (ConfigError naming ``prefix`` + the field)."""
    if bm.contact_law == "linear":
        k = stiffness if stiffness is not None else bd.auto_stiffness(bodies, dp, dt)
    else:
        k = 0.0
        cl.check_restitution("hertz", restitution, field=prefix + "restitution")
    lim = bd.contact_dt_limit(bm, bodies, dp, k, youngs, poisson, v_ref)
    if dt > lim * (1 + 1e-9):
        raise ConfigError(f"dt: {dt:.4g} s is above the body contact limit {lim:.4g} s (t_c/{bd.CONTACT_STEPS}; "
                          f"lower the {prefix}stiffness or the {prefix}youngs modulus, or dt)")
    if bm.contact_law == "linear":
        cl.check_restitution("linear", restitution, field=prefix + "restitution")
    return k, lim


def body_frame_arrays(state, consts, n_fluid: int):
    """body_id (N,) int32 (-1 off the bodies), body_vel (N, 2) m/s and body_force (N, 2) N/m (mass x the last
    acceleration: fluid + gravity + contacts) of every particle, for the frames of a body scene."""
    bc = consts.bodies
    n = state.pos.shape[0]
    owner = np.asarray(bc.owner)
    rows = slice(n_fluid, n_fluid + len(owner))
    bid = np.full(n, -1, np.int32)
    bid[rows] = owner
    b = np.asarray(state.bodies)
    m = np.asarray(bc.rho * bc.area)
    bv = np.zeros((n, 2), b.dtype)
    bf = np.zeros((n, 2), b.dtype)
    bv[rows] = b[owner][:, bd.V]
    bf[rows] = (m[:, None] * b[:, bd.A])[owner]
    return dict(body_id=bid, body_vel=bv, body_force=bf)


def body_observer(setup: Setup):
    """observe(state, params, consts) -> {"body_pos": (B, 2) m, "body_vel": (B, 2) m/s, "body_angle": (B,) rad}
    (positions in the tank frame)."""
    o = jnp.asarray(setup.meta["origin"])

    def observe(state, p, consts):
        b = state.bodies
        return {"body_pos": b[:, bd.X] - o.astype(b.dtype), "body_vel": b[:, bd.V], "body_angle": b[:, bd.THETA]}
    return observe


def frame_fields(setup: Setup):
    """Per-frame particle fields (``scenes.common.frame_fields``) plus body_id (-1 off the bodies), and each body
    particle's body velocity (m/s) and net body force (N/m: mass x the last acceleration, fluid + gravity +
    contacts)."""
    from jaxsph.scenes.common import frame_fields as base

    ph = setup.model.physics
    n_f = setup.meta["n_fluid"]
    fields0 = base(ph)

    def fields(state, p, consts):
        out = fields0(state, p, consts)
        out.update(body_frame_arrays(state, consts, n_f))
        return out
    return fields
