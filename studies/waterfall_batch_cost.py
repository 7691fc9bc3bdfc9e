"""Batch cost of a waterfall height sweep (issue 3): wall time of a B-member batch over the B single runs
of its heights (H = linspace(h0, h1, B)).

The machine's speed drifts between calls (up to 2x on the 2-core CI machine), so the runs are interleaved (every
single, then every batch, repeated ``--reps`` times) in one process; ratios are given from the fastest and from
the median time of each run.  Compile time is excluded (``RunResult.wall_time_s``).

    .venv/bin/python studies/waterfall_batch_cost.py                       # paper resolution, 400 steps, 3 repeats
    .venv/bin/python studies/waterfall_batch_cost.py --set dp=0.0125 --steps 200 --name batch_cost_dp0125

Writes studies/results/<name>.json.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from jaxsph.apps.bench import peak_rss_mb  # noqa: E402
from jaxsph.config import parse_sets  # noqa: E402
from jaxsph.io import write_json  # noqa: E402
from jaxsph.apps import waterfall_study as waterfall  # noqa: E402
from jaxsph.run import simulate  # noqa: E402
from jaxsph.scenes.common import Setup  # noqa: E402
from jaxsph.scenes.waterfall import Waterfall  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", default="3,8", help="batch sizes B")
    ap.add_argument("--steps", type=int, default=400, help="steps per run, from t = 0")
    ap.add_argument("--reps", type=int, default=3, help="interleaved repeats")
    ap.add_argument("--h0", type=float, default=0.35)
    ap.add_argument("--h1", type=float, default=0.55)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="waterfall setting")
    ap.add_argument("--method", default="mapped", choices=("mapped", "vmap"),
                    help="the batch: sweep_mapped (batched host driver) or sweep_core (one vmapped jit)")
    ap.add_argument("--name", default="waterfall_batch_cost")
    a = ap.parse_args(argv)
    over = parse_sets(a.set)
    sizes = [int(s) for s in a.sizes.split(",") if int(s) > 1]
    if a.method == "mapped":
        sweep = waterfall.sweep_mapped
    else:
        def sweep(hs, over, fd_step, n_steps):
            return waterfall.sweep_core(hs, over, fd_step=fd_step, autodiff=False, n_steps=n_steps)

    def single(h):  # one plain run, as the main job steps it (the host driver on one member)
        wf = Waterfall(waterfall.make_config(over, height=h))
        return simulate(Setup(wf.model, wf.params(h), wf.initial_state(h), wf.consts, a.steps, {}),
                        observe=wf.observer(), progress=False).wall_time_s
    batches = {B: [float(h) for h in np.linspace(a.h0, a.h1, B)] for B in sizes}
    singles = sorted({round(h, 12) for hs in batches.values() for h in hs})
    t_single = {h: [] for h in singles}
    t_batch = {B: [] for B in sizes}
    n_per = wf = None
    for rep in range(a.reps):
        for h in singles:
            t_single[h].append(single(h))
        for B in sizes:
            _, wf, timing = sweep(batches[B], over, fd_step=0.0, n_steps=a.steps)
            t_batch[B].append(timing["wall_time_s"])
            print(f"rep {rep} B={B}: {timing['wall_time_s']:.3f} s, its singles "
                  f"{sum(t_single[round(h, 12)][-1] for h in batches[B]):.3f} s", flush=True)
        n_per = wf.layout.n
    out = {"scene": f"waterfall {wf.cfg.feed}, dp {wf.cfg.dp}, {n_per} particles per member, {a.steps} steps "
                    f"from t = 0; batch: {a.method}, single: one plain run (simulate)",
           "settings": over, "batches": {str(B): hs for B, hs in batches.items()},
           "single_times_s": {f"{h:.6g}": t for h, t in t_single.items()},
           "batch_times_s": {str(B): t for B, t in t_batch.items()}, "peak_rss_mb": peak_rss_mb()}
    for B in sizes:
        for stat, f in (("", min), ("_median", np.median)):
            out[f"ratio_B{B}{stat}"] = float(f(t_batch[B]) / sum(f(t_single[round(h, 12)]) for h in batches[B]))
    path = ROOT / "studies" / "results" / f"{a.name}.json"
    write_json(path, out)
    print({k: v for k, v in out.items() if k.startswith("ratio")}, "->", path)


if __name__ == "__main__":
    main()
