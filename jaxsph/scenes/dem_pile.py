"""Granular column collapse: a column of polydisperse frictional particles against the left wall is released on a
floor and settles into a pile; the packing fraction of its core and the angle of repose of its flank are measured.

Default: 2-D (discs moving in a plane, sphere mass and inertia), 5000 particles, soft glass-like beads
(E = 1e7 Pa keeps the contact duration long enough for a ~1 s settling run; static overlaps stay ~1 % of R).
The packing fraction is the solid area (2-D) / volume (3-D) fraction of a sample window in the pile's core
(sampled on a grid of R/8 (2-D) or R/4 (3-D) points); the angle of repose is atan of the slope of a straight fit to the surface profile (the top of
the highest particle per bin) between 15 % and 85 % of the pile height on its flank.  A collapse deposit's flank
is flatter than the static angle of repose of a poured heap of the same material.  ``settled``: the rms speed is
below 1 % of sqrt(g d), d = 2R (a few rattlers in cavities may still move faster).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import jax.numpy as jnp
import numpy as np
from scipy.spatial import cKDTree

from jaxsph.config import ConfigError, setting
from jaxsph.dem import contact as cl
from jaxsph.scenes.geometry import check_particle_budget
from jaxsph.dem import walls as wl
from jaxsph.dem.step import (
    Consts,
    DEMParams,
    DEMPhysics,
    choose_dt,
    contact_duration,
    initial_state,
    make_model,
)
from jaxsph.neighbors import NeighborSpec
from jaxsph.scenes.common import Setup, check_dtype, n_steps_for


@dataclass(frozen=True)
class DemPileConfig:
    dim: int = setting(2, choices=(2, 3), doc="dimension")
    n_particles: int = setting(5000, "-", 0, None, "number of particles")
    aspect: float = setting(1.0, "-", 0.0, 20.0, "initial column height / width")
    depth_layers: int = setting(4, "-", 0, None, "3-D only: column depth in particles (walls front and back)")
    radius: float = setting(0.005, "m", 0.0, None, "largest particle radius")
    polydispersity: float = setting(0.2, "-", 0.0, 0.9, "radii uniform in [(1 - p) R, R]", lo_open=False)
    youngs_modulus: float = setting(1e7, "Pa", 0.0, None, "particle Young's modulus")
    poisson: float = setting(0.3, "-", -1.0, 0.5, "particle Poisson ratio")
    density: float = setting(2500.0, "kg/m^3", 0.0, None, "particle density")
    wall_factor: float = setting(1.0, "-", 0.0, None, "wall Young's modulus / particle Young's modulus")
    restitution: float = setting(0.5, "-", 0.0, 1.0, "coefficient of restitution (particles and walls)")
    friction: float = setting(0.5, "-", 0.0, 10.0, "particle-particle Coulomb friction", lo_open=False)
    wall_friction: float = setting(0.5, "-", 0.0, 10.0, "particle-wall Coulomb friction", lo_open=False)
    rolling_friction: float = setting(0.1, "-", 0.0, 10.0, "rolling resistance mu_r (torque mu_r R* F_n)",
                                      lo_open=False)
    tangential: str = setting("mindlin", choices=("mindlin", "linear_ratio"),
                              doc="tangential law: Hertz-Mindlin no-slip (hertz only) or k_t = kt_ratio x k_n")
    kt_ratio: float = setting(2.0 / 7.0, "-", 0.0, 10.0, "tangential / normal stiffness (linear_ratio)")
    tangential_damping: float = setting(0.2, "-", 0.0, 10.0, "tangential damping ratio (linear_ratio)",
                                        lo_open=False)
    contact_law: str = setting("hertz", choices=("hertz", "linear"), doc="normal contact law")
    stiffness: float = setting(2e4, "N/m", 0.0, None, "linear law spring k")
    damping: str = setting("calibrated", choices=("calibrated", "formula"), doc="damping from e")
    g: float = setting(9.81, "m/s^2", 0.0, None, "gravity")
    t_end: float = setting(3.0, "s", 0.0, None, "end time (3 s: the 5000-particle collapse has settled)")
    dt_factor: float = setting(0.04, "-", 0.0, 0.05, "dt = dt_factor x contact duration")
    dt: Optional[float] = setting(None, "s", 0.0, None, "forced time step (refused above t_c/20)")
    seed: int = setting(0, "-", None, None, "random seed (radii, jitter)")
    dtype: str = setting("float32", choices=("float32", "float64"), doc="floating point precision")


def build(cfg: DemPileConfig) -> Setup:
    check_dtype(cfg)
    dim, R, n = cfg.dim, cfg.radius, cfg.n_particles
    if n < 1:
        raise ConfigError("n_particles: must be >= 1")
    check_particle_budget(n, dim)
    a = 2.05 * R
    depth = cfg.depth_layers if dim == 3 else 1
    per_layer = n / depth
    nx = max(1, int(round(math.sqrt(per_layer / cfg.aspect))))
    nz = int(math.ceil(per_layer / nx))
    width, height = nx * a, nz * a
    margin = 2.0 * R
    runout = width + 4.0 * height  # generous: the pile should not reach the right wall
    lx = runout
    rng = np.random.default_rng(cfg.seed)
    if dim == 2:
        g = np.stack(np.meshgrid(np.arange(nx), np.arange(nz), indexing="ij"), -1).reshape(-1, 2)
    else:
        g = np.stack(np.meshgrid(np.arange(nx), np.arange(depth), np.arange(nz), indexing="ij"), -1).reshape(-1, 3)
    g = g[np.lexsort((g[:, 0], g[:, -1]))][:n]  # fill layer by layer from the bottom
    pos = (g + 0.5) * a + margin
    pos = pos + rng.uniform(-0.02, 0.02, pos.shape) * R
    radius = R * rng.uniform(1.0 - cfg.polydispersity, 1.0, n)
    lo = [margin] * dim
    hi = [margin + lx] + ([margin + depth * a] if dim == 3 else []) + [margin + height]
    planes = wl.box_planes(lo, hi, top=False)
    box = tuple([lx + 2 * margin + 4 * R] + ([depth * a + 2 * margin + 6 * R] if dim == 3 else [])
                + [height + 2 * margin + 8 * R])
    v_ref = math.sqrt(2.0 * cfg.g * height)
    r_min = (1.0 - cfg.polydispersity) * R
    tc = contact_duration(cfg.contact_law, cfg.youngs_modulus, cfg.poisson, cfg.wall_factor * cfg.youngs_modulus,
                          cfg.poisson, cfg.density, r_min, v_ref, cfg.stiffness)
    dt, dt_max = choose_dt(tc, cfg.dt_factor, cfg.dt)
    ph = DEMPhysics(dim=dim, contact_law=cfg.contact_law, friction=cfg.friction > 0 or cfg.wall_friction > 0,
                    tangential=cfg.tangential,
                    damping=cfg.damping, walls=planes, gravity=True, max_contacts=10 if dim == 2 else 16,
                    rolling=cfg.rolling_friction > 0 and (cfg.friction > 0 or cfg.wall_friction > 0))
    spec = NeighborSpec(box=box, cutoff=2.0 * R, skin=0.5 * R)
    cl.check_restitution(cfg.contact_law, cfg.restitution, cfg.damping)
    dtype = jnp.dtype(cfg.dtype)
    p = DEMParams(dt=dt, g=cfg.g, density=cfg.density, youngs=cfg.youngs_modulus, poisson=cfg.poisson,
                  wall_youngs=cfg.wall_factor * cfg.youngs_modulus, wall_poisson=cfg.poisson,
                  restitution=cfg.restitution, wall_restitution=cfg.restitution, friction=cfg.friction,
                  wall_friction=cfg.wall_friction, stiffness=cfg.stiffness, kt_ratio=cfg.kt_ratio,
                  tangential_damping=cfg.tangential_damping, dt_max=dt_max,
                  rolling_friction=cfg.rolling_friction)
    p = DEMParams(*(jnp.asarray(x, dtype) for x in p))
    state = initial_state(ph, pos, np.zeros_like(pos), dtype=dtype, g=cfg.g)
    consts = Consts(jnp.asarray(radius, dtype), jnp.zeros(n, bool))
    meta = dict(origin=margin, width=width, height=height, depth=depth * a if dim == 3 else None, dt=dt,
                contact_time=tc, radius=R)
    return Setup(make_model(ph, spec), p, state, consts, n_steps_for(cfg.t_end, dt), meta)


def solid_fraction(pos, radius, points):
    """Fraction of sample ``points`` covered by a particle (exact sampling of the solid, no edge bias)."""
    k = min(12, len(pos))
    d, i = cKDTree(pos).query(points, k=k)
    d, i = d.reshape(len(points), k), i.reshape(len(points), k)
    return float(np.mean(np.any(d < radius[i], axis=1)))


def measure(setup: Setup, pos, radius, vel=None) -> dict:
    """Packing fraction, angle of repose (deg), pile height and run-out (m) of a settled state (numpy)."""
    pos, radius = np.asarray(pos, float), np.asarray(radius, float)
    dim = pos.shape[1]
    o = setup.meta["origin"]
    R = setup.meta["radius"]
    x, z = pos[:, 0] - o, pos[:, -1] - o
    top = z + radius
    bw = 2.0 * R
    nb = int(np.ceil(x.max() / bw)) + 1
    b = np.clip((x / bw).astype(int), 0, nb - 1)
    prof = np.zeros(nb)
    np.maximum.at(prof, b, top)
    xc = (np.arange(nb) + 0.5) * bw
    hmax = prof.max()
    peak = int(np.argmax(prof))
    flank = np.arange(nb) >= peak
    sel = flank & (prof > 0.15 * hmax) & (prof < 0.85 * hmax)
    if sel.sum() >= 3:
        slope = np.polyfit(xc[sel], prof[sel], 1)[0]
        angle = float(np.degrees(np.arctan(abs(slope))))
    else:
        angle = float("nan")
    # core sample window: away from the walls and the surface
    x_half = xc[flank & (prof >= 0.5 * hmax)].max() if np.any(flank & (prof >= 0.5 * hmax)) else xc[peak]
    x0, x1 = 3.0 * R, max(3.0 * R + 4 * R, 0.6 * x_half)
    z0 = 3.0 * R
    z1 = max(z0 + 4 * R, 0.5 * prof[(xc >= x0) & (xc <= x1)].min()) if np.any((xc >= x0) & (xc <= x1)) else z0 + 4 * R
    inside = (x >= x0) & (x <= x1) & (z >= z0) & (z <= z1)
    if dim == 3:
        d = setup.meta["depth"]
        y = pos[:, 1] - o
        inside &= (y >= 2.0 * R) & (y <= d - 2.0 * R)
        axes = [np.arange(x0, x1, R / 4), np.arange(2.0 * R, d - 2.0 * R, R / 4), np.arange(z0, z1, R / 4)]
    else:
        axes = [np.arange(x0, x1, R / 8), np.arange(z0, z1, R / 8)]
    frac = solid_fraction(pos - o, radius, np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, dim))
    out = dict(packing_fraction=frac, angle_of_repose_deg=angle, pile_height=float(hmax),
               runout=float((x + radius).max()), sample_window=[float(x0), float(x1), float(z0), float(z1)],
               n_in_sample=int(inside.sum()))
    if vel is not None:
        speed = np.linalg.norm(np.asarray(vel), axis=-1)
        out["max_speed_end"] = float(np.max(speed))
        out["rms_speed_end"] = float(np.sqrt(np.mean(speed ** 2)))
        # settled: rms speed under 1 % of sqrt(g d), the speed of a fall through one particle diameter
        g = float(setup.params.g) if hasattr(setup, "params") else 9.81
        out["settled"] = bool(out["rms_speed_end"] < 0.01 * np.sqrt(g * 2.0 * R))
    return out


def frame_fields(physics=None):
    """Per-frame particle fields for output (a ``FrameWriter`` point-data dict): position, velocity, speed (m/s),
    radius (m) and, with friction, angular velocity (rad/s; the z component in 2-D, (N, 3) in 3-D) and the number
    of stored particle contacts per particle (``contacts``)."""
    def fields(state, p, consts):
        vel = np.asarray(state.vel)
        out = {"pos": np.asarray(state.pos), "vel": vel, "speed": np.linalg.norm(vel, axis=-1),
               "radius": np.asarray(consts.radius)}
        if state.omega is not None:
            w = np.asarray(state.omega)
            out["omega"] = w[:, 0] if w.shape[-1] == 1 else w
        if state.hist_j is not None:
            hj = np.asarray(state.hist_j)
            out["contacts"] = np.sum(hj < hj.shape[0], axis=1).astype(np.int32)
        return out
    return fields
