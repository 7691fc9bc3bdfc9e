"""Compose the declared SPH terms into one pure step (leapfrog, 001 eqs. 19-23) and its health check.

``make_model(physics, spec, outside=None)`` returns a ``Model`` whose ``step(state, nbrs, params, consts)``
advances one time step: rates at (x_n, v_{n-1/2}, rho_n), then v_{n+1/2} = v_{n-1/2} + dt a_n,
rho_{n+1} = rho_n + dt drho_n, x_{n+1} = x_n + dt (v_{n+1/2} + XSPH).  Only the terms ``physics`` declares
are traced; walls (non-fluid particles) never move, except the particles of rigid bodies (``physics.bodies``),
which ``jaxsph.sph.bodies`` moves with their body.
"""

from __future__ import annotations

import dataclasses

from typing import Callable, NamedTuple, Optional

import jax.numpy as jnp
from jaxsph._jax_md import space

from jaxsph import eos
from jaxsph.flags import Flag, combine
from jaxsph.kernels import get_kernel
from jaxsph.neighbors import NeighborSpec, SplitNeighborList, displacement_fn
from jaxsph.pairs import gather_j, neighbor_pairs, neighbor_sum, neighbor_sums, row_pairs
from jaxsph.sph import bodies, density, energy, momentum, renormalised_diffusion, shifting, viscosity, walls, xsph
from jaxsph.sph.physics import Physics
from jaxsph.sph.state import Consts, State

# The number of times each term has been traced, to show that undeclared terms never are.
TRACE_COUNTS: dict = {}


def _traced(name):
    TRACE_COUNTS[name] = TRACE_COUNTS.get(name, 0) + 1


class Model(NamedTuple):
    physics: Physics
    spec: NeighborSpec
    step: Callable
    rates: Callable
    check: Callable
    kind: str = "sph"


def make_model(physics: Physics, spec: NeighborSpec, outside: Optional[Callable] = None,
               n_fluid: Optional[int] = None, check_box: Optional[tuple] = None) -> Model:
    """Build the step for ``physics``; ``outside(pos) -> (N,) bool`` marks fluid positions inside walls.

    ``n_fluid``: the particles are ordered fluid first (``consts.is_fluid == arange(N) < n_fluid``, as every
    scene builds them); the fluid terms are then evaluated on the fluid rows of the neighbour list only and the
    wall extrapolation on the wall rows only, and the model's neighbour list leaves wall-wall pairs out
    (``NeighborSpec.wall_from``).  ``None`` evaluates every term on every row and masks (any order).
    ``check_box``: the box of the left-box check (default ``spec.box``).
    Rigid bodies (``physics.bodies``, ``jaxsph.sph.bodies``) need ``n_fluid``: their particles are the first
    wall rows, they take the moving-wall extrapolation and get the opposite of the fluid's pair forces back.
    """
    ph = physics
    bm = ph.bodies
    if bm is not None and n_fluid is None:
        raise ValueError("bodies: need the fluid-first particle order (n_fluid)")
    kern = get_kernel(ph.kernel)
    h, dim, dp = ph.h, ph.dim, ph.dp
    disp = displacement_fn(spec)
    _, shift = space.periodic(jnp.asarray(spec.box)) if spec.periodic else space.free()
    split = n_fluid is not None
    if split:
        spec = dataclasses.replace(spec, wall_from=int(n_fluid), wall_rows=ph.wall == "dummy")
    F = slice(0, n_fluid) if split else slice(None)  # rows that carry fluid terms
    W = slice(n_fluid, None) if split else slice(None)  # rows that carry wall terms

    def on_all(x_f, fluid):
        """Values on the rows F -> all particles, zero on the walls."""
        if split:
            return jnp.concatenate([x_f, jnp.zeros((fluid.shape[0] - n_fluid,) + x_f.shape[1:], x_f.dtype)])
        return jnp.where(fluid.reshape(fluid.shape + (1,) * (x_f.ndim - 1)), x_f, 0.0)

    def with_walls(x, x_w, fluid):
        """x with the wall entries replaced by x_w (values on the rows W)."""
        if split:
            return jnp.concatenate([x[:n_fluid], x_w.astype(x.dtype)])
        return jnp.where(fluid.reshape(fluid.shape + (1,) * (x.ndim - 1)), x, x_w)

    def forces(state: State, nbrs, p, consts: Consts):
        """Accelerations a (m/s^2), current P and rho, and the pair context (fluid rows) reused by the
        density rate and XSPH."""
        fluid = consts.is_fluid
        mass = p.rho0 * dp**dim
        pairs = neighbor_pairs(disp, state.pos, nbrs.idx, F)
        fluid_j = gather_j(fluid, pairs)
        w = kern.w(pairs.r, h, dim)
        grad_w = (kern.dw(pairs.r, h, dim) / pairs.r)[..., None] * pairs.dr
        sph_mask = pairs.mask & fluid_j if ph.wall == "repulsive" else pairs.mask

        if ph.density == "summation":
            _traced("summation_density")
            rho = mass * (neighbor_sum(w, sph_mask) + kern.w(jnp.zeros((), w.dtype), h, dim))
            if split:  # walls: rho0 (dummy walls replace it below; other walls take no part in the sums)
                rho = jnp.concatenate([rho, jnp.full((fluid.shape[0] - n_fluid,), p.rho0, rho.dtype)])
        else:
            rho = state.rho
        prs = eos.pressure(ph.eos, rho, p)
        vel = state.vel
        rho_j, p_j, v_j = gather_j((rho, prs, vel), pairs)
        vv_j = v_j
        if ph.wall == "dummy":
            _traced("dummy_wall")
            narrow = isinstance(nbrs, SplitNeighborList)  # the wall rows that see fluid, with their own list
            if narrow:
                wp = row_pairs(disp, state.pos, nbrs.wall_rows, nbrs.wall_idx)
            elif split:
                wp = neighbor_pairs(disp, state.pos, nbrs.idx, W)
            if split:
                wf_j, w_w = gather_j(fluid, wp), kern.w(wp.r, h, dim)
                pw_j, rw_j, vw_j = gather_j((prs, rho, vel), wp)
            else:
                wp, wf_j, w_w, pw_j, rw_j, vw_j = pairs, fluid_j, w, p_j, rho_j, v_j
            sums = tuple(neighbor_sum(a, wp.mask) for a in walls.extrapolation_pair(wp.dr, w_w, pw_j, rw_j, vw_j, wf_j))
            if narrow:  # on every wall particle: zero for those without a row (no fluid within the cutoff)
                n_wall = fluid.shape[0] - n_fluid
                sums = tuple(jnp.zeros((n_wall,) + a.shape[1:], a.dtype).at[nbrs.wall_rows - n_fluid].set(a, mode="drop")
                             for a in sums)
            pw, vw = walls.dummy_wall_values(sums, p)
            if bm is not None:
                _traced("bodies")
                pw, vw = bodies.moving_wall_values(pw, vw, sums, state.bodies, consts.bodies, bm.n_particles, p)
            prs = with_walls(prs, pw, fluid)
            rho = with_walls(rho, eos.density(ph.eos, pw, p), fluid)
            rho_j, p_j = gather_j((rho, prs), pairs)  # walls now carry their extrapolated values
            if ph.no_slip:
                vv_j = gather_j(with_walls(vel, vw, fluid), pairs)

        rho_i, p_i = rho[F][:, None], prs[F][:, None]
        v_i = vel[F][:, None]
        terms = [(momentum.pressure_pair(grad_w, p_i - p.p_atm, p_j - p.p_atm, rho_i, rho_j, mass), sph_mask)]
        parts = {} if ph.energy_diagnostics else None  # the non-conservative terms' pair values, by name
        if ph.viscosity == "artificial":
            _traced("artificial_viscosity")
            terms.append((viscosity.artificial_pair(pairs.dr, pairs.r[..., None], grad_w, v_i, v_j, rho_i, rho_j,
                                                    mass, p, h), sph_mask))
        elif ph.viscosity == "laminar":
            _traced("laminar_viscosity")
            terms.append((viscosity.laminar_pair(pairs.dr, pairs.r[..., None], grad_w, v_i, vv_j, rho_i, rho_j,
                                                 mass, p, h), sph_mask))
        if parts is not None and ph.viscosity is not None:
            parts[f"{ph.viscosity}_viscosity"] = terms[-1]
        if ph.wall == "repulsive":
            _traced("repulsive_wall")
            n_j = gather_j(consts.normal, pairs)
            terms.append((walls.repulsive_pair(pairs.dr, n_j, ~fluid_j, p, h, dp), pairs.mask))
            if parts is not None:
                parts["wall"] = terms[-1]
        if parts is not None:
            _traced("energy_diagnostics")
            if ph.wall == "dummy":
                parts["wall"] = (energy.dummy_wall_pair(grad_w, p_j - p.p_atm, rho_j, mass), sph_mask & ~fluid_j)
            parts["pressure"] = (p_i[..., 0] - p.p_atm, p_j - p.p_atm, rho_i[..., 0], rho_j)
        if bm is not None:
            total = bodies.pair_total(terms)
            acc = jnp.sum(total, axis=1)
            body_f = bodies.particle_reactions(total, pairs.j, n_fluid, bm.n_particles, mass)
        else:
            acc, body_f = neighbor_sums(*terms), None
        if ph.gravity:
            acc = acc.at[:, -1].add(-p.g)
        if ph.body:
            acc = acc.at[:, 0].add(p.body)
        return on_all(acc, fluid), prs, rho, (pairs, grad_w, w, fluid_j, sph_mask, rho_j, parts, body_f)

    def density_rate(rho, vel, v_j, p, fluid, ctx):
        """Continuity (+ diffusion) with the given velocities (v_j: gathered), on the pairs of ``forces``."""
        pairs, grad_w, _, fluid_j, sph_mask, rho_j, _, _ = ctx
        mass = p.rho0 * dp**dim
        terms = [(density.continuity_pair(grad_w, vel[F][:, None], v_j, mass), sph_mask)]
        if ph.density_diffusion and ph.diffusion_gradient:
            _traced("diffusion_gradient")
            drho = neighbor_sums(*terms) + renormalised_diffusion.rate(pairs, grad_w, rho, rho_j, fluid_j,
                                                                       fluid.shape[0], mass, p, h)
            return on_all(drho, fluid)
        if ph.density_diffusion:
            _traced("density_diffusion")
            terms.append((density.diffusion_pair(pairs.dr, pairs.r[..., None], grad_w, rho[F][:, None], rho_j, mass,
                                                 p, h), pairs.mask & fluid_j))
        drho = neighbor_sums(*terms)
        return on_all(drho, fluid)

    def rates(state: State, nbrs, p, consts: Consts):
        """(a, drho/dt, P, rho) at the state's positions and velocities (diagnostics and tests)."""
        acc, prs, rho, ctx = forces(state, nbrs, p, consts)
        drho = density_rate(rho, state.vel, gather_j(state.vel, ctx[0]), p, consts.is_fluid, ctx) \
            if ph.density == "continuity" \
            else jnp.zeros_like(rho)
        return acc, drho, prs, rho

    def step(state: State, nbrs, p, consts: Consts) -> State:
        """Symplectic (staggered) leapfrog: the density is advanced with the NEW velocity v_{n+1/2}, so the
        acoustic oscillation rho <-> v is integrated symplectically (forward Euler in both is unstable)."""
        fluid = consts.is_fluid
        acc, _, rho_now, ctx = forces(state, nbrs, p, consts)
        pairs, _, w, fluid_j, _, rho_j, _, body_f = ctx
        vel = jnp.where(fluid[:, None], state.vel + p.dt * acc, state.vel)
        v_j = gather_j(vel, pairs)
        drift = vel[F]
        if ph.xsph:
            _traced("xsph")
            mass = p.rho0 * dp**dim
            drift = drift + neighbor_sum(xsph.xsph_pair(w, vel[F][:, None], v_j, rho_now[F][:, None], rho_j, mass,
                                                        p.eps_xsph), pairs.mask & fluid_j)
        dx = p.dt * drift
        d_shift = None
        if ph.shifting is not None:
            _traced("shifting")
            moving = fluid[F] if state.status is None else fluid[F] & (state.status[F] == 2)
            d_shift = shifting.displacement(pairs, w, ctx[1], rho_j, fluid, moving, vel[F], p.rho0 * dp**dim, h,
                                            p.dt, p.shift, kern.w(jnp.asarray(dp, w.dtype), h, dim), dp)
            dx = dx + d_shift
        moved = shift(state.pos[F], dx).astype(state.pos.dtype)
        if split:
            pos = jnp.concatenate([moved, state.pos[n_fluid:]])
        else:
            pos = jnp.where(fluid[:, None], moved, state.pos)
        work = None
        if ph.energy_diagnostics:
            if state.work is None:
                raise ValueError("energy_diagnostics: the state has no work entry (build it with "
                                 "jaxsph.sph.energy.with_work)")
            pw = powers(state, vel, drift - vel[F], rho_now, p, consts, ctx, d_shift)
            work = (state.work + p.dt * pw).astype(state.work.dtype)
        body = state.bodies
        if bm is not None:
            bc = consts.bodies
            f_fl, t_fl = bodies.body_sums(body_f, bodies.arms(body, bc), bc, bm.n_bodies)
            body, pos_b, vel_b = bodies.advance(bm, body, bc, f_fl, t_fl, p.g, p.dt, shift, disp, ph.gravity)
            nb_end = n_fluid + bm.n_particles
            pos = pos.at[n_fluid:nb_end].set(pos_b.astype(pos.dtype))
            vel = vel.at[n_fluid:nb_end].set(vel_b.astype(vel.dtype))
        vel = vel.astype(state.vel.dtype)  # keep the carried dtypes when jax_enable_x64 is on
        if ph.density == "summation":
            return State(pos, vel, None, work=work, bodies=body)
        rho = state.rho + p.dt * density_rate(rho_now, vel, v_j, p, fluid, ctx)
        return State(pos, vel, rho.astype(state.rho.dtype), work=work, bodies=body)

    def powers(state, vel_new, dv, rho, p, consts, ctx, d_shift=None):
        """(K,) power (W/m in 2-D) of each term of ``energy.terms`` on the system A during the step from
        (x_n, v_{n-1/2}, rho_n) with the kick's new velocity ``vel_new`` = v_{n+1/2} and the XSPH correction ``dv``
        (rows F) and the shift ``d_shift`` (rows F, m); the formulas are those of ``jaxsph.sph.energy``."""
        pairs, grad_w, _, fluid_j, sph_mask, rho_j, parts, _ = ctx
        fluid = consts.is_fluid
        open_b = state.status is not None
        names = energy.terms(ph, open_b)
        if state.work.shape != (len(names),):
            raise ValueError(f"energy_diagnostics: state.work has shape {state.work.shape}, the terms {names} "
                             f"need ({len(names)},)")
        mass = p.rho0 * dp**dim
        active = fluid if not open_b else fluid & (state.status == 2)
        w_i = active[F].astype(vel_new.dtype) * mass
        vbar = 0.5 * (state.vel + vel_new)
        vb_i = vbar[F]
        out = {}
        for name in ("artificial_viscosity", "laminar_viscosity", "wall"):
            if name in parts:
                a = neighbor_sum(*parts[name])
                out[name] = jnp.sum(w_i * (vb_i * a).sum(-1))
        pg_i, pg_j, r_i, r_j = parts["pressure"]
        if ph.density_diffusion:
            d = neighbor_sum(density.diffusion_pair(pairs.dr, pairs.r[..., None], grad_w, rho[F][:, None], rho_j,
                                                    mass, p, h), pairs.mask & fluid_j)
            out["density_diffusion"] = jnp.sum(w_i * pg_i / r_i**2 * d)
        if "xsph" in names:
            out["xsph"] = jnp.sum(w_i * p.g * dv[:, -1])
        if ph.body:
            out["body"] = jnp.sum(w_i * p.body * vb_i[:, 0])
        if "shifting" in names:
            out["shifting"] = jnp.sum(w_i * p.g * d_shift[:, -1]) / p.dt
        if open_b:
            vb_j, act_j = gather_j((vbar, active), pairs)
            val = energy.open_boundary_pair(grad_w, pg_i[:, None], pg_j, r_i[:, None], r_j, vb_i[:, None], vb_j,
                                            mass)
            out["open_boundary"] = jnp.sum(w_i * neighbor_sum(val, sph_mask & fluid_j & ~act_j))
        zero = jnp.zeros((), vel_new.dtype)
        return jnp.stack([out.get(n, zero) for n in names]) if names else jnp.zeros((0,), vel_new.dtype)

    box = jnp.asarray(spec.box if check_box is None else check_box)

    def check(state: State, p, consts: Consts):
        """(flags bitmask, first offending particle) after a step."""
        fluid = consts.is_fluid
        rho = state.rho if state.rho is not None else jnp.full(fluid.shape, p.rho0)
        bad = {}
        finite = jnp.all(jnp.isfinite(state.pos), -1) & jnp.all(jnp.isfinite(state.vel), -1) & jnp.isfinite(rho)
        bad[Flag.NAN] = ~finite
        lo, hi = ph.rho_range
        bad[Flag.DENSITY] = fluid & ((rho < lo * p.rho0) | (rho > hi * p.rho0))
        if not spec.periodic:
            bad[Flag.LEFT_BOX] = fluid & jnp.any((state.pos < 0.0) | (state.pos >= box), -1)
        if outside is not None:
            bad[Flag.WALL_CROSSING] = fluid & outside(state.pos)
        vmax = jnp.max(jnp.where(fluid, jnp.linalg.norm(state.vel, axis=-1), 0.0))
        cmax = jnp.max(jnp.where(fluid, eos.sound_speed(ph.eos, rho, p), 0.0))
        # run-time CFL on the actual sound and flow speeds (Tait: c grows as (rho/rho0)^3 at impacts); the
        # set-up limit is 0.4 h/(c0 + v_ref), this flag fires past CFL 1, where the explicit step goes unstable
        dt_lim = h / (cmax + vmax)
        if ph.viscosity == "laminar":
            dt_lim = jnp.minimum(dt_lim, 0.25 * h * h / p.nu)
        bad[Flag.TIME_STEP] = jnp.zeros(fluid.shape, bool).at[0].set(p.dt > dt_lim)
        if bm is not None:
            rows = slice(n_fluid, n_fluid + bm.n_particles)
            if not spec.periodic:
                out = jnp.any((state.pos[rows] < 0.0) | (state.pos[rows] >= box), -1)
                bad[Flag.LEFT_BOX] = bad[Flag.LEFT_BOX].at[rows].set(out)
            if bm.contact_law == "hertz":
                short = jnp.any(bodies.hertz_contact_steps(bm, state.bodies, consts.bodies, p.dt) < bodies.CONTACT_STEPS)
                bad[Flag.TIME_STEP] = bad[Flag.TIME_STEP] | jnp.zeros(fluid.shape, bool).at[n_fluid].set(short)
        flags, first = combine(bad)
        crossings = jnp.sum(bad.get(Flag.WALL_CROSSING, jnp.zeros((), bool)), dtype=jnp.int32)
        return flags, first, crossings

    return Model(ph, spec, step, rates, check)
