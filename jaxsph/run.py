"""The scanned runner: steps in chunks under ``lax.scan``, flags carried through, neighbour overflow recovered.

Two entry points share one step body:
- ``rollout``: a pure function (jit, vmap and grad through it) running ``n_steps`` with a pre-sized neighbour
  list; reverse-mode memory options ``checkpoint = "auto" | "none" | "step" | "block" | "nested"`` (see
  ``rollout``; "auto" estimates each option's memory from shapes and picks the fastest that fits).
- ``simulate``: the host driver.  It runs segments (one jit call each, a scan over chunks of steps), checks
  the neighbour list after every chunk and, on overflow, re-runs that chunk from its start state with a list
  grown geometrically; raises ``SimulationError`` on a flag; records only what ``observe`` returns every step
  and full frames every ``frame_every`` steps; shows a progress bar.
"""

from __future__ import annotations

import math
import sys
import time
from functools import partial
from typing import Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from jaxsph import neighbors as nb
from jaxsph.flags import Flag, SimulationError

# Capacity growth on a neighbour overflow in ``simulate``: at least this factor (geometric, so the re-run of a
# chunk cannot loop forever), or the fresh allocation if larger.  Every slot costs ~4 % of a step, and counts
# past the initial 1.25 x allocation are rare (waterfall: max 31 of 32 to 0.75 s), so it is kept small.
REGROW_FACTOR = 1.2

FATAL_DEFAULT = int(Flag.NAN | Flag.DENSITY | Flag.TIME_STEP | Flag.LEFT_BOX | Flag.WALL_CROSSING | Flag.PENETRATION
                    | Flag.INFLOW | Flag.CONTACT_OVERFLOW)


class Health(NamedTuple):
    flags: jax.Array  # int32 bitmask of every flag raised so far
    step: jax.Array  # first step at which a fatal flag was raised (-1: none)
    particle: jax.Array  # the offending particle at that step
    first_flags: jax.Array  # the fatal flags raised at that step
    crossings: jax.Array  # largest number of fluid particles inside walls at any step


def healthy() -> Health:
    z = jnp.zeros((), jnp.int32)
    return Health(z, z - 1, z - 1, z, z)


class Carry(NamedTuple):
    state: object
    nbrs: object
    health: Health
    k: jax.Array  # steps done
    overflow: jax.Array  # bool: the neighbour list overflowed in a chunk that was then not applied


def _compact_ok(nbrs) -> bool:
    """Neighbour ids (and the padding id N) fit in int16."""
    return nbrs.idx.shape[0] < 32767


def _pack(nbrs):
    import dataclasses
    return dataclasses.replace(nbrs, idx=nbrs.idx.astype(jnp.int16))


def _unpack(nbrs):
    """The int32 ids of a packed list."""
    import dataclasses
    return dataclasses.replace(nbrs, idx=nbrs.idx.astype(jnp.int32))


def merge_flags(h: Health, flags, part, cross, k, fatal) -> Health:
    """``h`` with the flags of step ``k`` (``model.check``'s flags, first particle, wall crossings) merged in;
    the first step with a fatal flag is kept with its particle.  Elementwise, so batched health works too."""
    first = (h.step < 0) & ((flags & fatal) != 0)
    return Health(h.flags | flags, jnp.where(first, k, h.step), jnp.where(first, part, h.particle),
                  jnp.where(first, flags & fatal, h.first_flags), jnp.maximum(h.crossings, cross))


def _body(model, params, consts, observe, fatal, k_end=None, compact=False):
    """One step: neighbour update, physics step, flags, observables.  ``compact``: the carried neighbour ids are
    int16 (reverse mode stores one carry per step or block: the ids are most of it)."""

    def advance(carry: Carry):
        nbrs = (_unpack(carry.nbrs) if compact else carry.nbrs).update(
            lax.stop_gradient(carry.state.pos))
        state = model.step(carry.state, nbrs, params, consts)
        health = merge_flags(carry.health, *model.check(state, params, consts), carry.k, fatal)
        return Carry(state, _pack(nbrs) if compact else nbrs, health, carry.k + 1, carry.overflow)

    def body(carry: Carry, _):
        if k_end is None:
            new = advance(carry)
        else:
            new = lax.cond(carry.k < k_end, advance, lambda c: c, carry)
        obs = observe(new.state, params, consts) if observe is not None else ()
        return new, obs

    return body


def _remat_body(model, params, consts, observe, fatal, compact=False):
    """One step for the rematerialising options: the physics step and the observables under
    ``jax.checkpoint``, then flags and the neighbour update for the new positions (the carried list is the
    one of the carried state).  The update (a jax-md rebuild costs ~10 ms at 10 k particles; the dam break
    rebuilds ~110 times in 2 000 steps) and the flags take no part in the derivative and so are not recomputed
    in the backward pass, as they are when the whole step is rematerialised."""

    @partial(jax.checkpoint, prevent_cse=False)
    def physics(state, nbrs):
        new = model.step(state, _unpack(nbrs) if compact else nbrs, params, consts)
        return new, (observe(new, params, consts) if observe is not None else ())

    def body(carry: Carry, _):
        # physics gets the packed ids (the residual it keeps per step stays int16) and unpacks its own copy
        state, obs = physics(carry.state, carry.nbrs)
        nbrs = (_unpack(carry.nbrs) if compact else carry.nbrs).update(lax.stop_gradient(state.pos))
        health = merge_flags(carry.health, *model.check(state, params, consts), carry.k, fatal)
        return Carry(state, _pack(nbrs) if compact else nbrs, health, carry.k + 1, carry.overflow), obs

    return body


def _overflowed(nbrs):
    return jnp.any(nbrs.did_buffer_overflow)


def rollout(model, params, state0, consts, nbrs0, n_steps: int, observe: Optional[Callable] = None,
            checkpoint: str = "none", chunk: Optional[int] = None, fatal: int = FATAL_DEFAULT,
            memory_budget_gb: Optional[float] = None):
    """Run ``n_steps`` (static) and return (final state, observables stacked over steps, health, nbrs).

    Pure and differentiable; the caller checks ``nbrs.did_buffer_overflow`` (``simulate_fixed`` does).
    ``checkpoint`` (reverse-mode memory): "none" stores every step's residuals; "step" rematerialises each
    step's physics and observables (stores one carry per step; the neighbour update and the flags run once,
    after the step, so the returned list and its overflow flag are the final state's); "block"
    rematerialises blocks of ``chunk`` steps (one carry per block and one block's residuals: one
    recomputation, like "step", with memory ~ 2 sqrt(n carry residual)); "nested" rematerialises chunks of
    ~sqrt(n) steps and each step inside (two recomputations, least memory); "auto" picks the fastest that fits
    ``memory_budget_gb`` (``choose_checkpoint``).  The checkpointed options carry the neighbour ids as int16
    (N < 32767): they are most of a stored carry.
    """
    if checkpoint == "auto":  # under vmap the estimate is per member: pass memory_budget_gb = budget / batch
        checkpoint, auto_chunk, _ = choose_checkpoint(model, params, state0, consts, nbrs0, n_steps, observe,
                                                      memory_budget_gb)
        chunk = chunk or auto_chunk
    compact = checkpoint in ("step", "block", "nested") and _compact_ok(nbrs0)
    if checkpoint not in CHECKPOINTS[1:]:
        raise ValueError(f"checkpoint: unknown '{checkpoint}', allowed: {', '.join(CHECKPOINTS)}")
    if checkpoint in ("step", "nested"):  # the list is updated after each step, outside the recomputed part
        nbrs0 = nbrs0.update(lax.stop_gradient(state0.pos))
        body = _remat_body(model, params, consts, observe, fatal, compact)
    else:  # a plain forward measured 5 % faster with the update first (10 k particles, 2 000 steps)
        body = _body(model, params, consts, observe, fatal, compact=compact)
    carry = Carry(state0, _pack(nbrs0) if compact else nbrs0, healthy(), jnp.zeros((), jnp.int32),
                  jnp.zeros((), bool))
    if checkpoint in ("block", "nested"):
        chunk = chunk or (8 if checkpoint == "block" else max(1, int(round(math.sqrt(n_steps)))))
        n_chunks, rest = divmod(n_steps, chunk)

        @jax.checkpoint
        def chunk_fn(c, _):
            return lax.scan(body, c, None, length=chunk)

        carry, obs = lax.scan(chunk_fn, carry, None, length=n_chunks)
        obs = jax.tree_util.tree_map(lambda x: x.reshape((-1,) + x.shape[2:]), obs)
        if rest:
            carry, obs2 = lax.scan(body, carry, None, length=rest)
            obs = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b]), obs, obs2)
    else:
        carry, obs = lax.scan(body, carry, None, length=n_steps)
    return carry.state, obs, carry.health, _unpack(carry.nbrs) if compact else carry.nbrs


CHECKPOINTS = ("auto", "none", "step", "block", "nested")


def _nbytes(tree) -> int:
    return int(sum(np.prod(x.shape, dtype=np.int64) * np.dtype(x.dtype).itemsize
                   for x in jax.tree_util.tree_leaves(tree) if hasattr(x, "shape")))


def reverse_memory(model, params, state0, consts, nbrs0, observe=None) -> tuple:
    """(bytes of the scan carry as the checkpointed options store it, bytes reverse mode saves per step without
    checkpointing), from shapes only (``jax.eval_shape`` of ``jax.vjp`` of one step: its closure holds the
    residuals)."""
    carry = Carry(state0, nbrs0, healthy(), jnp.zeros((), jnp.int32), jnp.zeros((), bool))
    stored = carry._replace(nbrs=_pack(nbrs0)) if _compact_ok(nbrs0) else carry

    def one(c, p):
        return _body(model, p, consts, observe, FATAL_DEFAULT)(c, None)

    res = jax.eval_shape(lambda c, p: jax.vjp(one, c, p)[1], carry, params)
    return _nbytes(stored), _nbytes(res)


def checkpoint_costs(n_steps: int, carry_bytes: int, step_bytes: int) -> dict:
    """Estimated reverse-mode memory (bytes) and forward recomputations of each option, with the best block size."""
    k = int(min(n_steps, max(1, round(math.sqrt(n_steps * carry_bytes / max(step_bytes, 1))))))
    c = int(max(1, round(math.sqrt(n_steps))))
    return {
        "none": dict(bytes=n_steps * step_bytes, recomputations=0, chunk=None),
        "block": dict(bytes=math.ceil(n_steps / k) * carry_bytes + k * step_bytes, recomputations=1, chunk=k),
        "step": dict(bytes=n_steps * carry_bytes + step_bytes, recomputations=1, chunk=None),
        "nested": dict(bytes=(math.ceil(n_steps / c) + c) * carry_bytes + step_bytes, recomputations=2, chunk=c),
    }


def default_memory_budget_gb() -> float:
    """$JAXSPH_GRAD_MEMORY_GB, else half the accelerator's memory, else a quarter of the host's RAM."""
    import os
    if "JAXSPH_GRAD_MEMORY_GB" in os.environ:
        return float(os.environ["JAXSPH_GRAD_MEMORY_GB"])
    dev = jax.devices()[0]
    if dev.platform != "cpu":
        try:
            return 0.5 * dev.memory_stats()["bytes_limit"] / 2 ** 30
        except Exception:  # pragma: no cover - backend without memory stats
            pass
    return 0.25 * os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2 ** 30


def choose_checkpoint(model, params, state0, consts, nbrs0, n_steps, observe=None, memory_budget_gb=None):
    """(option, chunk, costs): the fastest option whose estimated memory fits the budget, in the order measured on
    a 10 k-particle, 2 000-step dam break (README): "none", then "step", then "nested" ("block" stores a whole
    block's residuals and measured slower than "nested").  Budget: ``memory_budget_gb`` or
    ``default_memory_budget_gb()``."""
    budget = memory_budget_gb if memory_budget_gb is not None else default_memory_budget_gb()
    costs = checkpoint_costs(n_steps, *reverse_memory(model, params, state0, consts, nbrs0, observe))
    for name in ("none", "step"):
        if costs[name]["bytes"] <= budget * 2 ** 30:
            return name, costs[name]["chunk"], costs
    return "nested", costs["nested"]["chunk"], costs


def raise_on(health: Health, dt: float, fatal: int = FATAL_DEFAULT):
    """Turn a fatal flag into a ``SimulationError`` naming step, time and particle."""
    h = jax.device_get(health)
    step = int(np.asarray(h.step).max()) if np.ndim(h.step) else int(h.step)
    if step >= 0:
        if np.ndim(h.step):
            b = int(np.argmax(np.asarray(h.step) >= 0))
            dt_b = np.ravel(np.asarray(dt))
            err = SimulationError(int(h.first_flags[b]), int(h.step[b]), (int(h.step[b]) + 1) * float(dt_b[b % dt_b.size]),
                                  int(h.particle[b]), f"batch member {b}")
            err.member = b
            raise err
        raise SimulationError(int(h.first_flags), step, (step + 1) * float(dt), int(h.particle))


class RunResult(NamedTuple):
    state: object
    observables: dict  # name -> (n_steps, ...) numpy array
    times: np.ndarray  # (n_steps,) s, time after each step
    frames: list  # (time, {field: array}) every frame_every steps
    health: Health
    n_steps: int
    wall_time_s: float  # run time without compilation
    compile_time_s: float
    capacity: int  # neighbour slots per particle at the end
    regrows: int  # neighbour-list re-allocations after overflow


def simulate(model, params, state0, consts, n_steps: int, observe: Optional[Callable] = None,
             frame_every: int = 0, frame_fields: Optional[Callable] = None, chunk: int = 50,
             capacity: Optional[int] = None, progress: bool = True, fatal: int = FATAL_DEFAULT,
             on_frame: Optional[Callable] = None, segment_steps: Optional[int] = None,
             checkpoint_path=None, checkpoint_every: int = 1, resume: bool = False,
             batched: bool = False) -> RunResult:
    """Host driver for one run (see module doc).  ``capacity`` forces the initial neighbour slots per particle.

    ``checkpoint_path``: an ``.npz`` written atomically every ``checkpoint_every`` segments (state, flags,
    neighbour list, observables so far); with ``resume=True`` the run continues from it and ends bit for bit
    where an uninterrupted run would.

    ``batched``: params, state0 and consts carry a leading member axis B; each chunk runs member after member
    (``lax.map`` of the chunk's scan), so one member's arrays stay in the caches for the whole chunk and each
    member rebuilds its own neighbour list only when its own particles move past the skin (a vmapped step
    turns that test into a select and rebuilds every step).  Capacities are shared (the worst member's); an
    overflow in any member re-runs the chunk for all.  Observables (n_steps, B, ...), health (B,), times from
    member 0's dt; no frames or checkpoints.
    """
    if batched and (frame_every or checkpoint_path is not None):
        raise ValueError("simulate: frames and checkpoints need batched=False")
    fn = nb.make(model.spec)
    if batched:
        nbrs = nb.allocate_batch(fn, state0.pos, model.spec, capacity=capacity)
    else:
        nbrs = nb.allocate(fn, state0.pos, model.spec, capacity=capacity)
    seg = frame_every if frame_every else (segment_steps or min(n_steps, 20 * chunk))
    chunk = max(1, min(chunk, seg))
    seg = max(chunk, int(math.ceil(seg / chunk)) * chunk)  # frames are written every ``seg`` steps
    n_chunks = seg // chunk

    def segment(carry: Carry, params, consts, k_end):
        def scan_chunk(c0):
            if not batched:
                return lax.scan(_body(model, params, consts, observe, fatal, k_end), c0, None, length=chunk)

            def member(args):
                c, p, cs = args
                return lax.scan(_body(model, p, cs, observe, fatal, k_end), c, None, length=chunk)

            new, obs = lax.map(member, (c0, params, consts))
            return new, jax.tree_util.tree_map(lambda x: jnp.swapaxes(x, 0, 1), obs)  # (chunk, B, ...)

        def chunk_fn(c: Carry, _):
            def go(c0):
                new, obs = scan_chunk(c0)
                bad = _overflowed(new.nbrs)
                flag = c0._replace(overflow=jnp.broadcast_to(bad, c0.overflow.shape))
                out = jax.tree_util.tree_map(lambda a, b: jnp.where(bad, a, b), flag, new)
                return out, obs

            def skip(c0):
                obs = jax.eval_shape(lambda: scan_chunk(c0)[1])
                return c0, jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), obs)

            stop = jnp.any(c.overflow) | jnp.any(c.health.step >= 0) | (jnp.max(c.k) >= k_end)
            return lax.cond(stop, skip, go, c)

        carry, obs = lax.scan(chunk_fn, carry, None, length=n_chunks)
        return carry, jax.tree_util.tree_map(lambda x: x.reshape((-1,) + x.shape[2:]), obs)

    carry = Carry(state0, nbrs, healthy(), jnp.zeros((), jnp.int32), jnp.zeros((), bool))
    if batched:
        B = state0.pos.shape[0]
        carry = carry._replace(**{f: jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (B,) + x.shape),
                                                             getattr(carry, f)) for f in ("health", "k", "overflow")})
    compile_time = 0.0
    compiled = {}

    def get_compiled(carry):
        key = (carry.nbrs.max_occupancy, carry.nbrs.cell_list_capacity)
        nonlocal compile_time
        if key not in compiled:
            t0 = time.perf_counter()
            compiled[key] = jax.jit(segment).lower(carry, params, consts, jnp.int32(0)).compile()
            compile_time += time.perf_counter() - t0
        return compiled[key]

    dt = float(np.ravel(np.asarray(params.dt))[0])
    obs_chunks, frames, regrows = [], [], 0
    if frame_every and frame_fields is not None:
        frames.append((0.0, frame_fields(state0, params, consts)))
        if on_frame:
            on_frame(0, frames[-1])
    done = 0
    if resume and checkpoint_path is not None:
        carry, obs_chunks, regrows = load_checkpoint(checkpoint_path, carry, fn, model.spec, model)
        done = int(carry.k)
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
            grown = (nb.grow_batch if batched else nb.grow)(fn, carry.state.pos, model.spec, carry.nbrs,
                                                            factor=REGROW_FACTOR)
            carry = carry._replace(nbrs=grown, overflow=jnp.zeros_like(carry.overflow))
            continue
        if frame_every and frame_fields is not None and (done % seg == 0 or done == n_steps):
            frames.append((done * dt, frame_fields(carry.state, params, consts)))
            if on_frame:
                on_frame(done, frames[-1])
        n_seg += 1
        if checkpoint_path is not None and (n_seg % max(1, checkpoint_every) == 0 or done == n_steps):
            save_checkpoint(checkpoint_path, carry, obs_chunks, regrows)
    if bar:
        bar.close()
    obs_all = jax.tree_util.tree_map(lambda *xs: np.concatenate(xs), *obs_chunks) if obs_chunks else {}
    times = dt * np.arange(1, n_steps + 1)
    return RunResult(carry.state, obs_all, times, frames, jax.device_get(carry.health), n_steps, wall, compile_time,
                     carry.nbrs.max_occupancy, regrows)


def _progress(n_steps, dt, enabled):
    if not enabled or n_steps < 200:
        return None
    try:
        from tqdm.auto import tqdm
    except ImportError:  # pragma: no cover
        return None

    class Bar(tqdm):
        @property
        def format_dict(self):
            d = super().format_dict
            d["postfix"] = f"t={d['n'] * dt:.4g}s"
            return d

    return Bar(total=n_steps, unit="step", file=sys.stderr, dynamic_ncols=True, mininterval=1.0)


def simulate_fixed(model, params, state0, consts, n_steps, observe=None, checkpoint="none", headroom=1.5,
                   batched=False, max_regrows=6, shard=None):
    """Jitted ``rollout`` with a neighbour list sized on the host; re-run with a grown list on overflow.

    ``batched``: leading axis of params/state0/consts is a batch; all members run in ONE vmapped jit.
    ``shard`` (batched only; None: when more than one device is present): the batch axis of the inputs and of
    the neighbour lists is split over all devices (``jaxsph.sweep``; padded to a multiple of the device count,
    the padding dropped from the outputs); jit propagates the sharding, the results equal the unsharded run.
    Returns (state, observables, health, nbrs).
    """
    from jaxsph.sweep import mesh_for, shard_batch, unpad
    fn = nb.make(model.spec)
    pos0 = state0.pos
    if batched:
        nbrs = nb.allocate_batch(fn, pos0, model.spec, extra_capacity=0)
    else:
        nbrs = nb.allocate(fn, pos0, model.spec)
    nbrs = _with_headroom(fn, pos0, model.spec, nbrs, headroom, batched)
    mesh = mesh_for(shard) if batched else None
    (params, state0, consts), n_pad = shard_batch((params, state0, consts), mesh)

    budget = None
    if checkpoint == "auto" and batched:  # the auto estimate is per member
        budget = default_memory_budget_gb() / state0.pos.shape[0]

    def run(p, s, c, n):
        return rollout(model, p, s, c, n, n_steps, observe, checkpoint, memory_budget_gb=budget)

    f = jax.jit(jax.vmap(run) if batched else run)
    for _ in range(max_regrows + 1):
        out = f(params, state0, consts, shard_batch(nbrs, mesh)[0])
        if not bool(jnp.any(out[3].did_buffer_overflow)):
            return unpad(out, n_pad)
        nbrs = (nb.grow_batch if batched else nb.grow)(fn, pos0, model.spec, nbrs)
    raise SimulationError(int(Flag.NEIGHBOR_OVERFLOW), n_steps, float("nan"), -1)


def _with_headroom(fn, pos, spec, nbrs, headroom, batched):
    if headroom <= 1.0:
        return nbrs
    return (nb.grow_batch if batched else nb.grow)(fn, pos, spec, nbrs, factor=headroom)


def save_checkpoint(path, carry: Carry, obs_chunks, regrows):
    """Write the host driver's carry (and observables so far) atomically to ``path`` (.npz)."""
    import io
    import os
    data = {}
    for k, v in carry.state._asdict().items():
        if v is not None:
            data[f"state.{k}"] = np.asarray(v)
    for k, v in carry.health._asdict().items():
        data[f"health.{k}"] = np.asarray(v)
    data["k"] = np.asarray(carry.k)
    data["nbrs.idx"] = np.asarray(carry.nbrs.idx)
    data["nbrs.reference_position"] = np.asarray(carry.nbrs.reference_position)
    data["nbrs.error"] = np.asarray(carry.nbrs.error.code)
    data["nbrs.max_occupancy"] = np.asarray(carry.nbrs.max_occupancy)
    data["nbrs.cell_list_capacity"] = np.asarray(-1 if carry.nbrs.cell_list_capacity is None
                                                 else carry.nbrs.cell_list_capacity)
    data["regrows"] = np.asarray(regrows)
    if obs_chunks:
        obs = jax.tree_util.tree_map(lambda *xs: np.concatenate(xs), *obs_chunks)
        for k, v in (obs.items() if isinstance(obs, dict) else []):
            data[f"obs.{k}"] = np.asarray(v)
    buf = io.BytesIO()
    np.savez(buf, **data)
    tmp = f"{path}.tmp-{os.getpid()}"
    with open(tmp, "wb") as fh:
        fh.write(buf.getvalue())
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def load_checkpoint(path, template: Carry, fn, spec, model=None):
    """(carry, observable chunks, regrows) from ``save_checkpoint``; the neighbour list is restored exactly
    (rebuilt at the model's search positions, then its stored ids and reference positions put back)."""
    import dataclasses

    from jax_md.partition import PartitionError
    z = np.load(path)
    st = template.state
    for k in st._fields:  # any state NamedTuple (SPH, DEM with its rotation and contact history); None fields stay None
        v, key = getattr(st, k), f"state.{k}"
        if (v is None) != (key not in z.files) or (v is not None and z[key].shape != np.shape(v)):
            from jaxsph.config import ConfigError
            raise ConfigError(f"checkpoint {path}: state field {k!r} does not match this run (stored "
                              f"{z[key].shape if key in z.files else None}, expected {None if v is None else np.shape(v)})")
    state = type(st)(**{k: (None if getattr(st, k) is None else jnp.asarray(z[f"state.{k}"], getattr(st, k).dtype))
                        for k in st._fields})
    health = Health(*(jnp.asarray(z[f"health.{k}"]) for k in Health._fields))
    occ = int(z["nbrs.max_occupancy"])
    cell = int(z["nbrs.cell_list_capacity"])
    nbrs = nb._rebuild_with(fn, state.pos, template.nbrs, spec, max_occupancy=occ,
                            cell_capacity=None if cell < 0 else cell)
    nbrs = dataclasses.replace(nbrs, idx=jnp.asarray(z["nbrs.idx"]),
                               reference_position=jnp.asarray(z["nbrs.reference_position"], state.pos.dtype),
                               error=PartitionError(jnp.asarray(z["nbrs.error"])))
    obs = {k[4:]: z[k] for k in z.files if k.startswith("obs.")}
    carry = Carry(state, nbrs, health, jnp.asarray(z["k"]), jnp.zeros((), bool))
    return carry, ([obs] if obs else []), int(z["regrows"])
