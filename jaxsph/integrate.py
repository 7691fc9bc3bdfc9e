"""Stable time-step limits for the explicit SPH integrator (s).

acoustic  dt <= 0.4 h / (c0 + v_ref)     (CFL; Monaghan 1992, 0.25-0.4 customary)
viscous   dt <= 0.125 h^2 / nu          (Morris et al. 1997; only with laminar viscosity)
force     dt <= 0.25 sqrt(h / g)         (Monaghan 1992)
The automatic step is cfl * h / (c0 + v_ref), capped by the other two.
"""

from __future__ import annotations

import math

from jaxsph.config import ConfigError

CFL_MAX = 0.4


def limits(h, c0, v_ref, g=0.0, nu=None):
    out = {"acoustic": CFL_MAX * h / (c0 + v_ref)}
    if nu:
        out["viscous"] = 0.125 * h * h / nu
    if g:
        out["force"] = 0.25 * math.sqrt(h / g)
    return out


def choose_dt(h, c0, v_ref, g=0.0, nu=None, cfl=0.25, dt=None):
    """The time step to use; a forced ``dt`` above a limit raises ConfigError naming the criterion."""
    lim = limits(h, c0, v_ref, g, nu)
    if dt is not None:
        for name, val in lim.items():
            if dt > val * (1 + 1e-9):
                formula = {"acoustic": "0.4 h/(c0+v_ref)", "viscous": "0.125 h^2/nu", "force": "0.25 sqrt(h/g)"}
                raise ConfigError(f"dt: {dt:.4g} s is above the {name} stability limit {val:.4g} s "
                                  f"({formula[name]})")
        return float(dt)
    auto = cfl * h / (c0 + v_ref)
    for name in ("viscous", "force"):
        if name in lim:
            auto = min(auto, lim[name])
    return float(auto)
