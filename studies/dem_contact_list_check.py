"""The slow checks of tests/test_dem_contact_list.py with their numbers: the contact list against the every-slot
evaluation in float64 (the 3-D walled box with gravity, friction and rolling resistance, 200 steps, a list that
holds the contacts at some steps and not at others; the gradient d/d(mu) of the 2-D box), written to
``studies/results/dem_contact_list_check.json``.

    PYTHONPATH=$PWD .venv/bin/python studies/dem_contact_list_check.py
"""

from __future__ import annotations

import datetime
import math
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from jaxsph.io.atomic import write_json  # noqa: E402
from jaxsph.run import rollout  # noqa: E402
from tests.test_dem_contact_list import R, box_scene, final, nbrs_of  # noqa: E402


def trajectories(dim, n=200):
    dense, p, s0, c = box_scene(dim, 0.0)
    nbrs = nbrs_of(dense, s0)
    ref, counts = final(dense, p, s0, c, nbrs, n)
    per_particle = 0.5 * (counts.min() + counts.max()) / s0.pos.shape[0]
    got, counts2 = final(box_scene(dim, per_particle)[0], p, s0, c, nbrs, n)
    rel = {f: float(jnp.max(jnp.abs(getattr(got, f) - getattr(ref, f))) / jnp.max(jnp.abs(getattr(ref, f))))
           for f in ("pos", "vel", "omega", "hist", "whist")}
    return dict(dim=dim, n_particles=int(s0.pos.shape[0]), n_steps=n, contact_list=per_particle,
                list_capacity=math.ceil(per_particle * s0.pos.shape[0]), contacts_min=int(counts.min()),
                contacts_max=int(counts.max()), same_contact_counts=bool(np.array_equal(counts, counts2)),
                same_history_ids=bool(jnp.all(got.hist_j == ref.hist_j)), max_relative_difference=rel)


def gradient(n=150):
    dense, p, s0, c = box_scene(2, 0.0, rolling=False, n_side=4)
    listed = box_scene(2, 2.0, rolling=False, n_side=4)[0]
    nbrs = nbrs_of(dense, s0)

    def loss(model):
        def f(mu):
            st = rollout(model, p._replace(friction=mu), s0, c, nbrs, n)[0]
            return jnp.mean(st.vel[:, 0] ** 2) + jnp.mean(st.omega ** 2) * R ** 2
        return jax.jit(jax.value_and_grad(f))(p.friction)
    (v0, g0), (v1, g1) = loss(dense), loss(listed)
    return dict(n_steps=n, loss_every_slot=float(v0), loss_list=float(v1), grad_every_slot=float(g0),
                grad_list=float(g1), grad_relative_difference=abs(float(g1 - g0)) / abs(float(g0)))


def main():
    with jax.enable_x64(True):
        rows = [trajectories(2), trajectories(3)]
        grad = gradient()
    for r in rows:
        print(r, flush=True)
    print(grad)
    commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    write_json(ROOT / "studies/results/dem_contact_list_check.json", dict(
        command="python studies/dem_contact_list_check.py", date=datetime.datetime.now(
            datetime.timezone.utc).isoformat(timespec="seconds"), commit=commit, dtype="float64",
        trajectories=rows, gradient=grad))


if __name__ == "__main__":
    main()
