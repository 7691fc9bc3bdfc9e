"""Pressure acceleration (001 eq. 13, 000): a_i = - sum_j m_j (P_i/rho_i^2 + P_j/rho_j^2) grad_i W_ij  (m/s^2).

The step passes gauge pressures P - P_atm: the atmosphere above a free surface balances P_atm there, and a uniform
pressure exerts no force in the continuum, so P_atm (001 eq. 16) shifts every reported pressure but no motion.
Without the shift a free surface, which has neighbours on one side only, would be pushed inwards by about
2 P_atm / (rho h).
"""

from __future__ import annotations


def pressure_pair(grad_w, pi, pj, rho_i, rho_j, mj):
    return -(mj * (pi / rho_i**2 + pj / rho_j**2))[..., None] * grad_w
