"""Waterfall height study (seed 001, issue 3): mean zone energy vs height H, dE/dH by AD and FD.

Runs, each as ONE jit-compiled batch (jaxsph.apps.waterfall_study.sweep_waterfall): the paper's heights 0.35/0.45/0.55 m and
a finer sweep 0.30..0.60 m (default 9 heights), each with its +-fd_step members; optionally the seed-faithful
setting at the paper heights and the AD-vs-FD agreement against run length.

    .venv/bin/python studies/waterfall_height.py                 # paper resolution dp = 0.00625 m (hours on 2 cores)
    .venv/bin/python studies/waterfall_height.py --dp 0.025      # the committed coarse results
    .venv/bin/python studies/waterfall_height.py --heights 0.35,0.45,0.55 --fd-step 0 --no-ad --no-seed \
        --lengths '' --name waterfall_height_paper                # the paper's three heights at its resolution

Writes studies/results/waterfall_height.json and studies/results/waterfall_height_<part>/ (sweep.json,
sweep_energy.png = 001 fig. 12, sweep_mean.png = 001 fig. 13).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from jaxsph.io import write_json  # noqa: E402
from jaxsph.scenes.waterfall import PAPER  # noqa: E402
from jaxsph.apps.waterfall_study import ad_vs_fd_vs_length, benchmark_step_rate, sweep_waterfall  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dp", type=float, default=0.00625, help="particle spacing (m); 001: 0.00625")
    ap.add_argument("--t-end", type=float, default=2.2, help="end time (s); 001: 2.2")
    ap.add_argument("--n-fine", type=int, default=9, help="heights in the fine sweep 0.30..0.60 m (>= 8)")
    ap.add_argument("--fd-step", type=float, default=0.01, help="central finite-difference step (m)")
    ap.add_argument("--no-seed", action="store_true", help="skip the seed-faithful sweep")
    ap.add_argument("--lengths", default="0.2,0.5,1.0", help="run lengths (s) for the AD-vs-FD study ('' skips)")
    ap.add_argument("--heights", default="", help="comma-separated heights (m) instead of the paper's + the fine ones")
    ap.add_argument("--no-ad", action="store_true", help="skip dE/dH by jvp (FD members only)")
    ap.add_argument("--name", default="waterfall_height", help="result stem: OUT/NAME.json, OUT/NAME_default/")
    ap.add_argument("--out", type=Path, default=ROOT / "studies" / "results", help="output folder")
    a = ap.parse_args(argv)
    out = a.out
    out.mkdir(parents=True, exist_ok=True)
    base = {"dp": a.dp, "t_end": a.t_end}
    fine = [float(h) for h in np.round(np.linspace(0.30, 0.60, a.n_fine), 4)]
    heights = sorted(set(fine) | set(PAPER["heights"]))
    if a.heights:
        heights = sorted(float(h) for h in a.heights.split(","))
    t0 = time.perf_counter()
    result = {"study": "waterfall_height", "dp": a.dp, "t_end": a.t_end, "fd_step": a.fd_step, "paper": PAPER}
    print(f"[waterfall_height] default setting, {len(heights)} heights, dp = {a.dp} m, t_end = {a.t_end} s", flush=True)
    d = sweep_waterfall(heights, base, out / f"{a.name}_default", a.fd_step, progress=True, autodiff=not a.no_ad)
    result["default"] = {k: v for k, v in d.items() if not k.startswith("series")}
    _table(d)
    if not a.no_seed:
        print("[waterfall_height] seed-faithful setting at the paper heights", flush=True)
        s = sweep_waterfall(PAPER["heights"], dict(base, seed_faithful=True), out / f"{a.name}_seed",
                            a.fd_step, progress=True, autodiff=not a.no_ad)
        result["seed_faithful"] = {k: v for k, v in s.items() if not k.startswith("series")}
        _table(s)
    if a.lengths:
        lengths = [float(x) for x in a.lengths.split(",") if x]
        print(f"[waterfall_height] AD vs FD against run length {lengths}", flush=True)
        result["ad_vs_fd_vs_length"] = ad_vs_fd_vs_length(lengths, PAPER["heights"], {"dp": a.dp}, a.fd_step)
        for row in result["ad_vs_fd_vs_length"]["rows"]:
            print(f"  t_end {row['t_end']}: AD {np.round(row['dE_dH_autodiff'], 3)}  FD {np.round(row['dE_dH_fd'], 3)}"
                  f"  rel {np.round(row['rel_diff'], 4)}", flush=True)
    result["benchmark_step_rate"] = benchmark_step_rate({"dp": a.dp}, n_steps=300)
    result["total_time_s"] = time.perf_counter() - t0
    write_json(out / f"{a.name}.json", result)
    print(f"[waterfall_height] wrote {out / (a.name + '.json')} in {result['total_time_s']:.0f} s")
    return result


def _table(r):
    print(f"  {'H (m)':>7} {'E_mean':>9} {'E_steady':>9} {'E_smooth':>9} {'dE/dH AD':>9} {'dE/dH FD':>9}  health")
    ad = r["dE_dH_autodiff"] or [float("nan")] * len(r["heights"])
    fd = r["dE_dH_fd"] or [float("nan")] * len(r["heights"])
    for h, e, et, es, a, f, hl in zip(r["heights"], r["E_mean"], r["E_mean_steady"], r["E_mean_smooth"], ad, fd,
                                      r["health"]):
        print(f"  {h:7.4f} {e:9.3f} {et:9.3f} {es:9.3f} {a:9.3f} {f:9.3f}  "
              f"{hl['fatal'] if hl['fatal_step'] >= 0 else 'ok'}")
    mem = f"memory {r['batch_memory_mb']:.0f} MB" if r.get("batch_memory_mb") else \
        f"peak RSS {r.get('peak_rss_mb', float('nan')):.0f} MB"
    print(f"  slope {r['slope_J_per_m']:.2f} J/m per m (t >= {r['steady_from_s']} s: {r['slope_steady_J_per_m']:.2f}; "
          f"001: 24.4); wall {r['wall_time_s']:.1f} s; {mem} "
          f"({r.get('batching', 'vmap')})", flush=True)


if __name__ == "__main__":
    main()
