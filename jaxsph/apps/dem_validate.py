"""DEM checks for the CLI: ``validate_dem_impact``, ``sweep_dem_bounce``, ``run_dem_pile``, ``bench_dem``.

Each returns a JSON-ready dict.  ``overrides`` are ``{key: string}`` applied with ``jaxsph.config.override``
(``ConfigError`` on a bad key or value).
"""

from __future__ import annotations

import time
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxsph import neighbors as nb
from jaxsph.config import override, to_dict
from jaxsph.dem.step import Consts, DEMParams, DEMPhysics, contact_duration, initial_state, make_model
from jaxsph.flags import describe
from jaxsph.io import animate_particles
from jaxsph.io.frames import read_frames
from jaxsph.io.plots import plot_particles
from jaxsph.neighbors import NeighborSpec
from jaxsph.run import RunDir, batched_rollout, rollout, simulate
from jaxsph.run.rundir import RESTART_FILE
from jaxsph.scenes import dem_bounce as db
from jaxsph.scenes import dem_impact as di
from jaxsph.scenes import dem_pile as dp
from jaxsph.sharding import mesh_for, n_devices, shard_batch, unpad
from jaxsph.config import ConfigError

RESTITUTIONS = (0.2, 0.4, 0.6, 0.8, 0.98)
# bench_dem's particle-steps/s targets at 10 k particles (issue 22: 3-D with friction 2e6, 2-D with friction 5e6;
# issue 8: 3e6 without friction)
BENCH_TARGETS = {(3, True): 2e6, (2, True): 5e6}
# the bench rows with the tangential law on a contact list (``DEMPhysics.contact_list``, contacts per particle):
# the bench packing reaches 0.99 contacts per particle in 3-D within its 200 steps
BENCH_CONTACT_LIST = 1.2


def _stack(tree, n):
    return jax.tree_util.tree_map(lambda x: jnp.stack([x] * n), tree)


def same_start_nbrs(spec, pos0, n):
    """One neighbour list allocated at ``pos0`` (N, dim), stacked n times (members that share the start)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fn = nb.make(spec)
        return _stack(nb.allocate(fn, pos0, spec), n)


def batched_runner(model, params, state0, consts, n_steps, observe=None):
    """(compiled run(params, state0, consts, nbrs) -> rollout outputs, nbrs, compile_time_s) for a batch whose
    members share their start positions (the DEM impact / bounce sweeps)."""
    nbrs = same_start_nbrs(model.spec, state0.pos[0], state0.pos.shape[0])

    def run(p, s, c, n):
        return batched_rollout(model, p, s, c, n, n_steps, observe, consts_batched=True)

    t0 = time.perf_counter()
    f = jax.jit(run).lower(params, state0, consts, nbrs).compile()
    return f, nbrs, time.perf_counter() - t0


def timed(f, *args):
    t0 = time.perf_counter()
    out = f(*args)
    jax.block_until_ready(out)
    return out, time.perf_counter() - t0


def _rel(value, ref):
    return dict(value=float(value), hertz=float(ref), rel_error=float(abs(value / ref - 1.0)))


def validate_dem_impact(cfg=None, overrides: dict = None) -> dict:
    """Chung & Ooi impact (the chosen test, default 1): delta_max, F_max, t_c against Hertz with e = 1, and the
    measured restitution for e in 0.2 ... 0.98, all six runs in one vmapped jit.

    Without ``cfg`` the run uses dt = t_c/200 and a contact onset half-way through a step (``onset_phase=0.5``):
    at dt = t_c/50 the measured e = 0.2 depends on where in a step the contact starts (-1.1 % ... +1.4 % in test 3
    over onset phases 0, 1/4, 1/2, 3/4; at t_c/200 and phase 1/2 -0.07 %)."""
    if cfg is None:  # validation resolution: the onset-phase error of e at t_c/50 is up to 1.4 % for e = 0.2
        cfg = override(di.DemImpactConfig(), {"dt_factor": "0.005", "onset_phase": "0.5"})
    if overrides:
        cfg = override(cfg, overrides)
    cfg = override(cfg, {"restitution": "1.0"})
    setup = di.build(cfg)
    es = (1.0,) + RESTITUTIONS
    n = len(es)
    p = _stack(setup.params, n)
    p = p._replace(restitution=jnp.asarray(es, p.dt.dtype), wall_restitution=jnp.asarray(es, p.dt.dtype))
    n_steps = int(setup.n_steps * 1.6)  # damped contacts last longer
    observe = di.observer(setup)
    s0, c0 = _stack(setup.state0, n), _stack(setup.consts, n)
    f, nbrs, t_compile = batched_runner(setup.model, p, s0, c0, n_steps, observe)
    out, wall = timed(f, p, s0, c0, nbrs)
    if bool(jnp.any(out[3].did_buffer_overflow)):
        raise RuntimeError("dem_impact: neighbour list overflow")
    obs = jax.device_get(out[1])
    dt, v = setup.meta["dt"], setup.meta["speed"]
    res = [di.measure({k: obs[k][b] for k in obs}, dt, v) for b in range(n)]
    o = setup.meta["oracle"]
    law = cfg.contact_law
    rep = dict(case="dem_impact", test=cfg.test, contact_law=law, damping=cfg.damping, dim=cfg.dim,
               metric="max relative error of delta_max, F_max (target 1 %), t_c (2 %), restitution (1 %)")
    rep["delta_max"] = _rel(res[0]["delta_max"], o["delta_max"])
    rep["force_max"] = _rel(res[0]["force_max"], o["force_max"])
    rep["contact_time"] = _rel(res[0]["contact_time"], o["contact_time"])
    rep["restitution"] = [dict(input=e, measured=r["restitution"], rel_error=abs(r["restitution"] / e - 1.0))
                          for e, r in zip(RESTITUTIONS, res[1:])]
    rep["restitution_convention"] = ("e = separation / approach normal speed, non-attractive (clipped) force; "
                                     + ("damping calibrated so the measured e equals the input"
                                        if cfg.damping == "calibrated" else "textbook damping formulas"))
    errs = {"delta_max": rep["delta_max"]["rel_error"] / 0.01, "force_max": rep["force_max"]["rel_error"] / 0.01,
            "contact_time": rep["contact_time"]["rel_error"] / 0.02}
    if law != "hertz":  # the linear law is checked against its own delta_max / duration, not Hertz's force
        errs.pop("force_max")
    errs["restitution"] = max(r["rel_error"] for r in rep["restitution"]) / 0.01
    rep["error"] = max(rep["delta_max"]["rel_error"], rep["force_max"]["rel_error"] if law == "hertz" else 0.0,
                       rep["contact_time"]["rel_error"], max(r["rel_error"] for r in rep["restitution"]))
    rep["tolerance"] = dict(delta_max=0.01, force_max=0.01, contact_time=0.02, restitution=0.01)
    rep["passed"] = bool(max(errs.values()) < 1.0)
    rep.update(n_particles=int(setup.state0.pos.shape[0]), n_steps=n_steps, batch=n,
               wall_time_s=wall, compile_time_s=t_compile, dt=dt)
    return rep


def sweep_dem_bounce(restitutions: list, overrides: dict = None, fd_step: float = 1e-3, shard: bool = None) -> dict:
    """Rebound height for each e, with d(rebound)/de by forward-mode AD (jvp through the whole run) and by
    central finite differences (e +- fd_step as extra members): ALL members in one vmapped jit.

    ``expected`` is the continuous model's rebound ratio (``dem_bounce.rebound_oracle``: the same contact law solved
    accurately with gravity acting through the contact; e^2 without gravity, ``e_squared``), and
    ``d_rebound_d_e_exact`` its derivative (central differences of the oracle, step 1e-4).  e in [0.01, 1].

    ``shard`` (None: when more than one device is present): the members (and their params, states, neighbour
    lists) are split over all devices along the batch axis (``jaxsph.sharding``; padded to a multiple of the
    device count, the padding dropped); the results equal the unsharded sweep.  Recorded as ``n_devices``."""
    cfg = db.DemBounceConfig()
    if overrides:
        cfg = override(cfg, overrides)
    setup = db.build(cfg)
    es = np.asarray([float(e) for e in restitutions])
    if np.any(es < db.E_MIN) or np.any(es > 1.0):
        raise ConfigError(f"restitution: values must be in [{db.E_MIN}, 1], got {es.tolist()}")
    h = min(fd_step, 0.5 * float(np.min(es)), 0.5 * float(np.min(1.0 - es)) if np.all(es < 1) else fd_step)
    members = np.concatenate([es, es + h, es - h])
    n = len(members)
    dtype = setup.params.dt.dtype
    p = _stack(setup.params, n)
    s0, c0 = _stack(setup.state0, n), _stack(setup.consts, n)
    rebound = db.rebound_height(setup)
    nbrs = same_start_nbrs(setup.model.spec, setup.state0.pos, n)

    def heights(e, p, s0, c0, nbrs):
        pe = p._replace(restitution=e, wall_restitution=e)

        st, _, health, _ = batched_rollout(setup.model, pe, s0, c0, nbrs, setup.n_steps, consts_batched=True)
        return jax.vmap(rebound)(st, pe), (st, health.flags)

    def primal_tangent(e, *batch):
        hh, jv, aux = jax.jvp(lambda x: heights(x, *batch), (e,), (jnp.ones_like(e),), has_aux=True)
        return hh, jv, aux

    mesh = mesh_for(shard)
    args, n_pad = shard_batch((jnp.asarray(members, dtype), p, s0, c0, nbrs), mesh)
    t0 = time.perf_counter()
    f = jax.jit(primal_tangent).lower(*args).compile()
    t_compile = time.perf_counter() - t0
    out, wall = timed(f, *args)
    hh, jv, (st, flags) = jax.device_get(unpad(out, n_pad))
    hh, jv = np.asarray(hh), np.asarray(jv)
    k = len(es)
    h0 = cfg.height
    flying = db.in_flight(setup, st, None)
    fd = (hh[k:2 * k] - hh[2 * k:]) / (2.0 * h)
    oracle = np.array([db.rebound_oracle(cfg, e) for e in es])
    ho = 1e-4
    exact = np.array([(db.rebound_oracle(cfg, min(e + ho, 1.0)) - db.rebound_oracle(cfg, e - ho))
                      / (min(e + ho, 1.0) - e + ho) for e in es]) * h0
    ad = jv[:k]
    return dict(case="dem_bounce", contact_law=cfg.contact_law, damping=cfg.damping, height=h0,
                restitution=es.tolist(), rebound_height=hh[:k].tolist(), rebound_ratio=(hh[:k] / h0).tolist(),
                expected=oracle.tolist(), e_squared=(es ** 2).tolist(), d_rebound_d_e_autodiff=ad.tolist(), d_rebound_d_e_fd=fd.tolist(),
                d_rebound_d_e_exact=exact.tolist(), ad_rel_error=(np.abs(ad / exact - 1.0)).tolist(),
                ad_bias=float(np.mean(ad / exact)), ad_over_fd=(ad / fd).tolist(), fd_step=h, in_flight_at_end=flying,
                flags=int(np.bitwise_or.reduce(np.asarray(flags))), n_members=n, n_steps=setup.n_steps,
                dt=setup.meta["dt"], wall_time_s=wall, compile_time_s=t_compile, n_devices=n_devices(mesh))


def bench_dem(n_particles: int = 10000, friction: bool = False, dim: int = 3, n_steps: int = 200,
              dtype: str = "float32", contact_law: str = "hertz", skin: float = None,
              contact_list: float = 0.0) -> dict:
    """Particle-steps per second of the DEM step (jitted scan of ``n_steps``) on a periodic random packing at
    solid fraction ~0.45 with random velocities (contacts everywhere), no gravity; with ``friction`` Hertz-Mindlin
    tangential contact (mu = 0.5).  ``target``: ``BENCH_TARGETS`` (3e6 where none is set); ``passed`` against it.  ``skin`` (in R; default 0.4 in
    2-D, 0.8 in 3-D: measured 1.11 / 1.92 / 1.22e6 particle-steps/s at 0.4 / 0.8 / 1.2 R in 3-D, the last with
    44 slots instead of 14).  ``contact_list``: ``DEMPhysics.contact_list`` (contacts per particle of the tangential
    law's contact list; 0: every neighbour slot)."""
    skin = (0.4 if dim == 2 else 0.8) if skin is None else skin
    R = 0.005
    side_n = int(np.ceil(n_particles ** (1.0 / dim)))
    a = 2.0 * R * 1.02
    box = side_n * a
    grid = np.stack(np.meshgrid(*[np.arange(side_n)] * dim, indexing="ij"), -1).reshape(-1, dim)[:n_particles]
    rng = np.random.default_rng(0)
    pos = (grid + 0.5) * a
    vel = rng.normal(0.0, 0.5, pos.shape)
    radius = R * rng.uniform(0.85, 1.0, n_particles)
    ph = DEMPhysics(dim=dim, contact_law=contact_law, friction=friction, gravity=False,
                    tangential="mindlin" if contact_law == "hertz" else "linear_ratio",
                    max_contacts=16 if dim == 3 else 8, contact_list=contact_list)
    spec = NeighborSpec(box=(box,) * dim, cutoff=2.0 * R, skin=skin * R, periodic=True)
    tc = contact_duration(contact_law, 1e7, 0.3, 1e10, 0.3, 2500.0, 0.85 * R, 2.0, 100.0, walls=False)
    dt = 0.02 * tc
    p = DEMParams(dt=dt, g=0.0, density=2500.0, youngs=1e7, poisson=0.3, restitution=0.7, friction=0.5,
                  stiffness=100.0, dt_max=0.05 * tc)
    dt_ = jnp.dtype(dtype)
    p = DEMParams(*(jnp.asarray(x, dt_) for x in p))
    model = make_model(ph, spec)
    s0 = initial_state(ph, pos, vel, dtype=dt_, g=0.0)
    c = Consts(jnp.asarray(radius, dt_), jnp.zeros(n_particles, bool))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fn = nb.make(spec)
        nbrs = nb.allocate(fn, s0.pos, spec)
        nbrs = nb.grow(fn, s0.pos, spec, nbrs, factor=1.3 if dim == 2 else 2.0)

    def run(s, nn):
        return rollout(model, p, s, c, nn, n_steps)[0::3]  # (state, nbrs)

    def attempt(nn):  # an overflowed run dropped neighbours: its figure is invalid, so grow and run again
        t0 = time.perf_counter()
        f = jax.jit(run).lower(s0, nn).compile()
        t_compile = time.perf_counter() - t0
        timed(f, s0, nn)  # warm
        (st, nbo), wall = timed(f, s0, nn)
        return (st, nbo, wall, t_compile), nbo.did_buffer_overflow

    target = BENCH_TARGETS.get((dim, friction), 3e6)
    (st, nbo, wall, t_compile), nbrs, _ = nb.until_fits(attempt, nbrs, lambda nn: nb.grow(fn, s0.pos, spec, nn),
                                                        max_regrows=3, n_steps=n_steps)
    return dict(case="dem_bench", n_particles=n_particles, dim=dim, friction=friction, contact_law=contact_law,
                contact_list=contact_list,
                dtype=dtype, n_steps=n_steps, neighbors_per_particle=int(nbrs.idx.shape[1]),
                overflow=bool(jnp.any(nbo.did_buffer_overflow)), wall_time_s=wall, compile_time_s=t_compile,
                particle_steps_per_s=n_particles * n_steps / wall, target=target,
                passed=bool(n_particles * n_steps / wall >= target))


def run_dem_pile(overrides: dict = None, progress: bool = False, out_dir=None, frames: int = 20,
                 resume: bool = False, animate: bool = False) -> dict:
    """Column collapse (``jaxsph.scenes.dem_pile``) with the host driver (overflow recovery, flags).

    Returns the pile measurement (packing fraction, angle of repose, ...) with the run's figures.  With
    ``out_dir`` the run also writes there: ``config.toml`` (the resolved settings; ``--config`` reproduces the run),
    ``run.json``, ``frames`` ParaView frames (``particles.pvd`` + ``frames/*.vtu``; 0: none), ``final.png``,
    ``final_state.npz`` (every state field), ``summary.json`` (the returned dict) and ``checkpoint.npz`` after every
    segment; ``resume=True`` continues from that checkpoint (``config.toml`` and ``run.json`` are kept) and ends bit
    for bit where an uninterrupted run with the same ``frames`` ends.
    """

    cfg = dp.DemPileConfig()
    if overrides:
        cfg = override(cfg, overrides)
    setup = dp.build(cfg)  # a ConfigError here leaves out_dir untouched
    out = Path(out_dir) if out_dir is not None else None
    if resume and out is None:
        raise ValueError("run_dem_pile: resume=True needs the out_dir that holds the checkpoint")
    frames = max(0, int(frames or 0)) if out is not None else 0
    if out is not None and resume and not (out / RESTART_FILE).is_file():
        raise FileNotFoundError(f"--resume: no {RESTART_FILE} in {out}")
    rd = RunDir(out, scene="dem_pile", config=cfg, frames=frames, resume=resume) if out is not None else None
    every = max(1, setup.n_steps // frames) if frames else 0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = simulate(setup, progress=progress, chunk=100, segment_steps=5000,
                       frames=rd.frames(every, dp.frame_fields(setup.model.physics)) if rd is not None else None,
                       restart=rd.restart() if rd is not None else None)
    if rd is not None:
        rd.close()
    if rd is not None and rd.writer is not None:
        if animate and res.frames:
            series = read_frames(out / "particles.pvd") if resume else res.frames
            animate_particles(out / "animation.gif", series, is_fluid_field=None, title="dem_pile", max_frames=60)
    st = jax.device_get(res.state)
    m = dp.measure(setup, st.pos, setup.consts.radius, st.vel)
    m.update(case="dem_pile", dim=cfg.dim, n_particles=int(setup.state0.pos.shape[0]), n_steps=setup.n_steps,
             dt=setup.meta["dt"], contact_time=setup.meta["contact_time"], t_end=cfg.t_end,
             initial_height=setup.meta["height"], initial_width=setup.meta["width"], friction=cfg.friction,
             wall_time_s=res.wall_time_s, compile_time_s=res.compile_time_s, regrows=res.regrows,
             particle_steps_per_s=setup.state0.pos.shape[0] * setup.n_steps / max(res.wall_time_s, 1e-9),
             neighbor_capacity=res.capacity, flags_seen=describe(int(res.health.flags)), config=to_dict(cfg))
    if out is not None:
        rd.write_final_state(st)
        speed = np.linalg.norm(np.asarray(st.vel), axis=-1)
        angle = m["angle_of_repose_deg"]
        angle = f"{angle:.1f} deg" if np.isfinite(angle) else "n/a (no flank yet)"
        plot_particles(out / "final.png", np.asarray(st.pos), speed,
                       f"dem_pile t = {setup.n_steps * setup.meta['dt']:.3g} s: packing {m['packing_fraction']:.3f}, "
                       f"repose {angle}")
        m.update(frames=len(rd.writer.entries) if rd.writer is not None else 0, resumed=bool(resume), out=str(out))
        rd.write_summary(m)
    return m
