"""Benchmarks (printed figures, never asserted): SPH dam break particle-steps per second, compile time, memory."""

from __future__ import annotations

import resource
import time

import jax

from jaxsph.config import override
from jaxsph.run import simulate


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def bench_sph_dam_break(n_target=10_000, steps=400, dtype="float32", overrides=None):
    """Dam break with about ``n_target`` particles: steady-state particle-steps/s without compilation."""
    from jaxsph.scenes import dam_break
    a = 0.05715
    cols = int((n_target / 2.3) ** 0.5)  # fluid a x 2a plus walls
    cfg = override(dam_break.DamBreakConfig(dp=a / cols, dtype=dtype), overrides or {})
    s = dam_break.build(cfg)
    n = int(s.state0.pos.shape[0])
    res = simulate(s.model, s.params, s.state0, s.consts, steps, progress=False, segment_steps=steps // 2)
    return dict(n_particles=n, n_steps=steps, particle_steps_per_s=n * steps / res.wall_time_s,
                step_ms=1e3 * res.wall_time_s / steps, compile_time_s=res.compile_time_s,
                neighbour_capacity=res.capacity, dtype=dtype, peak_rss_mb=peak_rss_mb())


def bench(overrides=None, quick=False):
    t0 = time.perf_counter()
    out = {"device": str(jax.devices()[0]), "sph_2d": []}
    sizes = (10_000,) if quick else (2_500, 10_000, 40_000)
    for n in sizes:
        out["sph_2d"].append(bench_sph_dam_break(n, steps=200 if quick else 400, overrides=overrides))
    main = [r for r in out["sph_2d"] if abs(r["n_particles"] - 10_000) < 3_000][0]
    out["particle_steps_per_s"] = main["particle_steps_per_s"]
    out["compile_time_s"] = main["compile_time_s"]
    out["peak_rss_mb"] = peak_rss_mb()
    try:
        from jaxsph.dem.validate import bench_dem
        out["dem_2d"] = [bench_dem(10_000, friction=False), bench_dem(10_000, friction=True)]
    except ImportError:
        pass
    out["wall_time_s"] = time.perf_counter() - t0
    return out
