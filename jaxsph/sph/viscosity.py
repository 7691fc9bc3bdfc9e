"""Viscous accelerations (m/s^2).

artificial (Monaghan 1992):  a_i = - sum_j m_j Pi_ij grad_i W_ij,  Pi_ij = -alpha c0 mu_ij / rho_bar for
    v_ij . r_ij < 0 (else 0), mu_ij = h v_ij . r_ij / (r_ij^2 + 0.01 h^2).
laminar (Morris et al. 1997):  a_i = sum_j m_j (mu_i + mu_j) / (rho_i rho_j) (r_ij . grad_i W_ij)
    / (r_ij^2 + 0.01 h^2) v_ij,  mu = rho nu.
"""

from __future__ import annotations

import jax.numpy as jnp


def artificial_pair(dr, r, grad_w, vi, vj, rho_i, rho_j, mj, p, h):
    vr = ((vi - vj) * dr).sum(-1)
    mu = h * vr / (r[..., 0] ** 2 + 0.01 * h * h)
    pi_ij = jnp.where(vr < 0.0, -p.alpha * p.c0 * mu / (0.5 * (rho_i + rho_j)), 0.0)
    return -(mj * pi_ij)[..., None] * grad_w


def laminar_pair(dr, r, grad_w, vi, vj, rho_i, rho_j, mj, p, h):
    coef = mj * p.nu * (rho_i + rho_j) / (rho_i * rho_j) * (dr * grad_w).sum(-1) / (r[..., 0] ** 2 + 0.01 * h * h)
    return coef[..., None] * (vi - vj)
