"""Pressure acceleration (001 eq. 13, 000): a_i = - sum_j m_j (P_i/rho_i^2 + P_j/rho_j^2) grad_i W_ij  (m/s^2)."""

from __future__ import annotations


def pressure_pair(grad_w, pi, pj, rho_i, rho_j, mj):
    return -(mj * (pi / rho_i**2 + pj / rho_j**2))[..., None] * grad_w
