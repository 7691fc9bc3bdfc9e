"""Rigid bodies in 2-D SPH, two-way coupled, with DEM contacts against the tank and each other.

A body is a disc or a box of boundary particles (spacing dp, ``layers`` rows thick inside its outline, like the
walls) that move rigidly with it.  Its particles sit in the rows ``n_fluid .. n_fluid + n_particles`` of the
particle arrays (after the fluid, before the fixed walls), so the SPH step treats them as walls:

- pressure: the dummy-wall extrapolation of Adami, Hu & Adams (2012, J. Comput. Phys. 231, 7057, eq. 27) with
  the wall particle's acceleration a_w,
  P_w = (sum_f P_f W_wf + (g_vec - a_w) . sum_f rho_f (x_w - x_f) W_wf) / sum_f W_wf,
  and, for no-slip viscosity, v_w = 2 u_w - sum_f v_f W_wf / sum_f W_wf (eq. 22) with u_w the rigid velocity;
  the artificial viscosity sees the rigid velocity u_w = V + omega x r (``State.vel`` of the body rows);
- force and torque back: the body receives the exact opposite of each pair acceleration its particles exert on
  the fluid, F_b = -sum_{f, j in b} m_f a_fj, T_b = sum_{f, j in b} (x_j - X_b) x (-m_f a_fj), so fluid + bodies
  conserve linear momentum to round-off (and angular momentum for the central pressure and artificial-viscosity
  pairs); gravity M g_vec and the contact forces are added.

The body state (``State.bodies``, (B, 9) in 2-D) holds per body the centre X (m), the velocity V (m/s, at the
half steps like the fluid's), the last acceleration A (m/s^2), the angle theta (rad), the angular velocity omega
(rad/s, half steps) and the last angular acceleration alpha (rad/s^2); columns ``X, V, A, THETA, OMEGA, ALPHA``.
The extrapolation at step n uses A and alpha of step n - 1 (explicit).  Leapfrog as the fluid's
(``jaxsph.sph.step``): forces at (X_n, V_{n-1/2}), V_{n+1/2} = V_{n-1/2} + dt F/M, X_{n+1} = X_n + dt V_{n+1/2}
(theta, omega alike with T/I); the particles are then placed rigidly at X_{n+1} + R(theta_{n+1}) r_ref.

Contacts (``jaxsph.dem.contact``): the outer layer of a body's particles are spheres of radius dp/2 (the outline
lies dp/2 outside their centres), against the tank's analytic planes (``jaxsph.dem.walls.Plane``, at the fluid's
wall surface) and wall segments (``jaxsph.dem.walls.Segment``: the waterfall's ledge) with m* = M_b, R* = dp/2,
and against the surface particles of other bodies (all pairs, m* =
M_a M_b / (M_a + M_b), R* = dp/4).  Normal law: linear (k per contact point, N/m per metre of depth in 2-D) or
Hertz (E*, Poisson), damping calibrated to the restitution e (``contact.damping``); several points of a flat face
touching at once damp more than e says (the effective damping ratio grows as sqrt(points)).  Friction (only when
declared): the Coulomb-capped tangential dashpot of ``contact.tangential_force`` with no stored spring
(history-free: the state carries no tangential history; a body on a slope creeps instead of sticking).

Time step (one rule for the coupled system): dt <= min(SPH limits (``jaxsph.integrate``), t_c / CONTACT_STEPS)
with the contact duration t_c of the lightest body against a plane, pi sqrt(M_min / (k n_face)) (linear, n_face
points of its longest face in contact) or the Hertz duration at the scene's reference speed (Chung & Ooi 2011,
``contact.contact_time``), for one point; ``contact_dt_limit`` gives it, scenes refuse a larger dt (ConfigError)
and the step's check raises ``Flag.TIME_STEP`` when a Hertz contact at the bodies' current speeds would last
fewer than CONTACT_STEPS steps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxsph.config import ConfigError
from jaxsph.dem import contact as cl
from jaxsph.dem import walls as dw

CONTACT_STEPS = 20  # steps a contact must last at least
LAWS = ("linear", "hertz")

# columns of State.bodies (2-D)
X, V, A = slice(0, 2), slice(2, 4), slice(4, 6)
THETA, OMEGA, ALPHA = 6, 7, 8
N_COLS = 9


@dataclass(frozen=True)
class BodyModel:
    """Static (hashable) declaration of a scene's rigid bodies: ``n_bodies`` bodies made of ``n_particles``
    particles (rows n_fluid .. n_fluid + n_particles), ``contact_law`` linear | hertz, ``friction`` (traced only
    when True), ``planes`` the tank's walls for the contacts, ``body_contact`` body-body contacts (only with two
    or more bodies), ``damping`` calibrated | formula (``jaxsph.dem.contact``), ``segments`` wall segments
    (``jaxsph.dem.walls.Segment``, 2-D) for walls that are not whole planes."""
    n_bodies: int
    n_particles: int
    contact_law: str = "linear"
    friction: bool = False
    planes: tuple = ()
    body_contact: bool = True
    segments: tuple = ()
    damping: str = "calibrated"

    def __post_init__(self):
        if self.contact_law not in LAWS:
            raise ValueError(f"contact_law: unknown '{self.contact_law}', allowed: {', '.join(LAWS)}")
        if self.n_bodies < 1 or self.n_particles < self.n_bodies:
            raise ValueError(f"bodies: {self.n_bodies} bodies of {self.n_particles} particles")


class BodyConsts(NamedTuple):
    """Per-body data (traced: vmap / grad over the density or the restitution need no rebuild).

    offset (P, 2) m: each body particle's position in its body's frame; owner (P,) int32 its body; surface (S,)
    int32: the particles (indices into the P) of the outer layer that make contacts; rho (B,) kg/m^3 body
    density; area (B,) m^2 (mass per metre M = rho area); j_area (B,) m^4 polar second moment of the outline
    about the centre (I = rho j_area); radius () m contact radius dp/2; stiffness () N/m per contact point
    (linear) or youngs () Pa with poisson () (hertz; the walls rigid); restitution (), friction () mu."""
    offset: jax.Array
    owner: jax.Array
    surface: jax.Array
    rho: jax.Array
    area: jax.Array
    j_area: jax.Array
    radius: jax.Array
    stiffness: jax.Array
    youngs: jax.Array
    poisson: jax.Array
    restitution: jax.Array
    friction: jax.Array


# --------------------------------------------------------------------------------------------- geometry (host)

def box_particles(width, height, dp, layers):
    """Body-frame particle offsets (P, 2) of a box ``width`` x ``height`` (m, whole multiples of dp) filled
    ``layers`` rows deep, and the mask of its outer layer."""
    nx, ny = int(round(width / dp)), int(round(height / dp))
    if nx < 1 or ny < 1 or abs(nx * dp - width) > 1e-6 * dp or abs(ny * dp - height) > 1e-6 * dp:
        raise ConfigError(f"body: a box {width:g} x {height:g} m is not a whole number of particles at dp = {dp:g} m")
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    depth = np.minimum(np.minimum(i, nx - 1 - i), np.minimum(j, ny - 1 - j)).ravel()
    off = np.stack([(i.ravel() + 0.5) * dp - 0.5 * width, (j.ravel() + 0.5) * dp - 0.5 * height], -1)
    keep = depth < layers
    return off[keep], depth[keep] == 0


def disc_particles(radius, dp, layers):
    """Body-frame offsets (P, 2) of a disc of ``radius`` (m) as ``layers`` concentric rings dp apart (ring k at
    radius R - (k + 1/2) dp holding round(2 pi r_k / dp) particles), and the mask of the outer ring."""
    pts, outer = [], []
    for k in range(layers):
        r = radius - (k + 0.5) * dp
        if r <= 0.25 * dp:
            if r > -0.5 * dp:
                pts.append(np.zeros((1, 2)))
                outer.append(np.full(1, k == 0))
            break
        n = max(int(round(2 * math.pi * r / dp)), 3)
        a = 2 * math.pi * (np.arange(n) + 0.5 * (k % 2)) / n
        pts.append(np.stack([r * np.cos(a), r * np.sin(a)], -1))
        outer.append(np.full(n, k == 0))
    return np.concatenate(pts), np.concatenate(outer)


@dataclass(frozen=True)
class Body:
    """One body as a scene places it: ``shape`` box | disc, ``centre`` (m), ``size`` (width, height) or
    (radius,) (m), ``density`` (kg/m^3), ``angle`` (rad), ``velocity`` (m/s)."""
    shape: str
    centre: tuple
    size: tuple
    density: float
    angle: float = 0.0
    velocity: tuple = (0.0, 0.0)

    def area_and_j(self):
        if self.shape == "box":
            w, h = self.size
            return w * h, w * h * (w * w + h * h) / 12.0
        (r,) = self.size
        return math.pi * r * r, 0.5 * math.pi * r ** 4

    def outline(self, n=64):
        """Points (n, 2) on the outline (m, world frame)."""
        if self.shape == "box":
            w, h = self.size
            t = np.linspace(0, 1, n // 4, endpoint=False)
            e = [np.stack([-w / 2 + w * t, np.full_like(t, -h / 2)], -1), np.stack([np.full_like(t, w / 2), -h / 2 + h * t], -1),
                 np.stack([w / 2 - w * t, np.full_like(t, h / 2)], -1), np.stack([np.full_like(t, -w / 2), h / 2 - h * t], -1)]
            loc = np.concatenate(e)
        else:
            a = np.linspace(0, 2 * math.pi, n, endpoint=False)
            loc = self.size[0] * np.stack([np.cos(a), np.sin(a)], -1)
        return np.asarray(self.centre) + loc @ rotation(self.angle).T

    def contains(self, pts, pad=0.0):
        """Points (n, 2) inside the outline grown by ``pad`` (m)."""
        loc = (np.asarray(pts) - np.asarray(self.centre)) @ rotation(self.angle)
        if self.shape == "box":
            w, h = self.size
            return (np.abs(loc[:, 0]) < w / 2 + pad) & (np.abs(loc[:, 1]) < h / 2 + pad)
        return np.linalg.norm(loc, axis=1) < self.size[0] + pad


def rotation(theta):
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


def place(bodies, dp, layers, box_lo=None, box_hi=None):
    """Particles of ``bodies`` (a sequence of ``Body``): (world positions (P, 2), owner (P,), offsets (P, 2),
    surface indices (S,), initial body state (B, 9)).  Refuses (ConfigError) a density <= 0, a body outside
    [box_lo, box_hi] (the tank's fluid box) and bodies that overlap."""
    offs, owners, surf, rows = [], [], [], []
    n = 0
    for b, body in enumerate(bodies):
        if body.shape not in ("box", "disc"):
            raise ConfigError(f"body {b}: shape '{body.shape}' unknown, allowed: box, disc")
        if not body.density > 0:
            raise ConfigError(f"body {b}: density must be > 0 kg/m^3 (got {body.density:g})")
        if body.shape == "box":
            off, outer = box_particles(*body.size, dp, layers)
        else:
            off, outer = disc_particles(body.size[0], dp, layers)
        offs.append(off)
        owners.append(np.full(len(off), b, np.int32))
        surf.append(n + np.flatnonzero(outer))
        n += len(off)
        st = np.zeros(N_COLS)
        st[X] = body.centre
        st[V] = body.velocity
        st[THETA] = body.angle
        rows.append(st)
        if box_lo is not None:
            out = body.outline()
            if np.any(out < np.asarray(box_lo) - 1e-9 * dp) or np.any(out > np.asarray(box_hi) + 1e-9 * dp):
                lo_s, hi_s = (", ".join(f"{v:.4g}" for v in np.ravel(x)) for x in (box_lo, box_hi))
                raise ConfigError(f"body {b}: outside the tank (its outline leaves [({lo_s}), ({hi_s})] m)")
        for a in range(b):
            tol = -1e-3 * dp  # touching bodies are allowed
            if bodies[a].contains(body.outline(256), tol).any() or body.contains(bodies[a].outline(256), tol).any():
                raise ConfigError(f"body {b}: overlaps body {a} at t = 0")
    offset = np.concatenate(offs)
    owner = np.concatenate(owners)
    state = np.stack(rows)
    pos = np.stack([state[o, X] + rotation(state[o, THETA]) @ r for r, o in zip(offset, owner)])
    return pos, owner, offset, np.concatenate(surf).astype(np.int32), state


def body_consts(bodies, owner, offset, surface, dp, stiffness=0.0, youngs=0.0, poisson=0.3, restitution=0.5,
                friction=0.0, dtype=jnp.float32) -> BodyConsts:
    aj = np.array([b.area_and_j() for b in bodies])
    f = lambda x: jnp.asarray(x, dtype)  # noqa: E731
    return BodyConsts(f(offset), jnp.asarray(owner, jnp.int32), jnp.asarray(surface, jnp.int32),
                      f([b.density for b in bodies]), f(aj[:, 0]), f(aj[:, 1]), f(0.5 * dp), f(stiffness), f(youngs),
                      f(poisson), f(restitution), f(friction))


def face_points(bodies, dp):
    """Particles of the longest flat face among ``bodies`` (the most points of one body that can touch a plane
    together; a disc touches with one)."""
    return max(int(round(max(b.size) / dp)) if b.shape == "box" else 1 for b in bodies)


def contact_dt_limit(bm: BodyModel, bodies, dp, stiffness=0.0, youngs=0.0, poisson=0.3, v_ref=1.0):
    """The contact's time-step limit t_c / CONTACT_STEPS (s), module doc: the lightest body against a plane."""
    m_min = min(b.density * b.area_and_j()[0] for b in bodies)
    if bm.contact_law == "linear":
        tc = math.pi * math.sqrt(m_min / (stiffness * face_points(bodies, dp)))
    else:
        es = 1.0 / ((1.0 - poisson ** 2) / youngs)
        tc = cl.contact_time("hertz", es, 0.5 * dp, m_min, v_ref)
    return tc / CONTACT_STEPS


def auto_stiffness(bodies, dp, dt):
    """The linear stiffness k (N/m per point) whose contact time resolves into 2 CONTACT_STEPS steps of ``dt``."""
    m_min = min(b.density * b.area_and_j()[0] for b in bodies)
    return m_min * (math.pi / (2 * CONTACT_STEPS * dt)) ** 2 / face_points(bodies, dp)


# --------------------------------------------------------------------------------------------- kinematics (traced)

def cross_w(w, r):
    """omega x r in 2-D: w (...,) and r (..., 2)."""
    return w[..., None] * jnp.stack([-r[..., 1], r[..., 0]], -1)


def cross_r(r, f):
    """r x f (z component) in 2-D."""
    return r[..., 0] * f[..., 1] - r[..., 1] * f[..., 0]


def _rot(theta, r):
    c, s = jnp.cos(theta), jnp.sin(theta)
    return jnp.stack([c * r[..., 0] - s * r[..., 1], s * r[..., 0] + c * r[..., 1]], -1)


def arms(body, bc: BodyConsts):
    """World-frame arms r = R(theta) r_ref (P, 2) of the body particles."""
    return _rot(body[bc.owner, THETA], bc.offset)


def rigid_velocity(body, bc: BodyConsts, r):
    """u = V + omega x r (P, 2)."""
    b = body[bc.owner]
    return b[:, V] + cross_w(b[:, OMEGA], r)


def rigid_acceleration(body, bc: BodyConsts, r):
    """a = A + alpha x r - omega^2 r (P, 2)."""
    b = body[bc.owner]
    w = b[:, OMEGA]
    return b[:, A] + cross_w(b[:, ALPHA], r) - (w * w)[:, None] * r


def moving_wall_values(pw, vw, sums, body, bc: BodyConsts, n_particles: int, p):
    """``dummy_wall_values``' (pw, vw) of the wall rows with the first ``n_particles`` (the body particles) given
    the acceleration term -a_w . sum_f rho_f (x_w - x_f) W / sum_f W and the moving-wall velocity 2 u_w + vw."""
    sw, _, srw, _ = sums
    sw, srw = sw[:n_particles], srw[:n_particles]
    r = arms(body, bc)
    a_w = rigid_acceleration(body, bc, r).astype(pw.dtype)
    has = sw > 1e-12
    dpw = jnp.where(has, -(a_w * srw).sum(-1) / jnp.where(has, sw, 1.0), 0.0)
    pw = pw.at[:n_particles].add(dpw)
    vw = vw.at[:n_particles].add(2.0 * rigid_velocity(body, bc, r).astype(vw.dtype))
    return pw, vw


def pair_total(terms):
    """sum_t values_t[i, j] (N_F, K, dim), the per-pair acceleration of ``neighbor_sums``' terms."""
    return sum(jnp.where(m if v.ndim == 2 else m[..., None], v, 0.0) for v, m in terms)


def particle_reactions(total, j, n_fluid: int, n_particles: int, mass):
    """Force (N/m in 2-D) on each body particle (P, dim): -mass x the sum of the pair accelerations ``total``
    (N_F, K, dim) of the fluid rows whose neighbour ``j`` (N_F, K) is that particle."""
    seg = j - n_fluid
    seg = jnp.where((seg >= 0) & (seg < n_particles), seg, n_particles).ravel()
    f = jax.ops.segment_sum(total.reshape(-1, total.shape[-1]), seg, num_segments=n_particles + 1)
    return -mass * f[:n_particles]


def body_sums(f, r, bc: BodyConsts, n_bodies: int):
    """(F (B, 2), T (B,)) from forces ``f`` (P, 2) at arms ``r`` (P, 2)."""
    return (jax.ops.segment_sum(f, bc.owner, num_segments=n_bodies),
            jax.ops.segment_sum(cross_r(r, f), bc.owner, num_segments=n_bodies))


def masses(bc: BodyConsts):
    return bc.rho * bc.area, bc.rho * bc.j_area


def _normal_law(bm: BodyModel, bc, delta, ddot, rstar, mstar):
    c = cl.damping(bm.contact_law, bc.restitution, bm.damping)
    es = cl.e_star(bc.youngs, bc.poisson, jnp.inf, bc.poisson) if bm.contact_law == "hertz" else bc.youngs
    return cl.normal_force(bm.contact_law, delta, ddot, es, rstar, mstar, bc.stiffness, c)


def _tangential(bm: BodyModel, bc, vt, n, fn, kn, contact, mstar, dt):
    """History-free Coulomb-capped tangential dashpot (``contact.tangential_force`` with a zero spring); the
    stiffness is 1 off contact (masked there) so that sqrt(m* k_t) keeps a finite derivative."""
    kn = jnp.where(contact, kn, 1.0)
    ft, _ = cl.tangential_force(jnp.zeros_like(vt), vt, n, fn, kn, contact, bc.friction, 1.0, 1.0, mstar, dt)
    return ft


def contact_forces(bm: BodyModel, body, bc: BodyConsts, r_s, pos_s, vel_s, dt, disp):
    """(F (B, 2), T (B,)) of the contacts of the surface particles at ``pos_s`` (arms ``r_s``), ``vel_s`` (S, 2);
    ``disp(a, b)`` the box's displacement a - b (minimum image in periodic boxes)."""
    dtype = pos_s.dtype
    B = bm.n_bodies
    owner = bc.owner[bc.surface]
    m_b, _ = masses(bc)
    m_s = m_b[owner]
    f = jnp.zeros_like(pos_s)
    torque = jnp.zeros((pos_s.shape[0],), dtype)
    if bm.planes:
        delta, nrm, _ = dw.wall_geometry(bm.planes, pos_s, jnp.broadcast_to(bc.radius, owner.shape).astype(dtype))
        vn = vel_s @ nrm.T  # (S, W)
        contact = delta > 0.0
        mstar = jnp.broadcast_to(m_s[:, None], delta.shape)
        fn, kn = _normal_law(bm, bc, delta, -vn, bc.radius, mstar)
        fw = fn[..., None] * nrm[None]
        cp = r_s[:, None, :] - bc.radius * nrm[None]  # arm of the contact point
        if bm.friction:
            vt = vel_s[:, None, :] - vn[..., None] * nrm[None]
            fw = fw + _tangential(bm, bc, vt, jnp.broadcast_to(nrm[None], vt.shape), fn, kn, contact, mstar, dt)
        f = f + fw.sum(1)
        torque = torque + cross_r(cp, fw).sum(1)
    if bm.segments:  # as the planes, with a normal per particle and segment (S, W, 2)
        delta, nrm, _ = dw.segment_geometry(bm.segments, pos_s, jnp.broadcast_to(bc.radius, owner.shape).astype(dtype))
        vn = (vel_s[:, None, :] * nrm).sum(-1)
        contact = delta > 0.0
        mstar = jnp.broadcast_to(m_s[:, None], delta.shape)
        fn, kn = _normal_law(bm, bc, delta, -vn, bc.radius, mstar)
        fw = fn[..., None] * nrm
        cp = r_s[:, None, :] - bc.radius * nrm
        if bm.friction:
            vt = vel_s[:, None, :] - vn[..., None] * nrm
            fw = fw + _tangential(bm, bc, vt, nrm, fn, kn, contact, mstar, dt)
        f = f + fw.sum(1)
        torque = torque + cross_r(cp, fw).sum(1)
    if bm.body_contact and B > 1:
        dr = jax.vmap(jax.vmap(disp, (None, 0)), (0, None))(pos_s, pos_s).astype(dtype)
        r2 = (dr * dr).sum(-1)
        other = owner[:, None] != owner[None, :]
        near = other & (r2 < (2.0 * bc.radius) ** 2)
        r = jnp.sqrt(jnp.where(near, r2, 1.0))
        n = jnp.where(near[..., None], dr / r[..., None], 0.0)
        delta = jnp.where(near, 2.0 * bc.radius - r, 0.0)
        vrel = vel_s[:, None, :] - vel_s[None, :, :]
        vn = (vrel * n).sum(-1)
        mstar = cl.effective(m_s[:, None], m_s[None, :])
        fn, kn = _normal_law(bm, bc, delta, -vn, 0.5 * bc.radius, mstar)
        fp = fn[..., None] * n
        if bm.friction:
            vt = vrel - vn[..., None] * n
            fp = fp + _tangential(bm, bc, vt, n, fn, kn, near & (delta > 0.0), mstar, dt)
        fp = jnp.where(near[..., None], fp, 0.0)
        f_i = fp.sum(1)
        f = f + f_i
        torque = torque + cross_r(r_s, f_i) - cross_r(0.5 * dr, fp).sum(1)  # at the midpoint x_a - dr / 2
    return (jax.ops.segment_sum(f, owner, num_segments=B), jax.ops.segment_sum(torque, owner, num_segments=B))


def advance(bm: BodyModel, body, bc: BodyConsts, f_fluid, t_fluid, g, dt, shift, disp, gravity: bool):
    """One leapfrog step of the bodies: (new body state (B, 9), particle positions (P, 2), velocities (P, 2)).

    ``f_fluid``, ``t_fluid``: the fluid's force and torque on each body at step n; the contact forces are
    evaluated here at (X_n, V_{n-1/2}); ``shift(x, dx)`` and ``disp(a, b)`` the box's rules (periodic boxes wrap)."""
    r = arms(body, bc)
    u = rigid_velocity(body, bc, r)
    pos_now = shift(body[bc.owner][:, X], r)
    s = bc.surface
    f_c, t_c = contact_forces(bm, body, bc, r[s], pos_now[s], u[s], dt, disp)
    m, inertia = masses(bc)
    force = f_fluid + f_c
    if gravity:
        force = force.at[:, 1].add(-m * g)
    acc = force / m[:, None]
    alpha = (t_fluid + t_c) / inertia
    vel = body[:, V] + dt * acc
    omega = body[:, OMEGA] + dt * alpha
    centre = shift(body[:, X], dt * vel)
    theta = body[:, THETA] + dt * omega
    new = jnp.concatenate([centre, vel, acc, theta[:, None], omega[:, None], alpha[:, None]], 1).astype(body.dtype)
    r1 = arms(new, bc)
    return new, shift(new[bc.owner][:, X], r1).astype(body.dtype), rigid_velocity(new, bc, r1).astype(body.dtype)


def hertz_contact_steps(bm: BodyModel, body, bc: BodyConsts, dt):
    """Steps t_c / dt of the shortest Hertz contact of a body's point against a plane at its current speed."""
    m, _ = masses(bc)
    v = jnp.sqrt((body[:, V] ** 2).sum(-1)) + jnp.abs(body[:, OMEGA]) * jnp.sqrt(bc.j_area / bc.area) * 2.0
    es = cl.e_star(bc.youngs, bc.poisson, jnp.inf, bc.poisson)
    ok = v > 0.0
    tc = 2.87 * (m * m / (bc.radius * es * es * jnp.where(ok, v, 1.0))) ** 0.2
    return jnp.where(ok, tc / dt, jnp.inf)
