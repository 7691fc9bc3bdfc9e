"""Sweeps beyond one device: the batch axis of a vmapped sweep sharded over devices, and over processes.

What it does
------------
Every batched sweep in jaxsph (``run.simulate_fixed(batched=True)``, the waterfall study's sweeps, the
restitution sweep) is ONE ``jax.jit`` of a ``vmap`` over a leading batch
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

Over several processes (hosts) the pieces below serve a ``jax.distributed`` job (``jaxsph.apps.sweep_demo``
runs one, the dam break over sound speeds): every process calls ``jax.distributed.initialize``, the mesh spans all processes' devices,
each process builds ONLY its own members (initial states, host-side neighbour lists) and contributes them with
``jax.make_array_from_process_local_data``; the neighbour-list capacities (static shapes, the compiled program
must be the same everywhere) are agreed as the maximum over processes; the results are gathered with
``multihost_utils.process_allgather`` and process 0 writes the JSON::

    python -m jaxsph.apps.sweep_demo --coordinator HOST0:PORT --num-processes 2 --process-id 0 --out sweep.json
    python -m jaxsph.apps.sweep_demo --coordinator HOST0:PORT --num-processes 2 --process-id 1 --out sweep.json

(``--auto``: ``jax.distributed.initialize()`` detects SLURM / Open MPI / Kubernetes settings itself.)  On CPU
the cross-process collectives go through gloo (``jax_cpu_collectives_implementation``).  Without
``--coordinator`` / ``--auto`` the demo runs in this process only, sharded over its local devices.
"""

from __future__ import annotations

from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import multihost_utils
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
    return multihost_utils.process_allgather(tree, tiled=True)


def agree_capacity(fn, pos_local, spec, nbrs_local):
    """Rebuild this process's stacked neighbour lists with the largest static capacities of all processes.

    ``max_occupancy`` and ``cell_list_capacity`` are static: they fix the array shapes of the compiled program,
    which must be the same in every process."""
    # jax-md is imported here, on first use: importing it starts the XLA backend, and a multi-process job must
    # call jax.distributed.initialize before that (this module is imported before the initialisation)
    from jaxsph import neighbors as nb

    caps = nb.capacities(nbrs_local)
    mine = np.asarray([-1 if v is None else v for v in caps.values()], np.int64)
    every = np.max(np.asarray(multihost_utils.process_allgather(mine)).reshape(-1, len(mine)), 0)
    if np.array_equal(every, mine):
        return nbrs_local
    agreed = {k: (None if v < 0 else int(v)) for k, v in zip(caps, every)}
    one = jax.tree_util.tree_map(lambda x: x[0], nbrs_local)
    members = [nb.rebuild_with(fn, pos_local[b], one, spec, **agreed) for b in range(pos_local.shape[0])]
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *members)


