"""Whole-run gradients: any ``SPHParams`` field (and the dam-break column height) through a complete scanned run.

Building blocks (all pure, so ``jax.grad``, ``jax.value_and_grad``, ``jax.jvp`` and ``jax.vmap`` compose):

- ``allocate_neighbors(setup, headroom)``: the neighbour list, sized on the host before jit (jax-md cannot
  allocate under a trace) with ``headroom`` x the initial capacity so the particles may cluster during the run.
- ``initial_state(setup, params, height=None)``: the dam-break start as a *jax function* of the column height
  and of rho0 / c0 / gamma (the scene builds its lattice in numpy): the fluid lattice's heights are scaled by
  ``height / H0`` and the density is the hydrostatic one of the EOS, recomputed with jnp.  Particle masses stay
  rho0 dp^2, so a changed height is a uniformly stretched column; at height = H0 it is the scene's start.
- ``with_theta(params, theta)``: ``SPHParams`` with the fields named in the dict ``theta`` replaced (any field;
  keep ``dt`` fixed while differentiating: the step count is static).
- ``run(setup, params, state0, nbrs, n_steps, observe, checkpoint, truncate)``: ``rollout`` of ``jaxsph.run``
  with reverse-mode memory options ``checkpoint = "auto" | "none" | "step" | "block" | "nested"`` (run.py;
  the default "auto" picks the fastest option whose estimated memory fits the budget, ``run.choose_checkpoint``)
  and, for long or
  chaotic horizons, ``truncate = K``: the run is cut into windows of K steps and ``lax.stop_gradient`` is applied
  to the carried state at every window boundary, so the backward pass through the dynamics stops after at most
  K steps (truncated back-propagation through time).  The forward values are unchanged.
- ``windowed_mse(sim, obs, window)``: a windowed loss: the squared misfit normalised per window of ``window``
  steps (each window weighs equally, so the late, chaotic part of a run cannot dominate the gradient).
- Observables: ``soft_front(setup, temperature)`` (a log-sum-exp surrogate of the non-smooth max(x) front),
  ``pressure_probe(setup, points)`` (kernel-weighted average of the fluid particles' pressures at fixed points).
- ``make_loss(...)``: a loss(theta) closure over one problem, for grad / jvp / vmap.
- ``value_and_grad(loss, mode, has_aux)``: the gradient by reverse mode (``jax.value_and_grad``) or by forward
  mode (one ``jax.jvp`` per parameter, all tangents in one ``vmap``, the primal computed once).  Forward mode
  stores nothing per step (memory of a plain run, no checkpointing needed) but costs ~2.2 forward runs per
  parameter; "auto" takes forward mode up to ``FORWARD_MAX_PARAMS`` parameters (``SMALL_FORWARD_MAX_PARAMS``
  in small scenes, ``gradient_mode``).  Both give the derivative of the same function (truncation's
  ``stop_gradient`` included).

Memory (``python -m jaxsph.gradients memory --checkpoint step ...`` measures one option in its own process; the
study ``studies/calibrate_eos.py memory`` writes the table ``studies/results/gradient_memory.json``).
"""

from __future__ import annotations

import math
from typing import Callable, Optional

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from jaxsph import eos
from jaxsph import neighbors as nb
from jaxsph.kernels import get_kernel
from jaxsph.params import SPHParams
from jaxsph.run import CHECKPOINTS, Health, healthy, rollout
from jaxsph.sph.state import State

# ----------------------------------------------------------------------------------------------- set-up pieces

def allocate_neighbors(setup, headroom: float = 1.5, state0=None, probe_steps: int = 0, probe_params=None):
    """Host-side neighbour list for ``setup`` with ``headroom`` x the initial per-particle capacity, or, with
    ``probe_steps``, ``headroom`` x the largest capacity that plain runs of that many steps needed (``simulate``,
    which grows its list on overflow; one run per SPHParams in ``probe_params``, default the setup's).  A
    differentiable run cannot grow its list, and every slot costs time: the 2 000-step, 10 k-particle dam break
    needs 36 slots (30 at the start), a 1 703-step 416-particle one 30, where twice the initial capacity is 60."""
    fn = nb.make(setup.model.spec)
    start = setup.state0 if state0 is None else state0
    pos = start.pos
    if probe_steps:
        from jaxsph.run import simulate
        need = max(simulate(setup.model, p, start, setup.consts, int(probe_steps), progress=False).capacity
                   for p in (probe_params or [setup.params]))
        return nb.allocate(fn, pos, setup.model.spec, capacity=min(int(math.ceil(headroom * need)), pos.shape[0] - 1))
    nbrs = nb.allocate(fn, pos, setup.model.spec)
    if headroom > 1.0:
        nbrs = nb.grow(fn, pos, setup.model.spec, nbrs, factor=headroom)
    return nbrs


def with_theta(params: SPHParams, theta: dict) -> SPHParams:
    """``params`` with the SPHParams fields in ``theta`` replaced (other keys, e.g. "height", are ignored)."""
    fields = {k: v for k, v in theta.items() if k in SPHParams._fields}
    return params._replace(**{k: jnp.asarray(v, jnp.asarray(params.c0).dtype) for k, v in fields.items()})


def initial_state(setup, params: SPHParams, height=None) -> State:
    """Dam-break start as a jax function of the column ``height`` (m; None: the scene's H) and of the EOS
    constants in ``params`` (hydrostatic density rho(rho0 g depth)); walls keep rho = rho0."""
    meta = setup.meta
    fluid = setup.consts.is_fluid
    pos = setup.state0.pos
    y0 = float(meta["origin"][1])
    H0 = float(meta["H"])
    dtype = pos.dtype
    if height is None:
        height = jnp.asarray(H0, dtype)
    scale = jnp.asarray(height, dtype) / H0
    y_rel = pos[:, 1] - y0
    y_new = jnp.where(fluid, y0 + y_rel * scale, pos[:, 1])
    pos = pos.at[:, 1].set(y_new)
    depth = jnp.where(fluid, height - y_rel * scale, 0.0)
    rho = eos.density(setup.model.physics.eos, params.rho0 * params.g * depth, params)
    rho = jnp.where(fluid, rho, params.rho0)
    if setup.state0.rho is None:
        rho = None
    return State(pos, jnp.zeros_like(setup.state0.vel), rho)


def _merge_health(a: Health, b: Health) -> Health:
    first = (a.step < 0) & (b.step >= 0)
    return Health(a.flags | b.flags, jnp.where(first, b.step, a.step), jnp.where(first, b.particle, a.particle),
                  jnp.where(first, b.first_flags, a.first_flags), jnp.maximum(a.crossings, b.crossings))


def run(setup, params: SPHParams, state0: State, nbrs, n_steps: int, observe: Optional[Callable] = None,
        checkpoint: str = "auto", chunk: Optional[int] = None, truncate: Optional[int] = None,
        memory_budget_gb: Optional[float] = None):
    """(final state, observables stacked over steps, health, nbrs) of ``n_steps`` (static) steps.

    ``truncate = K``: windows of K steps with ``lax.stop_gradient`` on the carry (state and neighbour list) at
    each window boundary: gradients flow back through at most K steps of dynamics (the parameters still enter
    every window directly).  ``checkpoint`` applies inside each window; "auto" is resolved once for the whole
    horizon (reverse mode keeps every window's residuals).  Under ``vmap`` the estimate is per member: pass
    ``memory_budget_gb`` = budget / batch size.
    """
    m = setup.model
    if checkpoint not in CHECKPOINTS:
        raise ValueError(f"checkpoint: unknown '{checkpoint}', allowed: {', '.join(CHECKPOINTS)}")
    if checkpoint == "auto":
        from jaxsph.run import choose_checkpoint
        checkpoint, auto_chunk, _ = choose_checkpoint(m, params, state0, setup.consts, nbrs, n_steps, observe,
                                                      memory_budget_gb)
        chunk = chunk or auto_chunk
    if truncate and chunk:
        chunk = min(chunk, int(truncate))
    if not truncate or truncate >= n_steps:
        return rollout(m, params, state0, setup.consts, nbrs, n_steps, observe, checkpoint, chunk)
    K = int(truncate)
    n_win, rest = divmod(n_steps, K)

    def window(carry, _, length=K):
        state, nb_, h = carry
        state = jax.tree_util.tree_map(lax.stop_gradient, state)
        s, obs, h2, nb2 = rollout(m, params, state, setup.consts, nb_, length, observe, checkpoint, chunk)
        # health.step counts from the window start: shift to global steps
        return (s, nb2, h2), (obs, h2)

    def merge(hs, offset0):
        hit = hs.step >= 0
        i = jnp.argmax(hit)
        anyhit = jnp.any(hit)
        step = jnp.where(anyhit, hs.step[i] + offset0 + i * K, -1).astype(jnp.int32)
        return Health(lax.reduce(hs.flags, jnp.int32(0), lax.bitwise_or, (0,)), step,
                      jnp.where(anyhit, hs.particle[i], -1), jnp.where(anyhit, hs.first_flags[i], 0),
                      jnp.max(hs.crossings))

    (s, nb_, _), (obs, hs) = lax.scan(window, (state0, nbrs, healthy()), None, length=n_win)
    obs = jax.tree_util.tree_map(lambda x: x.reshape((-1,) + x.shape[2:]), obs)
    health = merge(hs, 0)
    if rest:
        (s, nb_, h2), (obs2, _) = window((s, nb_, healthy()), None, length=rest)
        h2 = h2._replace(step=jnp.where(h2.step >= 0, h2.step + n_win * K, h2.step))
        health = _merge_health(health, h2)
        obs = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b]), obs, obs2)
    return s, obs, health, nb_


# ------------------------------------------------------------------------------------------------ observables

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


def pressure_probe(setup, points):
    """SPH-interpolated pressure (Pa) at fixed ``points`` (P, dim) in scene coordinates (m, relative to the
    tank's inner corner): sum_j W(|x - x_j|) P_j / sum_j W(|x - x_j|) over fluid particles, 0 where no fluid
    particle is within the kernel support."""
    ph = setup.model.physics
    kern = get_kernel(ph.kernel)
    pts = jnp.asarray(np.asarray(points, float) + np.asarray(setup.meta["origin"])[None, :],
                      setup.state0.pos.dtype)
    fluid = setup.consts.is_fluid
    h, dim = ph.h, ph.dim

    def probe(state, params):
        rho = state.rho if state.rho is not None else jnp.full(fluid.shape, params.rho0)
        prs = eos.pressure(ph.eos, rho, params)
        d = pts[:, None, :] - state.pos[None, :, :]
        r = jnp.sqrt(jnp.sum(d * d, -1) + 1e-30)
        w = jnp.where(fluid[None, :], kern.w(r, h, dim), 0.0)
        ws = jnp.sum(w, 1)
        return jnp.sum(w * prs[None, :], 1) / jnp.where(ws > 0, ws, 1.0) * (ws > 0)
    return probe


def observer(setup, probes=None, front_temperature=None):
    """observe(state, params, consts) -> {"front": (), "pressure": (P,)} for ``rollout``."""
    front = soft_front(setup, front_temperature)
    probe = pressure_probe(setup, probes) if probes is not None else None

    def observe(state, params, consts):
        out = {"front": front(state)}
        if probe is not None:
            out["pressure"] = probe(state, params)
        return out
    return observe


def windowed_mse(sim, obs, window: Optional[int] = None, scale=1.0):
    """Mean squared misfit over steps (axis 0); with ``window`` the mean of per-window means (equal weights)."""
    r = (sim - obs) / scale
    r2 = jnp.reshape(r * r, (r.shape[0], -1)).mean(-1)
    if not window or window >= r.shape[0]:
        return r2.mean()
    n = (r.shape[0] // window) * window
    return r2[:n].reshape(-1, window).mean(-1).mean()


# ----------------------------------------------------------------------------------------------- loss closures

def make_loss(setup, n_steps: int, loss_of_obs: Callable, observe: Callable, nbrs=None,
              checkpoint: str = "auto", truncate: Optional[int] = None, chunk: Optional[int] = None,
              base_params: Optional[SPHParams] = None, with_aux: bool = False,
              memory_budget_gb: Optional[float] = None):
    """loss(theta: dict) for one problem: theta holds SPHParams fields and/or "height" (m); the start is
    ``initial_state`` at that height and EOS.  ``loss_of_obs(obs, state) -> scalar``.  With ``with_aux`` the
    closure returns (loss, (obs, health, overflow)) (for ``has_aux=True``); without it, a run that overflowed
    its neighbour list (``nbrs`` too small for the run: neighbours were dropped) returns a NaN loss, and its
    derivatives are NaN too."""
    nbrs = allocate_neighbors(setup) if nbrs is None else nbrs
    base = setup.params if base_params is None else base_params

    def loss(theta):
        p = with_theta(base, theta)
        s0 = initial_state(setup, p, theta.get("height"))
        s, obs, health, nb_ = run(setup, p, s0, nbrs, n_steps, observe, checkpoint, chunk, truncate,
                                  memory_budget_gb)
        val = loss_of_obs(obs, s)
        overflow = jnp.any(nb_.did_buffer_overflow)
        if with_aux:
            return val, (obs, health, overflow)
        return jnp.where(overflow, jnp.nan, 1.0).astype(val.dtype) * val  # neighbours dropped: NaN value and gradient
    return loss


GRADIENT_MODES = ("auto", "reverse", "forward")
# "auto" takes forward mode up to this many parameters.  Measured (10 k particles x 2 000 steps, c0 and alpha, one
# process): two tangents 24.1-25.0 s against reverse mode with per-step checkpointing 24.1-25.9 s (peak memory in
# the README's table: 1.0 against 3.2 GB); each tangent costs about 2.2 forward runs, so at this size a third
# would lose (3 constants, 300 steps: forward mode 4.45 s, reverse 3.01 s).
FORWARD_MAX_PARAMS = 2
# Small scenes: forward mode measured faster for more parameters (the cause was not measured apart; dam
# break, four EOS constants, fastest of 2-3): 416 particles (float64, calibration twin) 0.29 vs 0.89 s, 1 040 (500
# steps, float32) 0.81 vs 1.39 s, 3 056 (500 steps) 2.23 vs 1.71 s: "auto" takes forward mode up to
# SMALL_FORWARD_MAX_PARAMS parameters at up to SMALL_PARTICLES particles.
SMALL_PARTICLES = 2_000
SMALL_FORWARD_MAX_PARAMS = 4


def gradient_mode(mode: str, n_params: int, n_particles: Optional[int] = None) -> str:
    """"reverse" or "forward" for ``mode`` in GRADIENT_MODES, ``n_params`` scalar parameters and (if known) a
    scene of ``n_particles`` particles."""
    if mode not in GRADIENT_MODES:
        raise ValueError(f"gradient: unknown '{mode}', allowed: {', '.join(GRADIENT_MODES)}")
    if mode == "auto":
        small = n_particles is not None and n_particles <= SMALL_PARTICLES
        return "forward" if n_params <= (SMALL_FORWARD_MAX_PARAMS if small else FORWARD_MAX_PARAMS) else "reverse"
    return mode


def value_and_grad(f: Callable, mode: str = "auto", has_aux: bool = False,
                   n_particles: Optional[int] = None) -> Callable:
    """Like ``jax.value_and_grad(f, has_aux=has_aux)`` for f(theta: pytree of arrays) -> scalar, with the
    derivative taken in ``mode``: "reverse", "forward" (d f / d theta_k = jvp of f along the k-th unit vector,
    all k in one vmap) or "auto" (``gradient_mode``: forward up to ``FORWARD_MAX_PARAMS`` scalars, or
    ``SMALL_FORWARD_MAX_PARAMS`` for a scene of at most ``SMALL_PARTICLES`` ``n_particles``)."""
    from jax.flatten_util import ravel_pytree

    def vg(theta):
        flat, unravel = ravel_pytree(theta)
        if gradient_mode(mode, flat.size, n_particles) == "reverse":
            return jax.value_and_grad(f, has_aux=has_aux)(theta)

        def f_flat(x):
            out = f(unravel(x))
            return out if has_aux else (out, ())

        def along(t):
            return jax.jvp(f_flat, (flat,), (t,), has_aux=True)

        val, dval, aux = jax.vmap(along, out_axes=(None, 0, None))(jnp.eye(flat.size, dtype=flat.dtype))
        grad = unravel(dval.astype(flat.dtype))
        return ((val, aux) if has_aux else val), grad
    return vg


def central_fd(f: Callable, theta: dict, key: str, rel_step: float = 1e-5):
    """Central finite difference d f / d theta[key] with step rel_step * |theta[key]|."""
    x = float(theta[key])
    h = rel_step * abs(x) if x != 0 else rel_step
    tp, tm = dict(theta), dict(theta)
    tp[key], tm[key] = x + h, x - h
    return (float(f(tp)) - float(f(tm))) / (2 * h)


# ------------------------------------------------------------------------------------- memory / time benchmark

def _rss_mb() -> float:
    import resource
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def benchmark(checkpoint: str, dp_frac: float, n_steps: int, mode: str = "both", dtype: str = "float32",
              gradient: str = "reverse", params: tuple = ("c0", "alpha"), repeats: int = 1) -> dict:
    """Forward and gradient time and this process's peak RSS for a dam break with dp = a / dp_frac (run it in a
    fresh process per option: peak RSS is per process).  ``gradient``: "reverse" (with ``checkpoint``) or
    "forward" (jvp per parameter; ``checkpoint`` is then ignored: nothing is stored per step)."""
    import time

    from jaxsph.config import override
    from jaxsph.scenes import dam_break

    cfg = override(dam_break.DamBreakConfig(), {"dp": 0.05715 / dp_frac, "dtype": dtype})
    setup = dam_break.build(cfg)
    nbrs = allocate_neighbors(setup, 1.5)
    obs_fn = observer(setup, probes=[[0.0 + 0.5 * cfg.dp, 0.2 * setup.meta["H"]]])

    def loss_of_obs(obs, s):
        return jnp.mean(obs["front"]) + 1e-4 * jnp.mean(obs["pressure"])

    if gradient == "forward":
        checkpoint = "none"
    loss = make_loss(setup, n_steps, loss_of_obs, obs_fn, nbrs=nbrs, checkpoint=checkpoint)
    theta = {k: getattr(setup.params, k) for k in params}
    out = dict(gradient=gradient, params=list(params), checkpoint=checkpoint,
               n_particles=int(setup.state0.pos.shape[0]), n_fluid=setup.meta["n_fluid"],
               n_steps=n_steps, dtype=dtype, neighbor_capacity=int(nbrs.max_occupancy))
    from jaxsph.run import checkpoint_costs, choose_checkpoint, reverse_memory
    cb, sb = reverse_memory(setup.model, setup.params, setup.state0, setup.consts, nbrs, obs_fn)
    out["estimate_mb"] = dict(carry=cb / 2**20, step_residuals=sb / 2**20,
                              options={k: v["bytes"] / 2**20 for k, v in checkpoint_costs(n_steps, cb, sb).items()})
    if checkpoint == "auto":
        out["auto_choice"] = choose_checkpoint(setup.model, setup.params, setup.state0, setup.consts, nbrs, n_steps,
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
        g = jax.jit(value_and_grad(loss, mode=gradient))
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
        fp = jax.jit(make_loss(setup, n_steps, loss_of_obs, obs_fn, nbrs=nbrs, checkpoint="none"))
        fp(theta).block_until_ready()
        ts = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            fp(theta).block_until_ready()
            ts.append(time.perf_counter() - t0)
        out["plain_forward_s"] = min(ts)
        out["grad_over_plain_forward"] = out["grad_s"] / out["plain_forward_s"]
    return out


def _main(argv=None):
    import argparse
    import json
    ap = argparse.ArgumentParser(prog="python -m jaxsph.gradients")
    sub = ap.add_subparsers(dest="cmd", required=True)
    m = sub.add_parser("memory", help="time and peak RSS of one checkpoint option (one process per option)")
    m.add_argument("--checkpoint", choices=CHECKPOINTS, default="nested")
    m.add_argument("--dp-frac", type=float, default=25.0, help="dp = a / dp_frac")
    m.add_argument("--steps", type=int, default=2000)
    m.add_argument("--mode", choices=("both", "forward", "grad"), default="both")
    m.add_argument("--dtype", default="float32")
    m.add_argument("--gradient", choices=("reverse", "forward"), default="reverse")
    m.add_argument("--params", default="c0,alpha", help="comma-separated SPHParams fields to differentiate")
    m.add_argument("--repeats", type=int, default=1, help="timed runs (the fastest is reported; gradient: one fewer)")
    a = ap.parse_args(argv)
    if a.dtype == "float64":  # a command line: switch x64 on before any array (the library only refuses)
        from jaxsph import enable_x64
        enable_x64()
    print(json.dumps(benchmark(a.checkpoint, a.dp_frac, a.steps, a.mode, a.dtype, a.gradient,
                               tuple(a.params.split(",")), a.repeats)))


if __name__ == "__main__":
    _main()
