"""A global list of the particle contacts of one step, for evaluating the tangential law on the contacts only.

The neighbour list holds K slots per particle (N, K) of which only the pairs in contact (overlap > 0) carry a
tangential force and history; in a loose packing that is a few per cent of the slots (the 3-D benchmark packing
of ``jaxsph.apps.dem_validate.bench_dem``: 0.33 contacts per particle in 14 slots).  ``compact`` lists the
contact slots, row by row and within a row in slot order, in a fixed capacity of M entries (static, so the step
stays jittable); the tangential law then runs on (M,) arrays and its results go back to the (N, K) slot layout
(``to_slots``) and to the per-particle contact table (``to_table``, the same table as ``step._store``: each row's
contacts in slot order, the first ``cap`` of them).  Every operation is a gather, a per-row count or a running
sum / maximum, except two scatters of N row marks and of the M results.  Entries past the number of contacts are padding (``valid`` false, row N - 1,
slot 0); the caller checks ``total <= M`` and evaluates every slot where it does not hold.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxsph.neighbors import _nth_set_bit


class ContactList(NamedTuple):
    row: jax.Array  # (M,) int32 particle i of each listed contact
    slot: jax.Array  # (M,) int32 its neighbour slot k in row i
    valid: jax.Array  # (M,) bool: a listed contact (False: padding)
    start: jax.Array  # (N,) int32 list index of row i's first contact
    count: jax.Array  # (N,) int32 contacts of row i
    total: jax.Array  # () int32 contacts in all rows (the list holds them all when total <= M)


def running_count(mask):
    """Running count of ``mask`` (N, K) along axis 1 (int32), as K - 1 column adds."""
    cols = [mask[:, 0].astype(jnp.int32)]
    for k in range(1, mask.shape[1]):
        cols.append(cols[-1] + mask[:, k].astype(jnp.int32))
    return jnp.stack(cols, axis=1)


def compact(contact, capacity: int) -> ContactList:
    """The contact slots of ``contact`` (N, K) as a list of ``capacity`` entries (row-major: by row, then slot).

    Row i's contacts take entries [start_i, start_i + count_i).  The row of entry m is the last row with contacts
    starting at or before m (each such row's id scattered at its start, then a running maximum); its slot is
    the position of the row's (m - start_i + 1)-th contact: the (m - start_i)-th set bit of the row's contact mask
    packed into a 32-bit word (``neighbors._nth_set_bit``) for K <= 32, else the first slot whose running count
    exceeds m - start_i."""
    n, k = contact.shape
    m = jnp.arange(capacity, dtype=jnp.int32)
    if k <= 32:
        bits = jnp.sum(contact.astype(jnp.uint32) << jnp.arange(k, dtype=jnp.uint32), axis=1, dtype=jnp.uint32)
        count = jax.lax.population_count(bits).astype(jnp.int32)
    else:
        cnt = running_count(contact)
        count = cnt[:, -1]
    end = jnp.cumsum(count)
    start = end - count
    total = end[-1]
    valid = m < total
    mark = jnp.zeros((capacity,), jnp.int32).at[jnp.where(count > 0, start, capacity)].max(
        jnp.arange(n, dtype=jnp.int32), mode="drop")
    row = jax.lax.cummax(mark)
    rank = m - start[row]
    if k <= 32:
        slot = _nth_set_bit(bits[row], rank)
    else:
        slot = jnp.minimum(jnp.sum(cnt[row] <= rank[:, None], axis=1, dtype=jnp.int32), k - 1)
    row = jnp.where(valid, row, n - 1)
    slot = jnp.where(valid, slot, 0)
    return ContactList(row, slot, valid, start, count, total)


def at(x, lst: ContactList):
    """The (N, K, ...) slot array ``x`` at the listed contacts, (M, ...)."""
    return x[lst.row, lst.slot]


def to_slots(values, lst: ContactList, k: int):
    """(M, ...) values of the listed contacts back in the (N, K, ...) slot layout, zero in the other slots."""
    n = lst.start.shape[0]
    flat = jnp.where(lst.valid, lst.row * k + lst.slot, n * k)  # padding: out of range, dropped
    out = jnp.zeros((n * k,) + values.shape[1:], values.dtype).at[flat].set(values, mode="drop")
    return out.reshape((n, k) + values.shape[1:])


def lookup(hist, hist_j, lst: ContactList, j):
    """History (M, dim) of each listed contact (partner ``j``) from the id-keyed table ``hist`` (N, C, dim),
    ``hist_j`` (N, C): the table slot by a chain of integer selects over the C slots, zero where none matches
    (the select chain of ``step._lookup``, on the listed contacts only)."""
    rows_j = hist_j[lst.row]
    src = jnp.full(j.shape, -1, jnp.int32)
    for c in range(hist_j.shape[1]):
        src = jnp.where((j == rows_j[:, c]) & lst.valid, c, src)
    h = hist[lst.row, jnp.maximum(src, 0)]
    return jnp.where((src >= 0)[:, None], h, 0.0)


def to_table(values, j, lst: ContactList, cap: int, n_id: int):
    """The per-particle contact table (N, cap, dim), (N, cap) of the listed contacts: row i's contacts in slot
    order (list entries start_i, start_i + 1, ...), the first ``cap`` of them; empty slots zero / ``n_id``."""
    c = jnp.arange(cap, dtype=jnp.int32)
    full = c[None, :] < lst.count[:, None]
    src = jnp.minimum(lst.start[:, None] + c[None, :], values.shape[0] - 1)
    hh = jnp.where(full[..., None], values[src], 0.0)
    hj = jnp.where(full, j[src], n_id).astype(jnp.int32)
    return hh, hj
