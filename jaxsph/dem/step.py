"""The DEM step: contact forces on a jax-md neighbour list, analytic walls, velocity Verlet.

``make_model(physics, spec)`` returns a ``Model`` (``spec``, ``step``, ``check``, ``forces``, ``energy``) for the
generic runner (``jaxsph.run``).  ``physics`` (``DEMPhysics``) is the static, hashable description of which terms
exist; every number is in the traced ``DEMParams`` so vmap / grad over e.g. the restitution need no rebuild.
Terms the physics does not declare are never traced: without friction there is no tangential force, no
rotation, and the state carries no tangential history (``omega``, ``alpha``, ``hist``, ``hist_j``, ``whist``,
``n_contacts`` are None); without ``rolling`` no rolling torque.  With friction the tangential law is Hertz-Mindlin
no-slip by default (``tangential="mindlin"``, ``contact.mindlin_force``) or the spring k_t = kt_ratio x normal
stiffness (``"linear_ratio"``, ``contact.tangential_force``).

Velocity Verlet (kick-drift-kick, one force evaluation per step) with the velocity-dependent forces (damping,
the direction of sliding friction and rolling resistance) evaluated at a predicted end-of-step velocity:
v' = v_n + dt/2 a_n, x_{n+1} = x_n + dt v', v~ = v_n + dt a_n, a_{n+1} = F(x_{n+1}, v~)/m,
v_{n+1} = v' + dt/2 a_{n+1} (the same for omega with torques).  This is the modified velocity Verlet of Groot &
Warren (1997, J. Chem. Phys. 107, 4423) with lambda = 1: v~ is v_{n+1} to O(dt^2), where the half-step velocity v'
(lambda = 1/2) lags it by dt/2 a, a first-order error in the dissipated energy that grows as the restitution falls
(a Hertz bounce at e = 0.1 and dt = t_c/50: rebound height -11 % with v', -3.1 % with v~ against the exact
solution of the same contact law).  The tangential springs advance by the contact point's displacement over the
step, dt times the half-step relative velocity.  ``state.acc`` is the acceleration at ``state.pos``; scenes start
without contacts so a_0 = g.

Tangential history (Cundall-Strack) is kept in a per-particle contact table of ``max_contacts`` slots keyed by the
partner's id (``hist_j``), independent of the neighbour list's slot order and capacity, so it survives
rebuilds and regrowth: each step the table is matched against the current neighbour ids, advanced, and
re-compacted to the contacts now active.  A particle with more contacts than slots would lose the history of the
extra ones: ``n_contacts`` records the count and ``check`` raises ``Flag.CONTACT_OVERFLOW``.  Wall histories are
(N, walls, dim) arrays.

The tangential law runs on every (N, K) neighbour slot by default.  With ``contact_list`` > 0 it runs on a list of
the step's contacts of ceil(contact_list x N) entries (``contact_list.compact``: gathers of the slot fields, the
law on the list, one scatter back to the slot layout and the table built from the list), the same values to
round-off; a step with more contacts than the list holds takes the every-slot evaluation (``lax.cond``, so
under ``vmap`` both run: leave it at 0 for batched runs).  The table, its overflow flag and the state are the
same either way.

``check`` raises ``Flag.TIME_STEP`` when dt > ``dt_max`` or when a contact the particles can make at their current
speeds would last fewer than ``min_contact_steps`` steps (``contact_steps``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np
from jaxsph._jax_md import space

from jaxsph.config import ConfigError
from jaxsph.dem import contact as cl
from jaxsph.dem import contact_list as clist
from jaxsph.dem import walls as wl
from jaxsph.flags import Flag, combine
from jaxsph.neighbors import NeighborSpec
from jaxsph.pairs import Pairs, gather_j, materialize

TRACE_COUNTS: dict = {}


def _traced(name):
    TRACE_COUNTS[name] = TRACE_COUNTS.get(name, 0) + 1


@dataclass(frozen=True)
class DEMPhysics:
    """Static (hashable) description: which terms exist.  ``contact_law``: hertz | linear | impulse; ``damping``: calibrated | formula;
    ``tangential`` (with friction): mindlin (Hertz-Mindlin no-slip, S_t = 8 G* sqrt(R* delta), damped like the normal
    law; needs contact_law=hertz) | linear_ratio (k_t = kt_ratio x normal stiffness, damping ratio
    ``tangential_damping``); ``rolling``: constant rolling-resistance torque (Ai et al. 2011 model A), off unless set."""
    dim: int = 3
    contact_law: str = "hertz"
    friction: bool = False
    tangential: str = "mindlin"
    damping: str = "calibrated"
    walls: tuple = ()  # tuple of walls.Plane
    gravity: bool = True
    max_contacts: int = 16
    rolling: bool = False  # rolling resistance (needs friction)
    contact_list: float = 0.0  # > 0: the tangential law on a list of contact_list x N contacts (contact_list.py)


class DEMParams(NamedTuple):
    """Traced numbers (SI): time step, gravity, material, restitution, friction, stiffness."""
    dt: float = 1e-6
    g: float = 9.81
    density: float = 2500.0
    youngs: float = 1e9
    poisson: float = 0.3
    wall_youngs: float = 1e12
    wall_poisson: float = 0.3
    restitution: float = 0.5
    wall_restitution: float = 0.5
    friction: float = 0.0
    wall_friction: float = 0.0
    stiffness: float = 1e5  # linear law spring constant k (N/m)
    kt_ratio: float = 2.0 / 7.0  # tangential / normal stiffness (tangential="linear_ratio")
    tangential_damping: float = 0.0  # gamma_t = 2 tangential_damping sqrt(m* k_t) (tangential="linear_ratio")
    dt_max: float = 1.0  # the refused-above time step (flag TIME_STEP when dt > dt_max)
    min_contact_steps: float = 10.0  # flag TIME_STEP when a contact at the current speeds lasts fewer steps
    rolling_friction: float = 0.0  # rolling resistance torque mu_r R* F_n against the relative rotation


class State(NamedTuple):
    pos: jax.Array  # (N, dim) m
    vel: jax.Array  # (N, dim) m/s
    acc: jax.Array  # (N, dim) m/s^2 at pos
    omega: Optional[jax.Array] = None  # (N, 1 | 3) rad/s (friction only)
    alpha: Optional[jax.Array] = None  # (N, 1 | 3) rad/s^2
    hist: Optional[jax.Array] = None  # (N, C, dim) tangential spring displacement per stored contact (m)
    hist_j: Optional[jax.Array] = None  # (N, C) partner id of each stored contact (N: empty)
    whist: Optional[jax.Array] = None  # (N, W, dim) wall tangential springs
    n_contacts: Optional[jax.Array] = None  # (N,) int32 particle contacts at this step (> max_contacts: overflow)


class Consts(NamedTuple):
    radius: jax.Array  # (N,) m
    fixed: jax.Array  # (N,) bool: fixed wall particles


class Model(NamedTuple):
    physics: DEMPhysics
    spec: NeighborSpec
    step: Callable
    check: Callable
    forces: Callable
    energy: Callable
    kind: str = "dem"


def n_rot(dim):
    return 1 if dim == 2 else 3


def cross_w(w, r):
    """omega x r; omega (..., 1) in 2-D, (..., 3) in 3-D."""
    if r.shape[-1] == 2:
        return w[..., 0:1] * jnp.stack([-r[..., 1], r[..., 0]], -1)
    return _cross3(w, r)


def cross_r(r, f):
    """r x f as (..., 1) in 2-D, (..., 3) in 3-D."""
    if r.shape[-1] == 2:
        return (r[..., 0] * f[..., 1] - r[..., 1] * f[..., 0])[..., None]
    return _cross3(r, f)


def _cross3(a, b):
    """a x b of (..., 3) arrays: ``jnp.cross``'s products, stacked on the last axis (``jnp.cross`` stacks on a
    leading axis and transposes, a copy XLA cannot fuse away)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return jnp.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], -1)


def mass_of(p: DEMParams, radius):
    """Spheres in 2-D and 3-D (2-D discs move in a plane with a sphere's mass and inertia)."""
    return p.density * (4.0 / 3.0) * jnp.pi * radius ** 3


def initial_state(physics: DEMPhysics, pos, vel, n_walls=None, dtype=jnp.float32, g=9.81):
    pos = jnp.asarray(pos, dtype)
    n, dim = pos.shape
    acc = jnp.zeros_like(pos)
    if physics.gravity:
        acc = acc.at[:, -1].set(-g)
    st = State(pos, jnp.asarray(vel, dtype), acc)
    if physics.friction and physics.contact_law != "impulse":
        c = physics.max_contacts
        st = st._replace(omega=jnp.zeros((n, n_rot(dim)), dtype), alpha=jnp.zeros((n, n_rot(dim)), dtype),
                         hist=jnp.zeros((n, c, dim), dtype), hist_j=jnp.full((n, c), n, jnp.int32),
                         whist=jnp.zeros((n, len(physics.walls), dim), dtype), n_contacts=jnp.zeros((n,), jnp.int32))
    return st


def _lookup(hist, hist_j, idx):
    """History of each neighbour slot (N, K, dim) from the id-keyed table (zero where the partner has none).

    The table slot of each neighbour slot by a chain of integer selects over the C table slots (ids are unique
    per row, so at most one matches), then one gather."""
    n = idx.shape[0]
    real = idx < n
    src = jnp.full(idx.shape, -1, jnp.int32)
    for c in range(hist_j.shape[1]):
        src = jnp.where((idx == hist_j[:, c:c + 1]) & real, c, src)
    h = jnp.take_along_axis(hist, jnp.maximum(src, 0)[..., None], axis=1)
    return jnp.where((src >= 0)[..., None], h, 0.0)


def _running_count(mask):
    """Running count of ``mask`` (N, K) along axis 1 (int32), as K - 1 column adds (XLA on CPU lowers
    ``jnp.cumsum`` to an O(K^2) reduce-window)."""
    cols = [mask[:, 0].astype(jnp.int32)]
    for k in range(1, mask.shape[1]):
        cols.append(cols[-1] + mask[:, k].astype(jnp.int32))
    return jnp.stack(cols, axis=1)


def pair_displacement(spec: NeighborSpec):
    """dr = x_i - x_j (..., dim) of broadcastable position arrays, the minimum image in a periodic box.

    The same values as jax-md's ``space.periodic`` displacement, mod(dR + L/2, L) - L/2, for positions in
    [0, L] (every dR + L/2 in [-L/2, 3L/2]), with the mod as one conditional add or subtract of L (exact there,
    as the floating remainder is); the remainder is a library call per element on CPU."""
    if not spec.periodic:
        return lambda xi, xj: xi - xj
    side = jnp.asarray(spec.box)

    def disp(xi, xj):
        x = (xi - xj) + side * 0.5
        x = jnp.where(x >= side, x - side, jnp.where(x < 0.0, x + side, x))
        return (x - 0.5 * side).astype(xi.dtype)
    return disp


def _store(h, idx, contact, cap):
    """Compact the active contacts of each row into ``cap`` slots, in neighbour-slot order (gathers only:
    slot c takes the first neighbour slot whose running contact count reaches c + 1)."""
    n, k = idx.shape
    if k == 0:  # a neighbour list without slots (a lone particle)
        return jnp.zeros((n, cap, h.shape[-1]), h.dtype), jnp.full((n, cap), n, jnp.int32)
    cnt = _running_count(contact)
    c = jnp.arange(1, cap + 1, dtype=jnp.int32)
    src = jnp.minimum(jnp.sum(cnt[:, :, None] < c[None, None, :], axis=1, dtype=jnp.int32), k - 1)
    valid = c[None, :] <= cnt[:, -1:]
    hh = jnp.where(valid[..., None], jnp.take_along_axis(h, src[..., None], axis=1), 0.0)
    hj = jnp.where(valid, jnp.take_along_axis(idx, src, axis=1), n).astype(jnp.int32)
    return hh, hj


def _rolling(w_rel, fn, rstar, mstar, p):
    """Constant rolling-resistance torque (Ai et al. 2011, model A): -mu_r R* F_n w_rel/|w_rel|, capped so that
    it cannot reverse the relative rotation within one step (I* |w_rel| / dt, I* = 2/5 m* R*^2)."""
    s2 = cl.vdot(w_rel, w_rel)
    ok = s2 > 0.0
    wn = jnp.sqrt(jnp.where(ok, s2, 1.0))
    t = jnp.minimum(p.rolling_friction * rstar * fn, 0.4 * mstar * rstar ** 2 * wn / p.dt)
    return jnp.where(ok[..., None], -(t / wn)[..., None] * w_rel, 0.0)


def make_model(physics: DEMPhysics, spec: NeighborSpec) -> Model:
    ph = physics
    law = ph.contact_law
    if law not in ("hertz", "linear", "impulse"):
        raise ConfigError(f"contact_law: unknown '{law}', allowed: hertz, linear, impulse")
    if law == "impulse" and ph.friction:
        raise ConfigError("friction: the impulse contact law is frictionless (set friction=0 or contact_law=hertz)")
    if ph.tangential not in ("mindlin", "linear_ratio"):
        raise ConfigError(f"tangential: unknown '{ph.tangential}', allowed: mindlin, linear_ratio")
    if ph.friction and ph.tangential == "mindlin" and law != "hertz":
        raise ConfigError(f"tangential: mindlin needs contact_law=hertz (got {law}); use tangential=linear_ratio")
    if not ph.contact_list >= 0.0:
        raise ConfigError(f"contact_list: {ph.contact_list} must be >= 0 (contacts per particle; 0: every slot)")
    rot = ph.friction
    mindlin = ph.tangential == "mindlin"
    pdisp = pair_displacement(spec)
    _, shift = space.periodic(jnp.asarray(spec.box)) if spec.periodic else space.free()
    planes = ph.walls
    spring_law = "hertz" if law == "impulse" else law

    def props(p, c):
        m = mass_of(p, c.radius)
        inv = jnp.where(c.fixed, 0.0, 1.0 / m)
        return m, inv

    def neighbor_geometry(pos, idx):
        """``pairs.neighbor_pairs`` (the same values) with the displacement written for the (N, K) arrays."""
        n = pos.shape[0]
        pos_j = gather_j(pos, Pairs(idx, None, None, None))
        dr = pdisp(pos[:, None, :], pos_j)
        r2 = cl.vdot(dr, dr)
        mask = (idx < n) & (r2 > 0.0)
        r = jnp.sqrt(jnp.where(mask, r2, 1.0))
        return Pairs(idx, mask, jnp.where(mask[..., None], dr, 0.0), r)

    def pair_geometry(pos, vel, p, c, nbrs):
        pairs = neighbor_geometry(pos, nbrs.idx)
        m, inv = props(p, c)
        r_j, inv_j, v_j = gather_j((c.radius, inv, vel), pairs)
        r_i = c.radius[:, None]
        delta = materialize(r_i + r_j - pairs.r)
        contact = pairs.mask & (delta > 0.0)
        n = materialize(pairs.dr / pairs.r[..., None])
        vrel = vel[:, None, :] - v_j
        inv_sum = inv[:, None] + inv_j
        mstar = 1.0 / jnp.where(inv_sum > 0.0, inv_sum, 1.0)
        rstar = r_i * r_j / (r_i + r_j)
        return pairs, r_i, r_j, delta, contact, n, vrel, mstar, rstar, m, inv, v_j

    def forces(pos, vel, omega, hist, hist_j, whist, nbrs, p: DEMParams, c: Consts, vel_half=None, omega_half=None):
        """Contact force (N, dim), torque, the new histories and the number of particle contacts per particle
        (friction only; more than ``max_contacts`` of them cannot all keep their history: ``check`` flags it).

        ``vel``, ``omega``: the velocities of the velocity-dependent forces; ``vel_half``, ``omega_half`` (default:
        the same) those whose dt multiple is the step's displacement (the tangential spring increments)."""
        vel_half = vel if vel_half is None else vel_half
        omega_half = omega if omega_half is None else omega_half
        pairs, r_i, r_j, delta, contact, n, vrel, mstar, rstar, m, inv, v_j = pair_geometry(pos, vel, p, c, nbrs)
        estar = materialize(cl.e_star(p.youngs, p.poisson, p.youngs, p.poisson))
        damp = materialize(cl.damping(spring_law, p.restitution, ph.damping))
        ddot = -cl.vdot(vrel, n)
        fn, kn = cl.normal_force(spring_law, delta, ddot, estar, rstar, mstar, p.stiffness, damp)
        fn = materialize(jnp.where(contact, fn, 0.0))
        force = jnp.sum(fn[..., None] * n, axis=1)
        torque = n_contacts = None
        if rot:
            _traced("tangential")
            k_slots = nbrs.idx.shape[1]
            capacity = min(int(math.ceil(ph.contact_list * pos.shape[0])), pos.shape[0] * k_slots)
            gs = materialize(cl.g_star(p.youngs, p.poisson, p.youngs, p.poisson)) if mindlin else None

            def tangential(h_old, v_i, w_i, v_j, w_j, vh_i, wh_i, vh_j, wh_j, n, fn, kn, delta, ri, rj, rs, ms, ct):
                """The tangential force and the new spring of contacts (any shape (...,) with (..., dim) vectors;
                ``ri``, ``rj`` broadcastable to (..., 1))."""
                def tangential_velocity(v, w, v_j, w_j):
                    vc = v - v_j - cross_w(ri * w + rj * w_j, n)
                    return vc - cl.vdot(vc, n, keepdims=True) * n
                vt = tangential_velocity(v_i, w_i, v_j, w_j)
                dxi = p.dt * tangential_velocity(vh_i, wh_i, vh_j, wh_j)
                vt, dxi = materialize(vt), materialize(dxi)
                if mindlin:
                    ft, h_new = cl.mindlin_force(h_old, dxi, vt, n, fn, delta, gs, rs, ms, damp, ct, p.friction)
                else:
                    ft, h_new = cl.tangential_force(h_old, vt, n, fn, kn, ct, p.friction, p.kt_ratio,
                                                    p.tangential_damping, ms, p.dt, dxi)
                return materialize(ft), materialize(h_new)

            def every_slot(_):
                """The law on all (N, K) neighbour slots."""
                w_j = gather_j(omega, pairs)
                vh_j, wh_j = gather_j((vel_half, omega_half), pairs)
                h_old = materialize(_lookup(hist, hist_j, nbrs.idx))
                ft, h_new = tangential(h_old, vel[:, None, :], omega[:, None, :], v_j, w_j, vel_half[:, None, :],
                                       omega_half[:, None, :], vh_j, wh_j, n, fn, kn, delta, r_i[..., None],
                                       r_j[..., None], rstar, mstar, contact)
                return (ft,) + _store(h_new, nbrs.idx, contact, ph.max_contacts)

            def listed(lst):
                """The law on the listed contacts only (``contact_list``), the same values in the same layout."""
                i, j = lst.row, clist.at(nbrs.idx, lst)
                j = jnp.minimum(j, pos.shape[0] - 1)
                h_old = materialize(clist.lookup(hist, hist_j, lst, j))
                n_m, fn_m, d_m, rj_m, rs_m, ms_m = (materialize(clist.at(x, lst))
                                                    for x in (n, fn, delta, r_j, rstar, mstar))
                kn_m = None if mindlin else materialize(clist.at(kn, lst))
                fields = jnp.concatenate([vel, omega, vel_half, omega_half], axis=-1)  # one gather per side
                cuts = np.cumsum([0, vel.shape[-1], omega.shape[-1], vel_half.shape[-1], omega_half.shape[-1]])
                f_i, f_j = materialize(fields[i]), materialize(fields[j])
                v_i, w_i, vh_i, wh_i = (f_i[:, a:b] for a, b in zip(cuts[:-1], cuts[1:]))
                v_jm, w_jm, vh_jm, wh_jm = (f_j[:, a:b] for a, b in zip(cuts[:-1], cuts[1:]))
                ft, h_new = tangential(h_old, v_i, w_i, v_jm, w_jm, vh_i, wh_i, vh_jm, wh_jm, n_m, fn_m, kn_m, d_m,
                                       materialize(c.radius[i])[:, None], rj_m[:, None], rs_m, ms_m, lst.valid)
                return (clist.to_slots(ft, lst, k_slots),) + clist.to_table(h_new, j, lst, ph.max_contacts,
                                                                          pos.shape[0])

            if capacity > 0 and k_slots > 0:
                lst = clist.compact(contact, capacity)
                ft, hist, hist_j = jax.lax.cond(lst.total <= capacity, listed, every_slot, lst)
            else:
                ft, hist, hist_j = every_slot(None)
            force = force + jnp.sum(ft, axis=1)
            torque = jnp.sum(cross_r(-r_i[..., None] * n, ft), axis=1)
            n_contacts = jnp.sum(contact, axis=1, dtype=jnp.int32)
            if ph.rolling:
                _traced("rolling")
                w_j = gather_j(omega, pairs)
                torque = torque + jnp.sum(_rolling(omega[:, None, :] - w_j, fn, rstar, mstar, p), axis=1)
        if planes:
            _traced("walls")
            dw, nw, _ = wl.wall_geometry(planes, pos, c.radius)  # (N, W), (W, dim)
            cw = dw > 0.0
            nwb = jnp.broadcast_to(nw[None], (pos.shape[0],) + nw.shape)
            vw = jnp.broadcast_to(vel[:, None, :], nwb.shape)
            ddw = -cl.vdot(vw, nwb)
            ew = materialize(cl.e_star(p.youngs, p.poisson, p.wall_youngs, p.wall_poisson))
            dampw = materialize(cl.damping(spring_law, p.wall_restitution, ph.damping))
            mw = jnp.broadcast_to(m[:, None], dw.shape)
            rw = jnp.broadcast_to(c.radius[:, None], dw.shape)
            fw, kw = cl.normal_force(spring_law, dw, ddw, ew, rw, mw, p.stiffness, dampw)
            fw = jnp.where(cw, fw, 0.0)
            force = force + jnp.sum(fw[..., None] * nwb, axis=1)
            if rot:
                def wall_tangential_velocity(v, w):
                    vcw = jnp.broadcast_to(v[:, None, :], nwb.shape) - cross_w(rw[..., None] * w[:, None, :], nwb)
                    return vcw - cl.vdot(vcw, nwb, keepdims=True) * nwb
                vtw = wall_tangential_velocity(vel, omega)
                dxw = p.dt * wall_tangential_velocity(vel_half, omega_half)
                if mindlin:
                    gw = materialize(cl.g_star(p.youngs, p.poisson, p.wall_youngs, p.wall_poisson))
                    ftw, whist = cl.mindlin_force(whist, dxw, vtw, nwb, fw, dw, gw, rw, mw, dampw, cw,
                                                  p.wall_friction)
                else:
                    ftw, whist = cl.tangential_force(whist, vtw, nwb, fw, kw, cw, p.wall_friction, p.kt_ratio,
                                                     p.tangential_damping, mw, p.dt, dxw)
                force = force + jnp.sum(ftw, axis=1)
                torque = torque + jnp.sum(cross_r(-rw[..., None] * nwb, ftw), axis=1)
                if ph.rolling:
                    wi = jnp.broadcast_to(omega[:, None, :], dw.shape + omega.shape[-1:])
                    torque = torque + jnp.sum(_rolling(wi, fw, rw, mw, p), axis=1)
        if law == "impulse":
            force = jnp.zeros_like(force)
        return force, torque, hist, hist_j, whist, n_contacts

    def impulses(pos, vel, p, c, nbrs):
        """The impulse form (000): approaching contacts get v_n -> -e v_n (pairs summed, Jacobi-style)."""
        _traced("impulse")
        pairs, r_i, r_j, delta, contact, n, vrel, mstar, rstar, m, inv, v_j = pair_geometry(pos, vel, p, c, nbrs)
        vn = cl.vdot(vrel, n)
        hit = contact & (vn < 0.0)
        j = jnp.where(hit, -(1.0 + p.restitution) * mstar * vn, 0.0)
        dv = jnp.sum(j[..., None] * n, axis=1) * inv[:, None]
        if planes:
            dw, nw, _ = wl.wall_geometry(planes, pos, c.radius)
            vnw = vel @ nw.T
            hitw = (dw > 0.0) & (vnw < 0.0)
            jw = jnp.where(hitw, -(1.0 + p.wall_restitution) * vnw, 0.0)
            dv = dv + jnp.where(c.fixed[:, None], 0.0, jw @ nw)
        return vel + dv

    def step(s: State, nbrs, p: DEMParams, c: Consts) -> State:
        dt = p.dt
        free = ~c.fixed[:, None]
        vh = s.vel + 0.5 * dt * s.acc
        pos = materialize(jnp.where(free, shift(s.pos, dt * vh), s.pos))
        wh = s.omega + 0.5 * dt * s.alpha if rot else None
        vp = s.vel + dt * s.acc  # predicted v_{n+1} for the velocity-dependent forces
        wp = s.omega + dt * s.alpha if rot else None
        force, torque, hist, hist_j, whist, n_contacts = forces(pos, vp, wp, s.hist, s.hist_j, s.whist, nbrs, p, c,
                                                                vh, wh)
        m, inv = props(p, c)
        acc = force * inv[:, None]
        if ph.gravity:
            acc = acc.at[:, -1].add(-p.g)
        acc = jnp.where(free, acc, 0.0)
        vel = vh + 0.5 * dt * acc
        if law == "impulse":
            vel = impulses(pos, vel, p, c, nbrs)
        if not rot:
            return State(pos, vel, acc)
        inertia = 0.4 * m * c.radius ** 2
        alpha = jnp.where(free, torque / inertia[:, None], 0.0)
        omega = wh + 0.5 * dt * alpha
        return State(pos, vel, acc, omega, alpha, hist, hist_j, whist, n_contacts)

    box = jnp.asarray(spec.box)

    def contact_steps(s: State, p: DEMParams, c: Consts):
        """Steps per contact t_c / dt (N,) of the shortest contact each particle can make at the current speeds.

        Hertz (Chung & Ooi 2011, eq. for the contact duration): t_c = 2.87 (m*^2 / (R* E*^2 v))^(1/5) at relative
        normal speed v; linear: t_c = pi sqrt(m*/k).  Particle i against a partner of the smallest radius present
        (m*, R* of that pair; the partner's speed bounded by |v_i| when i is the faster of the two, so v <= 2 |v_i|),
        and against the walls at v = |v_i| (R* = R_i, m* = m_i).  Every pair's contact time is bounded below by the
        value of its faster member, so the flag fires whenever some possible contact is resolved too coarsely."""
        m, _ = props(p, c)
        free = ~c.fixed
        r_min = jnp.min(c.radius)
        m_min = mass_of(p, r_min)
        speed = jnp.sqrt(jnp.sum(s.vel * s.vel, -1))
        big = jnp.asarray(jnp.inf, s.vel.dtype)

        def t_c(estar, rstar, mstar, v):
            if spring_law == "linear":
                return jnp.pi * jnp.sqrt(mstar / p.stiffness) * jnp.ones_like(v)
            ok = v > 0.0
            t = 2.87 * (mstar * mstar / (rstar * estar * estar * jnp.where(ok, v, 1.0))) ** 0.2
            return jnp.where(ok, t, big)

        es = cl.e_star(p.youngs, p.poisson, p.youngs, p.poisson)
        tc = t_c(es, c.radius * r_min / (c.radius + r_min), m * m_min / (m + m_min), 2.0 * speed)
        if planes:
            ew = cl.e_star(p.youngs, p.poisson, p.wall_youngs, p.wall_poisson)
            tc = jnp.minimum(tc, t_c(ew, c.radius, m, speed))
        return jnp.where(free, tc / p.dt, big)

    def check(s: State, p: DEMParams, c: Consts):
        bad = {Flag.NAN: ~(jnp.all(jnp.isfinite(s.pos), -1) & jnp.all(jnp.isfinite(s.vel), -1))}
        if not spec.periodic:
            bad[Flag.LEFT_BOX] = jnp.any((s.pos < 0.0) | (s.pos >= box.astype(s.pos.dtype)), -1)
        if planes:
            _, _, dist = wl.wall_geometry(planes, s.pos, c.radius)
            bad[Flag.PENETRATION] = ~c.fixed & jnp.any(dist < 0.0, -1)
        bad[Flag.TIME_STEP] = jnp.zeros(s.pos.shape[:1], bool).at[0].set(p.dt > p.dt_max)
        if law != "impulse":  # the impulse law has no contact duration to resolve
            bad[Flag.TIME_STEP] = bad[Flag.TIME_STEP] | (contact_steps(s, p, c) < p.min_contact_steps)
        if rot:
            bad[Flag.CONTACT_OVERFLOW] = s.n_contacts > ph.max_contacts
        flags, first = combine(bad)
        return flags, first, jnp.zeros((), jnp.int32)

    def tangential_energy(h, delta, gstar, estar, rstar, p):
        if mindlin:
            return cl.mindlin_energy(h, delta, gstar, rstar)
        kn = cl.normal_force(spring_law, delta, 0.0, estar, rstar, 1.0, p.stiffness, 0.0)[1]
        return 0.5 * p.kt_ratio * kn * jnp.sum(h * h, -1)

    def energy(s: State, nbrs, p: DEMParams, c: Consts):
        """(kinetic incl. rotational, elastic, gravitational) energy (J); elastic: the normal springs and, with
        friction, the tangential springs (S_t |xi|^2 / 2 with mindlin, k_t |xi|^2 / 2 with linear_ratio)."""
        m, inv = props(p, c)
        free = ~c.fixed
        ke = 0.5 * jnp.sum(jnp.where(free, m * jnp.sum(s.vel ** 2, -1), 0.0))
        if rot:
            ke = ke + 0.5 * jnp.sum(jnp.where(free, 0.4 * m * c.radius ** 2 * jnp.sum(s.omega ** 2, -1), 0.0))
        pairs, r_i, r_j, delta, contact, n, vrel, mstar, rstar, _, _, _ = pair_geometry(s.pos, s.vel, p, c, nbrs)
        estar = cl.e_star(p.youngs, p.poisson, p.youngs, p.poisson)
        el = 0.5 * jnp.sum(jnp.where(contact, cl.elastic_energy(spring_law, delta, estar, rstar, p.stiffness), 0.0))
        if rot:  # each pair's spring is stored in both rows (xi_ji = -xi_ij): half of the sum
            h = _lookup(s.hist, s.hist_j, nbrs.idx)
            el = el + 0.5 * jnp.sum(jnp.where(contact, tangential_energy(
                h, delta, cl.g_star(p.youngs, p.poisson, p.youngs, p.poisson), estar, rstar, p), 0.0))
        if planes:
            dw, _, _ = wl.wall_geometry(planes, s.pos, c.radius)
            ew = cl.e_star(p.youngs, p.poisson, p.wall_youngs, p.wall_poisson)
            rw = jnp.broadcast_to(c.radius[:, None], dw.shape)
            el = el + jnp.sum(jnp.where(dw > 0.0, cl.elastic_energy(spring_law, dw, ew, rw, p.stiffness), 0.0))
            if rot:
                gw = cl.g_star(p.youngs, p.poisson, p.wall_youngs, p.wall_poisson)
                el = el + jnp.sum(jnp.where(dw > 0.0, tangential_energy(s.whist, dw, gw, ew, rw, p), 0.0))
        pe = jnp.sum(jnp.where(free, m * p.g * s.pos[:, -1], 0.0)) if ph.gravity else jnp.zeros((), s.pos.dtype)
        return ke, el, pe

    return Model(ph, spec, step, check, forces, energy)


# ------------------------------------------------------------------------------------------------ time step

def contact_duration(law, youngs, poisson, wall_youngs, wall_poisson, density, r_min, v_ref, stiffness=None,
                     pairs=True, walls=True):
    """Shortest undamped contact duration t_c (s) among particle pairs and particle-wall contacts of the
    smallest particle at approach speed ``v_ref`` (Hertz) or pi sqrt(m*/k) (linear)."""
    m = density * 4.0 / 3.0 * math.pi * r_min ** 3
    out = []
    if pairs:
        es = 1.0 / (2.0 * (1.0 - poisson ** 2) / youngs)
        out.append(cl.contact_time(law, es, 0.5 * r_min, 0.5 * m, v_ref, stiffness))
    if walls:
        es = 1.0 / ((1.0 - poisson ** 2) / youngs + (1.0 - wall_poisson ** 2) / wall_youngs)
        out.append(cl.contact_time(law, es, r_min, m, v_ref, stiffness))
    return min(out)


def choose_dt(t_c: float, dt_factor: float, dt_user: Optional[float] = None, dt_max_factor: float = 0.05):
    """(dt, dt_max): dt = dt_factor t_c unless the user forces one; refused above dt_max = dt_max_factor t_c."""
    dt_max = dt_max_factor * t_c
    if dt_factor > dt_max_factor:
        raise ConfigError(f"dt_factor: {dt_factor} is above the stability limit {dt_max_factor} "
                          f"(dt must resolve the contact duration t_c = {t_c:.4g} s into >= {1 / dt_max_factor:.0f} steps)")
    if dt_user is None:
        return dt_factor * t_c, dt_max
    if dt_user > dt_max:
        raise ConfigError(f"dt: {dt_user:.4g} s is above the critical time step {dt_max:.4g} s = t_c/"
                          f"{1 / dt_max_factor:.0f} (contact duration t_c = {t_c:.4g} s from the stiffness and mass "
                          "of the smallest particle)")
    return float(dt_user), dt_max
