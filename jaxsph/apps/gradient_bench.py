"""Gradient memory and time benchmark: forward and gradient time and this process's peak RSS for a dam break,
one rematerialisation option per process (``python -m jaxsph.apps.gradient_bench memory --remat step ...``;
``studies/calibrate_eos.py memory`` runs the table)."""

from __future__ import annotations

import argparse
import json
import resource
import time

import jax
import jax.numpy as jnp

from jaxsph import enable_x64
from jaxsph import gradients as G
from jaxsph.config import override
from jaxsph.run import REMAT_POLICIES, choose_remat, remat_costs, reverse_memory
from jaxsph.scenes import dam_break


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def benchmark(remat: str, dp_frac: float, n_steps: int, mode: str = "both", dtype: str = "float32",
              gradient: str = "reverse", params: tuple = ("c0", "alpha"), repeats: int = 1) -> dict:
    """Forward and gradient time and this process's peak RSS for a dam break with dp = a / dp_frac (run it in a
    fresh process per option: peak RSS is per process).  ``gradient``: "reverse" (with ``remat``) or
    "forward" (jvp per parameter; ``remat`` is then ignored: nothing is stored per step)."""
    cfg = override(dam_break.DamBreakConfig(), {"dp": 0.05715 / dp_frac, "dtype": dtype})
    setup = dam_break.build(cfg)
    nbrs = G.allocate_neighbors(setup, 1.5)
    obs_fn = dam_break.probe_observer(setup, probes=[[0.0 + 0.5 * cfg.dp, 0.2 * setup.meta["H"]]])

    def loss_of_obs(obs, s):
        return jnp.mean(obs["front"]) + 1e-4 * jnp.mean(obs["pressure"])

    if gradient == "forward":
        remat = "none"
    start = dam_break.column_state_fn(setup)
    loss = G.make_loss(setup, n_steps, loss_of_obs, obs_fn, nbrs=nbrs, initial_state=start, remat=remat)
    theta = {k: getattr(setup.params, k) for k in params}
    out = dict(gradient=gradient, params=list(params), remat=remat,
               n_particles=int(setup.state0.pos.shape[0]), n_fluid=setup.meta["n_fluid"],
               n_steps=n_steps, dtype=dtype, neighbor_capacity=int(nbrs.max_occupancy))
    cb, sb = reverse_memory(setup.model, setup.params, setup.state0, setup.consts, nbrs, obs_fn)
    out["estimate_mb"] = dict(carry=cb / 2**20, step_residuals=sb / 2**20,
                              options={k: v["bytes"] / 2**20 for k, v in remat_costs(n_steps, cb, sb).items()})
    if remat == "auto":
        out["auto_choice"] = choose_remat(setup.model, setup.params, setup.state0, setup.consts, nbrs, n_steps,
                                               obs_fn)[:2]
    rss0 = _rss_mb()
    if mode in ("both", "forward"):
        f = jax.jit(loss)
        t0 = time.perf_counter()
        f(theta).block_until_ready()
        out["forward_compile_and_run_s"] = time.perf_counter() - t0
        ts = []
        for _ in range(repeats):  # the fastest of a few: run times of one program vary by +-25 % here
            t0 = time.perf_counter()
            v = f(theta).block_until_ready()
            ts.append(time.perf_counter() - t0)
        out["forward_s"] = min(ts)
        out["loss"] = float(v)
        out["rss_after_forward_mb"] = _rss_mb()
    if mode in ("both", "grad"):
        g = jax.jit(G.value_and_grad(loss, mode=gradient))
        t0 = time.perf_counter()
        jax.block_until_ready(g(theta))
        out["grad_compile_and_run_s"] = time.perf_counter() - t0
        ts = []
        for _ in range(max(1, repeats - 1)):
            t0 = time.perf_counter()
            v, gr = jax.block_until_ready(g(theta))
            ts.append(time.perf_counter() - t0)
        out["grad_s"] = min(ts)
        out["grad"] = {k: float(x) for k, x in gr.items()}
    out["rss_start_mb"] = rss0
    out["peak_rss_mb"] = _rss_mb()
    if "forward_s" in out and "grad_s" in out:
        out["grad_over_forward"] = out["grad_s"] / out["forward_s"]
        # the same loss without checkpointing, forward only: the cost of the plain run
        fp = jax.jit(G.make_loss(setup, n_steps, loss_of_obs, obs_fn, nbrs=nbrs, initial_state=start, remat="none"))
        fp(theta).block_until_ready()
        ts = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            fp(theta).block_until_ready()
            ts.append(time.perf_counter() - t0)
        out["plain_forward_s"] = min(ts)
        out["grad_over_plain_forward"] = out["grad_s"] / out["plain_forward_s"]
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m jaxsph.apps.gradient_bench")
    sub = ap.add_subparsers(dest="cmd", required=True)
    m = sub.add_parser("memory", help="time and peak RSS of one remat option (one process per option)")
    m.add_argument("--remat", choices=REMAT_POLICIES, default="nested")
    m.add_argument("--dp-frac", type=float, default=25.0, help="dp = a / dp_frac")
    m.add_argument("--steps", type=int, default=2000)
    m.add_argument("--mode", choices=("both", "forward", "grad"), default="both")
    m.add_argument("--dtype", default="float32")
    m.add_argument("--gradient", choices=("reverse", "forward"), default="reverse")
    m.add_argument("--params", default="c0,alpha", help="comma-separated SPHParams fields to differentiate")
    m.add_argument("--repeats", type=int, default=1, help="timed runs (the fastest is reported; gradient: one fewer)")
    a = ap.parse_args(argv)
    if a.dtype == "float64":  # a command line: switch x64 on before any array (the library only refuses)
        enable_x64()
    print(json.dumps(benchmark(a.remat, a.dp_frac, a.steps, a.mode, a.dtype, a.gradient,
                               tuple(a.params.split(",")), a.repeats)))


if __name__ == "__main__":
    main()
