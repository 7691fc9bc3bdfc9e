"""Plane Poiseuille flow (Morris, Fox & Zhu 1997): fluid between no-slip walls at y = 0 and y = L, periodic in x,
driven from rest by a body acceleration F along x; laminar viscosity nu.

Series solution (Morris et al. 1997, eq. 22), u_max = F L^2 / (8 nu):
    u(y, t) = F/(2 nu) y (L - y) - sum_n 4 F L^2 / (nu pi^3 (2n+1)^3) sin((2n+1) pi y / L) exp(-(2n+1)^2 pi^2 nu t / L^2)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from jaxsph.config import setting
from jaxsph.neighbors import NeighborSpec
from jaxsph.scenes import geometry
from jaxsph.scenes.common import (Setup, SPHSettings, cast_state, check_dtype, n_steps_for, params_from, physics_from,
                                  snapped)
from jaxsph.sph.state import Consts, State
from jaxsph.sph.step import make_model


@dataclass(frozen=True)
class PoiseuilleConfig(SPHSettings):
    channel: float = setting(1.0e-3, "m", 0.0, None, "channel width L")
    length_cells: int = setting(12, "-", 8, None, "channel length (periodic) in particle spacings", lo_open=False)
    dp: float = setting(1.0e-3 / 20, "m", 0.0, None, "particle spacing")
    nu: float = setting(1.0e-6, "m^2/s", 0.0, None, "kinematic viscosity")
    force: float = setting(1.0e-4, "m/s^2", 0.0, None, "driving body acceleration F")
    t_end: float = setting(1.0, "s", 0.0, None, "end time (steady after ~0.5 L^2/nu)")
    viscosity: str = setting("laminar", choices=("laminar",), doc="viscosity model")
    density_diffusion: bool = setting(False, doc="delta-SPH density diffusion")
    g: float = setting(0.0, "m/s^2", 0.0, None, "gravity (off)", lo_open=False)


def series(y, t, L, F, nu, terms=50):
    """Morris et al. (1997) series solution u(y, t) (m/s)."""
    y = np.asarray(y, float)
    u = F / (2 * nu) * y * (L - y)
    for n in range(terms):
        k = 2 * n + 1
        u -= 4 * F * L**2 / (nu * math.pi**3 * k**3) * np.sin(k * math.pi * y / L) * math.exp(-k**2 * math.pi**2 * nu * t / L**2)
    return u


def build(cfg: PoiseuilleConfig) -> Setup:
    check_dtype(cfg)
    ph = physics_from(cfg, gravity=False, body=True, no_slip=True, wall="dummy")
    L = snapped("channel", cfg.channel, cfg.dp, rows=2)  # whole rows, so the walls touch the lattice
    u_max = cfg.force * L**2 / (8 * cfg.nu)
    p = params_from(cfg, ph, u_max, body=cfg.force)
    layers = int(math.ceil(ph.cutoff / cfg.dp))
    lx = cfg.length_cells * cfg.dp
    fluid = geometry.lattice([0.0, 0.0], [lx, L], cfg.dp)
    wall_lo = geometry.lattice([0.0, -layers * cfg.dp], [lx, 0.0], cfg.dp)
    wall_hi = geometry.lattice([0.0, L], [lx, L + layers * cfg.dp], cfg.dp)
    margin = layers * cfg.dp + ph.cutoff
    pos = np.concatenate([fluid, wall_lo, wall_hi]) + np.array([0.0, margin])
    box = (lx, L + 2 * margin)
    is_fluid = np.arange(len(pos)) < len(fluid)
    spec = NeighborSpec(box=box, cutoff=ph.cutoff, skin=0.3 * cfg.dp, periodic=True)
    y_lo, y_hi = margin - cfg.dp, margin + L + cfg.dp

    def outside(x):
        return (x[:, 1] < y_lo) | (x[:, 1] > y_hi)

    model = make_model(ph, spec, outside, n_fluid=len(fluid))
    state = State(pos, np.zeros_like(pos), np.full(len(pos), cfg.rho0))
    consts = Consts(is_fluid)
    state, consts, p = cast_state(state, consts, p, cfg.dtype)
    n = n_steps_for(cfg.t_end, float(p.dt))
    return Setup(model, p, state, consts, n, dict(y0=margin, u_max=u_max, n_fluid=int(is_fluid.sum()), L=L))
