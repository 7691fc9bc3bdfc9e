"""Validation cases with stated tolerances: hydrostatic tank, Martin & Moyce dam break, Poiseuille channel.

Each ``validate_*`` returns {"case", "metric", "error", "tolerance", "passed", "n_particles", "n_steps",
"wall_time_s", "compile_time_s", ...details}.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from jaxsph import eos
from jaxsph.config import override
from jaxsph.run import simulate
from jaxsph.scenes import dam_break, hydrostatic, poiseuille

# the measured reference data ship with the package (copied from the project's shared/reference, README there)
REFERENCE = Path(os.environ.get("JAXSPH_REFERENCE", Path(__file__).resolve().parents[1] / "data" / "reference"))


def reference_csv(name):
    """Columns of a reference CSV (first line a '#' comment, second the header)."""
    path = REFERENCE / name
    if not path.exists():
        raise FileNotFoundError(f"reference data not found: {path} (set JAXSPH_REFERENCE to the folder)")
    lines = [ln for ln in path.read_text().splitlines() if ln.strip() and not ln.startswith("#")]
    names = [n.strip() for n in lines[0].split(",")]
    rows = np.array([[float(v) for v in ln.split(",")] for ln in lines[1:]])
    return {n: rows[:, k] for k, n in enumerate(names)}


def _result(case, metric, error, tol, setup, res, **extra):
    out = dict(case=case, metric=metric, error=float(error), tolerance=float(tol), passed=bool(error < tol),
               n_particles=int(setup.state0.pos.shape[0]), n_steps=int(res.n_steps),
               wall_time_s=round(res.wall_time_s, 3), compile_time_s=round(res.compile_time_s, 3))
    out.update(extra)
    return out


def validate_hydrostatic(overrides=None, progress=False):
    """Max |P - P_ref(y)| / (rho0 g H) over the fluid below the top two rows after 1 s at rest; P_ref is the
    weakly compressible profile of the same mass (``hydrostatic.compressible_pressure``), and
    ``error_incompressible`` the same against P_atm + rho0 g (H - y)."""
    cfg = override(hydrostatic.HydrostaticConfig(alpha=0.1, dp=0.02), overrides or {})
    s = hydrostatic.build(cfg)
    res = simulate(s, progress=progress)
    f = np.asarray(s.consts.is_fluid)
    rho = np.asarray(res.state.rho)[f]
    prs = np.asarray(eos.pressure(s.model.physics.eos, rho, s.params), float)
    y = np.asarray(res.state.pos, float)[f, 1] - s.meta["origin"][1]
    H = s.meta["depth"]  # the lattice's free surface (depth rounded down to whole rows)
    scale = cfg.rho0 * cfg.g * H
    D = hydrostatic.compressible_depth(s.model.physics.eos, s.params, H)
    below = y < D - 2 * cfg.dp
    p_ref = hydrostatic.compressible_pressure(s.model.physics.eos, s.params, H, y[below])
    err = float(np.max(np.abs(prs[below] - p_ref)) / scale)
    err_inc = float(np.max(np.abs(prs[below] - cfg.p_atm - cfg.rho0 * cfg.g * (H - y[below]))) / scale)
    vmax = float(np.max(np.linalg.norm(np.asarray(res.state.vel)[f], axis=1)))
    vlim = 0.01 * math.sqrt(cfg.g * cfg.depth)
    out = _result("hydrostatic", "max |P - P_ref(y)| / (rho0 g H) below the top two rows, P_ref the weakly "
                  "compressible profile of the same mass", err, 0.02, s, res, v_max=vmax, v_max_tolerance=vlim,
                  error_incompressible=err_inc, surface_depth_m=D)
    out["passed"] = bool(err < 0.02 and vmax < vlim)
    return out


def relative_rms(sim_t, sim_y, ref_t, ref_y, shift=0.0, left=None):
    """sqrt(mean(((y_sim(t_ref - shift) - y_ref) / y_ref)^2)), y_sim interpolated linearly in t."""
    ys = np.interp(np.asarray(ref_t) - shift, sim_t, sim_y, left=left)
    return float(np.sqrt(np.mean(((ys - ref_y) / ref_y) ** 2)))


def front_errors(T, Z, shift_max=0.2, n_shifts=21):
    """The front Z(T) against Martin & Moyce Table 2 (0 < T <= 3): (relative RMS without a shift, the smallest
    over ``n_shifts`` shifts in [0, shift_max], that shift).  Before the simulated start Z = 1."""
    ref = reference_csv("martin_moyce_1952_table2_n2_2_front.csv")
    sel = (ref["T"] <= 3.0) & (ref["T"] > 0)
    Tr, Zr = ref["T"][sel], ref["Z"][sel]
    rms0 = relative_rms(T, Z, Tr, Zr, left=1.0)
    best = min((relative_rms(T, Z, Tr, Zr, float(x), left=1.0), float(x)) for x in np.linspace(0.0, shift_max, n_shifts))
    return rms0, best[0], best[1]


def validate_dam_break(overrides=None, progress=False, shift_max=0.2):
    cfg = override(dam_break.DamBreakConfig(), overrides or {})
    s = dam_break.build(cfg)
    res = simulate(s, observe=dam_break.front_observer(s),
                   progress=progress)
    a = s.meta["a"]
    T = res.times * math.sqrt(2 * cfg.g / a)
    Z = res.observables["front"] / a
    rms0, best_rms, best_shift = front_errors(T, Z, shift_max)
    return _result("dam_break", "relative RMS error of the front Z(T) vs Martin & Moyce Table 2, T <= 3",
                   best_rms, 0.10, s, res, time_shift_T=best_shift, error_without_shift=rms0,
                   T=T[:: max(1, len(T) // 200)].tolist(), Z=Z[:: max(1, len(T) // 200)].tolist())


CASES = {"hydrostatic": validate_hydrostatic, "dam_break": validate_dam_break}


def validate_poiseuille(overrides=None, progress=False):
    cfg = override(poiseuille.PoiseuilleConfig(), overrides or {})
    s = poiseuille.build(cfg)
    res = simulate(s, progress=progress)
    f = np.asarray(s.consts.is_fluid)
    y = np.asarray(res.state.pos)[f, 1] - s.meta["y0"]
    u = np.asarray(res.state.vel)[f, 0]
    t = res.n_steps * float(s.params.dt)
    exact = poiseuille.series(y, t, s.meta["L"], cfg.force, cfg.nu)
    err = float(np.max(np.abs(u - exact)) / s.meta["u_max"])
    return _result("poiseuille", "max |u - u_series| / u_max at t_end", err, 0.02, s, res, u_max=s.meta["u_max"],
                   t_end=t)


CASES["poiseuille"] = validate_poiseuille
