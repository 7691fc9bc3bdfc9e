"""The multi-process sweep demo: the dam break over sound speeds, in one process (sharded over its local
devices) or over a ``jax.distributed`` job (see ``jaxsph.sharding``)::

    python -m jaxsph.apps.sweep_demo --coordinator HOST0:PORT --num-processes 2 --process-id 0 --out sweep.json
    python -m jaxsph.apps.sweep_demo --coordinator HOST0:PORT --num-processes 2 --process-id 1 --out sweep.json

(``--auto``: ``jax.distributed.initialize()`` detects SLURM / Open MPI / Kubernetes settings itself.)  On CPU
the cross-process collectives go through gloo (``jax_cpu_collectives_implementation``).  Without
``--coordinator`` / ``--auto`` the demo runs in this process only, sharded over its local devices.

The scene, the neighbour lists and the runner are imported inside the functions, after ``main`` has called
``jax.distributed.initialize``: importing jax-md starts the XLA backend, which must come after it.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import multihost_utils

from jaxsph.config import override
from jaxsph.sharding import agree_capacity, batch_mesh, from_process_local, gather, local_rows, mesh_for, n_devices, pad_count, unpad

DEMO_OVERRIDES = {"dp": str(0.05715 / 6), "t_end": "0.01"}  # a 6 x 12 particle dam break, ~60 steps


def demo_inputs(c0_scale: Sequence[float], overrides: Optional[dict] = None, members: Optional[Sequence[int]] = None):
    """(setup, params_b, state_b, consts_b) of the demo sweep: the dam break with sound speed c0 = scale x the
    scene's c0, stacked over ``members`` (indices into ``c0_scale``; default all)."""
    from jaxsph.scenes import dam_break
    setup = dam_break.build(override(dam_break.DamBreakConfig(), {**DEMO_OVERRIDES, **dict(overrides or {})}))
    members = range(len(c0_scale)) if members is None else members
    scale = jnp.asarray([float(c0_scale[m]) for m in members], setup.params.c0.dtype)
    k = len(scale)
    stack = lambda t: jax.tree_util.tree_map(lambda x: jnp.stack([jnp.asarray(x)] * k), t)
    p = stack(setup.params)
    p = p._replace(c0=p.c0 * scale)
    return setup, p, stack(setup.state0), stack(setup.consts)


def demo_result(c0_scale, setup, state, obs, health, n_dev: int, n_proc: int = 1, rows=None) -> dict:
    """The JSON of the demo sweep from its (unpadded, host) outputs."""
    st, o, h = jax.device_get((state, obs, health))
    front = np.asarray(o["front"], float)
    return {"case": "dam_break_c0_sweep", "c0_scale": [float(s) for s in c0_scale],
            "c0": [float(s) * float(setup.params.c0) for s in c0_scale], "n_steps": int(setup.n_steps),
            "n_particles": int(setup.state0.pos.shape[0]), "front_end": front[:, -1].tolist(), "front": front.tolist(),
            "pos_end": np.asarray(st.pos, float).tolist(), "flags": np.asarray(h.flags).astype(int).tolist(),
            "n_devices": int(n_dev), "n_processes": int(n_proc),
            "members_per_process": rows if rows is not None else [list(range(len(c0_scale)))]}


def run_demo(c0_scale: Sequence[float], overrides: Optional[dict] = None, shard: Optional[bool] = None) -> dict:
    """The demo sweep in this process: ``simulate_fixed(batched=True, shard=shard)`` over the sound speeds."""
    setup, p, s, c = demo_inputs(c0_scale, overrides)
    from jaxsph.run import simulate_fixed
    from jaxsph.scenes.dam_break import front_observer
    state, obs, health, _ = simulate_fixed(setup._replace(params=p, state0=s, consts=c), observe=front_observer(setup),
                                           batched=True, shard=shard)
    return demo_result(c0_scale, setup, state, obs, health, n_devices(mesh_for(shard)))


def run_demo_multiprocess(c0_scale: Sequence[float], overrides: Optional[dict] = None, headroom: float = 1.5,
                          max_regrows: int = 6) -> dict:
    """The demo sweep over all processes of an initialised ``jax.distributed`` job (see module doc).

    Every process must call it with the same arguments.  Neighbour lists are sized as in ``simulate_fixed``
    (worst member, ``headroom`` x), here per process and then agreed; on overflow all processes grow theirs."""
    from jaxsph import neighbors as nb
    from jaxsph.run import batched_rollout
    from jaxsph.scenes.dam_break import front_observer
    mesh = batch_mesh()
    B = len(c0_scale)
    n_pad = pad_count(B, n_devices(mesh))
    Bp = B + n_pad
    rows = local_rows(mesh, Bp)
    setup, p, s, c = demo_inputs(c0_scale, overrides, [min(int(r), B - 1) for r in rows])  # pads repeat the last
    spec = setup.model.spec
    fn = nb.make(spec)
    nbrs = nb.allocate_batch(fn, s.pos, spec)
    if headroom > 1.0:
        nbrs = nb.grow_batch(fn, s.pos, spec, nbrs, factor=headroom)
    observe = front_observer(setup)

    def run(pp, ss, cc, nn):
        return batched_rollout(setup.model, pp, ss, cc, nn, setup.n_steps, observe, consts_batched=True)

    f = jax.jit(run)
    args = from_process_local((p, s, c), mesh, Bp)

    def attempt(nn):  # capacities agreed over the processes first: the compiled program must be the same in all
        nn = agree_capacity(fn, s.pos, spec, nn)
        out = f(*args, from_process_local(nn, mesh, Bp))
        return out, gather(out[3].did_buffer_overflow)

    out, _, _ = nb.until_fits(attempt, nbrs, lambda nn: nb.grow_batch(fn, s.pos, spec, nn), max_regrows=max_regrows,
                              n_steps=setup.n_steps)
    state, obs, health = unpad(gather(out[:3]), n_pad)
    all_rows = np.asarray(gather_rows(rows)).reshape(jax.process_count(), -1)
    per_proc = [[int(r) for r in rr if r < B] for rr in all_rows]
    return demo_result(c0_scale, setup, state, obs, health, n_devices(mesh), jax.process_count(), per_proc)


def gather_rows(rows):
    """Every process's ``local_rows`` (processes hold equal shares: the batch is padded to the device count)."""
    return multihost_utils.process_allgather(np.asarray(rows, np.int64))


def main(argv=None) -> int:
    """``python -m jaxsph.apps.sweep_demo``: the demo sweep, in this process or over a ``jax.distributed`` job."""
    ap = argparse.ArgumentParser(prog="python -m jaxsph.apps.sweep_demo", description=__doc__.split("\n\n")[0])
    ap.add_argument("--coordinator", help="HOST:PORT of process 0 (jax.distributed.initialize)")
    ap.add_argument("--num-processes", type=int, default=1)
    ap.add_argument("--process-id", type=int, default=0)
    ap.add_argument("--auto", action="store_true", help="jax.distributed.initialize() detects the cluster (SLURM, ...)")
    ap.add_argument("--cpu-devices", type=int, default=None, help="CPU devices per process (jax_num_cpu_devices)")
    ap.add_argument("--c0-scale", default="0.6,0.8,1.0", help="comma-separated sound-speed factors (the batch)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="dam-break config override")
    ap.add_argument("--no-shard", action="store_true", help="single process: run the batch on one device")
    ap.add_argument("--out", default=None, help="JSON written by process 0")
    a = ap.parse_args(argv)
    if a.cpu_devices:
        jax.config.update("jax_num_cpu_devices", a.cpu_devices)
    distributed = a.auto or a.coordinator is not None
    if distributed:
        jax.config.update("jax_cpu_collectives_implementation", "gloo")  # CPU cross-process collectives
        if a.auto:
            jax.distributed.initialize()
        else:
            jax.distributed.initialize(a.coordinator, num_processes=a.num_processes, process_id=a.process_id)
    scale = [float(v) for v in a.c0_scale.split(",") if v.strip()]
    overrides = dict(kv.split("=", 1) for kv in a.set)
    if distributed:
        res = run_demo_multiprocess(scale, overrides)
    else:
        res = run_demo(scale, overrides, shard=False if a.no_shard else None)
    if jax.process_index() == 0:
        text = json.dumps(res)
        if a.out:
            Path(a.out).write_text(text)
            print(f"wrote {a.out}: {len(scale)} members on {res['n_devices']} devices, "
                  f"{res['n_processes']} processes", flush=True)
        else:
            print(text, flush=True)
    if distributed:
        jax.distributed.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
