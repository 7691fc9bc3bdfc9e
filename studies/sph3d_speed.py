"""3-D SPH step speed on the SPHERIC Test 2 collapse: the split neighbour list (``SplitNeighborList``: fluid rows,
and narrow rows for the wall particles that see fluid) against the list with every wall row at the full width
(``cell_neighbor_list`` with jax-md's wall mask, the list 3-D scenes were given before the split), interleaved in
one process (issue 23 item 3).

For each spacing: a scanned collapse of ``--equal-steps`` steps from the release with either list (positions and
the pressures of ``model.rates`` compared), then, after ``--warm-time`` s of the collapse, ``--repeats`` rounds of
[scan of ``--steps`` steps (neighbour update + step, as ``rollout``) with list A, the same with B, one forced rebuild
of A, one of B]; medians, ratios, rebuild counts.  Writes studies/results/sph3d_speed.json (command, date, commit,
CPU).

    PYTHONPATH=. .venv/bin/python studies/sph3d_speed.py --dp 0.045 0.03 0.025
"""

from __future__ import annotations

import argparse
import datetime
import resource
import subprocess
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from jaxsph import neighbors as nb
from jaxsph.apps.provenance import cpu_model
from jaxsph.config import override
from jaxsph.io.atomic import write_json
from jaxsph.scenes import spheric2 as s2

ROOT = Path(__file__).resolve().parents[1]


def full_width_fns(spec):
    """The 3-D list with all N rows at one width (wall-wall pairs masked)."""
    return nb.cell_neighbor_list(nb.displacement_fn(spec), np.asarray(spec.box), spec.cutoff, spec.skin,
                                 spec.capacity_multiplier, nb._wall_mask(spec.wall_from))


def scan_fn(model, p, consts, steps):
    def run(st0, n0):
        def body(c, _):
            stc, nc, k = c
            n1 = nc.update(stc.pos)
            k = k + jnp.any(n1.reference_position != nc.reference_position).astype(jnp.int32)
            return (model.step(stc, n1, p, consts), n1, k), None
        return lax.scan(body, (st0, n0, jnp.zeros((), jnp.int32)), None, length=steps)[0]
    return jax.jit(run)


def fitted(fn, f, st, spec):
    """(list, output of f) with the list grown until a scan from ``st`` does not overflow."""
    nbrs = nb.allocate(fn, st.pos, spec)
    for _ in range(nb.MAX_REGROWS):
        out = jax.block_until_ready(f(st, nbrs))
        if not nb.overflowed(out[1]):
            return nbrs, out
        nbrs = nb.grow(fn, st.pos, spec, out[1])
    raise RuntimeError("neighbour list still overflows")


def ms(f, *a):
    t0 = time.perf_counter()
    jax.block_until_ready(f(*a))
    return 1e3 * (time.perf_counter() - t0)


def one(dp, steps, equal_steps, warm_time, repeats):
    s = s2.build(override(s2.Spheric2Config(), {"dp": dp}))
    spec, model, p, consts = s.model.spec, s.model, s.params, s.consts
    n, nf = int(s.state0.pos.shape[0]), int(spec.wall_from)
    fa, fb = full_width_fns(spec), nb.make(spec)
    row = dict(dp=dp, n_particles=n, n_fluid=nf, n_steps=steps)

    # equality: a scanned collapse from the release
    if equal_steps:
        g = scan_fn(model, p, consts, equal_steps)
        na, oa = fitted(fa, g, s.state0, spec)
        nbb, ob = fitted(fb, g, s.state0, spec)
        pa = model.rates(oa[0], oa[1], p, consts)[2]
        pb = model.rates(ob[0], ob[1], p, consts)[2]
        row["equal"] = dict(
            n_steps=equal_steps, rebuilds=[int(oa[2]), int(ob[2])],
            pos_max_abs_diff_m=float(jnp.max(jnp.abs(oa[0].pos - ob[0].pos))),
            vel_max_abs_diff_m_s=float(jnp.max(jnp.abs(oa[0].vel - ob[0].vel))),
            rho_max_rel_diff=float(jnp.max(jnp.abs(oa[0].rho - ob[0].rho) / oa[0].rho)),
            p_max_abs_diff_pa=float(jnp.max(jnp.abs(pa - pb))),
            p_max_abs_pa=float(jnp.max(jnp.abs(pa))),
            bit_identical_pos=bool(jnp.all(oa[0].pos == ob[0].pos)))
        del na, nbb, oa, ob, g

    # warm-up: whole scans of the collapse with list B
    f_b = scan_fn(model, p, consts, steps)
    st = s.state0
    n_warm = max(1, int(np.ceil(warm_time / float(p.dt) / steps)))
    nbb = nb.allocate(fb, st.pos, spec)
    for _ in range(n_warm):
        out = f_b(st, nbb)
        if nb.overflowed(out[1]):
            nbb = nb.grow(fb, st.pos, spec, out[1])
            out = f_b(st, nbb)
        st, nbb = out[0], out[1]
    row["t_start_s"] = n_warm * steps * float(p.dt)
    f_a = scan_fn(model, p, consts, steps)
    t0 = time.perf_counter()
    na, outa = fitted(fa, f_a, st, spec)
    row["compile_and_first_a_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    nbb, outb = fitted(fb, f_b, st, spec)
    row["compile_and_first_b_s"] = time.perf_counter() - t0
    ra = jax.jit(lambda x, n_: nb.rebuild_with(fa, x, n_, spec))
    rb = jax.jit(lambda x, n_: nb.rebuild_with(fb, x, n_, spec))
    jax.block_until_ready((ra(st.pos, na), rb(st.pos, nbb)))
    T = {k: [] for k in ("step_a", "step_b", "rebuild_a", "rebuild_b")}
    for _ in range(repeats):
        T["step_a"].append(ms(f_a, st, na) / steps)
        T["step_b"].append(ms(f_b, st, nbb) / steps)
        T["rebuild_a"].append(ms(ra, st.pos, na))
        T["rebuild_b"].append(ms(rb, st.pos, nbb))
    med = {k: float(np.median(v)) for k, v in T.items()}
    idx_a = np.asarray(na.idx)
    cnt = (idx_a < n).sum(1)
    row.update(
        ms={k: [round(x, 1) for x in v] for k, v in T.items()}, median_ms=med,
        particle_steps_per_s_a=n / (1e-3 * med["step_a"]), particle_steps_per_s_b=n / (1e-3 * med["step_b"]),
        step_ratio_a_over_b=med["step_a"] / med["step_b"], rebuild_ratio_a_over_b=med["rebuild_a"] / med["rebuild_b"],
        rebuild_over_step_b=med["rebuild_b"] / med["step_b"],
        rebuilds_per_100_steps=[100.0 * int(outa[2]) / steps, 100.0 * int(outb[2]) / steps],
        list_a=dict(rows=int(idx_a.shape[0]), slots=int(na.max_occupancy), cell_capacity=int(na.cell_list_capacity),
                    fluid_row_count_max=int(cnt[:nf].max()), wall_row_count_max=int(cnt[nf:].max()),
                    wall_rows_with_fluid=float((cnt[nf:] > 0).mean())),
        list_b=dict(nb.capacities(nbb), rows_in_use=int(np.sum(np.asarray(nbb.wall_rows) < n)),
                    n_wall=n - nf),
        overflow=[nb.overflowed(outa[1]), nb.overflowed(outb[1])],
        peak_rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0)
    print(row, flush=True)
    return row


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--dp", type=float, nargs="+", default=[0.045, 0.03])
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--equal-steps", type=int, default=40)
    ap.add_argument("--warm-time", type=float, default=0.1)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default=str(ROOT / "studies/results/sph3d_speed.json"))
    a = ap.parse_args()
    commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True).stdout.strip()
    rows = []
    for dp in a.dp:  # the file is written after each spacing
        rows.append(one(dp, a.steps, a.equal_steps if dp >= 0.03 else 0, a.warm_time, a.repeats))
        write_json(a.out, dict(
            command="PYTHONPATH=. .venv/bin/python studies/sph3d_speed.py " + " ".join(sys.argv[1:]),
            date=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"), commit=commit,
            cpu=cpu_model(), note="machine shared with other jobs; A = every row at the full width, B = split list",
            jax=jax.__version__, dtype="float32", rows=rows))


if __name__ == "__main__":
    main()
