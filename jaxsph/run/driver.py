"""The host driver ``simulate`` and the fixed-capacity ``simulate_fixed``.

``simulate(setup, ...)`` runs segments (one jit call each, a scan over chunks of steps), checks the neighbour
list after every chunk and, on overflow, re-runs that chunk from its start state with a list grown
geometrically (``neighbors.grow``, x ``neighbors.GROWTH``); raises ``SimulationError`` on a fatal flag, naming
step, time and particle; records what ``observe`` returns every step, full frames on the ``Frames`` cadence and
a restart file on the ``Restart`` cadence; shows a progress bar.

``simulate_fixed(setup, ...)`` is one jitted ``rollout`` (or, batched, one ``batched_rollout``) with a list
sized on the host, re-run whole with a grown list on overflow (``neighbors.until_fits``).
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jaxsph._jax_md import partition as jmd_partition
from tqdm import tqdm  # the console bar (tqdm.auto warns in a notebook without ipywidgets)

from jaxsph import neighbors as nb
from jaxsph.config import ConfigError
from jaxsph.io.restart import read_restart, write_restart
from jaxsph.run.batched import batched_rollout
from jaxsph.run.body import Carry, body_fn, initial_carry, overflowed
from jaxsph.run.health import FATAL_DEFAULT, Health, raise_on
from jaxsph.run.remat import Remat, as_remat
from jaxsph.run.pure import rollout
from jaxsph.sharding import mesh_for, shard_batch, unpad


@dataclass(frozen=True, kw_only=True)
class Frames:
    """Full frames every ``every`` steps (and at step 0 and the end): ``fields(state, params, consts)`` gives
    the arrays of a frame (``scenes.common.frame_fields``); ``on_frame(step, (time, fields))`` is called for each
    (e.g. a ``FrameWriter``)."""
    every: int
    fields: Callable
    on_frame: Optional[Callable] = None


@dataclass(frozen=True, kw_only=True)
class Restart:
    """A restart file (``.npz``, ``io.restart``) written atomically every ``every`` segments and at the end;
    with ``resume=True`` the run continues from it and ends bit for bit where an uninterrupted run would."""
    path: Path | str
    every: int = 1
    resume: bool = False


class RunResult(NamedTuple):
    state: object
    observables: dict  # name -> (n_steps, ...) numpy array
    times: np.ndarray  # (n_steps,) s, time after each step
    frames: list  # (time, {field: array}) on the Frames cadence
    health: Health
    n_steps: int
    wall_time_s: float  # run time without compilation
    compile_time_s: float
    capacity: int  # neighbour slots per particle at the end
    regrows: int  # neighbour-list re-allocations after overflow


def simulate(setup, *, observe: Optional[Callable] = None, frames: Optional[Frames] = None,
             restart: Optional[Restart] = None, chunk: int = 50, segment_steps: Optional[int] = None,
             capacity: Optional[int] = None, progress: bool = True, fatal: int = FATAL_DEFAULT,
             batched: bool = False) -> RunResult:
    """Run ``setup`` (a scene's ``Setup``: model, params, state0, consts, n_steps; change any of them with
    ``setup._replace(...)``) on the host driver (module doc).

    ``observe(state, params, consts) -> {name: array}`` is recorded after every step.  ``chunk``: steps per
    overflow check; ``segment_steps``: steps per jit call (default 20 chunks; the frame cadence when frames are
    asked for); ``capacity``: force the initial neighbour slots per particle.

    ``batched``: params, state0 and consts carry a leading member axis B; each chunk runs member after member
    (``lax.map`` of the chunk's scan), so one member's arrays stay in the caches for the whole chunk and each
    member rebuilds its own neighbour list only when its own particles move past the skin.  Capacities are
    shared (the worst member's); an overflow in any member re-runs the chunk for all.  Observables
    (n_steps, B, ...), health (B,), times from member 0's dt; no frames or restart files.
    """
    model, params, state0, consts, n_steps = setup.model, setup.params, setup.state0, setup.consts, int(setup.n_steps)
    if batched and (frames is not None or restart is not None):
        raise ValueError("simulate: frames and restart files need batched=False")
    fn = nb.make(model.spec)
    if batched:
        nbrs = nb.allocate_batch(fn, state0.pos, model.spec, capacity=capacity)
    else:
        nbrs = nb.allocate(fn, state0.pos, model.spec, capacity=capacity)
    seg = frames.every if frames is not None else (segment_steps or min(n_steps, 20 * chunk))
    chunk = max(1, min(chunk, seg))
    seg = max(chunk, int(math.ceil(seg / chunk)) * chunk)  # frames are written every ``seg`` steps
    n_chunks = seg // chunk

    def segment(carry: Carry, params, consts, k_end):
        def scan_chunk(c0):
            if not batched:
                return lax.scan(body_fn(model, params, consts, observe, fatal, k_end), c0, None, length=chunk)

            def member(args):
                c, p, cs = args
                return lax.scan(body_fn(model, p, cs, observe, fatal, k_end), c, None, length=chunk)

            new, obs = lax.map(member, (c0, params, consts))
            return new, jax.tree_util.tree_map(lambda x: jnp.swapaxes(x, 0, 1), obs)  # (chunk, B, ...)

        def chunk_fn(c: Carry, _):
            def go(c0):
                new, obs = scan_chunk(c0)
                bad = overflowed(new.nbrs)
                # the chunk is taken again with a grown list; a fatal flag of a step before the overflow stands
                flag = c0._replace(overflow=jnp.broadcast_to(bad, c0.overflow.shape), health=new.health)
                out = jax.tree_util.tree_map(lambda a, b: jnp.where(bad, a, b), flag, new)
                return out, obs

            def skip(c0):
                obs = jax.eval_shape(lambda: scan_chunk(c0)[1])
                return c0, jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), obs)

            stop = jnp.any(c.overflow) | jnp.any(c.health.step >= 0) | (jnp.max(c.k) >= k_end)
            return lax.cond(stop, skip, go, c)

        carry, obs = lax.scan(chunk_fn, carry, None, length=n_chunks)
        return carry, jax.tree_util.tree_map(lambda x: x.reshape((-1,) + x.shape[2:]), obs)

    carry = initial_carry(state0, nbrs)
    if batched:
        B = state0.pos.shape[0]
        carry = carry._replace(**{f: jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (B,) + x.shape),
                                                             getattr(carry, f)) for f in ("health", "k", "overflow")})
    compile_time = 0.0
    compiled = {}

    def get_compiled(carry):
        key = nb.capacity_key(carry.nbrs)
        nonlocal compile_time
        if key not in compiled:
            t0 = time.perf_counter()
            compiled[key] = jax.jit(segment).lower(carry, params, consts, jnp.int32(0)).compile()
            compile_time += time.perf_counter() - t0
        return compiled[key]

    dt = float(np.ravel(np.asarray(params.dt))[0])
    obs_chunks, frame_list, regrows = [], [], 0
    done = 0
    if restart is not None and restart.resume:
        carry, obs_chunks, regrows = _load_restart(restart.path, carry, fn, model.spec)
        done = int(carry.k)
    if frames is not None and done == 0:
        frame_list.append((0.0, frames.fields(state0, params, consts)))
        if frames.on_frame:
            frames.on_frame(0, frame_list[-1])
    bar = _progress(n_steps, dt, progress)
    if bar and done:
        bar.update(done)
    wall = 0.0
    n_seg = 0
    while done < n_steps:
        k_end = min(n_steps, (done // seg + 1) * seg)
        f = get_compiled(carry)
        t0 = time.perf_counter()
        carry, obs = f(carry, params, consts, jnp.int32(k_end))
        carry.k.block_until_ready()
        wall += time.perf_counter() - t0
        new_done = int(np.max(np.asarray(carry.k)))
        if new_done > done:
            obs_chunks.append(jax.tree_util.tree_map(lambda x: np.asarray(x[: new_done - done]), obs))
        if bar:
            bar.update(new_done - done)
        done = new_done
        raise_on(carry.health, params.dt, fatal)
        if bool(np.any(np.asarray(carry.overflow))):
            regrows += 1
            grown = (nb.grow_batch if batched else nb.grow)(fn, carry.state.pos, model.spec, carry.nbrs)
            carry = carry._replace(nbrs=grown, overflow=jnp.zeros_like(carry.overflow))
            continue
        if frames is not None and (done % seg == 0 or done == n_steps):
            frame_list.append((done * dt, frames.fields(carry.state, params, consts)))
            if frames.on_frame:
                frames.on_frame(done, frame_list[-1])
        n_seg += 1
        if restart is not None and (n_seg % max(1, restart.every) == 0 or done == n_steps):
            _save_restart(restart.path, carry, obs_chunks, regrows)
    if bar:
        bar.close()
    obs_all = jax.tree_util.tree_map(lambda *xs: np.concatenate(xs), *obs_chunks) if obs_chunks else {}
    times = dt * np.arange(1, n_steps + 1)
    return RunResult(carry.state, obs_all, times, frame_list, jax.device_get(carry.health), n_steps, wall,
                     compile_time, carry.nbrs.max_occupancy, regrows)


def _progress(n_steps, dt, enabled):
    if not enabled or n_steps < 200:
        return None

    class Bar(tqdm):
        @property
        def format_dict(self):
            d = super().format_dict
            d["postfix"] = f"t={d['n'] * dt:.4g}s"
            return d

    return Bar(total=n_steps, unit="step", file=sys.stderr, dynamic_ncols=True, mininterval=1.0)


def simulate_fixed(setup, *, observe=None, remat: Remat | str = "none", headroom: float = 1.5, batched: bool = False,
                   max_regrows: int = nb.MAX_REGROWS, shard: Optional[bool] = None):
    """Jitted ``rollout`` of ``setup`` with a neighbour list sized on the host (``headroom`` x the start's
    capacity); re-run whole with a grown list on overflow (``neighbors.until_fits``).

    ``batched``: leading axis of params/state0/consts is a batch; all members run in ONE jit of
    ``batched_rollout`` (reverse-mode ``remat`` options apply to the unbatched run only).  ``shard`` (batched
    only; None: when more than one device is present): the batch axis of the inputs and of the neighbour lists
    is split over all devices (``jaxsph.sharding``; padded to a multiple of the device count, the padding
    dropped from the outputs); jit propagates the sharding, the results equal the unsharded run.
    Returns (state, observables, health, nbrs).
    """
    model, params, state0, consts, n_steps = setup.model, setup.params, setup.state0, setup.consts, int(setup.n_steps)
    fn = nb.make(model.spec)
    pos0 = state0.pos
    if batched:
        if as_remat(remat).policy != "none":
            raise ValueError("simulate_fixed: remat options need batched=False")
        nbrs = nb.allocate_batch(fn, pos0, model.spec)
    else:
        nbrs = nb.allocate(fn, pos0, model.spec)
    if headroom > 1.0:
        nbrs = (nb.grow_batch if batched else nb.grow)(fn, pos0, model.spec, nbrs, factor=headroom)
    mesh = mesh_for(shard) if batched else None
    (params, state0, consts), n_pad = shard_batch((params, state0, consts), mesh)

    if batched:
        f = jax.jit(lambda p, s, c, n: batched_rollout(model, p, s, c, n, n_steps, observe, consts_batched=True))
    else:
        f = jax.jit(lambda p, s, c, n: rollout(model, p, s, c, n, n_steps, observe, remat=remat))

    def attempt(nbrs):
        out = f(params, state0, consts, shard_batch(nbrs, mesh)[0])
        return out, out[3].did_buffer_overflow

    regrow = (lambda n: (nb.grow_batch if batched else nb.grow)(fn, pos0, model.spec, n))
    out, _, _ = nb.until_fits(attempt, nbrs, regrow, max_regrows=max_regrows, n_steps=n_steps)
    return unpad(out, n_pad)


def _save_restart(path, carry: Carry, obs_chunks, regrows):
    """The driver's carry (and the observables so far) as a restart file."""
    data = {f"state.{k}": v for k, v in carry.state._asdict().items() if v is not None}
    data.update({f"health.{k}": v for k, v in carry.health._asdict().items()})
    data.update({"k": carry.k, "nbrs.idx": carry.nbrs.idx, "nbrs.reference_position": carry.nbrs.reference_position,
                 "nbrs.error": carry.nbrs.error.code, "nbrs.max_occupancy": carry.nbrs.max_occupancy,
                 "nbrs.cell_list_capacity": -1 if carry.nbrs.cell_list_capacity is None
                 else carry.nbrs.cell_list_capacity, "regrows": regrows})
    if isinstance(carry.nbrs, nb.SplitNeighborList):
        data.update({"nbrs.wall_rows": carry.nbrs.wall_rows, "nbrs.wall_idx": carry.nbrs.wall_idx,
                     "nbrs.wall_capacity": carry.nbrs.wall_capacity, "nbrs.wall_occupancy": carry.nbrs.wall_occupancy})
    if obs_chunks:
        obs = jax.tree_util.tree_map(lambda *xs: np.concatenate(xs), *obs_chunks)
        data.update({f"obs.{k}": v for k, v in (obs.items() if isinstance(obs, dict) else [])})
    write_restart(path, data)


def _load_restart(path, template: Carry, fn, spec):
    """(carry, observable chunks, regrows) from a restart file; the neighbour list is restored exactly (rebuilt
    at the stored positions with the stored capacities, then its stored ids and reference positions put back).
    A file of another run (other state fields or shapes) raises ``ConfigError`` before anything runs."""
    z = read_restart(path)
    st = template.state
    for k in st._fields:  # any state NamedTuple (SPH, DEM with its rotation and contact history)
        v, key = getattr(st, k), f"state.{k}"
        if (v is None) != (key not in z) or (v is not None and z[key].shape != np.shape(v)):
            raise ConfigError(f"restart file {path}: state field {k!r} does not match this run (stored "
                              f"{z[key].shape if key in z else None}, expected {None if v is None else np.shape(v)})")
    missing = [f"health.{k}" for k in Health._fields if f"health.{k}" not in z]
    if missing:
        raise ConfigError(f"restart file {path}: not a jaxsph restart file (missing {', '.join(missing)})")
    state = type(st)(**{k: (None if getattr(st, k) is None else jnp.asarray(z[f"state.{k}"], getattr(st, k).dtype))
                        for k in st._fields})
    health = Health(*(jnp.asarray(z[f"health.{k}"]) for k in Health._fields))
    cell = int(z["nbrs.cell_list_capacity"])
    split = isinstance(template.nbrs, nb.SplitNeighborList)
    if split != ("nbrs.wall_rows" in z):
        raise ConfigError(f"restart file {path}: its neighbour list {'lacks' if split else 'has'} the wall rows of "
                          "this run's list (a file of another run)")
    walls = dict(wall_capacity=int(z["nbrs.wall_capacity"]), wall_occupancy=int(z["nbrs.wall_occupancy"])) \
        if split else {}
    nbrs = nb.rebuild_with(fn, state.pos, template.nbrs, spec, max_occupancy=int(z["nbrs.max_occupancy"]),
                           cell_capacity=None if cell < 0 else cell, **walls)
    stored = dict(wall_rows=jnp.asarray(z["nbrs.wall_rows"]), wall_idx=jnp.asarray(z["nbrs.wall_idx"])) \
        if split else {}
    nbrs = dataclasses.replace(nbrs, idx=jnp.asarray(z["nbrs.idx"]),
                               reference_position=jnp.asarray(z["nbrs.reference_position"], state.pos.dtype),
                               error=jmd_partition.PartitionError(jnp.asarray(z["nbrs.error"])), **stored)
    obs = {k[4:]: z[k] for k in z if k.startswith("obs.")}
    carry = Carry(state, nbrs, health, jnp.asarray(z["k"]), jnp.zeros((), bool))
    return carry, ([obs] if obs else []), int(z["regrows"])

