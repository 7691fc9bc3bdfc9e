"""Angular momentum of fluid + rigid bodies in free space (jaxsph/sph/bodies.py): no walls, no gravity, no
periodic images.  Writes studies/results/bodies_angmom.json.

    PYTHONPATH=. python studies/bodies_angmom.py [--steps 1000]

Set-up: a free disc of fluid (radius 0.12 m, dp 1 cm, rho0 1000 kg/m^3, c0 10 m/s, artificial viscosity
alpha 0.1, continuity density with density diffusion) in rigid rotation omega = 2 rad/s about its centre C, plus
a random velocity of 2 cm/s rms per particle; a disc body (radius 3 cm, 700 kg/m^3) inside it and a box
(6 x 4 cm, 400 kg/m^3, tilted 0.3 rad) straddling its edge, both moving with the rotation plus a drift of a few
cm/s and spinning 3 rad/s faster and slower than it.  The neighbour list is jax-md's free space
(``NeighborSpec(periodic=False)``: ``space.free`` displacements) on a 1 x 1 m cell grid with the disc at its
centre; the fluid stays more than 0.3 m from the grid's edge over the run (``r_max``).

The total angular momentum about the fixed point C,
    L = sum_f m_f (x_f - C) x v_f + sum_b (I_b omega_b + M_b (X_b - C) x V_b),
is conserved by the leapfrog of ``jaxsph.sph.step`` to round-off when the pair forces are central (pressure,
artificial viscosity) and each body takes the opposite of its particles' pair forces with the torque about its
centre of the same values: with positions x_{n+1} and velocities v_{n+1/2} of one state,
L_{n+1} - L_n = dt sum_i x_n x F_i(x_n) = 0 (x_{n+1} x v_{n+1/2} = x_n x v_{n+1/2}).  ``drift`` is
max_n |L_n - L_0| over the run, relative to |L_0| and to the sum of the moduli of the terms of L_0 (``scale``).

The ``perturbed`` runs replace the bodies' torque by a wrong one (sign, none, a lever arm 10 % long) to show the
size of the drift the test has to catch; "collision" (float64) sends the disc into the box, so that the DEM
contact (forces at the contact's midpoint, equal and opposite) trades L between them, and the same run without
contacts shows how much; ``VARIANTS`` (float64) turn on terms that may not conserve L exactly:
XSPH (Monaghan 1989: particles move with a smoothed velocity, not with v) and the laminar viscosity of Morris,
Fox & Zhu (1997, J. Comput. Phys. 136, 214), whose pair force is along v_i - v_j, not along x_i - x_j.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import json
import subprocess
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxsph import neighbors as nb
from jaxsph.neighbors import NeighborSpec
from jaxsph.params import SPHParams
from jaxsph.run.pure import rollout
from jaxsph.scenes import geometry
from jaxsph.sph import bodies as bd
from jaxsph.sph.physics import Physics
from jaxsph.sph.state import Consts, State
from jaxsph.sph.step import make_model

OUT = Path(__file__).resolve().parent / "results"
# terms whose pair forces are not central or whose positions do not move with v: L is not conserved exactly
VARIANTS = (("xsph", (("xsph", True),), (("eps_xsph", 0.5),)),
            ("laminar_nu_1e-4", (("viscosity", "laminar"),), (("nu", 1e-4),)))
CENTRE = np.array([0.5, 0.5])  # m, the fixed point of L and the fluid disc's centre


def free_setup(dp=0.01, dtype=jnp.float32, omega=2.0, radius=0.12, box=1.0, physics=(), params=(), collide=False):
    """(model, params, state, consts, n_fluid) of the module doc's set-up at ``dp`` in ``dtype``; ``physics`` and
    ``params``: (name, value) pairs overriding ``Physics`` and ``SPHParams`` fields; ``collide``: the disc
    starts 1.2 cm from the box, moving 0.3 m/s towards it, so that the two meet through the DEM contact."""
    c = CENTRE
    bodies = [bd.Body("disc", tuple(c + ([-0.045, 0.0] if collide else [0.05, 0.01])), (0.03,), 700.0),
              bd.Body("box", tuple(c + [-0.12, 0.0]), (0.06, 0.04), 400.0, 0.3)]
    pos_b, owner, offset, surf, body0 = bd.place(bodies, dp, 3)
    for k, b in enumerate(bodies):
        rel = np.asarray(b.centre) - c
        body0[k, bd.V] = omega * np.array([-rel[1], rel[0]]) + ([[-0.3, 0.0], [0.1, 0.0]][k] if collide else [0.05, -0.03 * k])
        body0[k, bd.OMEGA] = omega + 3.0 * (1 - 2 * k)
    fluid = geometry.lattice(c - radius, c + radius, dp)
    keep = np.linalg.norm(fluid - c, axis=1) < radius
    for b in bodies:
        keep &= ~b.contains(fluid, 0.5 * dp)
    fluid = fluid[keep]
    n_f = len(fluid)
    bm = bd.BodyModel(len(bodies), len(pos_b), "linear", False, (), True)
    ph = Physics(dp=dp, gravity=False, bodies=bm, **dict(physics))
    spec = NeighborSpec(box=(box, box), cutoff=ph.cutoff, skin=0.3 * dp, periodic=False)
    model = make_model(ph, spec, n_fluid=n_f)
    pos = np.concatenate([fluid, pos_b])
    rel = fluid - c
    vel = np.zeros_like(pos)
    vel[:n_f] = omega * np.stack([-rel[:, 1], rel[:, 0]], -1) + 0.02 * np.random.default_rng(0).standard_normal(rel.shape)
    r = pos_b - body0[owner][:, bd.X]
    vel[n_f:] = body0[owner][:, bd.V] + body0[owner][:, bd.OMEGA][:, None] * np.stack([-r[:, 1], r[:, 0]], -1)
    c0 = 10.0
    p = SPHParams(**{"c0": c0, "g": 0.0, "alpha": 0.1, "dt": 0.25 * ph.h / (c0 + 1.0), **dict(params)}).astype(dtype)
    bc = bd.body_consts(bodies, owner, offset, surf, dp, stiffness=1e4, restitution=0.5, dtype=dtype)
    state = State(jnp.asarray(pos, dtype), jnp.asarray(vel, dtype), jnp.full(len(pos), 1000.0, dtype),
                  bodies=jnp.asarray(body0, dtype))
    consts = Consts(jnp.asarray(np.arange(len(pos)) < n_f), None, bc)
    return model, p, state, consts, n_f


def observer(n_f, dp):
    """Per step: the fluid's L (kg m^2/s per m), each body's L, the sum of the moduli of L's terms, the total
    linear momentum and the largest distance |x - C| along an axis of any particle (m), all about CENTRE."""
    def observe(s, p, c):
        m_f = p.rho0 * dp ** 2
        m_b, i_b = bd.masses(c.bodies)
        cc = jnp.asarray(CENTRE, s.pos.dtype)
        lf = m_f * bd.cross_r(s.pos[:n_f] - cc, s.vel[:n_f])
        b = s.bodies
        spin, orbit = i_b * b[:, bd.OMEGA], m_b * bd.cross_r(b[:, bd.X] - cc, b[:, bd.V])
        return {"fluid": jnp.sum(lf), "bodies": spin + orbit,
                "scale": jnp.sum(jnp.abs(lf)) + jnp.sum(jnp.abs(spin)) + jnp.sum(jnp.abs(orbit)),
                "momentum": m_f * jnp.sum(s.vel[:n_f], 0) + jnp.sum(m_b[:, None] * b[:, bd.V], 0),
                "r_max": jnp.max(jnp.abs(s.pos - cc))}
    return observe


def run(dtype=jnp.float32, n_steps=1000, dp=0.01, physics=(), params=(), collide=False):
    """Observables (float64 numpy) of the initial state and after each step, and n_fluid; the total L is
    obs["fluid"] + obs["bodies"].sum(1).  Raises RuntimeError when a neighbour was dropped or a flag raised."""
    model, p, state, consts, n_f = free_setup(dp, dtype, physics=physics, params=params, collide=collide)
    fn = nb.make(model.spec)
    nbrs = nb.grow(fn, state.pos, model.spec, nb.allocate(fn, state.pos, model.spec), factor=1.5)
    observe = observer(n_f, dp)

    @jax.jit
    def go(s, nb_):
        _, obs, health, nb_ = rollout(model, p, s, consts, nb_, n_steps, observe)
        first = observe(s, p, consts)
        return jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a[None], b]), first, obs), health, nb_
    obs, health, nbrs = go(state, nbrs)
    if bool(nbrs.did_buffer_overflow) or int(health.step) >= 0:
        raise RuntimeError(f"angular momentum run failed: overflow {bool(nbrs.did_buffer_overflow)}, "
                           f"flag at step {int(health.step)}")
    return jax.tree_util.tree_map(lambda x: np.asarray(x, np.float64), obs), n_f


def drift(obs):
    """(max |L - L_0| / |L_0|, the same / scale_0, the bodies' own change of L / |L_0|)."""
    L = obs["fluid"] + obs["bodies"].sum(1)
    d = np.abs(L - L[0]).max()
    lb = obs["bodies"].sum(1)
    return float(d / abs(L[0])), float(d / obs["scale"][0]), float(np.abs(lb - lb[0]).max() / abs(L[0]))


@contextlib.contextmanager
def without_contacts():
    """The bodies' DEM contacts switched off while inside (to show that a collision run has one)."""
    orig = bd.contact_forces

    def none(*args):
        force, torque = orig(*args)
        return 0.0 * force, 0.0 * torque
    bd.contact_forces = none
    try:
        yield
    finally:
        bd.contact_forces = orig


@contextlib.contextmanager
def perturbed(kind):
    """The bodies' fluid torque made wrong while inside: "sign" (-T), "none" (0), "arm" (lever arms x 1.1)."""
    orig = bd.body_sums

    def wrong(f, r, bc, n):
        if kind == "arm":
            return orig(f, 1.1 * r, bc, n)
        force, torque = orig(f, r, bc, n)
        return force, (-torque if kind == "sign" else 0.0 * torque)
    bd.body_sums = wrong
    try:
        yield
    finally:
        bd.body_sums = orig


def case(dtype, n_steps, dp, physics=(), params=(), collide=False):
    t = time.perf_counter()
    obs, n_f = run(dtype, n_steps, dp, physics, params, collide)
    rel_l, rel_scale, bodies = drift(obs)
    P = obs["momentum"]
    return dict(dtype=jnp.dtype(dtype).name, n_fluid=n_f, L0=float(obs["fluid"][0] + obs["bodies"][0].sum()),
                scale0=float(obs["scale"][0]), drift_rel_L=rel_l, drift_rel_scale=rel_scale,
                bodies_L_change_rel=bodies,
                momentum_drift_rel=float(np.abs(P - P[0]).max() / np.linalg.norm(P[0])),
                bodies_L_end=obs["bodies"][-1].tolist(), r_max=float(obs["r_max"].max()),
                wall_s=time.perf_counter() - t)


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--dp", type=float, default=0.01)
    ap.add_argument("--out", default=None)
    a = ap.parse_args(argv)
    runs = [case(jnp.float32, a.steps, a.dp)]
    with jax.enable_x64(True):
        runs.append(case(jnp.float64, a.steps, a.dp))
    wrong = {}
    for kind in ("sign", "none", "arm"):
        with perturbed(kind):
            wrong[kind] = case(jnp.float32, a.steps, a.dp)
    other = {}
    with jax.enable_x64(True):
        for name, ph, pa in VARIANTS:
            other[name] = dict(physics=dict(ph), params=dict(pa), **case(jnp.float64, a.steps, a.dp, ph, pa))
        other["collision"] = case(jnp.float64, a.steps, a.dp, collide=True)
        with without_contacts():
            other["collision_without_contacts"] = case(jnp.float64, a.steps, a.dp, collide=True)
    data = dict(case="angular_momentum_free_space", dp=a.dp, n_steps=a.steps, runs=runs, perturbed_float32=wrong,
                other_terms_float64=other)
    commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    data.update(command="PYTHONPATH=. python studies/bodies_angmom.py " + " ".join(sys.argv[1:] if argv is None else argv),
                date=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"), commit=commit,
                machine="AMD EPYC, 2 cores, shared")
    path = Path(a.out) if a.out else OUT / "bodies_angmom.json"
    path.write_text(json.dumps(data, indent=1))
    print(json.dumps(data, indent=1))


if __name__ == "__main__":
    main()
