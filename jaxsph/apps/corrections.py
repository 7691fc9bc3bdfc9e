"""Each correction term on and off on every case of the convergence study, and what it costs.

``corrections(terms, quick=True)`` runs ``convergence.convergence`` once with the scene defaults ("off") and once
per term with that term's settings ("on"), and times the step with the term on against off, interleaved in one
process at the finest spacing of each scene (``cost``).  It returns (and with ``out_dir`` writes
``corrections.json``)::

    {"terms": {TERM: {"settings": {...}, "cases": {CASE: {"metric", "dp": [...], "off": [...], "on": [...],
                      "order_off": [...], "order_on": [...], "on_rows": [...]}},
                      "cost": {SCENE: {"dp", "n_particles", "steps", "steps_per_s_off", "steps_per_s_on",
                                       "ratio_on_off", "ratios", "cpu_ratio_on_off", "cpu_ratios"}}}},
     "off": <the convergence result with the defaults>, "quick": bool, "cpu_model": str}

Each term's entry also holds the command, date and commit that measured it.  ``ratio_on_off``
(``cpu_ratio_on_off``) is the median over the repetitions of (steps/s on) / (steps/s off) in wall-clock
(process CPU) time, each pair run back to back.  A term whose settings only change how the wall pressure is
read (``PROBE_SETTINGS``: ``wall_probe``, the Adami extrapolation of ``observables.pressure_probe``) leaves the
step as it is; its cost is that of a run reading one far-wall probe every step with that method against the
same run reading the default (Shepard) probe.
"""

from __future__ import annotations

import datetime
import statistics
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np

from jaxsph import neighbors as nb
from jaxsph.apps import convergence as cv
from jaxsph.config import override
from jaxsph.io.atomic import write_json
from jaxsph.observables import pressure_probe
from jaxsph.run import rollout
from jaxsph.scenes import dam_break, hydrostatic, poiseuille

TERMS = {"shifting": {"shifting": "delta_plus"}, "diffusion_gradient": {"diffusion_gradient": "true"},
         "wall_probe": {"pressure_probe": "wall"}}
PROBE_SETTINGS = ("pressure_probe",)  # settings that change what is read, not the step: costed with the probe on


def _cost_setups(quick, settings):
    """(scene, dp, setup) at the finest spacing of each scene of the study, with ``settings`` applied."""
    pick = 1 if quick else 0
    out = []
    dp = cv.SPACINGS["hydrostatic"][pick][-1]
    cfg = override(hydrostatic.HydrostaticConfig(alpha=0.1), dict(settings, dp=repr(dp)))
    out.append(("hydrostatic", dp, hydrostatic.build(cfg)))
    dp = cv.SPACINGS["poiseuille"][pick][-1]
    out.append(("poiseuille", dp, poiseuille.build(override(poiseuille.PoiseuilleConfig(), dict(settings, dp=repr(dp))))))
    dp = cv.SPACINGS["dam_break"][pick][-1]
    out.append(("dam_break", dp, dam_break.build(override(dam_break.DamBreakConfig(),
                                                          dict(settings, dp=repr(dp), tank_length="15")))))
    width, H, L, _, _ = cv.PRESSURE_SETUPS["buchner_pressure"]
    dp = cv.SPACINGS["buchner_pressure"][pick][-1]
    cfg = override(dam_break.DamBreakConfig(), dict(settings, width=repr(width), height_ratio=repr(H / width),
                                                   tank_length=repr(L / width), dp=repr(dp), wall_height="3"))
    out.append(("buchner_pressure", dp, dam_break.build(cfg)))
    return out


def _probe_observer(s, method):
    """observe(state, params, consts) of one far-wall pressure probe (``observables.pressure_probe``) at 0.2 of
    the tank's wall height (the cost of reading a probe every step, as the pressure cases do)."""
    f = np.asarray(s.consts.is_fluid)
    span = np.asarray(s.state0.pos, float)[f].max(0) - np.asarray(s.meta["origin"])
    x_wall = s.meta.get("L", span[0] + 0.5 * s.model.physics.dp)
    probe = pressure_probe(s, [[x_wall] + [0.2 * span[-1]] * (s.model.physics.dim - 1)], method)
    return lambda st, p, c: {"p": probe(st, p)[0]}


def _timed_rollout(s, n, probe=None):
    """A compiled ``rollout`` of ``n`` steps of setup ``s`` from its start (observing the far-wall probe of
    method ``probe`` every step when given), and its arguments."""
    fn = nb.make(s.model.spec)
    nbrs = nb.grow(fn, s.state0.pos, s.model.spec, nb.allocate(fn, s.state0.pos, s.model.spec), factor=1.3)
    obs = _probe_observer(s, probe) if probe is not None else None
    run = jax.jit(lambda p, st: rollout(s.model, p, st, s.consts, nbrs, n, obs)[0].pos)
    jax.block_until_ready(run(s.params, s.state0))  # compile
    return lambda: jax.block_until_ready(run(s.params, s.state0))


def cost(settings, quick=True, steps=200, repeats=5, log=print, scenes=None):
    """Steps/s with ``settings`` against the defaults at the start of each scene (the same ``steps`` from the
    same state), interleaved (off, on, off, on, ...) in this process after one compilation each.  Each entry
    gives the median of the per-pair ratios of wall-clock steps/s and of process-CPU steps/s (CPU time is less
    sensitive to other processes on a shared machine); ``scenes``: a subset of hydrostatic, poiseuille,
    dam_break, buchner_pressure."""
    probe = {k: v for k, v in settings.items() if k in PROBE_SETTINGS}
    scene_settings = {k: v for k, v in settings.items() if k not in PROBE_SETTINGS}
    off, on = _cost_setups(quick, {}), _cost_setups(quick, scene_settings)
    out = {}
    for (scene, dp, s_off), (_, _, s_on) in zip(off, on):
        if scenes is not None and scene not in scenes:
            continue
        if probe and "origin" not in s_off.meta:  # no wall to read (the periodic Poiseuille channel)
            continue
        n = min(steps, s_off.n_steps)
        if probe:  # the step is the same; the run reads the far-wall probe each step, default method against this
            runs = {"off": _timed_rollout(s_off, n, "shepard"), "on": _timed_rollout(s_on, n, probe["pressure_probe"])}
        else:
            runs = {"off": _timed_rollout(s_off, n), "on": _timed_rollout(s_on, n)}
        wall, cpu = {"off": [], "on": []}, {"off": [], "on": []}
        for _ in range(repeats):
            for key in ("off", "on"):
                t0, c0 = time.perf_counter(), time.process_time()
                runs[key]()
                wall[key].append(n / max(time.perf_counter() - t0, 1e-9))
                cpu[key].append(n / max(time.process_time() - c0, 1e-9))
        ratios = [b / a for a, b in zip(wall["off"], wall["on"])]
        cpu_ratios = [b / a for a, b in zip(cpu["off"], cpu["on"])]
        out[scene] = dict(dp=float(dp), n_particles=int(s_off.state0.pos.shape[0]), steps=n, repeats=repeats,
                          steps_per_s_off=statistics.median(wall["off"]), steps_per_s_on=statistics.median(wall["on"]),
                          ratio_on_off=statistics.median(ratios), ratios=ratios,
                          cpu_ratio_on_off=statistics.median(cpu_ratios), cpu_ratios=cpu_ratios)
        log(f"cost {scene} dp={dp:.4g}: on/off steps/s wall {out[scene]['ratio_on_off']:.3f}, "
            f"CPU {out[scene]['cpu_ratio_on_off']:.3f}")
    return out


def _table(off, on):
    cases = {}
    for name, c in off["cases"].items():
        o = on["cases"][name]
        cases[name] = dict(metric=c["metric"], dp=[r["dp"] for r in c["rows"]],
                           off=[r["error"] for r in c["rows"]], on=[r["error"] for r in o["rows"]],
                           order_off=c["observed_order"], order_on=o["observed_order"], on_rows=o["rows"])
    return cases


def corrections(terms=None, quick=True, out_dir=None, log=print, cases=None, previous=None):
    """The table of each term of ``TERMS`` (or the names in ``terms``) on and off.  ``previous``: a result of
    this function to extend: its defaults run ("off") is reused and its terms are kept (each term records the
    command, date and commit that measured it)."""
    names = list(terms or TERMS)
    t0 = time.perf_counter()
    if previous is not None:
        off, kept = previous["off"], dict(previous["terms"])
        for entry in kept.values():  # a term measured with the file's own run carries the file's provenance
            for key in ("command", "date", "commit"):
                entry.setdefault(key, previous.get(key))
        off.setdefault("provenance", {k: previous.get(k) for k in ("command", "date", "commit")})
    else:
        log("defaults (all terms off)")
        off, kept = cv.convergence(quick=quick, log=log, cases=cases), {}
    out = {**provenance(), "terms": kept, "off": off, "quick": quick}
    for name in names:
        log(f"{name} on: {TERMS[name]}")
        on = cv.convergence(quick=quick, overrides=TERMS[name], log=log, cases=cases)
        out["terms"][name] = dict(settings=TERMS[name], cases=_table(off, on),
                                  cost=cost(TERMS[name], quick=quick, log=log), **provenance())
    out["study_wall_time_s"] = round(time.perf_counter() - t0, 1)
    out["cpu_model"] = cv.cpu_model()
    if out_dir is not None:
        write_json(f"{out_dir}/corrections.json", out)
    return out


def provenance(argv=None) -> dict:
    """The command, UTC date and git commit (with ``+dirty`` when the tree has changes) of this run."""
    root = Path(__file__).resolve().parents[2]
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True,
                                timeout=30).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                               capture_output=True, text=True, timeout=30).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        commit, dirty = "unknown", ""
    return dict(command=" ".join(argv if argv is not None else sys.argv),
                date=datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
                commit=commit + ("+dirty" if dirty else ""))


def _fmt(x, pct=True):
    if x is None or not isinstance(x, (int, float)) or x != x:
        return "failed"
    return f"{100 * x:.3g} %" if pct else f"{x:+.2f}"


def markdown(result) -> str:
    """The tables of docs/accuracy.md: per term, error off/on per case and spacing with the observed orders, and
    the cost (steps/s on / off)."""
    lines = []
    for name, t in result["terms"].items():
        lines += [f"**{name}** (`{' '.join(f'--set {k}={v}' for k, v in t['settings'].items())}`; measured "
                  f"{t.get('date')}, commit {str(t.get('commit'))[:12]})", "",
                  "| case | dp (m) | error off | error on | order off | order on |", "|---|---|---|---|---|---|"]
        for case, c in t["cases"].items():
            for k, dp in enumerate(c["dp"]):
                oo = c["order_off"][k - 1] if k else None
                on = c["order_on"][k - 1] if k else None
                lines.append(f"| {case if k == 0 else ''} | {dp:.3g} | {_fmt(c['off'][k])} | {_fmt(c['on'][k])} | "
                             f"{_fmt(oo, False) if k else ''} | {_fmt(on, False) if k else ''} |")
        lines += ["", "| scene (finest spacing) | particles | steps/s off | steps/s on | on / off (wall) | "
                      "on / off (CPU) |", "|---|---|---|---|---|---|"]
        for scene, c in t["cost"].items():
            lines.append(f"| {scene} ({c['dp']:.3g} m) | {c['n_particles']} | {c['steps_per_s_off']:.0f} | "
                         f"{c['steps_per_s_on']:.0f} | {c['ratio_on_off']:.2f} | {c.get('cpu_ratio_on_off', float('nan')):.2f} |")
        lines.append("")
    return "\n".join(lines)


def probe_markdown(result, term="wall_probe") -> str:
    """The wall-probe table of docs/accuracy.md: per pressure case and spacing the RMS, first-peak and arrival
    errors read by every probe method on the same run, and the hydrostatic floor's pressure error per method."""
    t = result["terms"][term]
    methods = list(t["cases"]["buchner_pressure"]["on_rows"][0]["by_probe"])
    lines = ["| case | dp (m) | " + " | ".join(f"{m}: RMS / peak / arrival" for m in methods) + " |",
             "|---|---|" + "---|" * len(methods)]
    for case in ("buchner_pressure", "lobovsky_pressure"):
        for k, row in enumerate(t["cases"][case]["on_rows"]):
            cells = [f"{100 * b['error']:.1f} % / {100 * b['peak_error']:+.1f} % / {100 * b['arrival_error']:+.1f} %"
                     for b in (row["by_probe"][m] for m in methods)]
            lines.append(f"| {case if k == 0 else ''} | {row['dp']:.3g} | " + " | ".join(cells) + " |")
    lines += ["", "| hydrostatic dp (m) | profile error | bottom fluid row | " +
              " | ".join(f"floor, {m}" for m in methods) + " |", "|---|---|---|" + "---|" * len(methods)]
    for row in t["cases"]["hydrostatic"]["on_rows"]:
        fl = row["error_bottom_wall_by_probe"]
        lines.append(f"| {row['dp']:.3g} | {100 * row['error']:.3g} % | {100 * row['error_bottom']:.3g} % | " +
                     " | ".join(f"{100 * fl[m]:.3g} %" for m in methods) + " |")
    lines += ["", "| scene (finest spacing) | particles | steps/s, Shepard probe | steps/s, wall probe | "
                  "ratio (wall) | ratio (CPU) |", "|---|---|---|---|---|---|"]
    for scene, c in t["cost"].items():
        lines.append(f"| {scene} ({c['dp']:.3g} m) | {c['n_particles']} | {c['steps_per_s_off']:.0f} | "
                     f"{c['steps_per_s_on']:.0f} | {c['ratio_on_off']:.2f} | {c['cpu_ratio_on_off']:.2f} |")
    return "\n".join(lines) + "\n"
