"""Error flags carried through the scan and the exception the host raises from them."""

from __future__ import annotations

import enum

import jax.numpy as jnp


class Flag(enum.IntFlag):
    NAN = 1
    DENSITY = 2
    TIME_STEP = 4
    LEFT_BOX = 8
    WALL_CROSSING = 16
    NEIGHBOR_OVERFLOW = 32
    PENETRATION = 64
    INFLOW = 128
    CONTACT_OVERFLOW = 256


DESCRIPTION = {
    Flag.NAN: "non-finite position, velocity or density",
    Flag.DENSITY: "density outside the allowed range",
    Flag.TIME_STEP: "time step above its stability limit (DEM: a contact at the current speeds lasts too few steps)",
    Flag.LEFT_BOX: "particle left the neighbour-search box",
    Flag.WALL_CROSSING: "fluid particle crossed a wall",
    Flag.NEIGHBOR_OVERFLOW: "neighbour list overflow could not be recovered",
    Flag.PENETRATION: "particle penetrated a wall",
    Flag.INFLOW: "the inflow's reserve pool ran out of particles (raise inflow_reserve)",
    Flag.CONTACT_OVERFLOW: "a particle has more contacts than the DEM contact table holds (raise max_contacts)",
}


def combine(bad: dict):
    """(int32 bitmask, first offending particle or -1) from {Flag: (N,) bool} masks; traceable."""
    flags = jnp.zeros((), jnp.int32)
    first = jnp.full((), -1, jnp.int32)
    for flag, b in bad.items():
        anyb = jnp.any(b)
        flags = flags | jnp.where(anyb, jnp.int32(flag), 0)
        first = jnp.where((first < 0) & anyb, jnp.argmax(b).astype(jnp.int32), first)
    return flags, first


def describe(flags: int) -> str:
    return "; ".join(DESCRIPTION[f] for f in Flag if flags & f) or "none"


class SimulationError(RuntimeError):
    """Raised by the host driver when a flag is set; names the step, time, particle and cause."""

    def __init__(self, flags: int, step: int, time: float, particle: int, where: str = ""):
        self.flags, self.step, self.time, self.particle = int(flags), int(step), float(time), int(particle)
        self.where = where
        self.member = -1  # batched runs: the member that raised it
        super().__init__(f"simulation stopped at step {self.step} (t = {self.time:.6g} s), particle {self.particle}"
                         f"{' of ' + where if where else ''}: {describe(self.flags)}")
