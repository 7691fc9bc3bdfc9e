"""Wall models.

dummy (Adami, Hu & Adams 2012): wall particles take the pressure extrapolated from their fluid neighbours,
    P_w = (sum_f P_f W_wf + g_vec . sum_f rho_f (x_w - x_f) W_wf) / sum_f W_wf,   rho_w = EOS^-1(P_w),
    and, for no-slip viscosity, the velocity v_w = -sum_f v_f W_wf / sum_f W_wf (a wall at rest).
repulsive (001 eq. 24; Monaghan & Kos 1999): a fluid particle at normal distance y and tangential distance x
    from wall particle i feels f = n_i R(y) P(x) (m/s^2), R = A (1 - q) / sqrt(q), q = y / (2 dp) < 1,
    P = (1 + cos(pi x / dp)) / 2 for |x| < dp, A = wall_coef c0^2 / h.  Such walls take no part in SPH sums.
"""

from __future__ import annotations

import jax.numpy as jnp


def extrapolation_pair(dr, w, pj, rho_j, vj, fluid_j):
    wf = w * fluid_j
    return wf, wf * pj, (wf * rho_j)[..., None] * dr, wf[..., None] * vj


def dummy_wall_values(sums, p):
    """Wall pressure (Pa) and velocity (m/s) from the extrapolation sums (entries of fluid rows are unused)."""
    sw, spw, srw, svw = sums
    has = sw > 1e-12
    pw = jnp.where(has, (spw - p.g * srw[:, -1]) / jnp.where(has, sw, 1.0), p.p_atm)
    vw = -jnp.where(has[:, None], svw / jnp.where(has, sw, 1.0)[:, None], 0.0)
    return pw, vw


def repulsive_pair(dr, normal_j, wall_j, p, h, dp):
    """Acceleration on fluid particle i from wall particle j (dr = x_i - x_j)."""
    y = (dr * normal_j).sum(-1)
    x2 = (dr * dr).sum(-1) - y * y
    ok = x2 > 1e-12 * dp * dp
    x = jnp.where(ok, jnp.sqrt(jnp.where(ok, x2, 1.0)), 0.0)  # finite gradient when directly above the wall
    q = jnp.clip(y / (2.0 * dp), 1e-2, 1.0)
    a = p.wall_coef * p.c0**2 / h
    mag = a * (1.0 - q) / jnp.sqrt(q) * jnp.where(x < dp, 0.5 * (1.0 + jnp.cos(jnp.pi * x / dp)), 0.0)
    mag = jnp.where(wall_j & (y < 2.0 * dp), mag, 0.0)
    return mag[..., None] * normal_j
