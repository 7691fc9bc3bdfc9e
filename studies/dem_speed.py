"""DEM step speed against another commit, interleaved in one process (issue 22 item 6).

The base commit's ``jaxsph`` package is extracted with ``git archive`` into a temporary folder and imported as
``jaxsph_base``; both versions build the scene of ``jaxsph.apps.dem_validate.bench_dem`` (a periodic random packing
of 10 000 spheres / discs, R = 5 mm +- 15 %, solid fraction ~0.45, random velocities of std 0.5 m/s, Hertz with
Mindlin friction mu = 0.5, dt = t_c / 50, no gravity) and run the same jitted ``rollout`` of ``--steps`` steps,
A, B, A, B, ... ``--rounds`` times.  Prints particle-steps/s of each (best and median) and the ratio of the
medians, and writes the rows to ``--out`` (JSON).

    PYTHONPATH=$PWD .venv/bin/python studies/dem_speed.py --base main          # about 3 minutes on 2 cores
    PYTHONPATH=$PWD .venv/bin/python studies/dem_speed.py --base main --contact-list 1.2   # + the contact list
"""

from __future__ import annotations

import argparse
import datetime
import importlib
import io
import re
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from jaxsph.apps.provenance import cpu_model  # noqa: E402
from jaxsph.io.atomic import write_json  # noqa: E402



def extract_base(ref: str, where: Path) -> str:
    """``jaxsph`` of commit ``ref`` under ``where/jaxsph_base`` with its imports renamed; returns the commit."""
    commit = subprocess.check_output(["git", "-C", str(ROOT), "rev-parse", ref], text=True).strip()
    data = subprocess.check_output(["git", "-C", str(ROOT), "archive", commit, "jaxsph"])
    with tarfile.open(fileobj=io.BytesIO(data)) as tar:
        tar.extractall(where, filter="data")
    (where / "jaxsph").rename(where / "jaxsph_base")
    for f in (where / "jaxsph_base").rglob("*.py"):
        f.write_text(re.sub(r"\bjaxsph\b(?=[.\s\"])", "jaxsph_base", f.read_text()))
    sys.path.insert(0, str(where))
    return commit


def scene(pkg: str, n_particles: int, dim: int, friction: bool, dtype: str = "float32", contact_list: float = 0.0):
    """The ``bench_dem`` scene built with package ``pkg``: a jitted run(state, nbrs) and its inputs."""
    nb = importlib.import_module(f"{pkg}.neighbors")
    ds = importlib.import_module(f"{pkg}.dem.step")
    rollout = importlib.import_module(f"{pkg}.run").rollout
    skin = 0.4 if dim == 2 else 0.8
    R = 0.005
    side_n = int(np.ceil(n_particles ** (1.0 / dim)))
    a = 2.0 * R * 1.02
    box = side_n * a
    grid = np.stack(np.meshgrid(*[np.arange(side_n)] * dim, indexing="ij"), -1).reshape(-1, dim)[:n_particles]
    rng = np.random.default_rng(0)
    pos = (grid + 0.5) * a
    vel = rng.normal(0.0, 0.5, pos.shape)
    radius = R * rng.uniform(0.85, 1.0, n_particles)
    extra = {"contact_list": contact_list} if contact_list > 0 else {}  # a base without the option runs without it
    ph = ds.DEMPhysics(dim=dim, contact_law="hertz", friction=friction, gravity=False, tangential="mindlin",
                       max_contacts=16 if dim == 3 else 8, **extra)
    spec = nb.NeighborSpec(box=(box,) * dim, cutoff=2.0 * R, skin=skin * R, periodic=True)
    tc = ds.contact_duration("hertz", 1e7, 0.3, 1e10, 0.3, 2500.0, 0.85 * R, 2.0, 100.0, walls=False)
    p = ds.DEMParams(dt=0.02 * tc, g=0.0, density=2500.0, youngs=1e7, poisson=0.3, restitution=0.7, friction=0.5,
                     stiffness=100.0, dt_max=0.05 * tc)
    dt_ = jnp.dtype(dtype)
    p = ds.DEMParams(*(jnp.asarray(x, dt_) for x in p))
    model = ds.make_model(ph, spec)
    s0 = ds.initial_state(ph, pos, vel, dtype=dt_, g=0.0)
    c = ds.Consts(jnp.asarray(radius, dt_), jnp.zeros(n_particles, bool))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fn = nb.make(spec)
        nbrs = nb.grow(fn, s0.pos, spec, nb.allocate(fn, s0.pos, spec), factor=1.3 if dim == 2 else 2.0)
    return model, p, s0, c, nbrs, rollout, lambda nn: nb.grow(fn, s0.pos, spec, nn)


def compiled(pkg, n_particles, dim, friction, n_steps, contact_list=0.0):
    """(run, final state) of the scene; a run whose list overflowed is re-run with a grown list (as bench_dem)."""
    model, p, s0, c, nbrs, rollout, grow = scene(pkg, n_particles, dim, friction, contact_list=contact_list)
    run = jax.jit(lambda s, nn: rollout(model, p, s, c, nn, n_steps)[0::3])
    for _ in range(4):
        f = run.lower(s0, nbrs).compile()
        st, nbo = jax.block_until_ready(f(s0, nbrs))
        if not bool(np.any(np.asarray(nbo.did_buffer_overflow))):
            return (lambda: jax.block_until_ready(f(s0, nbrs))), st
        nbrs = grow(nbrs)
    raise RuntimeError(f"{pkg}: neighbour list overflow after 3 regrows")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--base", default="main", help="git ref to compare against (default main)")
    ap.add_argument("--n", type=int, default=10_000)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--cases", default="3:1,2:1,3:0", help="dim:friction, comma separated")
    ap.add_argument("--contact-list", type=float, default=0.0,
                    help="with friction, also time this tree with DEMPhysics.contact_list set to this (head_list)")
    ap.add_argument("--out", default=str(ROOT / "studies" / "results" / "dem_speed.json"))
    a = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="jaxsph_base_"))
    base = extract_base(a.base, tmp)
    head = subprocess.check_output(["git", "-C", str(ROOT), "rev-parse", "HEAD"], text=True).strip()
    rows = []
    for case in a.cases.split(","):
        dim, fr = (int(x) for x in case.split(":"))
        variants = [("base", "jaxsph_base", 0.0), ("head", "jaxsph", 0.0)]
        if fr and a.contact_list > 0:
            variants.append(("head_list", "jaxsph", a.contact_list))
        runs = {k: compiled(pkg, a.n, dim, bool(fr), a.steps, cl_) for k, pkg, cl_ in variants}
        diff = {k: float(np.max(np.abs(np.asarray(runs["base"][1].pos) - np.asarray(runs[k][1].pos))))
                for k in runs if k != "base"}
        walls = {k: [] for k in runs}
        for _ in range(a.rounds):
            for k in runs:
                t0 = time.perf_counter()
                runs[k][0]()
                walls[k].append(time.perf_counter() - t0)
        rate = {k: a.n * a.steps / statistics.median(v) for k, v in walls.items()}
        best = {k: a.n * a.steps / min(v) for k, v in walls.items()}
        row = dict(dim=dim, friction=bool(fr), n_particles=a.n, n_steps=a.steps, rounds=a.rounds,
                   base_particle_steps_per_s=rate["base"], head_particle_steps_per_s=rate["head"],
                   base_best=best["base"], head_best=best["head"], speedup=rate["head"] / rate["base"],
                   max_position_difference_m=diff["head"])
        if "head_list" in runs:
            row.update(contact_list=a.contact_list, head_list_particle_steps_per_s=rate["head_list"],
                       head_list_best=best["head_list"], speedup_list=rate["head_list"] / rate["base"],
                       max_position_difference_list_m=diff["head_list"])
        print(f"dim {dim} friction {bool(fr)}: " + ", ".join(f"{k} {rate[k]:.3g}" for k in runs) +
              f" particle-steps/s (median of {a.rounds}); " + ", ".join(f"{k}/base {rate[k] / rate['base']:.2f}x"
                                                                        for k in runs if k != "base") +
              "; max |pos difference| to base after %d steps (float32) " % a.steps +
              ", ".join(f"{k} {d:.2e} m" for k, d in diff.items()), flush=True)
        rows.append(row)
    out = dict(command=" ".join(["studies/dem_speed.py"] + sys.argv[1:]), date=datetime.datetime.now(
        datetime.timezone.utc).isoformat(timespec="seconds"), base_commit=base, head_commit=head,
        device=str(jax.devices()[0]), machine=f"{cpu_model()}, float32",
        rows=rows, note="the machine may be shared with other jobs: compare the ratio (base and head interleaved "
        "in one process); absolute figures vary with the load")
    write_json(Path(a.out), out)
    print("wrote", a.out)


if __name__ == "__main__":
    main()
