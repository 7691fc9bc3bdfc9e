"""Scalar observables of a particle state (pure jax.numpy: jit, vmap, jvp and grad through them).

Mechanical energy (001 eq. 3): E = sum_i w_i (1/2 m |v_i|^2 + m g y_i) over fluid particles, in J per metre of
depth in 2-D (m = rho0 dp^2 in kg/m), with y measured from ``y_ref``.  The weight w_i is
- ``box_weight``: 1 inside the rectangle (x0, x1, y0, y1), else 0 (the seed's "calculation zone");
- ``smooth_box_weight``: a product of logistic steps s(d) = sigmoid(4 d / width) of the signed distance d to
  each edge (slope 1/width at the edge, like a linear ramp ``width`` wide); -> the hard box as width -> 0.
  Smooth in the positions and in the rectangle, so the zone energy can be differentiated.

Velocity convention: the leapfrog state carries v at half steps (v_{n+1/2} next to x_{n+1}); the observables use
it as the velocity at x_{n+1} (an O(dt) lag, at most |a| dt ~ 1e-3 m/s here).
"""

from __future__ import annotations

from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np

from jaxsph import eos
from jaxsph.kernels import get_kernel


def box_weight(pos, rect):
    x0, x1, y0, y1 = rect
    x, y = pos[:, 0], pos[:, -1]
    return ((x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)).astype(pos.dtype)


def smooth_box_weight(pos, rect, width):
    x0, x1, y0, y1 = rect
    x, y = pos[:, 0], pos[:, -1]
    k = 4.0 / width
    s = jax.nn.sigmoid
    return s(k * (x - x0)) * s(k * (x1 - x)) * s(k * (y - y0)) * s(k * (y1 - y))


def particle_energy(pos, vel, mass, g, y_ref=0.0):
    """(N,) kinetic + potential energy per particle (J/m in 2-D)."""
    return 0.5 * mass * jnp.sum(vel * vel, -1) + mass * g * (pos[:, -1] - y_ref)


def mechanical_energy(pos, vel, is_fluid, mass, g, y_ref=0.0, weight=None):
    """Sum over fluid particles of weight * (1/2 m v^2 + m g (y - y_ref))."""
    e = particle_energy(pos, vel, mass, g, y_ref)
    w = is_fluid.astype(e.dtype) if weight is None else jnp.where(is_fluid, weight, 0.0)
    return jnp.sum(w * e)


def kinetic_energy(vel, is_fluid, mass, weight=None):
    e = 0.5 * mass * jnp.sum(vel * vel, -1)
    w = is_fluid.astype(e.dtype) if weight is None else jnp.where(is_fluid, weight, 0.0)
    return jnp.sum(w * e)


def zone_energy(pos, vel, is_fluid, mass, g, rect, y_ref=0.0, width=None):
    """Zone mechanical energy: hard box (width None or 0) or smooth window of ``width`` (m)."""
    w = box_weight(pos, rect) if not width else smooth_box_weight(pos, rect, width)
    return mechanical_energy(pos, vel, is_fluid, mass, g, y_ref, w)


def time_mean(series, axis=-1):
    """Mean over the recorded steps (uniform dt: the time average over (0, t_end])."""
    return jnp.mean(series, axis=axis) if isinstance(series, jax.Array) else np.mean(series, axis=axis)


def energy_budget(e_total, supplied=None, work=None, e_elastic=None):
    """Host-side energy budget of a run whose series start at t = 0 (J/m in 2-D).

    E(t) = E_total(t) + E_elastic(t) (mechanical plus stored compression energy, ``elastic_energy``; None: 0),
    S(t) the net energy supplied through open boundaries (cumulative, S(0) = 0; None: a closed system) and
    W_k(t) the cumulative work of each non-conservative term k (``work``: {name: series}, from the step's own
    pair sums, ``jaxsph.sph.energy``).  The residual

        R(t) = E(t) - E(0) - S(t) - sum_k W_k(t)

    is what no term accounts for: the time-integration and scheme error (it is not zero by construction).
    Returned: E_total_0/_end, E_elastic_0/_end, W_end {k: W_k(end)}, E_dissipated_end = -sum_k W_k(end) (the
    energy the terms took out), residual (series), residual_end, residual_max = max_t |R|, residual_rel_E0 =
    residual_max / |E(0)| and residual_rel_dissipated = residual_max / max_t |sum_k W_k|."""
    e = np.asarray(e_total, float)
    el = np.zeros_like(e) if e_elastic is None else np.asarray(e_elastic, float)
    sup = np.zeros_like(e) if supplied is None else np.asarray(supplied, float)
    w = {k: np.asarray(v, float) for k, v in (work or {}).items()}
    w_sum = sum(w.values()) if w else np.zeros_like(e)
    en = e + el
    res = en - en[0] - sup - w_sum
    r_max = float(np.max(np.abs(res)))
    w_scale = float(np.max(np.abs(w_sum)))
    return {"E_total_0": float(e[0]), "E_total_end": float(e[-1]), "E_elastic_0": float(el[0]),
            "E_elastic_end": float(el[-1]), "supplied_end": float(sup[-1]),
            "W_end": {k: float(v[-1]) for k, v in w.items()}, "E_dissipated_end": float(-w_sum[-1]),
            "E_dissipated": -w_sum, "residual": res, "residual_end": float(res[-1]), "residual_max": r_max,
            "residual_rel_E0": r_max / max(abs(float(en[0])), 1e-300),
            "residual_rel_dissipated": r_max / w_scale if w_scale > 0 else None}


__all__ = ["box_weight", "smooth_box_weight", "particle_energy", "mechanical_energy", "kinetic_energy",
           "zone_energy", "time_mean", "energy_budget"]


def elastic_energy(rho, is_fluid, mass, p, kind="tait"):
    """Stored compression energy sum_i m e(rho_i), e = int_rho0^rho P/rho'^2 drho' (P_atm = 0), J/m in 2-D.
    With it, E_mech + E_elastic changes only by dissipation (viscosity, density diffusion, time stepping)."""
    if kind == "linear":
        e = p.c0 ** 2 * (jnp.log(rho / p.rho0) + p.rho0 / rho - 1.0)
    else:
        b = p.rho0 * p.c0 ** 2 / p.gamma
        gm1 = p.gamma - 1.0
        e = b / (p.rho0 ** p.gamma * gm1) * (rho ** gm1 - p.rho0 ** gm1) + b * (1.0 / rho - 1.0 / p.rho0)
    return jnp.sum(jnp.where(is_fluid, mass * e, 0.0))


__all__ += ["elastic_energy"]


def soft_front(setup, temperature: Optional[float] = None):
    """Smooth surrogate of the surge front z = max(fluid x) - x0 + dp/2 (m from the back wall):
    ``T log sum exp(x / T)`` over fluid particles with temperature T (default dp).  It over-estimates the max by
    at most T log(N_fluid) and by about T log(#particles near the front) in practice; differentiable everywhere."""
    x0 = float(setup.meta["origin"][0])
    dp = setup.model.physics.dp
    T = dp if temperature is None else float(temperature)
    fluid = setup.consts.is_fluid

    def front(state):
        x = jnp.where(fluid, state.pos[:, 0], -jnp.inf)
        return T * jax.nn.logsumexp(x / T) - x0 + 0.5 * dp
    return front


PROBES = ("shepard", "wall", "linear")  # the pressure_probe methods


def pressure_probe(setup, points, method="shepard"):
    """Pressure (Pa) at fixed ``points`` (P, dim) in scene coordinates (m, relative to the tank's inner corner),
    from the fluid particles j within the kernel support of each point x (W_j = W(|x - x_j|), V_j = m / rho_j);
    P_atm where no fluid particle is within the support.  ``method``:

    - ``shepard``: the kernel-weighted average sum_j W_j P_j / sum_j W_j (DualSPHysics/PySPH gauges).
    - ``wall``: the pressure extrapolated to the wall point with the body-force term of Adami, Hu & Adams (2012,
      J. Comput. Phys. 231, eq. 27) for a wall at rest, P(x) = sum_j W_j (P_j + rho_j g_vec . (x - x_j)) / sum_j W_j
      with g_vec = (0, .., -g) (zero for a scene without gravity): the hydrostatic head between each fluid particle
      and the point is added, so a point on a wall (fluid on one side only) reads the wall's pressure, not the
      average over the fluid up to 2h away.
    - ``linear``: the first-order (kernel-gradient-corrected) extrapolation of the ghost nodes of mDBC (English,
      Dominguez, Vacondio et al. 2022, Comp. Part. Mech. 9, eqs. 9-12; DualSPHysics
      ``KerInteractionMdbcCorrection``) applied to the pressure at the point: solve
      [[sum V W, sum V dx W, sum V dy W], [sum V dW/dx, sum V dx dW/dx, ..], ..] (P, dP/dx, dP/dy)
      = (sum V P W, sum V P dW/dx, sum V P dW/dy) with dx = x_j - x (3 x 3 in 2-D, 4 x 4 in 3-D); where the
      determinant of that matrix with lengths in units of h is below 1e-3 (DualSPHysics' first-order limit)
      it falls back to ``shepard``.  Exact for a linear pressure field, whatever the support's shape.
    """
    if method not in PROBES:
        raise ValueError(f"method: unknown '{method}', allowed: {', '.join(PROBES)}")
    ph = setup.model.physics
    kern = get_kernel(ph.kernel)
    pts = jnp.asarray(np.asarray(points, float) + np.asarray(setup.meta["origin"])[None, :],
                      setup.state0.pos.dtype)
    fluid = setup.consts.is_fluid
    h, dim = ph.h, ph.dim

    def probe(state, params):
        rho = state.rho if state.rho is not None else jnp.full(fluid.shape, params.rho0)
        prs = eos.pressure(ph.eos, rho, params)
        d = pts[:, None, :] - state.pos[None, :, :]  # x - x_j
        r = jnp.sqrt(jnp.sum(d * d, -1) + 1e-30)
        w = jnp.where(fluid[None, :], kern.w(r, h, dim), 0.0)
        ws = jnp.sum(w, 1)
        has = ws > 0
        shepard = jnp.sum(w * prs[None, :], 1) / jnp.where(has, ws, 1.0)
        if method == "shepard":
            return jnp.where(has, shepard, params.p_atm)
        if method == "wall":
            head = -params.g * d[..., -1] * rho[None, :] if ph.gravity else 0.0
            return jnp.where(has, jnp.sum(w * (prs[None, :] + head), 1) / jnp.where(has, ws, 1.0), params.p_atm)
        vol = jnp.where(fluid, params.rho0 * ph.dp**dim / rho, 0.0)
        # lengths in units of h, so that the matrix is dimensionless: dx = (x_j - x) / h and h grad_j W
        dx = -d / h
        hgw = jnp.where(fluid[None, :], kern.dw(r, h, dim) / r, 0.0)[..., None] * dx * (h * h)  # (P, N, dim)
        rows = jnp.concatenate([w[..., None], hgw], -1) * vol[None, :, None]  # (P, N, 1 + dim)
        cols = jnp.concatenate([jnp.ones_like(w)[..., None], dx], -1)  # (P, N, 1 + dim)
        a = jnp.einsum("pnk,pnl->pkl", rows, cols)
        b = jnp.einsum("pnk,pn->pk", rows, prs[None, :])
        det = jnp.linalg.det(a)
        ok = jnp.abs(det) >= 1e-3
        safe = jnp.where(ok[:, None, None], a, jnp.eye(dim + 1, dtype=a.dtype))
        first = jnp.linalg.solve(safe, b[..., None])[:, 0, 0]
        return jnp.where(has, jnp.where(ok, first, shepard), params.p_atm)
    return probe
