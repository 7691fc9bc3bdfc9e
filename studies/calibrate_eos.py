"""EOS calibration study (issue 5): twin experiment and fits to Martin & Moyce / Buchner, with optax.

    python studies/calibrate_eos.py twin [--set key=value ...]        # -> results/calibrate_twin.json + plots
    python studies/calibrate_eos.py martin_moyce [--set ...]           # -> results/calibrate_martin_moyce.*
    python studies/calibrate_eos.py buchner [--set ...]                # -> results/calibrate_buchner.*
    python studies/calibrate_eos.py plot results/calibrate_twin.json   # re-draw the plots of a result
    python studies/calibrate_eos.py memory [--dp-frac 14 --steps 2000] # -> results/gradient_memory.json
    python studies/calibrate_eos.py variance                           # -> results/calibrate_gradient_variance.json

Settings are ``jaxsph.calibrate.CalibrationConfig`` fields (``--set true_c0=15 --set init_c0=22.5`` ...).
The memory study runs each checkpoint option in its own process (``python -m jaxsph.gradients memory``) and
reads its peak RSS (resource.getrusage ru_maxrss).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
RESULTS = ROOT / "studies" / "results"


def plots(res: dict, stem: str):
    from jaxsph.io.plots import plot_series, plot_xy
    out = []
    it = np.arange(len(res["loss_history"]))
    out.append(plot_series(RESULTS / f"{stem}_loss.png", it, {"loss": np.maximum(res["loss_history"], 1e-30)},
                           xlabel="iteration", ylabel="loss", title=f"{res['experiment']}: loss", logy=True))
    ser = {}
    for k, v in res["param_history"].items():
        ref = (res["true"] or {}).get(k) or res["initial"][k]
        ser[f"{k} / {'true' if res['true'] else 'initial'}"] = np.asarray(v) / ref
    out.append(plot_series(RESULTS / f"{stem}_params.png", it, ser, xlabel="iteration", ylabel="value / reference",
                           title=f"{res['experiment']}: parameter trajectories", hlines={"1": 1.0}))
    s = res["series"]
    if res["experiment"] == "twin":
        out.append(plot_xy(RESULTS / f"{stem}_front.png", s["t"], {"initial": s["initial_front_Z"],
                                                                   "fitted": s["fitted_front_Z"]},
                           xlabel="t (s)", ylabel="Z = front / a", markers=False,
                           extra_points={"observed": (s["t"], s["observed_front_Z"])},
                           title="twin: front (soft max) observation vs simulation"))
        j = 0
        while f"observed_P{j}" in s:
            out.append(plot_xy(RESULTS / f"{stem}_pressure{j}.png", s["t"], {"initial": s[f"initial_P{j}"],
                                                                             "fitted": s[f"fitted_P{j}"]},
                               xlabel="t (s)", ylabel="P / (rho g H)", markers=False,
                               extra_points={"observed": (s["t"], s[f"observed_P{j}"])},
                               title=f"twin: pressure probe {j} observation vs simulation"))
            j += 1
    elif res["experiment"] == "martin_moyce":
        out.append(plot_xy(RESULTS / f"{stem}_front.png", s["T"], {"initial": s["initial_Z"], "fitted": s["fitted_Z"],
                                                                   "usual c0=10sqrt(2gH)": s["usual_Z"]},
                           xlabel="T = t sqrt(2g/a)", ylabel="Z = z/a", markers=False,
                           extra_points={"Martin & Moyce 1952": (s["T_ref"], s["Z_ref"])},
                           title="dam break front: measurement vs simulation"))
    else:
        out.append(plot_xy(RESULTS / f"{stem}_pressure.png", s["T"], {"initial": s["initial_P"], "fitted": s["fitted_P"],
                                                                      "usual c0=10sqrt(2gH)": s["usual_P"]},
                           xlabel="T = t sqrt(g/H)", ylabel="P = p/(rho g H)", markers=False,
                           extra_points={"Buchner 2002": (s["T_ref"], s["P_ref"])},
                           title="far-wall pressure at 0.2H: measurement vs simulation"))
    return out


def run_experiment(name: str, sets: list, out_stem: str | None = None):
    from jaxsph import enable_x64
    from jaxsph.calibrate import CalibrationConfig, calibrate_eos
    from jaxsph.config import override, parse_sets
    from jaxsph.io.atomic import write_json
    ov = parse_sets(sets)
    ov.setdefault("experiment", name)
    if override(CalibrationConfig(), ov).dtype == "float64":  # the default: x64 on before any array
        enable_x64()
    res = calibrate_eos(ov, progress=True)
    stem = out_stem or f"calibrate_{name}"
    write_json(RESULTS / f"{stem}.json", res)
    for p in plots(res, stem):
        print("wrote", p)
    summary = {k: res.get(k) for k in ("true", "initial", "recovered", "rel_error", "iterations", "wall_time_s",
                                       "misfit_initial", "misfit_recovered", "misfit_usual", "skipped", "stopped")}
    print(json.dumps(summary, indent=1))
    return res


def memory(dp_frac: float, steps: int, options=("forward", "auto", "nested", "step", "none"), timeout=3000,
           mem_limit_gb=20.0, params="c0,alpha", repeats=3):
    """One subprocess per checkpoint option ("forward": forward-mode gradient, no checkpointing); an option that
    dies (e.g. out of memory) is recorded as failed."""
    from jaxsph.io.atomic import write_json
    rows = []
    for cp in options:
        mode = ["--gradient", "forward", "--checkpoint", "none"] if cp == "forward" else ["--checkpoint", cp]
        cmd = [sys.executable, "-m", "jaxsph.gradients", "memory", *mode, "--dp-frac", str(dp_frac),
               "--steps", str(steps), "--params", params, "--repeats", str(repeats)]
        t0 = time.perf_counter()
        limit = f"ulimit -v {int(mem_limit_gb * 1024 * 1024)}; " if mem_limit_gb else ""
        try:
            p = subprocess.run(["bash", "-c", limit + " ".join(cmd)], capture_output=True, text=True,
                               timeout=timeout, cwd=ROOT)
            if p.returncode == 0:
                row = json.loads(p.stdout.strip().splitlines()[-1])
            else:
                row = dict(checkpoint=cp, failed=True, returncode=p.returncode, stderr_tail=p.stderr[-600:])
            if cp == "forward":
                row["checkpoint"] = "forward"
        except subprocess.TimeoutExpired:
            row = dict(checkpoint=cp, failed=True, reason=f"timeout {timeout} s")
        row["process_wall_s"] = time.perf_counter() - t0
        row["fits_4GB"] = bool(not row.get("failed") and row["peak_rss_mb"] < 4096)
        rows.append(row)
        print(json.dumps(row), flush=True)
    out = dict(scene="dam break (Martin & Moyce), float32, loss = mean soft front + pressure probe, grad wrt c0 "
                     "and alpha; 'forward' = forward-mode gradient (one jvp per parameter in one vmap), the others "
                     "reverse mode", dp_frac=dp_frac, n_steps=steps, cpu="2 cores, no GPU",
               address_space_limit_gb=mem_limit_gb, rows=rows)
    out["params"] = params.split(",")
    out["timing"] = f"fastest of {repeats} forward and {max(1, repeats - 1)} gradient runs per process"
    write_json(RESULTS / ("gradient_memory.json" if params == "c0,alpha" else
                          f"gradient_memory_{params.replace(',', '_')}.json"), out)
    return out


def variance(horizons=(100, 200, 400, 800), members=6, jitter=0.02, truncate=50, dp_frac=8.0):
    """Spread of dL/dc0 and dL/dalpha over an ensemble of initial conditions (positions jittered by
    ``jitter`` dp) against the horizon, for the full and the truncated (K = ``truncate``) backward pass."""
    import jax
    import jax.numpy as jnp
    from jaxsph import gradients as G
    from jaxsph.config import override
    from jaxsph.io.atomic import write_json
    from jaxsph.scenes import dam_break
    from jaxsph.sph.state import State
    cfg = override(dam_break.DamBreakConfig(), {"dp": 0.05715 / dp_frac, "dt": 5e-5})
    s = dam_break.build(cfg)
    nbrs = G.allocate_neighbors(s, 2.0)
    obs_fn = G.observer(s, probes=[[0.5 * cfg.dp, 0.2 * s.meta["H"]]])
    rng = np.random.default_rng(0)
    fluid = np.asarray(s.consts.is_fluid)
    noise = jitter * cfg.dp * rng.standard_normal((members,) + s.state0.pos.shape) * fluid[None, :, None]
    rows = []
    for n in horizons:
        for K in (None, truncate):
            if K is not None and K >= n:
                continue

            def loss(th, dpos, n=n, K=K):
                p = G.with_theta(s.params, th)
                s0 = G.initial_state(s, p)
                s0 = State(s0.pos + dpos, s0.vel, s0.rho)
                _, obs, _, _ = G.run(s, p, s0, nbrs, n, obs_fn, "step", None, K)
                return jnp.mean(obs["front"]) / s.meta["a"] + jnp.mean(obs["pressure"]) / (1000 * 9.81 * 0.114)

            th = {"c0": s.params.c0, "alpha": jnp.asarray(0.1, s.params.c0.dtype)}
            t0 = time.perf_counter()
            g = jax.jit(jax.vmap(jax.grad(loss), in_axes=(None, 0)))(th, jnp.asarray(noise, s.state0.pos.dtype))
            g = {k: np.asarray(v) for k, v in g.items()}
            row = dict(horizon_steps=n, horizon_s=n * float(s.params.dt), truncate=K, members=members,
                       wall_s=time.perf_counter() - t0)
            for k, v in g.items():
                row[f"{k}_mean"] = float(v.mean())
                row[f"{k}_std"] = float(v.std(ddof=1))
                row[f"{k}_cv"] = float(v.std(ddof=1) / abs(v.mean())) if v.mean() != 0 else float("inf")
            rows.append(row)
            print(json.dumps(row), flush=True)
    out = dict(scene=f"dam break dp = a/{dp_frac:g}, float32, dt = 5e-5 s", jitter_dp=jitter, rows=rows,
               note="cv = std/|mean| of the gradient over initial-condition jitter")
    write_json(RESULTS / "calibrate_gradient_variance.json", out)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("what", choices=("twin", "martin_moyce", "buchner", "plot", "memory", "variance"))
    ap.add_argument("path", nargs="?")
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--out", default=None, help="output stem under studies/results (default calibrate_<what>)")
    ap.add_argument("--dp-frac", type=float, default=14.0)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--options", default="forward,auto,nested,step,none")
    ap.add_argument("--params", default="c0,alpha", help="memory: the SPHParams fields differentiated")
    ap.add_argument("--repeats", type=int, default=3, help="memory: timed forward runs (fastest reported)")
    ap.add_argument("--horizons", default="100,200,400,800", help="variance: horizons in steps")
    a = ap.parse_args(argv)
    RESULTS.mkdir(parents=True, exist_ok=True)
    if a.what == "plot":
        res = json.loads(Path(a.path).read_text())
        for p in plots(res, Path(a.path).stem):
            print("wrote", p)
    elif a.what == "memory":
        memory(a.dp_frac, a.steps, tuple(a.options.split(",")), params=a.params, repeats=a.repeats)
    elif a.what == "variance":
        variance(tuple(int(h) for h in a.horizons.split(",")))
    else:
        run_experiment(a.what, a.set, a.out)


if __name__ == "__main__":
    main()
