"""Studies: error against run time, and stability on stiff and extreme cases.

``error_vs_runtime(quick)`` sweeps resolution (spacings sqrt(2) apart) and the time-step factor in float32 and
float64 for the hydrostatic tank, Poiseuille, the dam break, the Buchner far-wall pressure and the DEM impact,
recording error, wall time without compilation, compile time, particle count and steps; it marks the Pareto
front and the observed convergence order.  Each case's ``error`` is the metric of ``jaxsph.apps.convergence``;
the dam break's is without a time shift (``error_shifted`` and ``time_shift_T``: the best shift in [0, 0.2]).
``stability(quick)`` runs the stiff and extreme cases and records how each ends.
"""

from __future__ import annotations

import argparse
import importlib
import json
import math
import sys
import time
import traceback
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from jaxsph.apps import convergence
from jaxsph.apps import validate as v
from jaxsph.apps.dem_validate import validate_dem_impact
from jaxsph.apps.dem_stability import stability_rows
from jaxsph import enable_x64
from jaxsph.config import ConfigError, override
from jaxsph.flags import SimulationError
from jaxsph.integrate import limits
from jaxsph.io.atomic import to_jsonable, write_json
from jaxsph.io.plots import plot_xy
from jaxsph.run import simulate


def _sph_cases(quick):
    spacings = {"hydrostatic": [0.04, 0.04 / 2**0.5, 0.02, 0.02 / 2**0.5],
                "poiseuille": [1e-3 / k for k in (10, 14, 20, 28)],
                "dam_break": [0.05715 / k for k in (10, 14, 20, 28)]}
    spacings["buchner_pressure"] = [convergence.BUCHNER_H / k for k in (10, 14, 20, 28)]
    fns = {"hydrostatic": v.validate_hydrostatic, "poiseuille": v.validate_poiseuille,
           "dam_break": v.validate_dam_break, "buchner_pressure": _buchner}
    extra = {"hydrostatic": {}, "poiseuille": {"t_end": "0.5"}, "dam_break": {}, "buchner_pressure": {}}
    if quick:
        spacings = {k: s[:2] for k, s in spacings.items()}
    return spacings, fns, extra


def _buchner(overrides):
    """The Buchner far-wall pressure case of the convergence study at ``overrides["dp"]``."""
    ov = {k: x for k, x in overrides.items() if k != "dp"}
    return convergence.pressure_row("buchner_pressure", float(overrides["dp"]), ov)[0]


def _error_fields(name, r):
    """The row's ``error``: the dam break's without a time shift, with the best shift in [0, 0.2] beside it."""
    if name == "dam_break":
        return dict(error=r["error_without_shift"], error_shifted=r["error"], time_shift_T=r["time_shift_T"])
    return dict(error=r["error"])


def pareto(points):
    """Indices of the (wall time, error) points not dominated by another (lower time and lower error)."""
    idx = []
    for i, (t, e) in enumerate(points):
        if not any((t2 <= t and e2 <= e) and (t2 < t or e2 < e) for t2, e2 in points):
            idx.append(i)
    return idx


def mark_pareto(rows):
    """Set ``pareto=True`` on the rows of the (wall time, error) Pareto front (finite errors only)."""
    ok = [i for i, r in enumerate(rows) if np.isfinite(r["error"])]
    for k in pareto([(rows[i]["wall_time_s"], rows[i]["error"]) for i in ok]):
        rows[ok[k]]["pareto"] = True
    return rows


def convergence_order(rows):
    """Least-squares slope of log(error) against log(dp) over the float64 runs at the smallest dt factor."""
    sel = [r for r in rows if r["dtype"] == "float64" and r["error"] > 0]
    if not sel:
        sel = [r for r in rows if r["error"] > 0]
    fmin = min(r["dt_factor"] for r in sel)
    sel = [r for r in sel if r["dt_factor"] == fmin]
    if len({r["dp"] for r in sel}) < 2:
        return None
    x = np.log([r["dp"] for r in sel])
    y = np.log([r["error"] for r in sel])
    return float(np.polyfit(x, y, 1)[0])


def error_vs_runtime(quick=False, overrides=None, out_dir=None, log=print):
    spacings, fns, extra = _sph_cases(quick)
    factors = [0.1, 0.25] if quick else [0.1, 0.2, 0.3, 0.4]
    dtypes = ["float32"] if quick else ["float32", "float64"]
    cases = {}
    for name, dps in spacings.items():
        rows = []
        for dtype in dtypes:
            if dtype == "float64":
                enable_x64()  # the float64 rows (the library refuses float64 while x64 is off)
            for dp in dps:
                for f in factors:
                    ov = dict(extra[name], dp=repr(dp), cfl=repr(f), dtype=dtype)
                    t0 = time.perf_counter()
                    try:
                        r = fns[name](ov)
                        rows.append(dict(dp=dp, dt_factor=f, dtype=dtype, **_error_fields(name, r),
                                         wall_time_s=r["wall_time_s"], compile_time_s=r["compile_time_s"],
                                         n_particles=r["n_particles"], n_steps=r["n_steps"]))
                    except (SimulationError, ConfigError) as e:
                        rows.append(dict(dp=dp, dt_factor=f, dtype=dtype, error=float("nan"), failed=str(e),
                                         wall_time_s=time.perf_counter() - t0, compile_time_s=0.0, n_particles=0,
                                         n_steps=0))
                    log(f"{name} dp={dp:.4g} cfl={f} {dtype}: error={rows[-1]['error']:.4g} "
                        f"t={rows[-1]['wall_time_s']:.2f}s")
        cases[name] = rows
    dem = _dem_rows(quick, log)
    if dem:
        cases["dem_impact"] = dem
    for rows in cases.values():
        mark_pareto(rows)
    orders = {k: convergence_order(v) for k, v in cases.items() if k != "dem_impact"}
    best = {}
    for k, rows in cases.items():
        good = [r for r in rows if np.isfinite(r["error"])]
        if good:
            b = min(good, key=lambda r: r["error"] * r["wall_time_s"])
            best[k] = {kk: b[kk] for kk in ("dp", "dt_factor", "dtype", "error", "wall_time_s")}
    out = {"cases": cases, "convergence_order": orders, "best_error_times_time": best, "quick": quick}
    if out_dir is not None:
        _write(out_dir, out)
    return out


def _dem_rows(quick, log):
    rows = []
    for dtf in ([0.02, 0.01] if quick else [0.04, 0.02, 0.01, 0.005]):
        for dtype in (["float32"] if quick else ["float32", "float64"]):
            if dtype == "float64":
                enable_x64()
            try:
                r = validate_dem_impact(overrides={"dt_factor": repr(dtf), "dtype": dtype})
            except (TypeError, ConfigError) as e:
                log(f"dem_impact skipped: {e}")
                return rows
            rows.append(dict(dp=None, dt_factor=dtf, dtype=dtype, error=r["error"], wall_time_s=r["wall_time_s"],
                             compile_time_s=r["compile_time_s"], n_particles=r["n_particles"], n_steps=r["n_steps"]))
            log(f"dem_impact dt/t_c={dtf} {dtype}: error={r['error']:.4g}")
    return rows


def _write(out_dir, out):

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    write_json(out_dir / "error_vs_runtime.json", out)
    for name, rows in out["cases"].items():
        good = [r for r in rows if np.isfinite(r["error"]) and r["error"] > 0]
        if not good:
            continue
        pts = {}
        for dtype in sorted({r["dtype"] for r in good}):
            for f in sorted({r["dt_factor"] for r in good}):
                sel = [r for r in good if r["dtype"] == dtype and r["dt_factor"] == f]
                if sel:
                    pts[f"{dtype}, {'dt/t_c' if name == 'dem_impact' else 'CFL'} {f}"] = (
                        [max(r["wall_time_s"], 1e-4) for r in sel], [r["error"] for r in sel])
        front = sorted([r for r in good if r.get("pareto")], key=lambda r: r["wall_time_s"])
        ys = {"Pareto front": ([max(r["wall_time_s"], 1e-4) for r in front], [r["error"] for r in front])} if front else {}
        plot_xy(out_dir / f"error_vs_runtime_{name}.png", None, ys, "wall time without compilation (s)",
                "error", f"{name}: error against run time (points: spacings)", loglog=True, extra_points=pts)


# ---------------------------------------------------------------------------------------------- stability
def _energy_observer(setup):
    m = float(setup.params.rho0) * setup.model.physics.dp ** setup.model.physics.dim

    def observe(state, p, consts):
        f = consts.is_fluid
        ke = 0.5 * m * jnp.sum(jnp.where(f[:, None], state.vel**2, 0.0))
        pe = m * p.g * jnp.sum(jnp.where(f, state.pos[:, -1], 0.0))
        rho = state.rho if state.rho is not None else jnp.full(f.shape, p.rho0)
        return {"E": ke + pe, "rho_err": jnp.max(jnp.where(f, jnp.abs(rho / p.rho0 - 1.0), 0.0))}
    return observe


def _run_case(name, scene, sets):

    mod = importlib.import_module(f"jaxsph.scenes.{scene}")
    cls = next(v for k, v in vars(mod).items() if k.endswith("Config") and isinstance(v, type)
               and v.__module__ == mod.__name__)
    row = dict(name=name, settings=dict(scene=scene, **sets), completed=False, nan_step=None,
               max_density_error=None, energy_drift=None, wall_crossings=None, dt=None, outcome="")
    try:
        cfg = override(cls(), sets)
        s = mod.build(cfg)
        row["dt"] = float(s.params.dt)
        res = simulate(s, observe=_energy_observer(s),
                       progress=False)
        E = res.observables["E"]
        row.update(completed=True, max_density_error=float(np.max(res.observables["rho_err"])),
                   energy_drift=float((E[-1] - E[0]) / max(abs(E[0]), 1e-12)),
                   wall_crossings=int(res.health.crossings), outcome="reached t_end")
    except ConfigError as e:
        row["outcome"] = f"refused before running: {e}"
    except SimulationError as e:
        row.update(nan_step=e.step if e.flags & 1 else None, outcome=f"stopped: {e}")
    except Exception as e:  # pragma: no cover - recorded, not hidden
        row["outcome"] = f"error: {type(e).__name__}: {e}"
        traceback.print_exc()
    return row


def stability_cases(quick=False):
    g = 9.81
    db = "dam_break"
    H = 0.05715 * 2
    coarse = {"dp": repr(0.05715 / 12)}
    cases = []
    for k in ([1, 10, 100] if quick else [1, 3, 10, 30, 100]):
        cases.append((f"stiff EOS c0 = {k} sqrt(gH), Tait", db, dict(coarse, c0=repr(k * math.sqrt(g * H)),
                                                                  t_end="0.1")))
    cases.append(("stiff EOS c0 = 100 sqrt(gH), linear", db, dict(coarse, c0=repr(100 * math.sqrt(g * H)),
                                                                 eos="linear", t_end="0.1")))
    # a fixed spacing: with dp scaled by the height the runs would be Froude-similar (identical in every
    # dimensionless number, as the quick study first showed), so taller columns would stress nothing
    dp_h = 0.025 if quick else 0.0125
    for h in ([0.5, 2.0] if quick else [0.25, 0.5, 1.0, 2.0]):
        cases.append((f"dam break column height {h} m, dp = {dp_h} m", db,
                      dict(width=repr(h / 2), dp=repr(dp_h), t_end=repr(1.0 * math.sqrt(h / 0.1143) * 0.1))))
    for a in ([0.0, 1.0] if quick else [0.0, 0.01, 0.1, 0.5, 1.0]):
        cases.append((f"artificial viscosity alpha = {a}", db, dict(coarse, alpha=repr(a), t_end="0.15")))
    cases.append(("very viscous Poiseuille (viscous limit active)", "poiseuille",
                  dict(nu="1e-3", force="1e-1", t_end="0.002")))
    base = override(__import__("jaxsph.scenes.dam_break", fromlist=["x"]).DamBreakConfig(), coarse)
    h = base.h_factor * base.dp
    v_ref = math.sqrt(2 * g * H)
    lim = limits(h, 10 * v_ref, v_ref, g)["acoustic"]
    for f in (0.5, 1.0, 2.0):
        cases.append((f"forced dt = {f} x acoustic limit", db, dict(coarse, dt=repr(f * lim), t_end="0.1")))
        cases.append((f"automatic dt, cfl = {0.2 * f}", db, dict(coarse, cfl=repr(0.2 * f), t_end="0.1")))
    cases.append(("seed-faithful c = sqrt(gH), no viscosity", db, dict(coarse, c0=repr(math.sqrt(g * H)),
                                                                       viscosity="none", t_end="0.2")))
    return cases


def stability(quick=False, out_dir=None, log=print):
    rows = []
    for name, scene, sets in stability_cases(quick):
        rows.append(_run_case(name, scene, sets))
        log(f"{name}: {rows[-1]['outcome']}")
    rows.extend(_waterfall_rows(quick, log))
    rows.extend(_dem_stability_rows(quick, log))
    out = {"cases": rows, "quick": quick}
    if out_dir is not None:

        Path(out_dir).mkdir(parents=True, exist_ok=True)
        write_json(Path(out_dir) / "stability.json", out)
    return out


def _waterfall_rows(quick, log):
    sets = {"height": "0.9", "height_max": "1.0", "dp": "0.05" if quick else "0.025",
            "t_end": "0.3" if quick else "1.0"}
    try:
        row = _run_case("waterfall H = 0.9 m", "waterfall", sets)
    except Exception as e:  # pragma: no cover
        row = dict(name="waterfall H = 0.9 m", settings=sets, completed=False, outcome=f"error: {e}")
    log(f"waterfall H = 0.9: {row['outcome']}")
    return [row]


def _dem_stability_rows(quick, log):
    return stability_rows(quick, log)


def script_main(study, doc: str, default_out, argv=None):
    """The command line of ``studies/error_vs_runtime.py`` and ``studies/stability.py``: --quick, --out; logs to
    stderr, the result (truncated) as JSON on stdout."""

    ap = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="reduced set (a few minutes)")
    ap.add_argument("--out", default=str(default_out), help="output directory")
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    res = study(quick=a.quick, out_dir=Path(a.out), log=lambda m: print(m, file=sys.stderr, flush=True))
    res["study_wall_time_s"] = time.perf_counter() - t0
    print(json.dumps(to_jsonable(res))[:2000])
    return res
