"""DEM checks for the CLI: ``validate_dem_impact``, ``sweep_dem_bounce``, ``run_dem_pile``, ``bench_dem``.

Each returns a JSON-ready dict.  ``overrides`` are ``{key: string}`` applied with ``jaxsph.config.override``
(``ConfigError`` on a bad key or value).
"""

from __future__ import annotations

import time
import warnings

import jax
import jax.numpy as jnp
import numpy as np

from jaxsph import neighbors as nb
from jaxsph.config import override
from jaxsph.run import rollout, simulate_fixed

RESTITUTIONS = (0.2, 0.4, 0.6, 0.8, 0.98)


def _stack(tree, n):
    return jax.tree_util.tree_map(lambda x: jnp.stack([x] * n), tree)


def _rel(value, ref):
    return dict(value=float(value), hertz=float(ref), rel_error=float(abs(value / ref - 1.0)))


def validate_dem_impact(cfg=None, overrides: dict = None) -> dict:
    """Chung & Ooi impact (the chosen test, default 1): delta_max, F_max, t_c against Hertz with e = 1, and the
    measured restitution for e in 0.2 ... 0.98, all six runs in one vmapped jit."""
    from jaxsph.scenes import dem_impact as di
    cfg = cfg if cfg is not None else di.DemImpactConfig()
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
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        t0 = time.perf_counter()
        out = simulate_fixed(setup.model, p, _stack(setup.state0, n), _stack(setup.consts, n), n_steps,
                             observe=observe, batched=True)
        jax.block_until_ready(out[0].pos)
        t1 = time.perf_counter()
        out = simulate_fixed(setup.model, p, _stack(setup.state0, n), _stack(setup.consts, n), n_steps,
                             observe=observe, batched=True)
        jax.block_until_ready(out[0].pos)
        t2 = time.perf_counter()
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
               wall_time_s=t2 - t1, compile_time_s=max(0.0, (t1 - t0) - (t2 - t1)), dt=dt)
    return rep
