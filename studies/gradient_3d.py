"""Whole-run gradients in 3-D: reverse-mode AD of a 3-D dam break's mean front position against central finite
differences (float64), for the sound speed c0 and the artificial viscosity alpha.

The loss is mean_t x_front(t) / a over ``--steps`` steps of the Martin & Moyce column extruded over its breadth
(``dam_break`` with ``dim=3``, dp = a / ``--cells``).  Writes ``studies/results/gradient_3d.json``.

    PYTHONPATH=. python studies/gradient_3d.py [--cells 4] [--steps 60]
"""

import argparse
import datetime
import sys
import time
from pathlib import Path

import jax

from jaxsph import enable_x64
from jaxsph import gradients as G
from jaxsph.apps.provenance import cpu_model, git_commit
from jaxsph.config import override
from jaxsph.io.atomic import write_json
from jaxsph.scenes import dam_break

OUT = Path(__file__).parent / "results" / "gradient_3d.json"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", type=int, default=4, help="particles across the column width a")
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--eps", type=float, default=1e-5, help="relative FD step")
    args = ap.parse_args(argv)
    enable_x64()
    import jax.numpy as jnp

    cfg = override(dam_break.DamBreakConfig(), {"dp": 0.05715 / args.cells, "dtype": "float64", "dim": 3})
    s = dam_break.build(cfg)
    nbrs = G.allocate_neighbors(s, 1.5)
    loss = G.make_loss(s, args.steps, lambda obs, st: jnp.mean(obs["front"]) / s.meta["a"], dam_break.front_observer(s),
                       nbrs=nbrs)
    theta = {"c0": s.params.c0, "alpha": s.params.alpha}
    t0 = time.perf_counter()
    value, grad = jax.jit(jax.value_and_grad(loss))(theta)
    t_grad = time.perf_counter() - t0
    f = jax.jit(loss)
    rows = []
    for k in theta:
        fd = G.central_fd(f, theta, k, args.eps)
        rows.append({"parameter": k, "autodiff": float(grad[k]), "central_fd": fd,
                     "relative_difference": abs(float(grad[k]) - fd) / abs(fd)})
    data = {"scene": "dam_break", "dim": 3, "dp": cfg.dp, "n_particles": int(s.state0.pos.shape[0]),
            "n_steps": args.steps, "loss": float(value), "fd_relative_step": args.eps, "rows": rows,
            "grad_wall_s_with_compile": t_grad, "dtype": "float64",
            "command": "PYTHONPATH=. python studies/gradient_3d.py " + " ".join(sys.argv[1:] if argv is None else argv),
            "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"), "commit": git_commit(),
            "machine": cpu_model() + ", shared with other jobs"}
    write_json(OUT, data)
    for r in rows:
        print(f"{r['parameter']}: AD {r['autodiff']:.9g}  FD {r['central_fd']:.9g}  rel {r['relative_difference']:.2e}")


if __name__ == "__main__":
    main()
