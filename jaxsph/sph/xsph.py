"""XSPH velocity correction (001 eq. 18): v_hat_i = v_i + eps sum_j m_j (v_j - v_i) / rho_bar_ij W_ij  (m/s)."""

from __future__ import annotations


def xsph_pair(w, vi, vj, rho_i, rho_j, mj, eps):
    return (eps * mj * w / (0.5 * (rho_i + rho_j)))[..., None] * (vj - vi)
