"""The waterfall study (seed 001): one run, the vmapped height sweep with dE/dH by forward-mode AD, benchmarks.

- ``run_waterfall(overrides, out_dir, progress=True, fatal=None, gif=False, n_frames=22) -> dict``: one height
  with the host driver ``simulate``; writes summary.json, energy.png (001 fig. 7), snapshot_*.png (fig. 6),
  ParaView frames (particles.pvd + frames/), optionally waterfall.gif.
- ``sweep_waterfall(heights, overrides, out_dir, fd_step=0.01, progress=True, autodiff=True) -> dict``: every
  height H_b and its finite-difference members H_b +- fd_step in ONE jit-compiled call: ``jax.jvp`` of the
  vmapped run over the B heights (primal = the runs, tangent = d/dH of every observable) and the plain vmapped
  run over the 2B FD heights (``batched_rollout``).  Writes sweep.json, sweep_energy.png (fig. 12), sweep_mean.png (fig. 13).
  Without autodiff (``method="map"``, the default then on one device): ``sweep_mapped``, one batched host-driver
  simulation that steps each chunk member after member.
- ``sweep_waterfall(..., sensitivity="windowed", window_s, spinup_s, transient_s)``: dE/dH of the whole run's mean
  by windowed tangents (``windowed_sensitivity``: one vmapped primal run carrying tangents restarted with
  ``Waterfall.height_tangent``, ``jaxsph.gradients.tangent_segments``); the plain jvp of a chaotic run grows as
  exp(lambda t).  Every sweep of >= 3 heights also reports ``dE_dH_regression`` +- ``dE_dH_regression_stderr``,
  the slope of E_mean_smooth (the differentiated observable) over the heights.
- ``ad_vs_fd_vs_length(t_ends, heights, overrides, fd_step)``: how AD and FD agree as the run gets longer.
- ``benchmark_step_rate(overrides, n_steps)``; batch cost: ``studies/waterfall_batch_cost.py``.

The differentiated quantity is the time mean of the smooth-window zone energy E_zone_smooth (J/m); the hard-box
mean E_mean is reported next to it.  H enters the run through the initial positions (ledge, reservoir), the
zone rectangle (read back from the ledge particles) and, for seed_faithful, c = sqrt(g H).
"""

from __future__ import annotations

import math
import sys
import time
from functools import partial
from pathlib import Path
from typing import Callable, Optional

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm  # the console bar (tqdm.auto warns in a notebook without ipywidgets)

from jaxsph import gradients as grad
from jaxsph import neighbors as nb
from jaxsph.apps.bench import peak_rss_mb
from jaxsph.config import override, to_dict
from jaxsph.flags import SimulationError, describe
from jaxsph.io import animate_particles, plot_particles, plot_series, plot_xy, write_json
from jaxsph.observables import energy_budget
from jaxsph.run import FATAL_DEFAULT, RunDir, batched_rollout, simulate
from jaxsph.scenes.common import Setup
from jaxsph.scenes.tank_bodies import body_frame_arrays
from jaxsph.scenes.waterfall import PAPER, Waterfall, WaterfallConfig
from jaxsph.sharding import mesh_for, n_devices, shard_batch, unpad

SERIES_POINTS = 400  # series in the JSON are subsampled to about this many points
# Inflow feed: the stream reaches the floor by ~0.4 s at every height; means from here on are "steady" means.
STEADY_FROM_S = 0.5


def make_config(overrides: Optional[dict] = None, **kw) -> WaterfallConfig:
    cfg = override(WaterfallConfig(), dict(overrides or {}))
    if kw:
        cfg = override(cfg, kw)
    return cfg


def _sub(t, y, n=SERIES_POINTS):
    k = max(1, int(math.ceil(len(t) / n)))
    return [float(v) for v in np.asarray(t)[::k]], [float(v) for v in np.asarray(y)[::k]]


def _frame_fields(wf: Waterfall):
    def fields(state, p, consts):
        vel = np.asarray(state.vel)
        out = {"pos": wf.to_physical(state.pos), "vel": vel, "rho": np.asarray(state.rho),
               "speed": np.linalg.norm(vel, axis=-1), "is_fluid": np.asarray(wf.active(state, consts))}
        if state.status is not None:
            out["status"] = np.asarray(state.status, np.int32)  # 0 parked, 1 inflow buffer, 2 flowing / wall
        if state.bodies is not None:  # rocks (debris): body id, velocity and force on their particles
            out.update(body_frame_arrays(state, consts, wf.layout.n_fluid))
        return out
    return fields


def _debris_summary(wf: Waterfall, o: dict, t) -> dict:
    """The rocks of a debris run: start and end centres (m, physical), end speeds, which passed the ledge (centre
    past the edge and below the ledge top) and when, and their masses (kg/m)."""
    lay, cfg = wf.layout, wf.cfg
    bp, bv = o["body_pos"], o["body_vel"]
    over = (bp[..., 0] > lay.x_edge) & (bp[..., 1] < cfg.height)
    first = [float(t[np.argmax(c)]) if c.any() else None for c in over.T]
    bc = wf.consts.bodies
    return dict(n=len(lay.rocks), shape=cfg.debris_shape, size=cfg.debris_size, density=cfg.debris_density,
                restitution=cfg.debris_restitution, friction=cfg.debris_friction, stiffness=wf.rock_stiffness,
                n_body_particles=lay.n_body, start=[list(r.centre) for r in lay.rocks], end=bp[-1].tolist(),
                speed_end=np.linalg.norm(bv[-1], axis=-1).tolist(), over_ledge_end=over[-1].tolist(),
                over_ledge_first_t=first, mass_kg_per_m=np.asarray(bc.rho * bc.area).tolist(),
                walls="contact segments: back wall, shelf, ledge face, floor, debris screen at the weir "
                      "(jaxsph.scenes.waterfall_debris)")


def _limits(wf: Waterfall, lot: bool = False):
    c, lay = wf.cfg, wf.layout
    dpL = lay.layers * c.dp
    x1 = (lay.x_lot + lay.n_lot_x * c.dp + 0.02) if (lot and lay.inflow) else c.tank_length + dpL + 0.02
    top = c.height + (0.3 if lay.inflow else c.reservoir_height + 0.05)
    if not lay.inflow:
        top = max(c.tank_height + 0.05, top)
    y0 = (lay.y_lot - 0.02) if (lot and lay.inflow) else -dpL - 0.02
    if lot and lay.inflow:
        top = max(top, lay.y_lot + lay.n_lot_y * c.dp + 0.02)
    return (-dpL - 0.02, x1), (y0, top)


def geometry_figure(path, overrides: Optional[dict] = None, height: Optional[float] = None) -> Path:
    """docs/waterfall_geometry.png: the initial particles with the calculation zone outlined (inflow feed: the
    whole box, coloured by status: parked reserve, inflow buffer, flowing water)."""
    cfg = make_config(overrides)
    H = cfg.height if height is None else height
    wf = Waterfall(cfg)
    s = wf.initial_state(H)
    lay = wf.layout
    xl, yl = _limits(wf, lot=True)
    title = (f"waterfall H = {H} m, dp = {cfg.dp} m: {lay.n_fluid} fluid, {lay.n_wall} wall ({lay.layers} layers)")
    if lay.inflow:
        return plot_particles(path, wf.to_physical(s.pos), color=np.asarray(s.status, float), cmap="viridis",
                              clabel="status: 0 parked reserve, 1 inflow buffer, 2 flowing",
                              is_fluid=np.asarray(wf.consts.is_fluid), rect=wf.zone(H), xlim=xl, ylim=yl,
                              title=title + f"; inflow {cfg.inflow_velocity} m/s x {cfg.inflow_depth} m",
                              figsize=(10.0, 7.5))
    return plot_particles(path, wf.to_physical(s.pos), color=np.asarray(s.rho), clabel="density (kg/m$^3$)",
                          is_fluid=np.asarray(wf.consts.is_fluid), rect=wf.zone(H), xlim=xl, ylim=yl,
                          title=title, figsize=(9.0, 5.5))


def run_waterfall(overrides: Optional[dict] = None, out_dir: Optional[Path] = None, progress: bool = True,
                  fatal: Optional[int] = None, gif: bool = False, n_frames: int = 22, resume: bool = False) -> dict:
    """One waterfall run at ``height`` (see module doc).  Returns the summary dict (also summary.json).

    ``fatal``: flags that stop the run (default: NaN, density range, time step, left box, wall crossing).  A
    SimulationError is caught and reported in the summary ("failed"), with no series.
    """
    cfg = make_config(overrides)
    wf = Waterfall(cfg, energy_diagnostics=cfg.debris == 0)  # the diagnostics do not cover rigid bodies
    p = wf.params()
    H = cfg.height
    s0 = wf.initial_state(H)
    observe = wf.observer()
    n = wf.n_steps
    out = Path(out_dir) if out_dir is not None else None
    frame_every = max(1, n // max(1, n_frames)) if out is not None else 0
    rd = RunDir(out, scene="waterfall", config=cfg, frames=max(1, n_frames), resume=resume) if out is not None else None
    summary = {"case": "waterfall", "height": H, "settings": to_dict(cfg), "n_particles": wf.layout.n,
               "n_fluid": wf.layout.n_fluid, "n_wall": wf.layout.n_wall, "wall_layers": wf.layout.layers,
               "dp": cfg.dp, "t_end": cfg.t_end, "dt": float(p.dt), "c0": float(p.c0), "n_steps": n,
               "zone": list(map(float, wf.zone(H))), "paper": PAPER,
               "velocity_convention": "state.vel = v_{n+1/2} used with x_{n+1} (leapfrog half-step lag)"}
    try:
        res = simulate(Setup(wf.model, p, s0, wf.consts, n, {}), observe=observe,
                       frames=rd.frames(frame_every, _frame_fields(wf)) if rd is not None else None,
                       restart=rd.restart() if rd is not None else None, progress=progress,
                       fatal=FATAL_DEFAULT if fatal is None else fatal)
    except SimulationError as e:
        summary.update(failed={"step": e.step, "time": e.time, "particle": e.particle, "flags": describe(e.flags),
                               "message": str(e)}, E_mean=None)
        if rd is not None:
            rd.close(prune=False)
            rd.write_summary(summary)
        return summary
    if rd is not None:
        rd.close()
    o = {k: np.asarray(v, float) for k, v in res.observables.items()}
    t = res.times
    obs0 = {k: float(v) for k, v in observe(s0, p, wf.consts).items() if np.ndim(v) == 0}
    e0 = obs0["E_total"]
    inflow = "E_in" in o
    first = lambda k: np.concatenate([[obs0[k]], o[k]])
    work = {k[2:]: first(k) for k in o if k.startswith("W_")}
    # open boundaries: the energy carried in by the released buffer particles minus that carried out past the
    # outlet (the ledger), plus the pressure work of the buffer and outgoing particles and their elastic energy
    # (the work terms open_boundary and feed_elastic, from the step's pair sums)
    supplied = first("E_in") - first("E_out") if inflow else None
    supply_terms = {k: work.pop(k) for k in ("open_boundary", "feed_elastic") if k in work}
    if inflow:
        supplied = supplied + sum(supply_terms.values())
    budget = energy_budget(first("E_total"), supplied, work, first("E_elastic") if "E_elastic" in o else None)
    health = res.health
    summary.update(
        E_mean=float(o["E_zone"].mean()), E_mean_smooth=float(o["E_zone_smooth"].mean()),
        smooth_minus_hard_mean=float(o["E_zone_smooth"].mean() - o["E_zone"].mean()),
        n_zone_mean=float(o["n_zone"].mean()),
        E_total_0=e0, E_total_end=float(o["E_total"][-1]), E_dissipated_end=budget["E_dissipated_end"],
        E_in_end=float(o["E_in"][-1]) if inflow else None, E_out_end=float(o["E_out"][-1]) if inflow else None,
        inlet_pressure_work_end=float(supply_terms["open_boundary"][-1]) if "open_boundary" in supply_terms else None,
        inlet_pressure_work_hydrostatic_end=float(wf.inflow_work(t[-1])) if inflow else None,
        feed_elastic_end=float(supply_terms["feed_elastic"][-1]) if "feed_elastic" in supply_terms else None,
        n_flowing_end=int(o["n_flowing"][-1]) if inflow else None,
        work_end=budget["W_end"], dissipated_end={k: -v for k, v in budget["W_end"].items()},
        budget_residual=budget["residual_max"], budget_residual_end=budget["residual_end"],
        budget_residual_rel_E0=budget["residual_rel_E0"],
        budget_residual_rel_dissipated=budget["residual_rel_dissipated"],
        E_elastic_0=budget["E_elastic_0"], E_elastic_end=budget["E_elastic_end"],
        budget_definition="R(t) = E_total(t) + E_elastic(t) - E(0) - S(t) - sum_k W_k(t), W_k the work of each "
                          "non-conservative term from the step's own pair sums (jaxsph.sph.energy), S = E_in - "
                          "E_out + W_open_boundary + W_feed_elastic (inflow feed; 0 for the reservoir); "
                          "E_dissipated = -sum_k W_k",
        wall_time_s=res.wall_time_s, compile_time_s=res.compile_time_s,
        particle_steps_per_s=wf.layout.n * n / max(res.wall_time_s, 1e-9),
        neighbor_capacity=res.capacity, neighbor_regrows=res.regrows,
        flags_seen=describe(int(health.flags)), max_wall_crossings=int(health.crossings),
        series={})
    for k in ("E_zone", "E_zone_smooth", "E_total", "E_kin", "n_zone") + (("E_in", "E_out", "n_flowing") if inflow else ()):
        summary["series"]["t"], summary["series"][k] = _sub(t, o[k])
    summary["series"]["budget_residual"] = _sub(t, budget["residual"][1:])[1]
    if cfg.debris:  # the energy diagnostics are off: no work terms, so no budget
        summary.update({k: None for k in ("E_dissipated_end", "budget_residual", "budget_residual_end",
                                          "budget_residual_rel_E0", "budget_residual_rel_dissipated")})
        summary.update(debris=_debris_summary(wf, o, t), budget_note="debris: the energy diagnostics are off (they "
                       "do not cover rigid bodies); no energy budget")
    if inflow:
        steady = t >= STEADY_FROM_S
        summary.update(steady_from_s=STEADY_FROM_S, E_mean_steady=float(o["E_zone"][steady].mean()) if steady.any() else None,
                       E_mean_smooth_steady=float(o["E_zone_smooth"][steady].mean()) if steady.any() else None)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        paper_val = dict(zip(PAPER["heights"], PAPER["E_mean"])).get(round(H, 4))
        hl = {f"mean {summary['E_mean']:.2f} J/m": summary["E_mean"]}
        if paper_val is not None:
            hl[f"001 mean {paper_val} J"] = paper_val
        plot_series(out / "energy.png", t, {"zone (hard box)": o["E_zone"], "zone (smooth window)": o["E_zone_smooth"]},
                    ylabel="mechanical energy in zone (J/m)", hlines=hl,
                    title=f"waterfall H = {H} m, dp = {cfg.dp} m (001 fig. 7)")
        et = first("E_total") + (first("E_elastic") if "E_elastic" in o else 0.0)
        series = {"E_total + E_elastic": et, "E_dissipated (sum of the terms)": budget["E_dissipated"]}
        if inflow:
            series["supplied S"] = supplied
        series["residual R"] = budget["residual"]
        plot_series(out / "budget.png", np.concatenate([[0.0], t]), series, ylabel="energy (J/m)",
                    title="energy budget (all flowing fluid): R = E - E(0) - S + E_dissipated")
        xl, yl = _limits(wf)
        frames = res.frames
        vmax = max(float(np.max(f["speed"][f["is_fluid"]])) for _, f in frames) if frames else None
        snaps = []
        for frac in (0.0, 0.1, 0.25, 0.5, 1.0):
            k = int(np.argmin([abs(tt - frac * cfg.t_end) for tt, _ in frames]))
            tt, f = frames[k]
            path = out / f"snapshot_t{tt:.2f}.png"
            plot_particles(path, f["pos"], color=f["speed"], is_fluid=f["is_fluid"], rect=wf.zone(H), xlim=xl,
                           ylim=yl, vmin=0.0, vmax=vmax, title=f"H = {H} m, t = {tt:.2f} s (001 fig. 6)",
                           figsize=(9.0, 5.5), body_id=f.get("body_id"))
            snaps.append(path.name)
        if not resume:  # an earlier run's snapshots at other times
            for stale in set(f.name for f in out.glob("snapshot_t*.png")) - set(snaps):
                (out / stale).unlink()
        summary["snapshots"] = snaps
        summary["paraview"] = "particles.pvd"
        if gif:
            animate_particles(out / "waterfall.gif", frames, rect=wf.zone(H), xlim=xl, ylim=yl, vmin=0.0, vmax=vmax,
                              max_frames=60)
            summary["gif"] = "waterfall.gif"
        rd.write_summary(summary)
    return summary


# ---------------------------------------------------------------------------------------------- the sweep

def _member_fns(wf: Waterfall, n_steps: int, on_progress: Optional[Callable] = None, progress_every: int = 100):
    """primal(H_b, nbrs_b) and with_tangent(H_b, nbrs_b): batched runs from heights H_b (B,)."""
    observe = wf.observer()

    def primal(Hb, nbrs):
        s0 = jax.vmap(wf.initial_state)(Hb)
        p = jax.vmap(wf.params)(Hb)
        _, obs, health, nb_out = batched_rollout(wf.model, p, s0, wf.consts, nbrs, n_steps, observe,
                                                 on_progress=on_progress, progress_every=progress_every)
        return obs, health, nb_out.did_buffer_overflow

    def with_tangent(Hb, nbrs):
        def f(Hb):
            obs, health, over = primal(Hb, nbrs)
            return obs, (health, over)
        obs, dobs, aux = jax.jvp(f, (Hb,), (jnp.ones_like(Hb),), has_aux=True)
        return obs, dobs, aux[0], aux[1]

    return primal, with_tangent


def _members(heights, fd_step):
    """(centre heights, their +-fd_step members, all of them) as floats."""
    heights = [float(h) for h in heights]
    fd = [h + s * fd_step for h in heights for s in (-1.0, 1.0)] if fd_step else []
    return heights, fd, heights + fd


def _batch_nbrs(wf: Waterfall, Hs, headroom=1.25):
    """Worst-case batch neighbour lists with ``headroom`` x the start's capacity: a batch cannot regrow mid-run
    (an overflow re-runs it whole), and the main job's counts stayed within 1.22 x its start capacity (32 -> 39)."""
    spec = wf.model.spec
    fn = nb.make(spec)
    pos = jax.vmap(lambda H: wf.initial_state(H).pos)(jnp.asarray(Hs, wf.dtype))
    nbrs = nb.allocate_batch(fn, pos, spec)
    return fn, pos, nb.grow_batch(fn, pos, spec, nbrs, factor=headroom)


def _health_list(health):
    h = jax.device_get(health)
    return [{"flags": describe(int(f)), "fatal_step": int(s), "fatal": describe(int(ff)), "max_wall_crossings": int(c)}
            for f, s, ff, c in zip(np.atleast_1d(h.flags), np.atleast_1d(h.step), np.atleast_1d(h.first_flags),
                                   np.atleast_1d(h.crossings))]


def _compile_timed(jitted, args, timing: dict):
    """``jitted`` lowered and compiled for ``args``; ``timing`` gains compile_time_s and batch_memory_mb (XLA's
    memory analysis: temporaries + arguments + outputs, MiB; None where the backend has none)."""
    t0 = time.perf_counter()
    comp = jitted.lower(*args).compile()
    timing["compile_time_s"] = time.perf_counter() - t0
    try:
        ma = comp.memory_analysis()
        timing["batch_memory_mb"] = float((ma.temp_size_in_bytes + ma.argument_size_in_bytes
                                           + ma.output_size_in_bytes) / 2**20)
    except Exception:  # pragma: no cover - backend without memory analysis
        timing["batch_memory_mb"] = None
    return comp


def sweep_core(heights, overrides: Optional[dict] = None, fd_step: float = 0.01, autodiff: bool = True,
               n_steps: Optional[int] = None, max_regrows: int = 4, shard: Optional[bool] = None,
               on_progress: Optional[Callable] = None, progress_every: int = 100, progress: bool = False):
    """Run the batch (see module doc); returns (raw dict of numpy arrays, Waterfall, timing dict).

    ``shard`` (None: when more than one device is present): the heights, the FD heights and their neighbour
    lists are split over all devices along the batch axis (``jaxsph.sharding``, each group padded to a multiple
    of the device count, the padding dropped); the results equal the unsharded sweep.  ``raw["n_devices"]``."""
    heights, members_fd, all_h = _members(heights, fd_step)
    cfg = make_config(overrides, height=max(all_h))
    wf = Waterfall(cfg)
    n = wf.n_steps if n_steps is None else int(n_steps)
    B, F = len(heights), len(members_fd)
    bar = None
    if progress and on_progress is None:  # a bar over the batch's scans (centre with tangents, FD members)

        groups = 2 if F else 1
        bar = tqdm(total=groups * n, unit="step", file=sys.stderr, dynamic_ncols=True, mininterval=1.0,
                   desc=f"{groups} batched scan{'s' if groups > 1 else ''} of {n} steps")

        def on_progress(k):
            bar.update(min(progress_every, bar.total - bar.n))
    primal, with_tangent = _member_fns(wf, n, on_progress, progress_every)

    def batch(hc, hf, nb_c, nb_f):
        if autodiff:
            obs_c, dobs_c, h_c, o_c = with_tangent(hc, nb_c)
        else:
            obs_c, h_c, o_c = primal(hc, nb_c)
            dobs_c = None
        res_f = primal(hf, nb_f) if F else None
        return obs_c, dobs_c, h_c, o_c, res_f

    fn, pos, nbrs = _batch_nbrs(wf, all_h)
    hc = jnp.asarray(heights, wf.dtype)
    hf = jnp.asarray(members_fd if F else [0.0], wf.dtype)
    timing = {}
    mesh = mesh_for(shard)
    (hc, pad_c), (hf, pad_f) = shard_batch(hc, mesh), shard_batch(hf, mesh)
    def attempt(nbrs):
        nb_c = shard_batch(jax.tree_util.tree_map(lambda x: x[:B], nbrs), mesh)[0]
        nb_f = shard_batch(jax.tree_util.tree_map(lambda x: x[B:], nbrs), mesh)[0]
        comp = _compile_timed(jax.jit(batch), (hc, hf, nb_c, nb_f), timing)
        t0 = time.perf_counter()
        if bar is not None:
            bar.reset()  # a re-run after a neighbour regrow starts the count again
        out = jax.block_until_ready(comp(hc, hf, nb_c, nb_f))
        timing["wall_time_s"] = time.perf_counter() - t0
        over = bool(np.any(np.asarray(out[3]))) or (F and bool(np.any(np.asarray(out[4][2]))))
        return out, over

    try:
        out, nbrs, _ = nb.until_fits(attempt, nbrs, lambda n_: nb.grow_batch(fn, pos, wf.model.spec, n_),
                                     max_regrows=max_regrows, n_steps=n)
    except SimulationError:
        if bar is not None:
            bar.close()
        raise
    if bar is not None:
        bar.update(bar.total - bar.n)  # the last partial interval of each scan
        bar.close()
    obs_c, dobs_c, h_c, _, res_f = out
    obs_c, dobs_c, h_c = unpad((obs_c, dobs_c, h_c), pad_c)
    res_f = unpad(res_f, pad_f) if F else None
    raw = {"heights": np.asarray(heights), "fd_heights": np.asarray(members_fd), "n_steps": n,
           "n_devices": n_devices(mesh),
           "dt": float(wf.params(heights[0]).dt),
           "obs": {k: np.asarray(v) for k, v in obs_c.items()},
           "dobs": {k: np.asarray(v) for k, v in dobs_c.items()} if dobs_c is not None else None,
           "health": _health_list(h_c),
           "obs_fd": {k: np.asarray(v) for k, v in res_f[0].items()} if F else None,
           "health_fd": _health_list(res_f[1]) if F else None,
           "neighbor_capacity": int(np.asarray(nbrs.max_occupancy)) if np.ndim(nbrs.max_occupancy) == 0
           else int(nbrs.max_occupancy)}
    return raw, wf, timing


def tangent_core(heights, overrides: Optional[dict] = None, segments=None, n_steps: Optional[int] = None,
                 key: str = "E_zone_smooth", max_regrows: int = 4, restart: str = "nappe"):
    """The primal runs at ``heights`` (one vmapped batch) carrying the tangents d/dH of ``segments``
    (``jaxsph.gradients.Segment``; None: one plain segment over the whole run) through
    ``jaxsph.gradients.tangent_segments``; restart tangent ``Waterfall.height_tangent(kind=restart)``.
    Returns (raw dict of numpy arrays, Waterfall, timing dict)."""
    heights = [float(h) for h in heights]
    wf = Waterfall(make_config(overrides, height=max(heights)))
    n = wf.n_steps if n_steps is None else int(n_steps)
    segments = list(segments) if segments is not None else [grad.Segment(0, 0, n)]
    Hb = jnp.asarray(heights, wf.dtype)
    s0, ds0 = jax.jvp(jax.vmap(wf.initial_state), (Hb,), (jnp.ones_like(Hb),))
    ds0 = ds0._replace(status=None)  # integer field: no tangent
    p0, dp0 = jax.jvp(jax.vmap(wf.params), (Hb,), (jnp.ones_like(Hb),))
    if restart not in Waterfall.RESTARTS:
        raise ValueError(f"restart: unknown '{restart}', allowed: {', '.join(Waterfall.RESTARTS)}")
    rs = partial(wf.height_tangent, kind=restart)

    def batch(s0, ds0, p0, dp0, nbrs):
        out = grad.tangent_segments(wf.model, p0, s0, wf.consts, nbrs, n, wf.observer(), key, segments,
                                    ds0, dp0, restart=rs, norm_mask=wf.active)
        out.pop("state")
        return out

    fn, pos, nbrs = _batch_nbrs(wf, heights)
    timing = {}

    def attempt(nbrs):
        comp = _compile_timed(jax.jit(lambda *a: {k: v for k, v in batch(*a).items() if k not in ("slots", "n_slots")}),
                              (s0, ds0, p0, dp0, nbrs), timing)
        t0 = time.perf_counter()
        out = jax.block_until_ready(comp(s0, ds0, p0, dp0, nbrs))
        timing["wall_time_s"] = time.perf_counter() - t0
        return out, bool(np.any(np.asarray(out["nbrs"].did_buffer_overflow)))

    out, nbrs, _ = nb.until_fits(attempt, nbrs, lambda n_: nb.grow_batch(fn, pos, wf.model.spec, n_),
                                 max_regrows=max_regrows, n_steps=n)
    slots, M = grad.assign_slots(segments)
    raw = {"heights": np.asarray(heights), "n_steps": n, "dt": float(wf.params(heights[0]).dt),
           "obs": {k: np.asarray(v) for k, v in out["obs"].items()}, "dobj": np.asarray(out["dobj"]),
           "norm_pos": np.asarray(out["norm_pos"]), "norm_vel": np.asarray(out["norm_vel"]),
           "segments": segments, "slots": slots, "n_slots": M, "health": _health_list(out["health"]),
           "neighbor_capacity": int(np.max(np.asarray(nbrs.max_occupancy)))}
    return raw, wf, timing


def sweep_mapped(heights, overrides: Optional[dict] = None, fd_step: float = 0.01, n_steps: Optional[int] = None,
                 progress: bool = False):
    """The primal sweep (no tangent) by the batched host driver ``simulate(batched=True)``: ONE jit-compiled
    segment function steps all members, each chunk of steps member after member (``lax.map``), so a member's
    arrays stay in the caches for the chunk and each member keeps its own neighbour list (rebuilt only when
    its own particles pass the skin), params (seed_faithful: c0 = sqrt(g H) per member) and ledge (the
    wall-crossing test reads H from the positions).  The host driver brings chunked scans, neighbour regrow,
    flags and a progress bar; a fatal flag in any member stops the sweep (``SimulationError`` naming the
    member's height).

    Why not vmap: on 2 cores a vmapped primal batch cost 1.36-1.43x its B single runs (a vmapped skin test
    is a select: every member rebuilds every step); members side by side in one state cost 1.04-1.10x (its
    cell list and pair buffers outgrow the caches); mapped chunks 0.99-1.04x (README, batch cost)."""
    heights, members_fd, all_h = _members(heights, fd_step)
    wf = Waterfall(make_config(overrides, height=max(all_h)))
    H = jnp.asarray(all_h, wf.dtype)
    B = len(all_h)
    state0 = jax.vmap(wf.initial_state)(H)
    params = jax.vmap(wf.params)(H)
    consts = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (B,) + x.shape), wf.consts)
    steps = wf.n_steps if n_steps is None else int(n_steps)
    try:
        res = simulate(Setup(wf.model, params, state0, consts, steps, {}), observe=wf.observer(), progress=progress,
                       batched=True)
    except SimulationError as e:
        member = e.member
        raise SimulationError(e.flags, e.step, e.time, e.particle,
                              f"sweep member {member} (H = {all_h[member]:.4g} m)" if member >= 0 else "") from e
    obs = {k: np.swapaxes(np.asarray(v), 0, 1) for k, v in res.observables.items()}  # (members, steps)
    health = _health_list(res.health)
    Bc = len(heights)
    raw = {"heights": np.asarray(heights), "fd_heights": np.asarray(members_fd), "n_steps": steps, "n_devices": 1,
           "dt": float(np.ravel(params.dt)[0]), "obs": {k: v[:Bc] for k, v in obs.items()}, "dobs": None,
           "health": health[:Bc], "obs_fd": {k: v[Bc:] for k, v in obs.items()} if members_fd else None,
           "health_fd": health[Bc:] if members_fd else None, "neighbor_capacity": int(res.capacity),
           "neighbor_regrows": int(res.regrows), "batch_particles": int(B * wf.layout.n)}
    timing = {"wall_time_s": res.wall_time_s, "compile_time_s": res.compile_time_s, "batch_memory_mb": None,
              "peak_rss_mb": peak_rss_mb()}
    return raw, wf, timing


def _slope(h, e):
    h, e = np.asarray(h, float), np.asarray(e, float)
    if len(h) < 2:
        return None
    return float(np.polyfit(h, e, 1)[0])


def regression(h, e):
    """(slope, standard error of the slope) of the least-squares line e = a + b h (``np.polyfit``; stderr =
    sqrt(sum r^2 / (n - 2) / sum (h - mean h)^2)), None for fewer than 2 (stderr: 3) points."""
    h, e = np.asarray(h, float), np.asarray(e, float)
    if len(h) < 2:
        return None, None
    b, a = np.polyfit(h, e, 1)
    if len(h) < 3:
        return float(b), None
    r = e - (a + b * h)
    return float(b), float(np.sqrt(np.sum(r * r) / (len(h) - 2) / np.sum((h - h.mean()) ** 2)))


# Windowed sensitivity defaults (seconds), from the measurements of studies/waterfall_sensitivity.py (docs,
# waterfall study): the tangent grows as exp(lambda t), lambda ~ 15 /s at dp = 0.025 m (e-folding 0.06 s);
# over 8 heights x 2.2 s, W = 0.1 s without spin-up gave the smallest bias (+0.04 J/m per m against the
# regression) and spread (1.0); longer windows and spin-ups let the chaotic growth in (spread 2-36).
WINDOW_S = 0.1
SPINUP_S = 0.0
TRANSIENT_S = 0.3


def windowed_sensitivity(heights, overrides: Optional[dict] = None, window_s: float = WINDOW_S,
                         spinup_s: float = SPINUP_S, transient_s: float = TRANSIENT_S, restart: str = "nappe",
                         n_steps: Optional[int] = None, key: str = "E_zone_smooth") -> dict:
    """d/dH of the time mean of ``key`` over the whole run by windowed tangents (``jaxsph.gradients.
    plan_windows`` / ``tangent_segments`` / ``windowed_estimate``): the plain tangent over [0, transient_s),
    then windows of window_s, each tangent restarted spinup_s before its window with
    ``Waterfall.height_tangent(kind=restart)``; one primal run per height (vmapped) carrying
    ceil(spinup_s / window_s) + 1 tangents.  Returns a dict of lists per height plus the raw arrays."""
    cfg = make_config(overrides, height=max(float(h) for h in heights))
    wf = Waterfall(cfg)
    n = wf.n_steps if n_steps is None else int(n_steps)
    dt = float(wf.params(cfg.height).dt)
    steps = lambda s: int(round(s / dt))
    segs = grad.plan_windows(n, steps(window_s), steps(spinup_s), min(n, steps(transient_s)))
    raw, wf, timing = tangent_core(heights, overrides, segs, n, key=key, restart=restart)
    est = grad.windowed_estimate(raw["dobj"], segs, raw["slots"], n)
    return {"dE_dH": [float(v) for v in est["estimate"]], "window_stderr": [float(v) for v in est["window_stderr"]],
            "n_windows": est["n_windows"], "n_tangents": raw["n_slots"], "window_s": steps(window_s) * dt,
            "spinup_s": steps(spinup_s) * dt, "transient_s": min(n, steps(transient_s)) * dt, "restart": restart,
            "raw": raw, "wf": wf, "timing": timing}


SENSITIVITIES = grad.SENSITIVITY_METHODS


def sweep_waterfall(heights, overrides: Optional[dict] = None, out_dir: Optional[Path] = None,
                    fd_step: float = 0.01, progress: bool = True, autodiff: bool = True,
                    shard: Optional[bool] = None, method: str = "auto", sensitivity: str = "plain",
                    window_s: float = WINDOW_S, spinup_s: float = SPINUP_S, transient_s: float = TRANSIENT_S,
                    restart: str = "nappe") -> dict:
    """All heights and their +-fd_step members in one jit call; dE/dH by jax.jvp and by central differences of
    the time-mean smooth zone energy.  Returns (and writes to out_dir/sweep.json) the result dict.
    ``shard``: split the batch over all devices (see ``sweep_core``); the result records ``n_devices``.

    ``sensitivity`` (with ``autodiff``): "plain", the jvp of the whole run (exact for the discrete run, but over
    a chaotic run its size grows as exp(lambda t)); "windowed", ``windowed_sensitivity`` (window_s, spinup_s,
    transient_s, restart), the FD members then run in the batched driver.  Either way the result carries
    ``dE_dH_sensitivity`` and, for 3 or more heights, ``dE_dH_regression`` +- ``dE_dH_regression_stderr``: the
    slope of the straight-line fit of E_mean_smooth (the differentiated observable) over the heights."""
    if method not in ("auto", "vmap", "map"):
        raise ValueError(f"method: unknown '{method}', allowed: auto, vmap, map")
    if sensitivity not in SENSITIVITIES:
        raise ValueError(f"sensitivity: unknown '{sensitivity}', allowed: {', '.join(SENSITIVITIES)}")
    if autodiff and sensitivity == "windowed":
        return _sweep_windowed(heights, overrides, out_dir, fd_step, progress, window_s, spinup_s, transient_s,
                               restart)
    if method == "auto":  # mapped chunks give no tangent and run on one device
        method = "vmap" if (autodiff or (shard is not False and jax.device_count() > 1)) else "map"
    if progress:
        print(f"waterfall sweep: {len(heights)} heights + {2 * len(heights) if fd_step else 0} FD members, "
              + ("in one batched simulation, member after member per chunk" if method == "map"
                 else "in one vmapped jit call"),
              file=sys.stderr, flush=True)
    if method == "map":
        if autodiff:
            raise ValueError("method: 'map' gives no dE/dH by autodiff; use autodiff=False or method='vmap'")
        raw, wf, timing = sweep_mapped(heights, overrides, fd_step, progress=progress)
    else:
        raw, wf, timing = sweep_core(heights, overrides, fd_step, autodiff, shard=shard, progress=progress)
    cfg = wf.cfg
    o = raw["obs"]
    e_mean = o["E_zone"].mean(-1)
    e_smooth = o["E_zone_smooth"].mean(-1)
    t_all = raw["dt"] * np.arange(1, raw["n_steps"] + 1)
    steady = t_all >= STEADY_FROM_S
    e_steady = o["E_zone"][:, steady].mean(-1) if steady.any() else np.full(len(e_mean), np.nan)
    res = {"case": "waterfall_sweep", "heights": [float(h) for h in raw["heights"]],
           "E_mean": [float(v) for v in e_mean], "E_mean_smooth": [float(v) for v in e_smooth],
           "smooth_minus_hard": [float(a - b) for a, b in zip(e_smooth, e_mean)],
           "slope_J_per_m": _slope(raw["heights"], e_mean),
           "slope_smooth_J_per_m": _slope(raw["heights"], e_smooth),
           "steady_from_s": STEADY_FROM_S, "E_mean_steady": [float(v) for v in e_steady],
           "slope_steady_J_per_m": _slope(raw["heights"], e_steady), "feed": wf.cfg.feed,
           "dE_dH_autodiff": [float(v) for v in raw["dobs"]["E_zone_smooth"].mean(-1)] if raw["dobs"] else None,
           "dE_dH_fd": None, "fd_step": fd_step,
           "paper": {k: PAPER[k] for k in ("heights", "E_mean", "slope_J_per_m")},
           "n_particles": wf.layout.n, "n_fluid": wf.layout.n_fluid, "n_wall": wf.layout.n_wall,
           "dp": cfg.dp, "t_end": cfg.t_end, "n_steps": raw["n_steps"], "dt": raw["dt"],
           "batch_members": len(raw["heights"]) + len(raw["fd_heights"]),
           "wall_time_s": timing["wall_time_s"], "compile_time_s": timing["compile_time_s"],
           "batch_memory_mb": timing["batch_memory_mb"], "neighbor_capacity": raw["neighbor_capacity"],
           "health": raw["health"], "seed_faithful": cfg.seed_faithful, "n_devices": raw["n_devices"],
           "method": ("one batched simulation, each chunk of steps member after member (sweep_mapped); "
                      "dE/dH by FD only" if method == "map" else
                      "one jax.jit: vmap(jax.jvp(run)) over heights + vmap(run) over H +- fd_step; "
                      "dE/dH of the time mean of E_zone_smooth"),
           "batching": method}
    if method == "map":
        res.update(neighbor_regrows=raw["neighbor_regrows"], batch_particles=raw["batch_particles"],
                   peak_rss_mb=timing["peak_rss_mb"])
    res.update(_sensitivity_keys(res["heights"], e_smooth, res["dE_dH_autodiff"], "plain" if autodiff else None))
    if raw["obs_fd"] is not None:
        ef = raw["obs_fd"]["E_zone_smooth"].mean(-1).reshape(-1, 2)
        res["dE_dH_fd"] = [float((b - a) / (2 * fd_step)) for a, b in ef]
        res["E_mean_smooth_fd_members"] = ef.tolist()
        res["health_fd"] = raw["health_fd"]
        if res["dE_dH_autodiff"] is not None:
            res["ad_fd_rel_diff"] = [abs(a - f) / max(abs(f), 1e-12) for a, f in zip(res["dE_dH_autodiff"],
                                                                                   res["dE_dH_fd"])]
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        t = raw["dt"] * np.arange(1, raw["n_steps"] + 1)
        plot_series(out / "sweep_energy.png", t, {f"H = {h:.3g} m": o["E_zone"][b] for b, h in enumerate(raw["heights"])},
                    ylabel="mechanical energy in zone (J/m)", title=f"zone energy per height, dp = {cfg.dp} m (001 fig. 12)")
        plot_xy(out / "sweep_mean.png", raw["heights"], {"jaxsph hard box": e_mean, "jaxsph smooth window": e_smooth},
                extra_points={"001": (PAPER["heights"], PAPER["E_mean"])}, xlabel="waterfall height H (m)",
                ylabel="time-mean zone energy (J/m)", title=f"mean zone energy vs height (001 fig. 13), dp = {cfg.dp} m")
        res["series_t"], _ = _sub(t, t)
        res["series_E_zone"] = [_sub(t, o["E_zone"][b])[1] for b in range(len(raw["heights"]))]
        write_json(out / "sweep.json", res)
    return res


REGRESSION_NOTE = ("dE_dH_regression: slope of the least-squares line of E_mean_smooth (time mean of the smooth-"
                   "window zone energy E_zone_smooth, the observable the sensitivity differentiates) over the "
                   "sweep's heights, J/m per m, with its standard error; slope_J_per_m is the hard-box E_mean's")


def _sensitivity_keys(heights, e_smooth, dE, method, **extra) -> dict:
    slope, err = regression(heights, e_smooth) if len(heights) >= 3 else (None, None)
    out = {"dE_dH_sensitivity": dE, "sensitivity_method": method, "window_s": None,
           "dE_dH_regression": slope, "dE_dH_regression_stderr": err,
           "regression_observable": "E_mean_smooth", "regression_note": REGRESSION_NOTE}
    out.update(extra)
    return out


def _sweep_windowed(heights, overrides, out_dir, fd_step, progress, window_s, spinup_s, transient_s, restart):
    """``sweep_waterfall`` with sensitivity="windowed": the centre heights through ``windowed_sensitivity``, the
    FD members through ``sweep_mapped``."""
    heights, members_fd, all_h = _members(heights, fd_step)
    ov = dict(overrides or {})
    if progress:
        print(f"waterfall sweep: {len(heights)} heights with windowed tangents"
              + (f" + {len(members_fd)} FD members in the batched driver" if members_fd else ""),
              file=sys.stderr, flush=True)
    make_config(ov, height=max(all_h)).validate()  # every member's height fits the geometry
    w = windowed_sensitivity(heights, ov, window_s, spinup_s, transient_s, restart)
    raw, wf, timing = w["raw"], w["wf"], w["timing"]
    cfg = wf.cfg
    o = raw["obs"]
    e_mean, e_smooth = o["E_zone"].mean(-1), o["E_zone_smooth"].mean(-1)
    t_all = raw["dt"] * np.arange(1, raw["n_steps"] + 1)
    steady = t_all >= STEADY_FROM_S
    e_steady = o["E_zone"][:, steady].mean(-1) if steady.any() else np.full(len(e_mean), np.nan)
    res = {"case": "waterfall_sweep", "heights": heights,
           "E_mean": [float(v) for v in e_mean], "E_mean_smooth": [float(v) for v in e_smooth],
           "smooth_minus_hard": [float(a - b) for a, b in zip(e_smooth, e_mean)],
           "slope_J_per_m": _slope(heights, e_mean), "slope_smooth_J_per_m": _slope(heights, e_smooth),
           "steady_from_s": STEADY_FROM_S, "E_mean_steady": [float(v) for v in e_steady],
           "slope_steady_J_per_m": _slope(heights, e_steady), "feed": cfg.feed,
           "dE_dH_autodiff": None, "dE_dH_fd": None, "fd_step": fd_step,
           "paper": {k: PAPER[k] for k in ("heights", "E_mean", "slope_J_per_m")},
           "n_particles": wf.layout.n, "n_fluid": wf.layout.n_fluid, "n_wall": wf.layout.n_wall,
           "dp": cfg.dp, "t_end": cfg.t_end, "n_steps": raw["n_steps"], "dt": raw["dt"],
           "batch_members": len(all_h), "wall_time_s": timing["wall_time_s"],
           "compile_time_s": timing["compile_time_s"], "batch_memory_mb": timing["batch_memory_mb"],
           "neighbor_capacity": raw["neighbor_capacity"], "health": raw["health"],
           "seed_faithful": cfg.seed_faithful, "n_devices": 1,
           "method": "windowed tangents: one vmapped primal run per height carrying the window tangents "
                     "(jaxsph.gradients.tangent_segments); FD members in the batched driver (sweep_mapped)",
           "batching": "vmap"}
    res.update(_sensitivity_keys(heights, e_smooth, w["dE_dH"], "windowed", window_s=w["window_s"],
                                 spinup_s=w["spinup_s"], transient_s=w["transient_s"], restart=restart,
                                 n_windows=w["n_windows"], n_tangents=w["n_tangents"],
                                 dE_dH_window_stderr=w["window_stderr"]))
    if members_fd:
        raw_f, _, t_f = sweep_mapped(members_fd, ov, 0.0, n_steps=raw["n_steps"], progress=progress)
        ef = raw_f["obs"]["E_zone_smooth"].mean(-1).reshape(-1, 2)
        res["dE_dH_fd"] = [float((b - a) / (2 * fd_step)) for a, b in ef]
        res["E_mean_smooth_fd_members"] = ef.tolist()
        res["health_fd"] = raw_f["health"]
        res["fd_wall_time_s"] = t_f["wall_time_s"]
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        plot_xy(out / "sweep_mean.png", heights, {"jaxsph hard box": e_mean, "jaxsph smooth window": e_smooth},
                extra_points={"001": (PAPER["heights"], PAPER["E_mean"])}, xlabel="waterfall height H (m)",
                ylabel="time-mean zone energy (J/m)", title=f"mean zone energy vs height (001 fig. 13), dp = {cfg.dp} m")
        res["series_t"], _ = _sub(t_all, t_all)
        res["series_E_zone"] = [_sub(t_all, o["E_zone"][b])[1] for b in range(len(heights))]
        write_json(out / "sweep.json", res)
    return res


def ad_vs_fd_vs_length(t_ends, heights, overrides: Optional[dict] = None, fd_step: float = 0.01) -> dict:
    """AD and FD dE/dH for each run length (one batched call per length)."""
    rows = []
    for te in t_ends:
        r = sweep_waterfall(heights, dict(overrides or {}, t_end=te), None, fd_step, progress=False)
        rows.append({"t_end": te, "heights": r["heights"], "dE_dH_autodiff": r["dE_dH_autodiff"],
                     "dE_dH_fd": r["dE_dH_fd"], "rel_diff": r.get("ad_fd_rel_diff"), "E_mean_smooth": r["E_mean_smooth"],
                     "wall_time_s": r["wall_time_s"], "n_steps": r["n_steps"]})
    return {"fd_step": fd_step, "rows": rows}


# ---------------------------------------------------------------------------------------------- benchmarks

def benchmark_step_rate(overrides: Optional[dict] = None, n_steps: int = 300) -> dict:
    """Particle-steps/s of a short ``simulate`` run; extrapolated wall time to the config's t_end."""
    cfg = make_config(overrides)
    wf = Waterfall(cfg)
    p = wf.params()
    res = simulate(Setup(wf.model, p, wf.initial_state(cfg.height), wf.consts, n_steps, {}), observe=wf.observer(),
                   progress=False)
    rate = wf.layout.n * n_steps / res.wall_time_s
    return {"dp": cfg.dp, "n_particles": wf.layout.n, "n_fluid": wf.layout.n_fluid, "n_wall": wf.layout.n_wall,
            "n_steps_measured": n_steps, "wall_time_s": res.wall_time_s, "compile_time_s": res.compile_time_s,
            "particle_steps_per_s": rate, "steps_per_s": n_steps / res.wall_time_s,
            "n_steps_full": wf.n_steps, "extrapolated_full_run_s": wf.n_steps / (n_steps / res.wall_time_s),
            "dt": float(p.dt), "t_end": cfg.t_end}


__all__ = ["run_waterfall", "sweep_waterfall", "windowed_sensitivity", "tangent_core", "regression", "sweep_core",
           "sweep_mapped", "ad_vs_fd_vs_length", "benchmark_step_rate",
           "geometry_figure", "make_config"]
