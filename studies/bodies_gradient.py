"""Derivatives of the dam break with debris by autodiff against central finite differences (float64).

``density`` (default): d(run-out)/d(block density), a vmapped batch over the density in one compiled program
and the derivative over a short horizon; writes studies/results/bodies_gradient.json.

``restitution``: d(run-out of the second block)/d(restitution coefficient e) of two blocks one dp apart, the
first pushed by the surge into the second (the block-block contact, and the floor contacts, see e): the
forward-mode derivative (jvp of the whole run) of the run-out at every step against central FD at two steps
(eps = 1e-4 and eps/10) over a horizon scan; the horizon is the longest time at which the two FD estimates agree
within 2 % and the AD is within 5 % of the FD; reverse mode (grad) checked at that horizon.  The run-out is
piecewise smooth in e (contact points touch and leave the floor, the calibrated damping interpolates a table),
so a coarse FD (``coarse_eps`` = 0.01, also recorded) averages over its kinks and differs from both.  Writes
studies/results/bodies_gradient_restitution.json.

    PYTHONPATH=. python studies/bodies_gradient.py [density] [--dp 0.02] [--t-end 0.25]
    PYTHONPATH=. python studies/bodies_gradient.py restitution [--dp 0.02] [--t-end 0.6] [--horizons 12]
"""

from __future__ import annotations

import argparse
import datetime
import json
import subprocess
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import jaxsph
from jaxsph import neighbors as nb
from jaxsph.run.pure import rollout
from jaxsph.scenes import dam_break_debris as dbd
from jaxsph.sph import bodies as bd

OUT = Path(__file__).resolve().parent / "results"


def runout_fn(setup, nbrs):
    """f(rho_b) -> mean run-out (m) of the blocks at the end, all blocks of density rho_b."""
    x0 = jnp.asarray([b["centre"][0] for b in setup.meta["bodies"]], setup.state0.pos.dtype)

    def f(rho_b):
        bc = setup.consts.bodies
        cs = setup.consts._replace(bodies=bc._replace(rho=jnp.full_like(bc.rho, rho_b)))
        st, _, health, nb_out = rollout(setup.model, setup.params, setup.state0, cs, nbrs, setup.n_steps)
        return jnp.mean(st.bodies[:, bd.X][:, 0] - x0), (health.step, nb_out.did_buffer_overflow)
    return f


def compute(dp=0.02, t_end=0.25, eps=5.0):
    """The batch over four densities and AD against central FD (step ``eps`` kg/m^3) at 1200 kg/m^3 (float64;
    needs x64 on)."""
    cfg = dbd.DamBreakDebrisConfig(dp=dp, t_end=t_end, dtype="float64", n_blocks=2, block_x=0.25,
                                   block_density=1200.0)
    setup = dbd.build(cfg)
    fn = nb.make(setup.model.spec)
    nbrs = nb.grow(fn, setup.state0.pos, setup.model.spec, nb.allocate(fn, setup.state0.pos, setup.model.spec),
                   factor=2.0)
    f = runout_fn(setup, nbrs)
    rhos = jnp.asarray([900.0, 1200.0, 1500.0, 2000.0])
    batch = jax.jit(jax.vmap(lambda r: f(r)))
    t0 = time.perf_counter()
    runs, (hstep, over) = batch(rhos)
    runs.block_until_ready()
    t_batch = time.perf_counter() - t0
    assert not bool(jnp.any(over)) and bool(jnp.all(hstep < 0))
    vg = jax.jit(jax.value_and_grad(lambda r: f(r)[0]))
    t0 = time.perf_counter()
    val, ad = vg(jnp.asarray(1200.0))
    t_grad = time.perf_counter() - t0
    fj = jax.jit(lambda r: f(r)[0])
    fd = (fj(1200.0 + eps) - fj(1200.0 - eps)) / (2 * eps)
    return dict(dp=dp, t_end=t_end, n_steps=setup.n_steps, n_particles=int(setup.state0.pos.shape[0]),
                densities=rhos.tolist(), runout_batch=np.asarray(runs).tolist(), runout_at_1200=float(val),
                d_runout_d_density_ad=float(ad), d_runout_d_density_fd=float(fd), fd_eps=eps,
                relative_difference=float(abs(ad - fd) / abs(fd)), batch_wall_s_with_compile=t_batch,
                grad_wall_s_with_compile=t_grad, dtype="float64")


def restitution_setup(dp=0.02, t_end=0.5, e=0.3):
    """Two blocks 5 cm, 1200 kg/m^3, mu 0.4, one dp apart from x = 0.25 m, restitution ``e`` (float64)."""
    cfg = dbd.DamBreakDebrisConfig(dp=dp, t_end=t_end, dtype="float64", n_blocks=2, block_x=0.25,
                                   block_density=1200.0, block_gap=dp, restitution=e)
    return dbd.build(cfg)


def restitution_series_fn(setup, nbrs, n_steps=None, remat="none"):
    """f(e) -> (run-out (n_steps, B) m of every block after every step, (first flagged step, overflow))."""
    n_steps = setup.n_steps if n_steps is None else n_steps
    x0 = jnp.asarray([b["centre"][0] for b in setup.meta["bodies"]], setup.state0.pos.dtype)

    def observe(state, p, consts):
        return state.bodies[:, bd.X][:, 0] - x0

    def f(e):
        bc = setup.consts.bodies
        cs = setup.consts._replace(bodies=bc._replace(restitution=jnp.asarray(e, bc.restitution.dtype)))
        _, obs, health, nb_out = rollout(setup.model, setup.params, setup.state0, cs, nbrs, n_steps, observe,
                                         remat=remat)
        return obs, (health.step, nb_out.did_buffer_overflow)
    return f


def compute_restitution(dp=0.02, t_end=0.5, e=0.3, eps=1e-4, n_horizons=10, coarse_eps=0.01):
    """The horizon scan of d(run-out of block 1)/de (module doc); needs x64 on."""
    setup = restitution_setup(dp, t_end, e)
    fn = nb.make(setup.model.spec)
    nbrs = nb.grow(fn, setup.state0.pos, setup.model.spec, nb.allocate(fn, setup.state0.pos, setup.model.spec),
                   factor=2.0)
    f = restitution_series_fn(setup, nbrs)
    fj = jax.jit(f)
    t0 = time.perf_counter()
    base, (hstep, over) = fj(e)
    assert not bool(over) and int(hstep) < 0, "the base run overflowed or flagged"
    t_fwd = time.perf_counter() - t0
    t0 = time.perf_counter()
    (_, tan) = jax.jit(lambda x: jax.jvp(lambda y: f(y)[0], (x,), (jnp.ones_like(x),)))(jnp.asarray(e))
    t_jvp = time.perf_counter() - t0
    fd = {}
    for h in (eps, 0.1 * eps, coarse_eps):
        hi, lo = fj(e + h)[0], fj(e - h)[0]
        fd[h] = (hi - lo) / (2 * h)
    dt = float(setup.params.dt)
    n = setup.n_steps
    ks = np.unique(np.linspace(n / n_horizons, n, n_horizons).round().astype(int) - 1)
    block = 1
    rows = []
    for k in ks:
        ad, f1, f2 = float(tan[k, block]), float(fd[eps][k, block]), float(fd[0.1 * eps][k, block])
        rows.append(dict(t=(k + 1) * dt, step=int(k + 1), runout=float(base[k, block]), ad=ad, fd_eps=f1,
                         fd_tenth_eps=f2, fd_coarse=float(fd[coarse_eps][k, block]),
                         fd_spread=abs(f1 - f2) / max(abs(f2), 1e-300), ad_vs_fd=abs(ad - f1) / max(abs(f1), 1e-300)))
    for r in rows:  # the block has not moved yet: e has no effect (both zero to round-off)
        r["no_effect"] = abs(r["fd_eps"]) < 1e-9 and abs(r["ad"]) < 1e-9
    good = [r for r in rows if not r["no_effect"] and r["fd_spread"] < 0.02 and r["ad_vs_fd"] < 0.05]
    # the horizon: the last time of the leading run of good rows (a later agreement after a failure is chance)
    horizon = None
    for r in rows:
        if r["no_effect"]:
            continue
        if r["fd_spread"] < 0.02 and r["ad_vs_fd"] < 0.05:
            horizon = r
        else:
            break
    # contact of the two blocks: the gap between their faces (m) along the run
    s = setup.meta["block_size"]
    gap = base[:, 1] - base[:, 0] + dp  # centre distance - block size; starts at dp
    touch = np.flatnonzero(np.asarray(gap) < 1e-3 * dp)
    out = dict(parameter="restitution", dp=dp, t_end=t_end, dt=dt, n_steps=n,
               n_particles=int(setup.state0.pos.shape[0]), block_size=s, block_gap=dp, block_density=1200.0,
               friction=0.4, restitution=e, fd_eps=eps, fd_tenth_eps=0.1 * eps, fd_coarse_eps=coarse_eps,
               observed="run-out of the second (downstream) block, m",
               first_block_contact_t=float((touch[0] + 1) * dt) if touch.size else None,
               rows=rows, n_good=len(good), horizon=horizon,
               forward_wall_s_with_compile=t_fwd, jvp_wall_s_with_compile=t_jvp, dtype="float64")
    if horizon is not None:
        kh = horizon["step"]
        g = restitution_series_fn(setup, nbrs, kh, remat="step")  # reverse mode: one stored carry per step
        t0 = time.perf_counter()
        val, grad = jax.jit(jax.value_and_grad(lambda x: g(x)[0][-1, block]))(jnp.asarray(e))
        out.update(grad_at_horizon=float(grad), grad_vs_fd=abs(float(grad) - horizon["fd_eps"])
                   / abs(horizon["fd_eps"]), grad_wall_s_with_compile=time.perf_counter() - t0,
                   runout_at_horizon_check=float(val))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("which", nargs="?", default="density", choices=("density", "restitution"))
    ap.add_argument("--dp", type=float, default=0.02)
    ap.add_argument("--t-end", type=float, default=None)
    ap.add_argument("--eps", type=float, default=None)
    ap.add_argument("--horizons", type=int, default=12, help="restitution: times of the horizon scan")
    a = ap.parse_args(argv)
    jaxsph.enable_x64()
    if a.which == "restitution":
        data = compute_restitution(a.dp, a.t_end or 0.5, eps=a.eps or 1e-4, n_horizons=a.horizons)
        name = "bodies_gradient_restitution.json"
    else:
        data = compute(a.dp, a.t_end or 0.25, a.eps or 5.0)
        name = "bodies_gradient.json"
    commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    data.update(command="PYTHONPATH=. python studies/bodies_gradient.py " + " ".join(sys.argv[1:] if argv is None else argv),
                date=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"), commit=commit,
                machine="AMD EPYC, 2 cores, shared")
    (OUT / name).write_text(json.dumps(data, indent=1))
    print(json.dumps(data, indent=1))


if __name__ == "__main__":
    main()
