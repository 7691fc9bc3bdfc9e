"""Convergence with resolution: six 2-D cases, each run at spacings that halve, with the observed order.

For each case the study records, per spacing, the error against its reference, the wall time without
compilation, the particle count and the steps, and the observed order p = log2(e_coarse / e_fine) of each
refinement.  ``convergence(quick)`` returns (and with ``out_dir`` writes ``convergence.json`` and one log-log plot
per case)::

    {"cases": {NAME: {"metric": str, "rows": [{"dp", "error", "wall_time_s", "n_particles", "n_steps", ...}],
                      "observed_order": [...]}}, "quick": bool}

Cases and references (``jaxsph/data/reference``, units and time axes in its README):

- ``hydrostatic``: tank of depth H = 0.3 m at rest for 1 s; max |P - P_ref(y)| / (rho0 g H) over the fluid below
  the top two rows.  P_ref is the hydrostatic profile of the same weakly compressible fluid
  (``hydrostatic.compressible_pressure``); each row also gives ``error_incompressible`` against rho0 g (H - y),
  which cannot fall below about g H / (2 c0^2) (0.25 % at the default c0 = 10 sqrt(2 g H)).
- ``poiseuille``: max |u - u_series| / u_max at t = 0.5 s (Morris et al. 1997 series).
- ``dam_break_front``: relative RMS of the surge front Z(T) against Martin & Moyce (1952) Table 2, T <= 3, without
  a time shift (``error``) and with the best shift in [0, 0.2] (``error_shifted``, ``time_shift_T``);
  ``self_difference``: RMS of Z(T) against the next coarser run's, relative to Z.
- ``dam_break_height``: relative RMS of the residual column height at the back wall H(tau) against Martin & Moyce
  Table 6 over its measured range tau = t sqrt(g/a) <= 7.4 (the height from the water in a band 2 dp wide along
  the wall, ``back_wall_height``).  The same runs as the front, in a tank 15 a long so
  that no reflection from the far wall reaches the back wall within the record.
- ``buchner_pressure`` / ``lobovsky_pressure``: the far-wall pressure P = p / (rho0 g H) at Buchner's (2002)
  probe (0.2 H) and Lobovsky et al.'s (2014) sensor 1 (3 mm above the floor), T = t sqrt(g/H) <= 7.  The probe
  is the kernel-weighted (Shepard) average over the fluid within the kernel support of the wall point
  (``observables.pressure_probe``), sampled every step and filtered by a centred moving average of 0.1 in T.
  ``error``: RMS of (filtered simulation - measurement) at the measured times, relative to the measured peak;
  ``peak_error``: relative error of the first impact peak (maximum within 0.5 in T after arrival); ``arrival_error``:
  relative error of the arrival time (the first T at which P exceeds 0.25).  ``pressure_probe`` (a scene
  setting, default ``shepard``) picks the probe of ``error`` (``observables.pressure_probe``: ``wall`` is the
  Adami 2012 extrapolation to the wall point, ``linear`` the mDBC first-order one); ``by_probe`` holds the
  scores of every probe method on the same run.  Hydrostatic rows also give ``error_bottom`` (the bottom fluid
  row's mean pressure) and ``error_bottom_wall`` (the floor's pressure read by the scene's probe at points along
  the floor, ``validate_hydrostatic``).
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from jaxsph.apps.provenance import cpu_model
from jaxsph.apps.measured import (BUCHNER_H, LOBOVSKY_H, MM_A, dam_break_rows,
                                  pressure_row, reference_csv, relative_rms)
from jaxsph.apps.validate import validate_hydrostatic, validate_poiseuille
from jaxsph.config import ConfigError, override
from jaxsph.flags import SimulationError
from jaxsph.io.atomic import write_json
from jaxsph.io.plots import plot_xy
from jaxsph.scenes import dam_break
from jaxsph.scenes.hydrostatic import HydrostaticConfig
from jaxsph.scenes.poiseuille import PoiseuilleConfig

CASE_NAMES = ("hydrostatic", "poiseuille", "dam_break_front", "dam_break_height", "buchner_pressure",
              "lobovsky_pressure")

# spacings of each case (each half the previous); the quick set fits the default suite's budget
SPACINGS = {
    "hydrostatic": ([0.3 / 15, 0.3 / 30, 0.3 / 60], [0.3 / 10, 0.3 / 20, 0.3 / 40]),
    "poiseuille": ([1e-3 / 10, 1e-3 / 20, 1e-3 / 40], [1e-3 / 10, 1e-3 / 20, 1e-3 / 40]),
    "dam_break": ([MM_A / 25, MM_A / 50, MM_A / 100], [MM_A / 10, MM_A / 20, MM_A / 40]),
    "buchner_pressure": ([BUCHNER_H / 20, BUCHNER_H / 40, BUCHNER_H / 80], [BUCHNER_H / 10, BUCHNER_H / 20, BUCHNER_H / 40]),
    "lobovsky_pressure": ([LOBOVSKY_H / 20, LOBOVSKY_H / 40, LOBOVSKY_H / 80],
                          [LOBOVSKY_H / 10, LOBOVSKY_H / 20, LOBOVSKY_H / 40]),
}

METRICS = {
    "hydrostatic": "max |P - P_ref(y)| / (rho0 g H) below the top two rows, P_ref the weakly compressible hydrostatic "
                   "profile of the same mass",
    "poiseuille": "max |u - u_series| / u_max at t = 0.5 s",
    "dam_break_front": "relative RMS of Z(T) vs Martin & Moyce Table 2, 0 < T <= 3, no time shift",
    "dam_break_height": "relative RMS of the back-wall height H(tau) vs Martin & Moyce Table 6, tau <= 7.4",
    "buchner_pressure": "RMS(filtered P_sim - P_meas) / max P_meas, far wall at 0.2 H, T <= 7 (Buchner 2002)",
    "lobovsky_pressure": "RMS(filtered P_sim - P_meas) / max P_meas, far wall 3 mm above the floor, T <= 7 "
                         "(Lobovsky et al. 2014)",
}


def observed_orders(errors):
    """p = log2(e_coarse / e_fine) for each refinement (None where an error is not positive and finite)."""
    out = []
    for a, b in zip(errors[:-1], errors[1:]):
        ok = all(np.isfinite(x) and x > 0 for x in (a, b))
        out.append(float(math.log2(a / b)) if ok else None)
    return out


def failed_row(dp, err):
    """The row of a run that stopped (``SimulationError``) or was refused (``ConfigError``): error NaN and why."""
    return dict(dp=float(dp), error=float("nan"), wall_time_s=0.0, n_particles=0, n_steps=0, failed=str(err))


# ------------------------------------------------------------------------------------------- static cases
def hydrostatic_row(dp, overrides=None):
    r = validate_hydrostatic(dict(overrides or {}, dp=repr(dp)))
    return dict(dp=float(dp), error=r["error"], wall_time_s=r["wall_time_s"], n_particles=r["n_particles"],
                n_steps=r["n_steps"], error_incompressible=r["error_incompressible"], v_max=r["v_max"],
                error_bottom=r["error_bottom"], error_bottom_wall=r["error_bottom_wall"],
                error_bottom_wall_by_probe=r["error_bottom_wall_by_probe"])


def poiseuille_row(dp, overrides=None):
    r = validate_poiseuille(dict(overrides or {}, dp=repr(dp), t_end="0.5"))
    return dict(dp=float(dp), error=r["error"], wall_time_s=r["wall_time_s"], n_particles=r["n_particles"],
                n_steps=r["n_steps"])


# ------------------------------------------------------------------------------------------- the study
def check_overrides(overrides: dict, cases) -> None:
    """Refuse (ConfigError, before any run) a setting that one of ``cases``' scenes does not have or accept: a
    setting of the study applies to every case, so a failure inside the first run would hide it as a failed row."""
    scenes = {"hydrostatic": HydrostaticConfig, "poiseuille": PoiseuilleConfig}
    for cls in dict.fromkeys(scenes.get(name, dam_break.DamBreakConfig) for name in CASE_NAMES if name in cases):
        override(cls(), dict(overrides))


def convergence(quick=False, overrides=None, out_dir=None, log=print, cases=None):
    """Run the study (``quick``: the coarse spacings of the default suite); ``cases``: a subset of CASE_NAMES."""
    want = set(cases or CASE_NAMES)
    pick = 1 if quick else 0
    ov = dict(overrides or {})
    check_overrides(ov, want)
    out = {name: {"metric": METRICS[name], "rows": []} for name in CASE_NAMES if name in want}
    series = {}
    t0 = time.perf_counter()
    for name, fn in (("hydrostatic", hydrostatic_row), ("poiseuille", poiseuille_row)):
        for dp in SPACINGS[name][pick] if name in want else ():
            try:
                out[name]["rows"].append(fn(dp, ov))
            except (SimulationError, ConfigError) as e:
                out[name]["rows"].append(failed_row(dp, e))
            log(f"{name} dp={dp:.4g}: error {out[name]['rows'][-1]['error']:.3g}")
    if want & {"dam_break_front", "dam_break_height"}:
        prev = None
        for dp in SPACINGS["dam_break"][pick]:
            try:
                fr, hr, ser = dam_break_rows(dp, ov)
            except (SimulationError, ConfigError) as e:
                for name in ("dam_break_front", "dam_break_height"):
                    if name in out:
                        out[name]["rows"].append(failed_row(dp, e))
                log(f"dam break dp={dp:.4g}: {e}")
                prev = None
                continue
            if prev is not None:  # self-convergence: the difference from the next coarser run
                fr["self_difference"] = relative_rms(prev["T"], prev["Z"], ser["T"], ser["Z"])
            prev = ser
            series.setdefault("dam_break_front", []).append((dp, ser["T"], ser["Z"]))
            series.setdefault("dam_break_height", []).append((dp, ser["tau"], ser["H"]))
            for name, row in (("dam_break_front", fr), ("dam_break_height", hr)):
                if name in out:
                    out[name]["rows"].append(row)
            log(f"dam break dp={dp:.4g}: front {fr['error']:.3g} (shifted {fr['error_shifted']:.3g} at "
                f"{fr['time_shift_T']:.3g}), height {hr['error']:.3g}")
    for name in ("buchner_pressure", "lobovsky_pressure"):
        for dp in SPACINGS[name][pick] if name in want else ():
            try:
                row, ser = pressure_row(name, dp, ov)
            except (SimulationError, ConfigError) as e:
                out[name]["rows"].append(failed_row(dp, e))
                log(f"{name} dp={dp:.4g}: {e}")
                continue
            out[name]["rows"].append(row)
            series.setdefault(name, []).append((dp, ser["T"], ser["P"]))
            series[name + "_ref"] = (ser["T_ref"], ser["P_ref"])
            log(f"{name} dp={dp:.4g}: error {row['error']:.3g}, peak {row['peak_error']:+.3g}, "
                f"arrival {row['arrival_error']:+.3g}")
    for case in out.values():
        case["observed_order"] = observed_orders([r["error"] for r in case["rows"]])
    result = {"cases": out, "quick": quick, "study_wall_time_s": round(time.perf_counter() - t0, 1),
              "cpu_model": cpu_model()}
    if out_dir is not None:
        write(out_dir, result, series)
    return result


def write(out_dir, result, series=None):
    """``convergence.json``, ``convergence_<case>.png`` (error against dp, log-log) and the signals of the
    dam-break and pressure cases at each spacing against the measurements (``convergence_<case>_signal.png``)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    name = "convergence_quick" if result.get("quick") else "convergence"
    write_json(out_dir / f"{name}.json", result)
    for case, c in result["cases"].items():
        rows = [r for r in c["rows"] if np.isfinite(r["error"]) and r["error"] > 0]
        if len(rows) < 2:
            continue
        dps = [r["dp"] for r in rows]
        ys = {"error": (dps, [r["error"] for r in rows])}
        e0 = rows[0]["error"]
        ys["order 1"] = (dps, [e0 * (d / dps[0]) for d in dps])
        ys["order 2"] = (dps, [e0 * (d / dps[0]) ** 2 for d in dps])
        plot_xy(out_dir / f"{name}_{case}.png", None, ys, "particle spacing dp (m)", "error",
                f"{case}: {c['metric'][:60]}", loglog=True)
    for case, runs in (series or {}).items():
        if case.endswith("_ref"):
            continue
        ys = {f"dp = {dp:.3g} m": (list(map(float, t)), list(map(float, y))) for dp, t, y in runs}
        pts = None
        if case + "_ref" in series:
            tr, pr = series[case + "_ref"]
            pts = {"measured": (list(map(float, tr)), list(map(float, pr)))}
        elif case == "dam_break_front":
            ref = reference_csv("martin_moyce_1952_table2_n2_2_front.csv")
            pts = {"Martin & Moyce Table 2": (ref["T"].tolist(), ref["Z"].tolist())}
        elif case == "dam_break_height":
            ref = reference_csv("martin_moyce_1952_table6_n2_2_height.csv")
            pts = {"Martin & Moyce Table 6": (ref["tau"].tolist(), ref["H"].tolist())}
        xl = {"dam_break_front": "T = t sqrt(2g/a)", "dam_break_height": "tau = t sqrt(g/a)"}.get(case, "T = t sqrt(g/H)")
        yl = {"dam_break_front": "Z = z/a", "dam_break_height": "H = h/(n^2 a)"}.get(case, "P = p/(rho0 g H)")
        plot_xy(out_dir / f"{name}_{case}_signal.png", None, ys, xl, yl, case, markers=False, extra_points=pts)
