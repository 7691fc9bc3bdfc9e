"""The comparisons against measured references shared by ``jaxsph validate`` and the convergence study
(``jaxsph study convergence``): the reference data, the Martin & Moyce (1952) dam-break front (Table 2) and
residual column height at the back wall (Table 6), and the far-wall impact pressure against Buchner (2002) and
Lobovsky et al. (2014), with the targets of issue 19.

Front: relative RMS of Z(T) = z/a, T = t sqrt(2g/a), 0 < T <= 3 (``front_errors``).  Height: relative RMS of
H(tau) = h/(n^2 a), tau = t sqrt(g/a), over Table 6's range tau <= 7.4, the height counted from the fluid in a band
2 dp wide along the back wall (``back_wall_height``), in a tank 15 a long so that no reflection reaches the back
wall within the record (``dam_break_rows``; target: RMS <= 5 %).  Pressure: P = p / (rho0 g H) at the far wall,
T = t sqrt(g/H) <= 7, the probe of the scene's ``pressure_probe`` setting (default ``shepard``: the
kernel-weighted average over the fluid within the kernel support of the wall point, ``observables.pressure_probe``)
sampled every step and filtered by a centred moving average 0.1 wide in T (``pressure_row``, ``pressure_scores``);
targets: the first impact peak (the maximum within 0.5 in T after arrival, the first T with P > 0.25) within 15 %
of the measured one, its arrival within 3 %, and RMS(filtered simulation - measurement) at the measured times at
most 20 % of the measured peak (``pressure_criteria``).
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from jaxsph.config import override
from jaxsph.observables import PROBES, pressure_probe
from jaxsph.run import simulate
from jaxsph.scenes import dam_break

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


MM_A = 0.05715  # Martin & Moyce's column width a (2.25 in)
BUCHNER_H = 0.6  # Buchner's column height (m), column 2H wide, tank 5.366 H
LOBOVSKY_H = 0.3  # Lobovsky's column height (m), column 0.6 m wide, tank 1.61 m
PRESSURE_T_END = 7.0  # end of the pressure records compared (T = t sqrt(g/H))
FILTER_T = 0.1  # width of the centred moving average applied to the simulated pressure (in T)
ARRIVAL_P = 0.25  # the impact has arrived when P = p / (rho0 g H) first exceeds this
PEAK_WINDOW_T = 0.5  # the first impact peak: the maximum within this long after arrival (in T)

# the targets of issue 19 (item 2) for the measured-reference cases
HEIGHT_RMS_TOL = 0.05  # relative RMS of H(tau) against Table 6
PRESSURE_RMS_TOL = 0.20  # RMS(filtered P_sim - P_meas) / max P_meas
PEAK_TOL = 0.15  # |first peak - measured| / measured
ARRIVAL_TOL = 0.03  # |arrival T - measured| / measured
HEIGHT_REFERENCE = "martin_moyce_1952_table6_n2_2_height.csv"


def _row(dp, error, res, setup, **extra):
    row = dict(dp=float(dp), error=float(error), wall_time_s=round(float(res.wall_time_s), 3),
               n_particles=int(setup.state0.pos.shape[0]), n_steps=int(res.n_steps),
               compile_time_s=round(float(res.compile_time_s), 3))
    row.update(extra)
    return row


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


# ------------------------------------------------------------------------------------------- dam break
BAND = 2.0  # the back-wall band's width in spacings


def back_wall_height(setup):
    """Observable: height (m) of the water at the back wall, from the fluid particles in a band ``BAND`` dp wide
    along it: count x dp^2 / (BAND dp), the height of that much water at the rest spacing.  A count, not the
    highest particle: a droplet thrown up the wall adds dp / BAND, not its height."""
    x0 = float(setup.meta["origin"][0])
    dp = setup.model.physics.dp

    def height(state, consts):
        near = consts.is_fluid & (state.pos[:, 0] - x0 < BAND * dp)
        return jnp.sum(near).astype(state.pos.dtype) * (dp / BAND)
    return height


def height_error(tau, H):
    """Relative RMS of the back-wall height H(tau) = h / (n^2 a) against Martin & Moyce Table 6 (n^2 = 2) at its
    measured times (tau = t sqrt(g/a) <= 7.4), H interpolated linearly in tau."""
    ref6 = reference_csv(HEIGHT_REFERENCE)
    return relative_rms(tau, H, ref6["tau"], ref6["H"])


def dam_break_rows(dp, overrides=None, shift_max=0.2, progress=False):
    """One Martin & Moyce run (n^2 = 2, a = 2.25 in, tank 15 a, to tau = 7.4): the front row, the height row
    (``error``: ``height_error``) and the series {T, Z, tau, H} (about 400 samples)."""
    base = override(dam_break.DamBreakConfig(), dict(overrides or {}))
    t_end = 7.45 * math.sqrt(base.width / base.g)
    cfg = override(base, dict(dp=repr(dp), tank_length="15", t_end=repr(t_end)))
    g = cfg.g
    s = dam_break.build(cfg)
    front = dam_break.front_observer(s)
    height = back_wall_height(s)
    res = simulate(s, observe=lambda st, p, c: dict(front(st, p, c), height=height(st, c)), progress=progress)
    a, n2 = s.meta["a"], cfg.height_ratio
    T = res.times * math.sqrt(2 * g / a)
    Z = np.asarray(res.observables["front"]) / a
    e0, e_shift, shift = front_errors(T, Z, shift_max, n_shifts=41)
    tau = res.times * math.sqrt(g / a)
    Hh = np.asarray(res.observables["height"]) / (n2 * a)
    e_h = height_error(tau, Hh)
    k = max(1, len(T) // 400)
    series = dict(T=T[::k], Z=Z[::k], tau=tau[::k], H=Hh[::k])
    front_row = _row(dp, e0, res, s, error_shifted=e_shift, time_shift_T=shift)
    height_row = _row(dp, e_h, res, s)
    return front_row, height_row, series


# ------------------------------------------------------------------------------------------- wall pressure
PRESSURE_SETUPS = {
    # column width, column height, tank length (m), probe height above the floor (m), reference file
    "buchner_pressure": (2 * BUCHNER_H, BUCHNER_H, 5.366 * BUCHNER_H, 0.2 * BUCHNER_H,
                         "buchner_2002_2d_dambreak_pressure.csv"),
    "lobovsky_pressure": (0.6, LOBOVSKY_H, 1.61, 0.003, "lobovsky_2014_p1_z3mm.csv"),
}


def moving_average(t, y, width):
    """Centred moving average of ``y`` (sampled every dt of ``t``) over ``width`` (same units as t)."""
    n = max(1, int(round(width / (t[1] - t[0]))))
    k = np.ones(n) / n
    num = np.convolve(y, k, mode="same")
    den = np.convolve(np.ones_like(y), k, mode="same")
    return num / den


def arrival(t, p, level=ARRIVAL_P):
    above = np.nonzero(p > level)[0]
    return float(t[above[0]]) if len(above) else float("nan")


def first_peak(t, p, t_arrival, window=PEAK_WINDOW_T):
    sel = (t >= t_arrival) & (t <= t_arrival + window)
    return float(np.max(p[sel])) if np.any(sel) else float("nan")




def pressure_reference(name):
    """The measured record (T, P) of pressure case ``name`` up to T = 7, sorted in T."""
    ref = reference_csv(PRESSURE_SETUPS[name][4])
    order = np.argsort(ref["T"], kind="stable")
    Tr, Pr = ref["T"][order], ref["P"][order]
    m = Tr <= PRESSURE_T_END
    return Tr[m], Pr[m]


def pressure_scores(T, P, Tr, Pr):
    """A filtered simulated record P(T) against the measured (Tr, Pr): {error: RMS(P(Tr) - Pr) / max Pr, peak,
    peak_error: (peak - measured peak) / measured peak, arrival_T, arrival_error: (arrival - measured) /
    measured}; P interpolated linearly in T at the measured times."""
    ta_ref = arrival(Tr, Pr)
    pk_ref = first_peak(Tr, Pr, ta_ref)
    err = float(np.sqrt(np.mean((np.interp(Tr, T, P) - Pr) ** 2)) / np.max(Pr))
    ta_sim = arrival(T, P)
    pk_sim = first_peak(T, P, ta_sim)
    return dict(error=err, peak=pk_sim, peak_error=(pk_sim - pk_ref) / pk_ref, arrival_T=ta_sim,
                arrival_error=(ta_sim - ta_ref) / ta_ref)


def pressure_criteria(scores):
    """Each target of a pressure case -> bool (a NaN, no arrival or no peak, fails): rms (error <= 20 %),
    peak (|peak_error| <= 15 %), arrival (|arrival_error| <= 3 %)."""
    return dict(rms=bool(scores["error"] <= PRESSURE_RMS_TOL), peak=bool(abs(scores["peak_error"]) <= PEAK_TOL),
                arrival=bool(abs(scores["arrival_error"]) <= ARRIVAL_TOL))


def pressure_row(name, dp, overrides=None, progress=False, methods=PROBES):
    """One run of pressure case ``name`` (``PRESSURE_SETUPS``) at spacing ``dp`` read at the far-wall probe by each
    of ``methods`` of ``observables.pressure_probe`` (the scene's ``pressure_probe`` always among them): the row
    (``pressure_scores`` of the scene's probe, ``by_probe`` for each method read) and the series {T, P (filtered,
    about 600 samples), T_ref, P_ref}.  Each method read adds to the compile time (all three: about 1.5 times that
    of the scene's probe alone at H/8), not to the simulated state."""
    width, H, L, z_probe, ref_file = PRESSURE_SETUPS[name]
    g = override(dam_break.DamBreakConfig(), dict(overrides or {})).g
    t_end = (PRESSURE_T_END + 0.05) * math.sqrt(H / g)
    cfg = override(dam_break.DamBreakConfig(), dict(overrides or {}, width=repr(width), height_ratio=repr(H / width),
                                                    tank_length=repr(L / width), dp=repr(dp), t_end=repr(t_end),
                                                    wall_height="3"))
    s = dam_break.build(cfg)
    point = [[s.meta["L"], z_probe]]
    methods = tuple(dict.fromkeys((cfg.pressure_probe, *methods)))
    probes = {m: pressure_probe(s, point, m) for m in methods}  # the same run read by each probe method
    res = simulate(s, observe=lambda st, p, c: {m: f(st, p)[0] for m, f in probes.items()}, progress=progress)
    scale = cfg.rho0 * g * s.meta["H"]
    T = res.times * math.sqrt(g / s.meta["H"])
    Tr, Pr = pressure_reference(name)
    signals = {m: moving_average(T, np.asarray(res.observables[m], float) / scale, FILTER_T) for m in methods}
    by_probe = {m: pressure_scores(T, P, Tr, Pr) for m, P in signals.items()}
    main = dict(by_probe[cfg.pressure_probe])
    P = signals[cfg.pressure_probe]
    k = max(1, len(T) // 600)
    ta_ref = arrival(Tr, Pr)
    row = _row(dp, main.pop("error"), res, s, **main, peak_measured=first_peak(Tr, Pr, ta_ref), arrival_T_measured=ta_ref,
               probe=cfg.pressure_probe, by_probe=by_probe)
    return row, dict(T=T[::k], P=P[::k], T_ref=Tr, P_ref=Pr)
