"""The energy budget study (issue 19 item 7): the budget's true residual with each term's work from its own pair
sums (``jaxsph.sph.energy``, ``observables.energy_budget``).

    R(t) = E_total(t) + E_elastic(t) - E(0) - S(t) - sum_k W_k(t)

Cases: (a) an inviscid dam break (no viscosity, no density diffusion: the dummy walls' work is the one term) at
dt, dt/2, dt/4 and at three spacings, where R is the scheme's own error; (b) the dam break with the default
artificial viscosity and delta-SPH (float64 and float32); (c) the waterfall at the CLI's coarse setting
(dp = 0.025 m, 0.6 s, float32; also float64 at dt and dt/2, and the seed-faithful setting with repulsive walls
and XSPH); (d) the cost of the diagnostics (the waterfall's step rate with them on and off, interleaved).

``energy_budget_study(quick, out_dir, log) -> dict``; writes ``energy_budget.json`` (``energy_budget_quick.json``).
"""

from __future__ import annotations

import datetime
import sys
import time
from pathlib import Path

import jax
import numpy as np

from jaxsph.apps.provenance import cpu_model, git_commit
from jaxsph.apps.waterfall_study import make_config, run_waterfall
from jaxsph.io import write_json
from jaxsph.observables import energy_budget
from jaxsph.run import simulate
from jaxsph.scenes import dam_break
from jaxsph.scenes.common import Setup, energy_observer, with_energy_diagnostics
from jaxsph.scenes.waterfall import Waterfall

A = 0.05715  # the dam break's column width (m)


def _budget_row(b: dict) -> dict:
    return {k: b[k] for k in ("E_total_0", "E_total_end", "E_elastic_0", "E_elastic_end", "W_end", "E_dissipated_end",
                              "residual_end", "residual_max", "residual_rel_E0", "residual_rel_dissipated")}


def dam_break_budget(dp_div: float, t_end: float, dt_factor: float = 1.0, dtype: str = "float64", **settings) -> dict:
    """The dam break at dp = a / dp_div with energy diagnostics; dt = dt_factor x the automatic step."""
    cfg = dam_break.DamBreakConfig(dp=A / dp_div, t_end=t_end, dtype=dtype, **settings)
    s = with_energy_diagnostics(dam_break.build(cfg))
    if dt_factor != 1.0:
        s = s._replace(params=s.params._replace(dt=s.params.dt * dt_factor),
                       n_steps=int(round(s.n_steps / dt_factor)))
    obs = energy_observer(s)
    o0 = {k: float(v) for k, v in obs(s.state0, s.params, s.consts).items()}
    res = simulate(s, observe=obs, progress=False)
    ser = {k: np.concatenate([[o0[k]], np.asarray(v, float)]) for k, v in res.observables.items()}
    work = {k[2:]: v for k, v in ser.items() if k.startswith("W_")}
    b = energy_budget(ser["E_total"], None, work, ser["E_elastic"])
    return dict(case="dam_break", dp=cfg.dp, dp_div=dp_div, t_end=t_end, dt=float(s.params.dt), dt_factor=dt_factor,
                n_steps=s.n_steps, n_fluid=int(np.sum(np.asarray(s.consts.is_fluid))), dtype=dtype,
                settings={k: v for k, v in settings.items()}, wall_time_s=res.wall_time_s, **_budget_row(b))


def orders(rows, key="dt") -> list:
    """Observed orders log(R_k / R_{k+1}) / log(x_k / x_{k+1}) between successive rows (x = dt or dp)."""
    out = []
    for a, b in zip(rows, rows[1:]):
        out.append(float(np.log(a["residual_max"] / b["residual_max"]) / np.log(a[key] / b[key])))
    return out


WATERFALL_KEYS = ("dp", "t_end", "dt", "n_steps", "n_particles", "E_total_0", "E_total_end", "E_elastic_0",
                  "E_elastic_end", "E_in_end", "E_out_end", "inlet_pressure_work_end",
                  "inlet_pressure_work_hydrostatic_end", "feed_elastic_end", "work_end", "dissipated_end",
                  "E_dissipated_end", "budget_residual", "budget_residual_end", "budget_residual_rel_E0",
                  "budget_residual_rel_dissipated", "flags_seen", "wall_time_s", "budget_definition")


def waterfall_budget(overrides: dict, dt_factor: float = 1.0, run_dir=None) -> dict:
    """``run_waterfall`` at ``overrides`` (its files in ``run_dir``; None: none), dt = dt_factor x its step; the
    budget's keys."""
    ov = dict(overrides)
    if dt_factor != 1.0:
        cfg = make_config(ov)
        ov["dt"] = float(Waterfall(cfg).params().dt) * dt_factor
    s = run_waterfall(ov, None if run_dir is None else Path(run_dir), progress=False)
    if s.get("failed"):
        return dict(overrides=overrides, dt_factor=dt_factor, failed=s["failed"])
    return dict(overrides=overrides, dt_factor=dt_factor, dtype=s["settings"]["dtype"],
                **{k: s.get(k) for k in WATERFALL_KEYS})


def diagnostics_cost(overrides: dict, n_steps: int = 600, repeats: int = 3) -> dict:
    """The waterfall's wall time for ``n_steps`` (compilation excluded) with the diagnostics off and on,
    interleaved ``repeats`` times; the ratio of the medians."""
    cfg = make_config(overrides)
    times = {False: [], True: []}
    for _ in range(repeats):
        for on in (False, True):
            wf = Waterfall(cfg, energy_diagnostics=on)
            res = simulate(Setup(wf.model, wf.params(), wf.initial_state(cfg.height), wf.consts, n_steps, {}),
                           observe=wf.observer(), progress=False)
            times[on].append(res.wall_time_s)
    off, on = float(np.median(times[False])), float(np.median(times[True]))
    return dict(overrides=overrides, n_steps=n_steps, n_particles=Waterfall(cfg).layout.n, wall_time_off_s=times[False],
                wall_time_on_s=times[True], median_off_s=off, median_on_s=on, on_over_off=on / off)


def _provenance(quick=False) -> dict:
    return {"command": " ".join([Path(sys.argv[0]).name] + sys.argv[1:]),
            "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
            "git_commit": git_commit(), "cpu_model": cpu_model(), "quick": quick}


def waterfall_runs(cases=({"dp": 0.025, "t_end": 2.2}, {}), out_dir=None, run_dir=None, log=print) -> dict:
    """The waterfall's budget over whole runs (default: dp = 0.025 m over the default 2.2 s, and the default main
    job, dp = 0.00625 m); writes ``energy_budget_waterfall.json``; the runs' files (budget.png, frames) go to
    ``run_dir``/<index> when given."""
    t0 = time.perf_counter()
    out = dict(_provenance(), rows=[])
    for k, ov in enumerate(cases):
        out["rows"].append(waterfall_budget(dict(ov), run_dir=None if run_dir is None else Path(run_dir) / str(k)))
        log(f"waterfall {ov}: {out['rows'][-1].get('work_end')}, residual {out['rows'][-1].get('budget_residual')}")
        if out_dir is not None:  # after each run: a long study keeps what it has
            out["study_wall_time_s"] = round(time.perf_counter() - t0, 1)
            Path(out_dir).mkdir(parents=True, exist_ok=True)
            write_json(Path(out_dir) / "energy_budget_waterfall.json", out)
    return out


def energy_budget_study(quick: bool = False, out_dir=None, log=print) -> dict:
    """Run the cases of the module doc (``quick``: fewer and shorter) and write ``energy_budget.json``."""
    t0 = time.perf_counter()
    out = {**_provenance(quick),
           "budget": "R(t) = E_total(t) + E_elastic(t) - E(0) - S(t) - sum_k W_k(t); W_k from the step's pair sums "
                     "(jaxsph.sph.energy); residual_max = max_t |R|"}
    t_end = 0.06 if quick else 0.2
    inv = dict(viscosity="none", density_diffusion=False)
    with jax.enable_x64(True):
        rows = []
        for f in ((1.0, 0.5) if quick else (1.0, 0.5, 0.25)):
            rows.append(dam_break_budget(10, t_end, f, **inv))
            log(f"inviscid dam break a/10 dt x {f}: residual {rows[-1]['residual_max']:.3g} J/m")
        out["inviscid_dt"] = {"rows": rows, "orders": orders(rows, "dt")}
        rows = []
        for d in ((6, 10) if quick else (8, 12, 16)):
            rows.append(dam_break_budget(d, t_end, **inv))
            log(f"inviscid dam break a/{d}: residual {rows[-1]['residual_max']:.3g} J/m")
        out["inviscid_dp"] = {"rows": rows, "orders": orders(rows, "dp"),
                              "note": "dt = 0.25 h/(c0 + v_ref) follows dp"}
        out["viscous_float64"] = dam_break_budget(10, t_end)
        log(f"viscous dam break float64: {out['viscous_float64']['W_end']}, residual "
            f"{out['viscous_float64']['residual_max']:.3g}")
    out["viscous_float32"] = dam_break_budget(10, t_end, dtype="float32")
    wf_ov = {"dp": 0.025, "t_end": 0.2 if quick else 0.6}
    out["waterfall_main"] = waterfall_budget(wf_ov)
    log(f"waterfall {wf_ov}: {out['waterfall_main'].get('work_end')}, residual "
        f"{out['waterfall_main'].get('budget_residual')}")
    if not quick:
        with jax.enable_x64(True):
            out["waterfall_float64_dt"] = [waterfall_budget(dict(wf_ov, dtype="float64"), f) for f in (1.0, 0.5)]
        r = [w.get("budget_residual") for w in out["waterfall_float64_dt"]]
        out["waterfall_float64_order"] = float(np.log2(r[0] / r[1])) if all(r) else None
        log(f"waterfall float64 dt, dt/2: residual {r}")
        out["waterfall_seed_faithful"] = waterfall_budget(dict(wf_ov, seed_faithful=True))
        log(f"waterfall seed-faithful: {out['waterfall_seed_faithful'].get('work_end')}, residual "
            f"{out['waterfall_seed_faithful'].get('budget_residual')}")
    out["cost"] = diagnostics_cost({"dp": 0.025}, n_steps=300 if quick else 600, repeats=2 if quick else 3)
    log(f"diagnostics cost on/off: {out['cost']['on_over_off']:.3f}")
    out["study_wall_time_s"] = round(time.perf_counter() - t0, 1)
    if out_dir is not None:
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        write_json(out_dir / ("energy_budget_quick.json" if quick else "energy_budget.json"), out)
    return out


__all__ = ["energy_budget_study", "waterfall_runs", "dam_break_budget", "waterfall_budget", "diagnostics_cost", "orders"]
