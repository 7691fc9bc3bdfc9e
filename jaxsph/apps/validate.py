"""Validation cases with stated tolerances: hydrostatic tank (2-D and 3-D), Martin & Moyce dam break (front and
residual column height), Poiseuille channel, far-wall impact pressure against Buchner (2002) and Lobovsky et al.
(2014), SPHERIC Test 2 (3-D dam break on an obstacle against MARIN's measurements).

Each ``validate_*`` returns {"case", "metric", "error", "tolerance", "passed", "n_particles", "n_steps",
"wall_time_s", "compile_time_s", ...details}.
"""

from __future__ import annotations

import math

import jax
import numpy as np

from jaxsph import eos
from jaxsph.apps import measured as M
from jaxsph.apps.measured import front_errors, reference_csv
from jaxsph.config import override
from jaxsph.flags import Flag
from jaxsph.observables import PROBES, pressure_probe
from jaxsph.run import simulate
from jaxsph.run.health import FATAL_DEFAULT
from jaxsph.scenes import dam_break, hydrostatic, poiseuille, spheric2

def _result(case, metric, error, tol, setup, res, **extra):
    out = dict(case=case, metric=metric, error=float(error), tolerance=float(tol), passed=bool(error < tol),
               n_particles=int(setup.state0.pos.shape[0]), n_steps=int(res.n_steps),
               wall_time_s=round(res.wall_time_s, 3), compile_time_s=round(res.compile_time_s, 3))
    out.update(extra)
    return out


def floor_pressures(setup, state):
    """{method: (K,) pressure (Pa)} on the floor of a hydrostatic tank read by each method of
    ``observables.pressure_probe`` (one jit for all) at the points y = 0 whose whole kernel support lies over the
    floor away from the side walls (x from 2h to width - 2h, one per spacing; in 3-D along the tank's mid-line);
    empty arrays where the tank is too narrow for one such point."""
    ph = setup.model.physics
    f = np.asarray(setup.consts.is_fluid)
    x0 = np.asarray(setup.state0.pos, float)[f].min(0) - np.asarray(setup.meta["origin"]) - 0.5 * ph.dp
    x1 = np.asarray(setup.state0.pos, float)[f].max(0) - np.asarray(setup.meta["origin"]) + 0.5 * ph.dp
    r = ph.cutoff
    xs = np.arange(x0[0] + r, x1[0] - r + 1e-9, ph.dp)
    if not len(xs):
        return {m: np.zeros(0) for m in PROBES}
    pts = np.zeros((len(xs), ph.dim))
    pts[:, 0] = xs
    if ph.dim == 3:
        pts[:, 1] = 0.5 * (x0[1] + x1[1])
    probes = {m: pressure_probe(setup, pts, m) for m in PROBES}
    out = jax.jit(lambda st, p: {m: fn(st, p) for m, fn in probes.items()})(state, setup.params)
    return {m: np.asarray(v, float) for m, v in out.items()}


def validate_hydrostatic(overrides=None, progress=False):
    """Max |P - P_ref(y)| / (rho0 g H) over the fluid below the top two rows after 1 s at rest; P_ref is the
    weakly compressible profile of the same mass (``hydrostatic.compressible_pressure``), and
    ``error_incompressible`` the same against P_atm + rho0 g (H - y).  ``error_bottom``: |mean P - mean P_ref|
    / (rho0 g H) over the bottom fluid row (the bottom pressure); ``error_bottom_wall``: max |P_floor -
    P_ref(0)| / (rho0 g H) of the floor's pressure read by the scene's ``pressure_probe`` (``floor_pressures``;
    every probe method in ``error_bottom_wall_by_probe``); in 3-D (``--set dim=3``) that is the case's
    metric (tolerance 1 %), with the profile's max error still within 2 %.  In 3-D the kernel is the quintic
    spline at h = dp unless ``kernel`` or ``h_factor`` is set: its lattice moment sum_j V_j (x_j - x_i) dW/dx
    is 1.0010 against 0.9935 for the cubic at h = 1.3 dp (bottom pressure +0.94 % against +1.64 % measured,
    studies/results/hydrostatic_3d.json)."""
    ov = overrides or {}
    cfg = override(hydrostatic.HydrostaticConfig(alpha=0.1, dp=0.02), ov)
    if cfg.dim == 3 and "kernel" not in ov and "h_factor" not in ov:
        cfg = override(cfg, {"kernel": "quintic", "h_factor": 1.0})
    s = hydrostatic.build(cfg)
    res = simulate(s, progress=progress)
    f = np.asarray(s.consts.is_fluid)
    rho = np.asarray(res.state.rho)[f]
    prs = np.asarray(eos.pressure(s.model.physics.eos, rho, s.params), float)
    y = np.asarray(res.state.pos, float)[f, -1] - s.meta["origin"][-1]
    H = s.meta["depth"]  # the lattice's free surface (depth rounded down to whole rows)
    scale = cfg.rho0 * cfg.g * H
    D = hydrostatic.compressible_depth(s.model.physics.eos, s.params, H)
    below = y < D - 2 * cfg.dp
    p_ref = hydrostatic.compressible_pressure(s.model.physics.eos, s.params, H, y[below])
    err = float(np.max(np.abs(prs[below] - p_ref)) / scale)
    err_inc = float(np.max(np.abs(prs[below] - cfg.p_atm - cfg.rho0 * cfg.g * (H - y[below]))) / scale)
    vmax = float(np.max(np.linalg.norm(np.asarray(res.state.vel)[f], axis=1)))
    vlim = 0.01 * math.sqrt(cfg.g * cfg.depth)
    bottom = y < cfg.dp
    p_bot = float(np.mean(prs[bottom]))
    p_bot_ref = float(np.mean(hydrostatic.compressible_pressure(s.model.physics.eos, s.params, H, y[bottom])))
    err_bot = abs(p_bot - p_bot_ref) / scale
    floor_ref = float(hydrostatic.compressible_pressure(s.model.physics.eos, s.params, H, 0.0))
    floor = floor_pressures(s, res.state)
    # a tank narrower than two kernel supports has no floor point clear of the side walls: no floor reading
    err_floor = {m: float(np.max(np.abs(v - floor_ref)) / scale) if v.size else None for m, v in floor.items()}
    floor_mean = float(np.mean(floor[cfg.pressure_probe])) if floor[cfg.pressure_probe].size else None
    extra = dict(v_max=vmax, v_max_tolerance=vlim, error_incompressible=err_inc, surface_depth_m=D,
                 error_bottom=err_bot, bottom_pressure_pa=p_bot, bottom_pressure_ref_pa=p_bot_ref, dim=cfg.dim,
                 pressure_probe=cfg.pressure_probe, error_bottom_wall=err_floor[cfg.pressure_probe],
                 error_bottom_wall_by_probe=err_floor, bottom_wall_pressure_pa=floor_mean,
                 bottom_wall_pressure_ref_pa=floor_ref)
    if cfg.dim == 3:
        out = _result("hydrostatic", "|mean P - mean P_ref| / (rho0 g H) over the bottom fluid row (3-D tank), "
                      "P_ref the weakly compressible profile of the same mass", err_bot, 0.01, s, res,
                      error_profile=err, error_profile_tolerance=0.02, **extra)
        out["passed"] = bool(err_bot < 0.01 and err < 0.02 and vmax < vlim)
        return out
    out = _result("hydrostatic", "max |P - P_ref(y)| / (rho0 g H) below the top two rows, P_ref the weakly "
                  "compressible profile of the same mass", err, 0.02, s, res, **extra)
    out["passed"] = bool(err < 0.02 and vmax < vlim)
    return out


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

# default spacings of the measured-reference cases: the dam break's own default (a/25), the pressure cases at
# H/20 (the middle spacing of the quick convergence study); each takes about 10-20 s on 2 cores
PRESSURE_DP = {"buchner_pressure": M.BUCHNER_H / 20, "lobovsky_pressure": M.LOBOVSKY_H / 20}
# the scene each case builds (its settings are that scene's, ``--set`` as for ``jaxsph run``)
CASE_SCENES = {"dam_break_height": "dam_break", "buchner_pressure": "dam_break", "lobovsky_pressure": "dam_break"}
# cases ``validate all`` leaves out unless asked (``--include-slow``): SPHERIC Test 2 takes 16-35 min on 2 cores
SLOW_CASES = ("spheric2",)


def _failed(criteria):
    return [k for k, ok in criteria.items() if not ok]


def validate_dam_break_height(overrides=None, progress=False):
    """Residual column height at the back wall H(tau) = h / (n^2 a) against Martin & Moyce (1952) Table 6
    (n^2 = 2, tau = t sqrt(g/a) <= 7.4): relative RMS <= 5 % (issue 19).  The run and metric are the convergence
    study's ``dam_break_height`` (``measured.dam_break_rows``: tank 15 a long, height counted in a band 2 dp wide
    along the back wall), at the dam break's default dp = a/25 unless ``--set dp=...``."""
    cfg = override(dam_break.DamBreakConfig(), overrides or {})
    _, row, ser = M.dam_break_rows(cfg.dp, overrides, progress=progress)
    criteria = dict(rms=bool(row["error"] <= M.HEIGHT_RMS_TOL))
    return dict(case="dam_break_height", metric="relative RMS of the back-wall height H(tau) = h/(n^2 a) vs Martin "
                "& Moyce 1952 Table 6 (n^2 = 2), tau = t sqrt(g/a) <= 7.4", error=row["error"],
                tolerance=M.HEIGHT_RMS_TOL, passed=all(criteria.values()), criteria=criteria, failed=_failed(criteria),
                n_particles=row["n_particles"], n_steps=row["n_steps"], wall_time_s=row["wall_time_s"],
                compile_time_s=row["compile_time_s"], dp=row["dp"], reference=M.HEIGHT_REFERENCE,
                probe=dict(kind="fluid count in a band along the back wall", band_width_dp=M.BAND,
                           height="count x dp / band width"), tank_length_a=15.0,
                series=dict(tau=np.asarray(ser["tau"]).tolist(), H=np.asarray(ser["H"]).tolist()))


def _validate_pressure(name, reference, overrides, progress):
    ov = dict(overrides or {})
    dp = override(dam_break.DamBreakConfig(), dict(ov, dp=ov.get("dp", repr(PRESSURE_DP[name])))).dp
    row, ser = M.pressure_row(name, dp, ov, progress=progress, methods=())  # the scene's probe only
    criteria = M.pressure_criteria(row)
    width, H, L, z_probe, ref_file = M.PRESSURE_SETUPS[name]
    return dict(case=name, metric=f"RMS(filtered P_sim - P_meas) / max P_meas, P = p/(rho0 g H) at the far wall "
                f"{z_probe:g} m above the floor, T = t sqrt(g/H) <= {M.PRESSURE_T_END:g} ({reference})",
                error=row["error"], tolerance=M.PRESSURE_RMS_TOL, passed=all(criteria.values()), criteria=criteria,
                failed=_failed(criteria), n_particles=row["n_particles"], n_steps=row["n_steps"],
                wall_time_s=row["wall_time_s"], compile_time_s=row["compile_time_s"], dp=row["dp"],
                peak=row["peak"], peak_measured=row["peak_measured"], peak_error=row["peak_error"],
                peak_tolerance=M.PEAK_TOL, arrival_T=row["arrival_T"], arrival_T_measured=row["arrival_T_measured"],
                arrival_error=row["arrival_error"], arrival_tolerance=M.ARRIVAL_TOL,
                filter=dict(kind="centred moving average", width_T=M.FILTER_T),
                probe=dict(method=row["probe"], point_m=[L, z_probe], sampling="every step",
                           methods="observables.pressure_probe (shepard: kernel-weighted average over the fluid "
                                   "within the kernel support of the wall point; wall: Adami 2012 extrapolation; "
                                   "linear: mDBC first order)"),
                arrival_level_P=M.ARRIVAL_P, peak_window_T=M.PEAK_WINDOW_T, setup_m=dict(column_width=width,
                column_height=H, tank_length=L), reference=ref_file,
                series=dict(T=np.asarray(ser["T"]).tolist(), P=np.asarray(ser["P"]).tolist()))


def validate_buchner_pressure(overrides=None, progress=False):
    """Far-wall impact pressure of a 2-D dam break (column 2H x H, H = 0.6 m, tank 5.366 H) at 0.2 H against
    Buchner (2002): first peak within 15 %, its arrival within 3 %, RMS of (filtered simulation - measurement) up
    to T = 7 at most 20 % of the measured peak (issue 19).  Run, probe, filter and metric are the convergence
    study's ``buchner_pressure`` (``measured.pressure_row``), read by the scene's probe alone (``--set
    pressure_probe=wall`` or ``linear`` for the others; the study reads all three); default dp = H/20 unless
    ``--set dp=...``."""
    return _validate_pressure("buchner_pressure", "Buchner 2002", overrides, progress)


def validate_lobovsky_pressure(overrides=None, progress=False):
    """Far-wall impact pressure of a 2-D dam break (column 0.6 m x 0.3 m, tank 1.61 m) at sensor 1, 3 mm above the
    floor, against Lobovsky et al. (2014), with the targets and the pipeline of ``validate_buchner_pressure``;
    default dp = H/20 = 0.015 m unless ``--set dp=...``."""
    return _validate_pressure("lobovsky_pressure", "Lobovsky et al. 2014", overrides, progress)


CASES["dam_break_height"] = validate_dam_break_height
CASES["buchner_pressure"] = validate_buchner_pressure
CASES["lobovsky_pressure"] = validate_lobovsky_pressure

# SPHERIC Test 2 tolerances (issue 23): gauge RMS over t <= 1.5 s, front arrival (first height above 0.01 m) at
# H3/H2/H1, P1 impact arrival and first peak
SPHERIC2_RMS_TOL = 0.025  # m
SPHERIC2_RMS_T = 1.5  # s
SPHERIC2_ARRIVAL_H = 0.01  # m
SPHERIC2_ARRIVAL_TOL = 0.05  # s
SPHERIC2_P1_ARRIVAL_TOL = 0.02  # s
SPHERIC2_P1_PEAK_TOL = 0.30  # relative
SPHERIC2_P1_THRESHOLD = 0.25  # P / (rho g H) that marks the impact's arrival
SPHERIC2_P1_FILTER_S = 0.005  # moving-average width of the P1 signal (s)
SPHERIC2_P1_PEAK_WINDOW_S = 0.05  # the first peak: the filtered maximum within this time after arrival (s)


def first_crossing(t, y, level):
    """First time (s) at which ``y`` rises above ``level``, linearly interpolated between samples; None if never."""
    t, y = np.asarray(t, float), np.asarray(y, float)
    k = np.flatnonzero(y > level)
    if len(k) == 0:
        return None
    i = int(k[0])
    if i == 0:
        return float(t[0])
    return float(t[i - 1] + (level - y[i - 1]) * (t[i] - t[i - 1]) / (y[i] - y[i - 1]))


def moving_average(t, y, width):
    """Centred moving average of ``y`` over ``width`` seconds (uniform sampling assumed; edges: shrinking window)."""
    y = np.asarray(y, float)
    dt = float(np.median(np.diff(t))) if len(t) > 1 else width
    n = max(1, int(round(width / dt)))
    c = np.concatenate([[0.0], np.cumsum(y)])
    k = np.arange(len(y))
    lo, hi = np.clip(k - n // 2, 0, len(y)), np.clip(k - n // 2 + n, 0, len(y))
    return (c[hi] - c[lo]) / np.maximum(hi - lo, 1)


def spheric2_reference():
    """MARIN's gauges {t, H1..H4} (m, s) and Kleefsman et al.'s P1 {t, p} (s, Pa; from T = t sqrt(g/H),
    P = p/(rho g H), H = 0.55 m, rho = 1000 kg/m^3, g = 9.81 m/s^2; the file comments give the axes)."""
    h = reference_csv("marin_spheric2_water_heights.csv")
    gauges = {"t": h["t"]}
    for k in h:
        if k != "t":
            gauges[k.split("_")[0]] = h[k]
    p = reference_csv("kleefsman_2005_spheric2_p1.csv")
    H, g = spheric2.COLUMN[2], 9.81
    return gauges, {"t": p["T"] / math.sqrt(g / H), "p": p["P"] * 1000.0 * g * H}


def spheric2_compare(t, heights: dict, p1, t_end=None):
    """The comparison of ``validate_spheric2`` from a simulated record: times t (s), {H1..H4: heights (m)}, P1 (Pa).
    Returns the metrics dict (RMS per gauge over t <= 1.5 s and over the whole simulated record, arrivals, P1)."""
    ref, pref = spheric2_reference()
    t = np.asarray(t, float)
    t_end = float(t[-1]) if t_end is None else t_end
    out = {"gauges": {}}
    for g in ("H1", "H2", "H3", "H4"):
        y = np.asarray(heights[g], float)
        tr, yr = ref["t"], ref[g]
        sim = np.interp(tr, np.concatenate([[0.0], t]), np.concatenate([[y[0]], y]))
        win = tr <= min(SPHERIC2_RMS_T, t_end) + 1e-9
        whole = tr <= t_end + 1e-9
        d = dict(rms_m=float(np.sqrt(np.mean((sim[win] - yr[win]) ** 2))),
                 rms_whole_m=float(np.sqrt(np.mean((sim[whole] - yr[whole]) ** 2))), rms_window_s=[0.0, float(min(SPHERIC2_RMS_T, t_end))],
                 max_m=float(np.max(y)), ref_max_m=float(np.max(yr[win])))
        if g != "H4":
            a, ar = first_crossing(t, y, SPHERIC2_ARRIVAL_H), first_crossing(tr, yr, SPHERIC2_ARRIVAL_H)
            d.update(arrival_s=a, ref_arrival_s=ar, arrival_error_s=None if a is None else abs(a - ar))
        out["gauges"][g] = d
    rho_g_H = 1000.0 * 9.81 * spheric2.COLUMN[2]
    pf = moving_average(t, p1, SPHERIC2_P1_FILTER_S)
    level = SPHERIC2_P1_THRESHOLD * rho_g_H
    a, ar = first_crossing(t, pf, level), first_crossing(pref["t"], pref["p"], level)
    peak = None
    if a is not None:
        win = (t >= a) & (t <= a + SPHERIC2_P1_PEAK_WINDOW_S)
        peak = float(np.max(pf[win]))
    wr = (pref["t"] >= ar) & (pref["t"] <= ar + SPHERIC2_P1_PEAK_WINDOW_S)
    peak_ref = float(np.max(pref["p"][wr]))
    out["P1"] = dict(arrival_s=a, ref_arrival_s=ar, arrival_error_s=None if a is None else abs(a - ar),
                     peak_pa=peak, ref_peak_pa=peak_ref,
                     peak_error=None if peak is None else abs(peak - peak_ref) / peak_ref,
                     raw_max_pa=float(np.max(p1)), threshold_pa=level, filter_s=SPHERIC2_P1_FILTER_S,
                     peak_window_s=SPHERIC2_P1_PEAK_WINDOW_S)
    return out


def spheric2_passed(cmp: dict) -> dict:
    """Each criterion of ``validate_spheric2`` -> bool."""
    ok = {f"rms_{g}": d["rms_m"] <= SPHERIC2_RMS_TOL for g, d in cmp["gauges"].items()}
    for g in ("H3", "H2", "H1"):
        e = cmp["gauges"][g]["arrival_error_s"]
        ok[f"arrival_{g}"] = e is not None and e <= SPHERIC2_ARRIVAL_TOL
    p = cmp["P1"]
    ok["P1_arrival"] = p["arrival_error_s"] is not None and p["arrival_error_s"] <= SPHERIC2_P1_ARRIVAL_TOL
    ok["P1_peak"] = p["peak_error"] is not None and p["peak_error"] <= SPHERIC2_P1_PEAK_TOL
    return ok


def validate_spheric2(overrides=None, progress=False, every_s=0.005):
    """SPHERIC Test 2 (``jaxsph.scenes.spheric2``, default dp 0.05 m over 1.5 s) against MARIN's gauges H1-H4
    (RMS <= 0.025 m over t <= 1.5 s; front arrival, first height above 0.01 m, within 0.05 s at H3, H2, H1) and
    Kleefsman et al.'s P1 (arrival, the first rise of the 5 ms moving average above 0.25 rho g H, within 0.02 s;
    its maximum within 0.05 s after arrival within 30 % of the measured first peak).  ``error``: the largest
    gauge RMS (m).  The series (every ``every_s`` s; P1 raw) are returned for plotting.

    A fluid particle that crosses a wall (or then leaves the box) does not stop the run: ``wall_crossings`` is the
    largest number inside walls at any step, ``outside_end`` the number outside the tank or inside the obstacle at
    the end with their bounding box."""
    cfg = override(spheric2.Spheric2Config(), overrides or {})
    s = spheric2.build(cfg)
    fatal = FATAL_DEFAULT & ~int(Flag.WALL_CROSSING | Flag.LEFT_BOX)
    res = simulate(s, observe=spheric2.gauge_observer(s), progress=progress, fatal=fatal)
    t = np.asarray(res.times, float)
    obs = {k: np.asarray(v, float) for k, v in res.observables.items()}
    cmp = spheric2_compare(t, obs, obs["P1"], t_end=float(t[-1]))
    ok = spheric2_passed(cmp)
    err = max(d["rms_m"] for d in cmp["gauges"].values())
    stride = max(1, int(round(every_s / float(s.params.dt))))
    m = s.meta
    pos_end = np.asarray(res.state.pos, float)[: m["n_fluid"]] - m["origin"]
    olo, ohi = m["obstacle"]
    L, W, _ = m["tank"]
    out_tank = np.any(pos_end < -cfg.dp, 1) | (pos_end[:, 0] > L + cfg.dp) | (pos_end[:, 1] > W + cfg.dp)
    in_obst = np.all((pos_end > olo + cfg.dp) & (pos_end < ohi - cfg.dp), 1)
    bad = out_tank | in_obst
    strays = dict(outside_end=int(bad.sum()), outside_tank_end=int(out_tank.sum()), inside_obstacle_end=int(in_obst.sum()),
                  outside_box_m=[pos_end[bad].min(0).tolist(), pos_end[bad].max(0).tolist()] if bad.any() else None,
                  wall_crossings=int(res.health.crossings), flags=int(res.health.flags))
    out = _result("spheric2", "largest RMS error (m) of the gauges H1-H4 against MARIN over t <= 1.5 s (all "
                  "criteria in 'criteria')", err, SPHERIC2_RMS_TOL, s, res, dp=cfg.dp, dt=float(s.params.dt),
                  n_fluid=m["n_fluid"], n_wall=m["n_wall"], n_obstacle=m["n_obstacle"], column_m=list(m["column"]),
                  volume_error=m["volume_error"], regrows=res.regrows, neighbor_capacity=res.capacity,
                  criteria=ok, comparison=cmp, **strays, series=dict(t=t[::stride].tolist(),
                                                          **{k: v[::stride].tolist() for k, v in obs.items()}),
                  p1_series=dict(t=t.tolist(), p=obs["P1"].tolist()))
    out["passed"] = bool(all(ok.values()))
    return out


CASES["spheric2"] = validate_spheric2
