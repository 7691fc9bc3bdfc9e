"""Sweeps beyond one device: the batch axis of a vmapped sweep sharded over devices, and over processes.

What it does
------------
Every batched sweep in jaxsph (``run.simulate_fixed(batched=True)``, ``waterfall.sweep_core`` /
``sweep_waterfall``, ``dem.validate.sweep_dem_bounce``) is ONE ``jax.jit`` of a ``vmap`` over a leading batch
axis.  Members never talk to each other, so the batch axis can be split across devices with no change to the
program: put the batched inputs on ``NamedSharding(mesh, PartitionSpec("batch"))`` of a 1-D mesh over the
devices and ``jit`` propagates the sharding through the whole run (each device steps its own members; there are
no collectives in the step).  Arrays without a batch axis (shared constants) stay replicated.

A sharded batch must have a multiple of the device count members: ``shard_batch`` pads by repeating the last
member and returns the pad count; ``unpad`` drops the padded members from the outputs.  The padded members
are real, valid runs (copies of the last one), so they raise no flags and need no more neighbour slots.

How to use it
-------------
On one machine nothing is needed: the sweeps take ``shard: bool | None`` (None: shard when more than one device
is present, ``jax.device_count() > 1``) and record ``n_devices`` in their result.  By hand::

    mesh = batch_mesh()                               # 1-D mesh over jax.devices(), axis "batch"
    (params_b, state_b), n_pad = shard_batch((params_b, state_b), mesh)
    out = jax.jit(jax.vmap(run))(params_b, state_b)   # sharded like its inputs
    out = unpad(out, n_pad)

On CPU, ``XLA_FLAGS=--xla_force_host_platform_device_count=4`` gives 4 (fake) devices to try it.

Over several processes (hosts), ``main`` (``python -m jaxsph.sweep``) runs a small demo sweep, the dam break
over sound speeds: every process calls ``jax.distributed.initialize``, the mesh spans all processes' devices,
each process builds ONLY its own members (initial states, host-side neighbour lists) and contributes them with
``jax.make_array_from_process_local_data``; the neighbour-list capacities (static shapes, the compiled program
must be the same everywhere) are agreed as the maximum over processes; the results are gathered with
``multihost_utils.process_allgather`` and process 0 writes the JSON::

    python -m jaxsph.sweep --coordinator HOST0:PORT --num-processes 2 --process-id 0 --out sweep.json
    python -m jaxsph.sweep --coordinator HOST0:PORT --num-processes 2 --process-id 1 --out sweep.json

(``--auto``: ``jax.distributed.initialize()`` detects SLURM / Open MPI / Kubernetes settings itself.)  On CPU
the cross-process collectives go through gloo (``jax_cpu_collectives_implementation``).  Without
``--coordinator`` / ``--auto`` the demo runs in this process only, sharded over its local devices.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Optional, Sequence

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

BATCH_AXIS = "batch"


# ------------------------------------------------------------------------------------- one process

def use_sharding(shard: Optional[bool], devices=None) -> bool:
    """The ``shard`` argument of the sweeps: None means "shard when more than one device is present"."""
    if shard is None:
        return len(jax.devices() if devices is None else devices) > 1
    return bool(shard)


def batch_mesh(devices=None) -> Mesh:
    """A 1-D mesh over ``devices`` (default: ``jax.devices()``, all processes' devices) with axis "batch"."""
    devs = jax.devices() if devices is None else list(devices)
    return Mesh(np.asarray(devs, dtype=object), (BATCH_AXIS,))


def mesh_for(shard: Optional[bool], devices=None) -> Optional[Mesh]:
    """``batch_mesh(devices)`` when ``use_sharding(shard, devices)``, else None (``shard_batch`` passes through)."""
    return batch_mesh(devices) if use_sharding(shard, devices) else None


def n_devices(mesh: Optional[Mesh]) -> int:
    """Devices a batch runs on: the mesh size, 1 without a mesh (recorded as ``n_devices`` in sweep results)."""
    return 1 if mesh is None else int(mesh.devices.size)


def batch_sharding(mesh: Mesh) -> NamedSharding:
    """Leading axis split over the mesh's "batch" axis, the other axes whole."""
    return NamedSharding(mesh, PartitionSpec(BATCH_AXIS))


def replicated(mesh: Mesh) -> NamedSharding:
    """Every device holds the whole array (shared constants)."""
    return NamedSharding(mesh, PartitionSpec())


def _leaves(tree):
    return [x for x in jax.tree_util.tree_leaves(tree) if x is not None]


def batch_size(tree) -> int:
    """The common leading-axis length of every leaf of ``tree``; ValueError if the leaves disagree or one is a
    scalar (every leaf handed to ``shard_batch`` must carry the batch axis)."""
    sizes = {int(np.shape(x)[0]) if np.ndim(x) else None for x in _leaves(tree)}
    if None in sizes or len(sizes) != 1:
        raise ValueError(f"shard_batch: every leaf needs the same leading batch axis, got leading sizes {sizes}")
    return sizes.pop()


def pad_count(n: int, n_dev: int) -> int:
    """Members to add so that ``n`` becomes a multiple of ``n_dev`` (0 for an empty batch)."""
    return (-n) % n_dev if n else 0


def pad_batch(tree, n_pad: int):
    """Append ``n_pad`` copies of the last member along the leading axis of every leaf."""
    if n_pad <= 0:
        return tree
    import jax.numpy as jnp
    return jax.tree_util.tree_map(lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], n_pad, axis=0)]), tree)


def unpad(tree, n_pad: int):
    """Drop the last ``n_pad`` members (the padding of ``shard_batch``) from every leaf's leading axis.

    The slice of a batch-sharded array is replicated (jax arrays shard evenly only), which is what the callers
    want: they read the members back to the host next."""
    if n_pad <= 0:
        return tree
    return jax.tree_util.tree_map(lambda x: x[: x.shape[0] - n_pad], tree)


def shard_batch(tree, mesh: Optional[Mesh]):
    """(tree on the batch sharding, n_pad): every leaf of ``tree`` has the batch as leading axis; the batch is
    padded to a multiple of the mesh size by repeating the last member.  ``mesh=None``: ``(tree, 0)`` untouched.

    Pytree dataclasses (jax-md ``NeighborList``) keep their static fields: only the array leaves move."""
    if mesh is None:
        return tree, 0
    n_pad = pad_count(batch_size(tree), n_devices(mesh))
    return jax.device_put(pad_batch(tree, n_pad), batch_sharding(mesh)), n_pad


# ------------------------------------------------------------------------------------- many processes

def local_rows(mesh: Mesh, n_global: int) -> np.ndarray:
    """Global batch indices held by this process's devices under ``batch_sharding(mesh)`` (contiguous)."""
    idx = batch_sharding(mesh).addressable_devices_indices_map((n_global,))
    rows = sorted({r for sl in idx.values() for r in range(*sl[0].indices(n_global))})
    if rows and rows != list(range(rows[0], rows[-1] + 1)):
        raise ValueError(f"local_rows: this process's members {rows} are not contiguous; order the mesh by process")
    return np.asarray(rows, int)


def from_process_local(tree, mesh: Mesh, n_global: int):
    """Global batch-sharded arrays from this process's members (``local_rows``) of every leaf of ``tree``."""
    sh = batch_sharding(mesh)
    return jax.tree_util.tree_map(
        lambda x: jax.make_array_from_process_local_data(sh, np.asarray(x), (n_global,) + tuple(np.shape(x)[1:])), tree)


def gather(tree):
    """Every process gets the whole of each (global, batch-sharded) leaf as a numpy array."""
    from jax.experimental import multihost_utils
    return multihost_utils.process_allgather(tree, tiled=True)


def agree_capacity(fn, pos_local, spec, nbrs_local):
    """Rebuild this process's stacked neighbour lists with the largest static capacities of all processes.

    ``max_occupancy`` and ``cell_list_capacity`` are static: they fix the array shapes of the compiled program,
    which must be the same in every process."""
    from jax.experimental import multihost_utils

    from jaxsph import neighbors as nb
    cell = nbrs_local.cell_list_capacity
    mine = np.asarray([nbrs_local.max_occupancy, -1 if cell is None else cell], np.int64)
    occ, cell_all = (int(v) for v in np.max(np.asarray(multihost_utils.process_allgather(mine)).reshape(-1, 2), 0))
    if occ == nbrs_local.max_occupancy and cell_all == mine[1]:
        return nbrs_local
    one = jax.tree_util.tree_map(lambda x: x[0], nbrs_local)
    members = [nb._rebuild_with(fn, pos_local[b], one, spec, max_occupancy=occ,
                                cell_capacity=None if cell_all < 0 else cell_all) for b in range(pos_local.shape[0])]
    import jax.numpy as jnp
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *members)


# ------------------------------------------------------------------------------------- the demo sweep

DEMO_OVERRIDES = {"dp": str(0.05715 / 6), "t_end": "0.01"}  # a 6 x 12 particle dam break, ~60 steps


def demo_inputs(c0_scale: Sequence[float], overrides: Optional[dict] = None, members: Optional[Sequence[int]] = None):
    """(setup, params_b, state_b, consts_b) of the demo sweep: the dam break with sound speed c0 = scale x the
    scene's c0, stacked over ``members`` (indices into ``c0_scale``; default all)."""
    import jax.numpy as jnp

    from jaxsph.config import override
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
    from jaxsph.run import simulate_fixed
    from jaxsph.scenes.dam_break import front_observer
    setup, p, s, c = demo_inputs(c0_scale, overrides)
    state, obs, health, _ = simulate_fixed(setup.model, p, s, c, setup.n_steps, observe=front_observer(setup),
                                           batched=True, shard=shard)
    return demo_result(c0_scale, setup, state, obs, health, n_devices(mesh_for(shard)))


def run_demo_multiprocess(c0_scale: Sequence[float], overrides: Optional[dict] = None, headroom: float = 1.5,
                          max_regrows: int = 6) -> dict:
    """The demo sweep over all processes of an initialised ``jax.distributed`` job (see module doc).

    Every process must call it with the same arguments.  Neighbour lists are sized as in ``simulate_fixed``
    (worst member, ``headroom`` x), here per process and then agreed; on overflow all processes grow theirs."""
    from jaxsph import neighbors as nb
    from jaxsph.flags import Flag, SimulationError
    from jaxsph.run import rollout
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
        return rollout(setup.model, pp, ss, cc, nn, setup.n_steps, observe)

    f = jax.jit(jax.vmap(run))
    args = from_process_local((p, s, c), mesh, Bp)
    for _ in range(max_regrows + 1):
        nbrs = agree_capacity(fn, s.pos, spec, nbrs)
        out = f(*args, from_process_local(nbrs, mesh, Bp))
        if not bool(np.any(gather(out[3].did_buffer_overflow))):
            break
        nbrs = nb.grow_batch(fn, s.pos, spec, nbrs)
    else:
        raise SimulationError(int(Flag.NEIGHBOR_OVERFLOW), setup.n_steps, float("nan"), -1)
    state, obs, health = unpad(gather(out[:3]), n_pad)
    all_rows = np.asarray(gather_rows(rows)).reshape(jax.process_count(), -1)
    per_proc = [[int(r) for r in rr if r < B] for rr in all_rows]
    return demo_result(c0_scale, setup, state, obs, health, n_devices(mesh), jax.process_count(), per_proc)


def gather_rows(rows):
    """Every process's ``local_rows`` (processes hold equal shares: the batch is padded to the device count)."""
    from jax.experimental import multihost_utils
    return multihost_utils.process_allgather(np.asarray(rows, np.int64))


def main(argv=None) -> int:
    """``python -m jaxsph.sweep``: the demo sweep, in this process or over a ``jax.distributed`` job."""
    ap = argparse.ArgumentParser(prog="python -m jaxsph.sweep", description=__doc__.split("\n\n")[0])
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
