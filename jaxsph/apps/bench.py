"""Benchmarks (printed figures, never asserted): SPH dam break particle-steps per second, compile time, memory."""

from __future__ import annotations

import dataclasses
import resource
import time

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from jaxsph import neighbors as nb
from jaxsph.apps.dem_validate import BENCH_CONTACT_LIST, bench_dem
from jaxsph.config import override
from jaxsph.gradients import value_and_grad
from jaxsph.params import SPHParams
from jaxsph.run import rollout, simulate
from jaxsph.scenes import dam_break, dam_break_debris, geometry, spheric2
from jaxsph.sph.physics import Physics
from jaxsph.sph.state import Consts, State
from jaxsph.sph.step import make_model


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def bench_sph_dam_break(n_target=10_000, steps=400, dtype="float32", overrides=None):
    """Dam break with about ``n_target`` particles: steady-state particle-steps/s without compilation."""
    a = 0.05715
    cols = int((n_target / 2.3) ** 0.5)  # fluid a x 2a plus walls
    cfg = override(dam_break.DamBreakConfig(dp=a / cols, dtype=dtype), overrides or {})
    s = dam_break.build(cfg)
    n = int(s.state0.pos.shape[0])
    res = simulate(s._replace(n_steps=steps), progress=False, segment_steps=steps // 2)
    return dict(n_particles=n, n_steps=steps, particle_steps_per_s=n * steps / res.wall_time_s,
                step_ms=1e3 * res.wall_time_s / steps, compile_time_s=res.compile_time_s,
                neighbor_capacity=res.capacity, dtype=dtype, peak_rss_mb=peak_rss_mb())


def _dam_break(n_target, dtype="float32"):
    a = 0.05715
    cols = int((n_target / 2.3) ** 0.5)
    return dam_break.build(override(dam_break.DamBreakConfig(dp=a / cols, dtype=dtype), {}))


def bench_vmap(n_target=10_000, batches=(1, 4, 16), steps=100):
    """Time per member of one vmapped batch of sound speeds (ONE jit), against the single run."""

    s = _dam_break(n_target)
    fn = nb.make(s.model.spec)
    nbrs = nb.grow(fn, s.state0.pos, s.model.spec, nb.allocate(fn, s.state0.pos, s.model.spec), factor=1.3)
    rows = []
    for b in batches:
        c0s = float(s.params.c0) * jnp.linspace(1.0, 1.2, b).astype(s.state0.pos.dtype)

        def run(c0):
            return rollout(s.model, s.params._replace(c0=c0), s.state0, s.consts, nbrs, steps)[0].pos

        f = jax.jit(jax.vmap(run))
        t0 = time.perf_counter()
        f = f.lower(c0s).compile()
        ct = time.perf_counter() - t0
        f(c0s).block_until_ready()
        t0 = time.perf_counter()
        f(c0s).block_until_ready()
        wall = time.perf_counter() - t0
        rows.append(dict(batch=b, n_particles=int(s.state0.pos.shape[0]), n_steps=steps, wall_time_s=wall,
                         time_per_member_s=wall / b, compile_time_s=ct, peak_rss_mb=peak_rss_mb()))
    return rows


def bench_grad(n_target=2_500, steps=500, remat="step", gradient="reverse"):
    """Time of the gradient (w.r.t. c0) of a whole run over the forward time: reverse mode with ``remat``
    or forward mode (``gradient="forward"``: one jvp, nothing stored per step)."""
    s = _dam_break(n_target)
    fn = nb.make(s.model.spec)
    nbrs = nb.grow(fn, s.state0.pos, s.model.spec, nb.allocate(fn, s.state0.pos, s.model.spec), factor=1.3)
    cp = "none" if gradient == "forward" else remat

    def loss(c0, remat="none"):
        st = rollout(s.model, s.params._replace(c0=c0), s.state0, s.consts, nbrs, steps, remat=remat)[0]
        return (st.pos[:, 0] ** 2).mean()

    fwd = jax.jit(loss)  # the plain forward run
    vg = jax.jit(value_and_grad(lambda c0: loss(c0, cp), mode=gradient))
    c0 = s.params.c0
    out = {}
    for name, f in (("forward", fwd), ("grad", vg)):
        jax.block_until_ready(f(c0))
        t0 = time.perf_counter()
        jax.block_until_ready(f(c0))
        out[name] = time.perf_counter() - t0
    return dict(n_particles=int(s.state0.pos.shape[0]), n_steps=steps, gradient=gradient,
                remat=cp, forward_s=out["forward"], grad_s=out["grad"],
                grad_over_forward=out["grad"] / out["forward"])


def bench_sph_3d(n_target=30_000, steps=100, dtype="float32", speed=0.05):
    """3-D SPH step throughput: a periodic cube of fluid (continuity, Tait, artificial viscosity, delta-SPH,
    no walls, no gravity) with random velocities of std ``speed`` c0; particle-steps/s without compilation.
    At the default 5 % the list is rebuilt every ~3 steps (7 in 20 measured; a forced rebuild took 1.4 s at 30 k
    particles, 138 slots), so the figure is dominated by rebuilds; ``speed`` = 0.005 measures the step itself."""

    side = int(round(n_target ** (1.0 / 3.0)))
    dp = 0.01
    ph = Physics(dim=3, dp=dp, wall=None, gravity=False, viscosity="artificial", density_diffusion=True)
    pos = geometry.lattice([0.0] * 3, [side * dp] * 3, dp)
    rng = np.random.default_rng(0)
    c0 = 10.0
    vel = rng.normal(0.0, speed * c0, pos.shape)
    spec = nb.NeighborSpec(box=(side * dp,) * 3, cutoff=ph.cutoff, skin=0.3 * dp, periodic=True)
    model = make_model(ph, spec, n_fluid=len(pos))
    dt_ = jnp.dtype(dtype)
    st = State(jnp.asarray(pos, dt_), jnp.asarray(vel, dt_), jnp.full(len(pos), 1000.0, dt_))
    p = SPHParams(c0=c0, dt=0.3 * ph.h / (1.2 * c0), alpha=0.05).astype(dt_)
    c = Consts(jnp.ones(len(pos), bool))
    fn = nb.make(spec)
    nbrs = nb.grow(fn, st.pos, spec, nb.allocate(fn, st.pos, spec), factor=1.2)
    t0 = time.perf_counter()
    f = jax.jit(lambda s_, n_: rollout(model, p, s_, c, n_, steps)[0::3]).lower(st, nbrs).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(f(st, nbrs))
    t0 = time.perf_counter()
    out, nb_out = jax.block_until_ready(f(st, nbrs))
    wall = time.perf_counter() - t0
    return dict(n_particles=len(pos), n_steps=steps, speed_over_c0=speed, particle_steps_per_s=len(pos) * steps / wall,
                step_ms=1e3 * wall / steps, compile_time_s=compile_s, neighbor_capacity=int(nbrs.max_occupancy),
                overflow=bool(np.any(np.asarray(nb_out.did_buffer_overflow))), dtype=dtype,
                peak_rss_mb=peak_rss_mb())


def bench_spheric2(dp=0.045, steps=40, dtype="float32", warm_time=0.1):
    """3-D SPH in a moving flow: the SPHERIC Test 2 collapse (``jaxsph.scenes.spheric2``, dummy walls, 3/4 of
    the particles wall) after ``warm_time`` s of the collapse (whole chunks), ``steps`` steps of one jitted scan
    (neighbour update + step, as ``rollout``).
    ``step_ms``: wall time per step, rebuilds included; ``rebuild_ms``: one forced full rebuild (median of 3);
    ``rebuilds_per_100_steps``: rebuilds in the run (skin test of jax-md) x 100 / steps.  dp 0.045 m gives
    27 024 particles, 0.03 m 66 808, 0.025 m 104 326.  The list is the split one (``neighbors.SplitNeighborList``:
    fluid rows, and narrow rows for the wall particles that see fluid); a chunk that overflows it is re-run
    with the list grown (``neighbors.grow``)."""
    s = spheric2.build(override(spheric2.Spheric2Config(), {"dp": dp}))
    spec, model = s.model.spec, s.model
    dt_ = jnp.dtype(dtype)
    st = jax.tree_util.tree_map(lambda x: x.astype(dt_) if jnp.issubdtype(x.dtype, jnp.floating) else x, s.state0)
    p = jax.tree_util.tree_map(lambda x: jnp.asarray(x, dt_) if jnp.issubdtype(jnp.asarray(x).dtype, jnp.floating)
                               else x, s.params)
    fn = nb.make(spec)
    nbrs = nb.allocate(fn, st.pos, spec)  # as the driver: 1.25 x the fullest row

    def run(st0, n0):
        def body(c, _):
            stc, nc, k = c
            n1 = nc.update(stc.pos)
            k = k + jnp.any(n1.reference_position != nc.reference_position).astype(jnp.int32)
            return (model.step(stc, n1, p, s.consts), n1, k), None
        return lax.scan(body, (st0, n0, jnp.zeros((), jnp.int32)), None, length=steps)[0]

    f = jax.jit(run)
    t0 = time.perf_counter()
    f.lower(st, nbrs).compile()
    compile_s = time.perf_counter() - t0
    n_warm = max(1, int(np.ceil(warm_time / float(p.dt) / steps)))
    for k in range(n_warm + 1):  # the warm-up chunks, then the chunk timed
        out = f(st, nbrs)
        while nb.overflowed(out[1]):
            nbrs = nb.grow(fn, st.pos, spec, out[1])
            out = f(st, nbrs)
        if k < n_warm:
            st, nbrs = out[0], out[1]
    t0 = time.perf_counter()
    _, nb_out, rebuilds = jax.block_until_ready(f(st, nbrs))
    wall = time.perf_counter() - t0
    rebuild = jax.jit(lambda x, n_: nb.rebuild_with(fn, x, n_, spec))
    jax.block_until_ready(rebuild(st.pos, nbrs))
    ts = []
    for _ in range(3):
        t1 = time.perf_counter()
        jax.block_until_ready(rebuild(st.pos, nbrs))
        ts.append(time.perf_counter() - t1)
    n = int(st.pos.shape[0])
    return dict(scene="spheric2", dp=dp, t_start_s=n_warm * steps * float(p.dt), n_particles=n, n_fluid=int(s.meta["n_fluid"]), n_steps=steps,
                particle_steps_per_s=n * steps / wall, step_ms=1e3 * wall / steps,
                rebuild_ms=1e3 * float(np.median(ts)), rebuilds_per_100_steps=100.0 * int(rebuilds) / steps,
                compile_time_s=compile_s, neighbor_capacity=int(nbrs.max_occupancy),
                neighbor_capacities=nb.capacities(nbrs),
                overflow=bool(np.any(np.asarray(nb_out.did_buffer_overflow))), dtype=dtype, peak_rss_mb=peak_rss_mb())


def bench_gather_scatter(n=10_160, k=45, repeats=200) -> dict:
    """ms per call of the primitives a Dense list (gathers x[j]) and a Sparse/OrderedSparse list with pairs
    computed once (scatter-adds to both ends) trade, on (n, k) random local indices."""
    rng = np.random.default_rng(0)
    j = jnp.asarray(np.clip(np.arange(n)[:, None] + rng.integers(-200, 200, (n, k)), 0, n - 1), jnp.int32)
    g = jnp.asarray(rng.normal(size=(n, k)), jnp.float32)
    x = jnp.asarray(rng.normal(size=(n,)), jnp.float32)
    cases = {"gather": lambda i: jnp.sum((x + i)[j]),
             "scatter_add": lambda i: jnp.sum(jnp.zeros(n).at[j].add(g + i)),
             "segment_sum": lambda i: jnp.sum(jax.ops.segment_sum((g + i).ravel(), j.ravel(), n))}
    out = dict(n=n, k=k)
    for name, f in cases.items():
        loop = jax.jit(lambda f=f: lax.scan(lambda c, i: (c + f(i.astype(jnp.float32)), ()), jnp.zeros(()),
                                            jnp.arange(repeats))[0])
        loop().block_until_ready()
        t0 = time.perf_counter()
        loop().block_until_ready()
        out[f"{name}_ms"] = 1e3 * (time.perf_counter() - t0) / repeats
    return out


def bench_batched(n_target=10_000, batches=(1, 4, 16), steps=100):
    """Time per member of the batched host driver (``simulate(batched=True)``: each chunk member after member,
    own neighbour lists) over a sweep of sound speeds, against one plain ``simulate`` run."""

    s = _dam_break(n_target)
    single = simulate(s._replace(n_steps=steps), progress=False).wall_time_s
    rows = []
    for b in batches:
        c0s = float(s.params.c0) * jnp.linspace(1.0, 1.2, b).astype(s.state0.pos.dtype)
        stack = lambda t: jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (b,) + jnp.shape(x)), t)
        batch = s._replace(params=stack(s.params)._replace(c0=c0s), state0=stack(s.state0), consts=stack(s.consts),
                           n_steps=steps)
        res = simulate(batch, progress=False, batched=True)
        rows.append(dict(batch=b, n_particles=int(s.state0.pos.shape[0]), n_steps=steps, wall_time_s=res.wall_time_s,
                         time_per_member_s=res.wall_time_s / b, single_run_s=single,
                         ratio_over_b_singles=res.wall_time_s / (b * single), compile_time_s=res.compile_time_s,
                         peak_rss_mb=peak_rss_mb()))
    return rows


def without_bodies(setup):
    """(model, state0, consts) of a body scene (``scenes.tank_bodies``) with the body particles and the coupling
    removed: the same fluid and walls."""
    n_f, n_b = setup.meta["n_fluid"], setup.meta["n_body_particles"]
    keep = np.r_[0:n_f, n_f + n_b:setup.state0.pos.shape[0]]
    st = setup.state0
    state = State(st.pos[keep], st.vel[keep], None if st.rho is None else st.rho[keep])
    consts = Consts(setup.consts.is_fluid[keep])
    ph = dataclasses.replace(setup.model.physics, bodies=None)
    return make_model(ph, setup.model.spec, n_fluid=n_f), state, consts


def _timed_rollout(model, p, state, consts, steps):
    """A compiled ``steps``-step rollout and a function timing one call of it (s; checks no overflow, no flag)."""
    fn = nb.make(model.spec)
    nbrs = nb.grow(fn, state.pos, model.spec, nb.allocate(fn, state.pos, model.spec), factor=1.5)
    f = jax.jit(lambda s, n: rollout(model, p, s, consts, n, steps)).lower(state, nbrs).compile()
    jax.block_until_ready(f(state, nbrs))

    def once():
        t0 = time.perf_counter()
        out = f(state, nbrs)
        jax.block_until_ready(out)
        assert not bool(out[3].did_buffer_overflow) and int(out[2].step) < 0
        return time.perf_counter() - t0
    return once


def bench_coupled(dp=0.01, steps=500, repeats=5, n_blocks=2):
    """Cost of the rigid-body coupling: ``dam_break_debris`` (``n_blocks`` blocks; at dp 1 cm two blocks are 3.5 %
    of the particles) against the same scene with the blocks removed, the same steps, timed interleaved
    (A, B, A, B, ...) after compilation.  cost_ratio = fastest time with bodies / fastest without."""
    setup = dam_break_debris.build(dam_break_debris.DamBreakDebrisConfig(dp=dp, n_blocks=n_blocks))
    m0, s0, c0 = without_bodies(setup)
    with_b = _timed_rollout(setup.model, setup.params, setup.state0, setup.consts, steps)
    plain = _timed_rollout(m0, setup.params, s0, c0, steps)
    tw, tp = [], []
    for _ in range(repeats):
        tw.append(with_b())
        tp.append(plain())
    n_w, n_p = int(setup.state0.pos.shape[0]), int(s0.pos.shape[0])
    return dict(scene="dam_break_debris", dp=dp, n_blocks=n_blocks, steps=steps, repeats=repeats, n_particles=n_w,
                n_particles_without_bodies=n_p, body_particle_fraction=setup.meta["n_body_particles"] / n_w,
                seconds_with=tw, seconds_without=tp, particle_steps_per_s=n_w * steps / min(tw),
                without_bodies_particle_steps_per_s=n_p * steps / min(tp), cost_ratio=min(tw) / min(tp),
                cost_ratio_median=float(np.median(tw) / np.median(tp)),
                cost_ratio_per_particle=(min(tw) / n_w) / (min(tp) / n_p))


def bench(overrides=None, quick=False):
    """The benchmark suite: SPH 2-D dam break at ~2.5/10/40/160 k particles, DEM 2-D at the same sizes, vmap
    batches and batched-driver batches of 1/4/16 sound speeds at 10 k, the gradient of a 500-step run over its
    forward time (reverse mode with per-step checkpointing and forward mode), 3-D SPH (the SPHERIC Test 2
    collapse at dp = 0.045 and 0.03 m, about 27 k and 67 k particles, and a periodic cube at ~30 k) and 3-D DEM at
    10 k without and with friction, and the rigid-body coupling's cost (``coupled``: the dam break with debris
    against the same scene without its blocks).  ``quick``: 10 k only, shorter runs."""
    t0 = time.perf_counter()
    out = {"device": str(jax.devices()[0]), "sph_2d": []}
    sizes = (10_000,) if quick else (2_500, 10_000, 40_000, 160_000)
    for n in sizes:
        out["sph_2d"].append(bench_sph_dam_break(n, steps=200 if quick else 400, overrides=overrides))
    main = [r for r in out["sph_2d"] if abs(r["n_particles"] - 10_000) < 3_000][0]
    out["particle_steps_per_s"] = main["particle_steps_per_s"]
    out["compile_time_s"] = main["compile_time_s"]
    out["peak_rss_mb"] = peak_rss_mb()
    out["vmap"] = bench_vmap(10_000, (1, 4) if quick else (1, 4, 16), steps=50 if quick else 100)
    out["batched"] = bench_batched(10_000, (1, 4) if quick else (1, 4, 16), steps=50 if quick else 100)
    steps = 100 if quick else 500
    out["grad"] = [bench_grad(2_500, steps, gradient="reverse"), bench_grad(2_500, steps, gradient="forward")]
    best = min(out["grad"], key=lambda r: r["grad_over_forward"])
    out["grad_over_forward"] = best["grad_over_forward"]
    out["grad_best"] = best["gradient"]
    out["dem_2d"] = [bench_dem(n, friction=False, dim=2) for n in sizes] + [bench_dem(10_000, friction=True, dim=2)]
    out["coupled"] = bench_coupled(steps=200 if quick else 500, repeats=3 if quick else 7)
    if not quick:
        out["dem_2d"].append(bench_dem(10_000, friction=True, dim=2, contact_list=BENCH_CONTACT_LIST))
        out["dem_3d"] = [bench_dem(10_000, friction=False, dim=3), bench_dem(10_000, friction=True, dim=3),
                         bench_dem(10_000, friction=True, dim=3, contact_list=BENCH_CONTACT_LIST)]
        out["sph_3d"] = [bench_spheric2(0.045), bench_spheric2(0.025, steps=20)]
        out["sph_3d_cube"] = [bench_sph_3d(30_000), bench_sph_3d(30_000, speed=0.005)]
        out["gather_vs_scatter"] = bench_gather_scatter()
    if jax.devices()[0].platform == "gpu":  # issue 8's GPU target: 2-D SPH at one million particles
        out["sph_2d"].append(bench_sph_dam_break(1_000_000, steps=200, overrides=overrides))
    out["wall_time_s"] = time.perf_counter() - t0
    return out
