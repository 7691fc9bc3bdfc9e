"""Density: continuity equation (001 eq. 15), summation (000), delta-SPH diffusion.

continuity:  d rho_i/dt = sum_j m_j (v_i - v_j) . grad_i W_ij                          (kg/m^3/s)
summation:   rho_i = sum_j m_j W_ij + m_i W(0)                                           (kg/m^3)
diffusion:   D_i = delta h c0 sum_j 2 (rho_i - rho_j - (rho^H_i - rho^H_j)) (r_ij . grad_i W_ij)
                    / (r_ij^2 + 0.01 h^2) m_j / rho_j,  rho^H_i - rho^H_j = -rho0 g (y_i - y_j) / c0^2
             (Molteni & Colagrossi 2009; hydrostatic correction as in Antuono et al. 2012, linearised.)
"""

from __future__ import annotations


def continuity_pair(grad_w, vi, vj, mj):
    return mj * ((vi - vj) * grad_w).sum(-1)


def diffusion_pair(dr, r, grad_w, rho_i, rho_j, mj, p, h):
    hydro = -p.rho0 * p.g * dr[..., -1] / p.c0**2
    psi = 2.0 * (rho_i - rho_j - hydro) * (dr * grad_w).sum(-1) / (r[..., 0] ** 2 + 0.01 * h * h)
    return p.delta * h * p.c0 * psi * mj / rho_j
