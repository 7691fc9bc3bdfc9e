"""Hand-written reverse-mode derivative (VJP) of the SPH step, used by the "step" and "nested" gradient options.

``make_step_vjp(physics, spec, n_fluid, step_aux)`` returns the step as a ``jax.custom_vjp`` whose backward
pass is derived by hand, or ``None`` for physics it does not cover.  Covered: continuity density, linear or
Tait EOS, artificial viscosity or none, delta-SPH diffusion, dummy walls without no-slip (or no walls),
gravity and body force, any kernel, fluid particles ordered first.  Not covered (jax AD is used): summation
density, XSPH, laminar viscosity, repulsive walls, no-slip walls.  ``jax.jvp`` cannot go through a
custom_vjp: forward mode uses the plain step (``run.forward_mode``).

The residuals are the step's inputs and the fluid's pair accelerations, so nothing is rematerialised: the
backward pass recomputes the wall extrapolation and the pair geometry itself.  The neighbour list's symmetry
(j is a neighbour of i iff i is one of j) makes every pair sum row-local: for a pair force c_ij grad W_ij with
symmetric c, particle k's cotangents collect (A_k - A_j) from its own row (A: the cotangent of the
acceleration), so the backward pass gathers and never scatters.  Rows go in blocks (``lax.map``) so that a
block's (rows, K) intermediates stay in cache.  Measured (10 k particles, 2-core CPU, float32): the backward
of one step 7.0-8.1 ms against jax AD's 7.2-7.8 ms in isolation; in a 200-step gradient, where AD must also
recompute the step, 2.02-2.07 s against 2.22 s.

Notation (pair k-j of row k): dr = x_k - x_j, r = |dr|, F = W'(r)/r (so grad_k W = F dr), F'_r = F'(r)/r,
eta2 = 0.01 h^2; d(F dr . a)/d dr = F a + F'_r (a . dr) dr is used throughout.  tests/test_sph_adjoint.py
checks it against jax AD in float64, for the state and every parameter.
"""

from __future__ import annotations

from typing import Callable, Optional

import jax
import jax.numpy as jnp
from jax import lax

from jaxsph import eos
from jaxsph.kernels import get_kernel
from jaxsph.neighbors import NeighborSpec, displacement_fn
from jaxsph.pairs import materialize, pair_geometry
from jaxsph.params import SPHParams

ROW_BLOCKS = 4  # blocks of fluid rows per pass (200-step dam break, 10 k particles: 2.07 s with 4, 2.51 with 2, 2.32 with 8)


def supported(ph) -> bool:
    return (ph.density == "continuity" and ph.viscosity in (None, "artificial") and not ph.xsph
            and ph.wall in (None, "dummy") and not ph.no_slip)


def _rowwise(fn, start: int, stop: int, nblk: int):
    """``fn(rows)`` over the rows [start, stop) in ``nblk`` equal blocks (``lax.map``) and a remainder block;
    ``rows(a)`` slices a per-particle array to the block.  Outputs are concatenated over the rows."""
    n = stop - start
    if n <= 0:
        return None
    nblk = max(1, min(nblk, n))
    size = n // nblk
    outs = []
    if size > 0:
        def one(b):
            s = start + b * size
            return fn(lambda a: lax.dynamic_slice_in_dim(a, s, size, 0))
        o = fn(lambda a: a[start:start + size]) if nblk == 1 else lax.map(one, jnp.arange(nblk))
        if nblk > 1:
            o = jax.tree_util.tree_map(lambda x: x.reshape((nblk * size,) + x.shape[2:]), o)
        outs.append(o)
    if start + nblk * size < stop:
        outs.append(fn(lambda a: a[start + nblk * size:stop]))
    return outs[0] if len(outs) == 1 else jax.tree_util.tree_map(lambda *x: jnp.concatenate(x), *outs)


def make_step_vjp(ph, spec: NeighborSpec, n_fluid: Optional[int], step_aux: Callable) -> Optional[Callable]:
    """``step`` with the hand-written VJP, or None where ``ph`` has terms it does not cover."""
    if n_fluid is None or not supported(ph):
        return None
    kern = get_kernel(ph.kernel)
    h, dim, dp = ph.h, ph.dim, ph.dp
    disp = displacement_fn(spec)
    nf = int(n_fluid)
    walls = ph.wall == "dummy"
    eta2 = 0.01 * h * h

    def F_of(r):
        return kern.dw(r, h, dim) / r

    def Fp_of(r):  # F'(r) / r, elementwise
        return jax.vmap(jax.grad(F_of))(r.ravel()).reshape(r.shape) / r

    def geometry(pos, rows, idx):
        pr = pair_geometry(disp, pos, rows(pos), rows(idx))
        return pr, F_of(pr.r)

    @jax.custom_vjp
    def core(state, idx, p, consts):
        return step_aux(state, _Idx(idx.astype(jnp.int32)), p, consts)[0]

    def fwd(state, idx, p, consts):
        new, acc_pairs = step_aux(state, _Idx(idx.astype(jnp.int32)), p, consts)
        return new, (state, idx, p, consts, acc_pairs)

    def bwd(res, ct):
        state, idx, p, consts, acc_pairs = res
        idx = idx.astype(jnp.int32)  # the residual may be the packed int16 ids
        pos, vel, rho = state.pos, state.vel, state.rho
        n = pos.shape[0]
        dt = p.dt
        m = p.rho0 * dp**dim
        Xb, Vb, Rb = ct.pos, ct.vel, ct.rho
        P0 = eos.pressure(ph.eos, rho, p)
        e_up = jnp.zeros((dim,), pos.dtype).at[-1].set(1.0)  # unit vector along the last axis (an .at[] update is one more pass)

        # ---- forward quantities: wall extrapolation, accelerations, new velocities
        if walls:
            def wall_sums(rows):
                pr, _ = geometry(pos, rows, idx)
                fj = pr.mask & (pr.j < nf)
                jc = jnp.minimum(pr.j, n - 1)
                w = jnp.where(fj, kern.w(pr.r, h, dim), 0.0)
                return (w.sum(1), (w * P0[jc]).sum(1), (w * rho[jc] * pr.dr[..., -1]).sum(1))
            with jax.named_scope("ph_wallsums"):
                sw, spw, sry = _rowwise(wall_sums, nf, n, 1)
            has = sw > 1e-12
            swh = jnp.where(has, sw, 1.0)
            pw = jnp.where(has, (spw - p.g * sry) / swh, p.p_atm)
            rho_w, rho_w_vjp = jax.vjp(lambda a, q: eos.density(ph.eos, a, q), pw, p)
            prs = jnp.concatenate([P0[:nf], pw])
            rhof = jnp.concatenate([rho[:nf], rho_w])
        else:
            prs, rhof = P0, rho
        prs, rhof, velm = materialize(prs), materialize(rhof), materialize(vel)

        def visc_q(r, ri, rj, vr, mask):
            """(vr < 0) m c0 h / ((r^2 + eta2) rho_bar): the viscous term is alpha q vr grad W."""
            q = m * p.c0 * h / ((r * r + eta2) * 0.5 * (ri + rj))
            return jnp.where(mask & (vr < 0.0), q, 0.0)

        acc = acc_pairs
        if ph.gravity:
            acc = acc.at[:, -1].add(-p.g)
        if ph.body:
            acc = acc.at[:, 0].add(p.body)
        velp = materialize(jnp.concatenate([vel[:nf] + dt * acc, vel[nf:]]))

        # ---- continuity and diffusion (drho = sum m (v'_k - v'_j) . grad W + diffusion), rho' = rho + dt drho
        D = materialize(jnp.concatenate([dt * Rb[:nf], jnp.zeros((n - nf,), Rb.dtype)]))
        dH = -p.rho0 * p.g / p.c0**2  # d H / d dy, H_kj = -rho0 g dy / c0^2
        diffuse = ph.density_diffusion

        def density_adjoint(fluid_rows):
            def fn(rows):
                pr, F = geometry(pos, rows, idx)
                jc = jnp.minimum(pr.j, n - 1)
                Fp = Fp_of(pr.r)
                dr, r2, mask = pr.dr, pr.r * pr.r, pr.mask
                Dk, Dj = rows(D)[:, None], D[jc]
                Ds = jnp.where(mask, Dk + Dj, 0.0)
                u = rows(velp)[:, None] - velp[jc]
                udr = (u * dr).sum(-1)
                vt = m * jnp.sum((Ds * F)[..., None] * dr, 1)
                xpair = m * Ds[..., None] * (F[..., None] * u + (Fp * udr)[..., None] * dr)
                out = dict(v=vt, cont=m * jnp.sum(jnp.where(mask, F * udr, 0.0), 1))
                if diffuse and fluid_rows:
                    fm = mask & (pr.j < nf)
                    ri, rj = rows(rhof)[:, None], rhof[jc]
                    Phi = F * r2 / (r2 + eta2)
                    Phip = Fp * r2 / (r2 + eta2) + F * 2.0 * eta2 / (r2 + eta2) ** 2  # Phi'(r) / r
                    H = dH * dr[..., -1]
                    base = jnp.where(fm, h * p.c0 * m * 2.0 * Phi, 0.0)  # diffusion = delta base (rho_k - rho_j - H) / rho_j
                    ck, cj = Dk * p.delta * base / rj, Dj * p.delta * base / ri  # this pair's and its mirror's
                    out["rho"] = jnp.sum(ck - cj - cj * (rj - ri + H) / ri, 1)
                    phip = jnp.where(fm, h * p.c0 * m * 2.0 * Phip, 0.0)
                    xpair = xpair + (((Dk * p.delta / rj) * (ri - rj - H) + (Dj * p.delta / ri) * (rj - ri + H))
                                     * phip)[..., None] * dr
                    xpair = xpair - ((ck - cj) * dH)[..., None] * e_up
                    out["diff"] = jnp.sum(base / rj * (ri - rj - H), 1)  # diffusion rate / delta
                    out["hsum"] = jnp.sum(base * dr[..., -1] / rj, 1)
                out["x"] = xpair.sum(1)
                return out
            return fn
        with jax.named_scope("ph_densF"):
            dF = _rowwise(density_adjoint(True), 0, nf, ROW_BLOCKS)
        with jax.named_scope("ph_densW"):
            dW = _rowwise(density_adjoint(False), nf, n, 1) if n > nf else None
        Vt = Vb + jnp.concatenate([dt * Xb[:nf] + dF["v"], dW["v"]]) if dW is not None else Vb + dt * Xb + dF["v"]
        drho = dF["cont"] + (p.delta * dF["diff"] if diffuse else 0.0)

        # ---- momentum: cotangent A of the fluid accelerations (walls: 0)
        A = materialize(jnp.concatenate([dt * Vt[:nf], jnp.zeros((n - nf, dim), Vt.dtype)]))

        def momentum_adjoint(fluid_rows):
            def fn(rows):
                pr, F = geometry(pos, rows, idx)
                jc = jnp.minimum(pr.j, n - 1)
                Fp = Fp_of(pr.r)
                dr, mask = pr.dr, pr.mask
                ri, pi, vi = rows(rhof)[:, None], rows(prs)[:, None], rows(velm)[:, None]
                rj, pj = rhof[jc], prs[jc]
                dA = rows(A)[:, None] - A[jc]
                dAdr = (dA * dr).sum(-1)
                s = jnp.where(mask, F * dAdr, 0.0)  # (A_k - A_j) . grad W
                coef = jnp.where(mask, -m * (pi / ri**2 + pj / rj**2), 0.0)
                pbar = -m / ri**2 * s
                rbar = 2.0 * m * pi / ri**3 * s
                vcoef = jnp.zeros_like(s)
                xextra = 0.0
                alpha_bar = jnp.zeros_like(s)
                if ph.viscosity == "artificial":
                    vj = velm[jc]
                    vr = ((vi - vj) * dr).sum(-1)
                    q = visc_q(pr.r, ri, rj, vr, mask)
                    alpha_bar = q * vr * F * (rows(A)[:, None] * dr).sum(-1)  # A_k . d(acc_k)/d alpha
                    aq = p.alpha * q
                    coef = coef + aq * vr
                    vcoef = aq * s
                    rbar = rbar - aq * vr * s / (ri + rj)
                    xextra = vcoef[..., None] * (vi - vj) - (vr * vcoef * 2.0 / (pr.r**2 + eta2))[..., None] * dr
                xpair = coef[..., None] * (F[..., None] * dA + (Fp * dAdr)[..., None] * dr) + xextra
                if walls and fluid_rows:  # the walls' extrapolation sums, read from the fluid side
                    wj = mask & (pr.j >= nf)
                    w = jnp.where(wj, kern.w(pr.r, h, dim), 0.0)
                    dw = jnp.where(wj, kern.dw(pr.r, h, dim) / pr.r, 0.0)
                    S = Sbar[jc]  # (.., 3): cotangents of the wall j's sums sw, spw, sry
                    dy_wf = -dr[..., -1]
                    wbar = S[..., 0] + S[..., 1] * pi + S[..., 2] * ri * dy_wf
                    pbar = pbar + S[..., 1] * w
                    rbar = rbar + S[..., 2] * w * dy_wf
                    xpair = xpair + (wbar * dw)[..., None] * dr - (S[..., 2] * ri * w)[..., None] * e_up
                return dict(p=pbar.sum(1), rho=rbar.sum(1), v=jnp.sum(vcoef[..., None] * dr, 1), x=xpair.sum(1),
                            alpha=alpha_bar.sum(1))
            return fn

        params_bar = {}
        if walls and n > nf:
            with jax.named_scope("ph_momW"):
                mW = _rowwise(momentum_adjoint(False), nf, n, 1)
            pw_from_rho, p_from_rho = rho_w_vjp(mW["rho"])  # rho_w = EOS^-1(pw)
            pwbar = mW["p"] + pw_from_rho
            sbar_pw = jnp.where(has, pwbar / swh, 0.0)
            sbar_ry = jnp.where(has, -p.g * pwbar / swh, 0.0)
            sbar_w = jnp.where(has, -pw * pwbar / swh, 0.0)
            params_bar["g_wall"] = -jnp.sum(jnp.where(has, pwbar * sry / swh, 0.0))
            params_bar["p_atm_wall"] = jnp.sum(jnp.where(has, 0.0, pwbar))
            params_bar["eos_w"] = p_from_rho
            Sbar = materialize(jnp.concatenate([jnp.zeros((nf, 3), pos.dtype),
                                                jnp.stack([sbar_w, sbar_pw, sbar_ry], -1)]))

            def wall_rows_x(rows):  # positions of the walls in their extrapolation sums
                pr, _ = geometry(pos, rows, idx)
                jc = jnp.minimum(pr.j, n - 1)
                fj = pr.mask & (pr.j < nf)
                w = jnp.where(fj, kern.w(pr.r, h, dim), 0.0)
                dw = jnp.where(fj, kern.dw(pr.r, h, dim) / pr.r, 0.0)
                S = rows(Sbar)[:, None]
                wbar = S[..., 0] + S[..., 1] * P0[jc] + S[..., 2] * rho[jc] * pr.dr[..., -1]
                x = jnp.sum((wbar * dw)[..., None] * pr.dr, 1)
                return x.at[:, -1].add(jnp.sum(S[..., 2] * rho[jc] * w, 1))
            with jax.named_scope("ph_wallx"):
                xw_walls = _rowwise(wall_rows_x, nf, n, 1)
        with jax.named_scope("ph_momF"):
            mF = _rowwise(momentum_adjoint(True), 0, nf, ROW_BLOCKS)

        # ---- assemble the state cotangent
        pbar_f = mF["p"]
        rbar_f = Rb[:nf] + mF["rho"] + (dF["rho"] if diffuse else 0.0)
        _, eos_vjp = jax.vjp(lambda a, q: eos.pressure(ph.eos, a, q), rho[:nf], p)
        rho_from_p, p_eos = eos_vjp(pbar_f)
        xbar_f = Xb[:nf] + dF["x"] + mF["x"]
        vbar_f = Vt[:nf] + mF["v"]
        rbar_f = rbar_f + rho_from_p
        if n > nf:
            xbar_w = Xb[nf:] + dW["x"] + (mW["x"] + xw_walls if walls else 0.0)
            vbar_w = Vt[nf:] + (mW["v"] if walls else 0.0)
            xbar = jnp.concatenate([xbar_f, xbar_w])
            vbar = jnp.concatenate([vbar_f, vbar_w])
            rbar = jnp.concatenate([rbar_f, Rb[nf:]])
        else:
            xbar, vbar, rbar = xbar_f, vbar_f, rbar_f

        # ---- parameters
        zero = jnp.zeros((), pos.dtype)
        pb = dict(c0=zero, rho0=zero, gamma=zero, alpha=zero, eps_xsph=zero, delta=zero, nu=zero, p_atm=zero,
                  g=zero, body=zero, wall_coef=zero, dt=zero)
        Af, Df = A[:nf], D[:nf]
        pb["alpha"] = jnp.sum(mF["alpha"])
        pb["c0"] = p.alpha * pb["alpha"] / p.c0
        pb["rho0"] = (jnp.sum(Af * acc_pairs) + jnp.sum(Df * dF["cont"])) / p.rho0
        if diffuse:
            dd, hh = jnp.sum(Df * dF["diff"]), jnp.sum(Df * dF["hsum"])
            pb["delta"] = dd
            pb["c0"] = pb["c0"] + p.delta * dd / p.c0 - 2.0 * p.delta * p.rho0 * p.g / p.c0**3 * hh
            pb["rho0"] = pb["rho0"] + p.delta * dd / p.rho0 + p.delta * p.g / p.c0**2 * hh
            pb["g"] = p.delta * p.rho0 / p.c0**2 * hh
        if ph.gravity:
            pb["g"] = pb["g"] - jnp.sum(A[:nf, -1])
        if ph.body:
            pb["body"] = jnp.sum(A[:nf, 0])
        pb["dt"] = (jnp.sum(Xb[:nf] * velp[:nf]) + jnp.sum(Vt[:nf] * acc) + jnp.sum(Rb[:nf] * drho))
        if walls and n > nf:
            pb["g"] = pb["g"] + params_bar["g_wall"]
            pb["p_atm"] = pb["p_atm"] + params_bar["p_atm_wall"]
        pbar = SPHParams(**pb)
        pbar = jax.tree_util.tree_map(lambda a, b: a + b, pbar, p_eos)
        if walls and n > nf:
            pbar = jax.tree_util.tree_map(lambda a, b: a + b, pbar, params_bar["eos_w"])
        pbar = jax.tree_util.tree_map(lambda b, a: jnp.asarray(b, jnp.asarray(a).dtype).reshape(jnp.shape(a)),
                                      pbar, p)
        sbar = state._replace(pos=xbar.astype(pos.dtype), vel=vbar.astype(vel.dtype), rho=rbar.astype(rho.dtype))
        cbar = jax.tree_util.tree_map(jnp.zeros_like, consts)
        return sbar, None, pbar, cbar

    core.defvjp(fwd, bwd)

    def step_vjp(state, nbrs, p, consts):
        return core(state, nbrs.idx, p, consts)

    return step_vjp


class _Idx:
    """A stand-in neighbour list: the step reads ``.idx`` only."""
    def __init__(self, idx):
        self.idx = idx
