"""Equations of state P(rho) (Pa) and their inverses rho(P), used by walls that extrapolate pressure.

- ``linear``: P = c0^2 (rho - rho0) + P_atm  (001 eq. 16; with P_atm = 0 this is 000's P = B (rho - rho0),
  B = c0^2 in m^2/s^2).
- ``tait``: P = B ((rho/rho0)^gamma - 1) + P_atm, B = rho0 c0^2 / gamma (Monaghan 1994; Batchelor).
c0 (m/s) is the sound speed at rho0; both laws have dP/drho = c0^2 at rho0.
"""

from __future__ import annotations

import jax.numpy as jnp


def pressure(kind: str, rho, p):
    if kind == "linear":
        return p.c0**2 * (rho - p.rho0) + p.p_atm
    if kind == "tait":
        b = p.rho0 * p.c0**2 / p.gamma
        return b * ((rho / p.rho0) ** p.gamma - 1.0) + p.p_atm
    raise ValueError(f"eos: unknown '{kind}', allowed: linear, tait")


def density(kind: str, pres, p):
    """Inverse of ``pressure``; clipped so that a strong suction cannot give a negative density."""
    if kind == "linear":
        return p.rho0 + (pres - p.p_atm) / p.c0**2
    if kind == "tait":
        b = p.rho0 * p.c0**2 / p.gamma
        return p.rho0 * jnp.clip(1.0 + (pres - p.p_atm) / b, 1e-3) ** (1.0 / p.gamma)
    raise ValueError(f"eos: unknown '{kind}', allowed: linear, tait")


def sound_speed(kind: str, rho, p):
    """Local sound speed sqrt(dP/drho) (m/s)."""
    if kind == "linear":
        return p.c0 * jnp.ones_like(rho)
    return p.c0 * (rho / p.rho0) ** (0.5 * (p.gamma - 1.0))
