"""Carried state and per-particle constants of an SPH run."""

from __future__ import annotations

from typing import NamedTuple, Optional

import jax


class State(NamedTuple):
    """pos (m), vel (m/s; at half steps, 001 eqs. 22-23), rho (kg/m^3; None with summation density)."""
    pos: jax.Array
    vel: jax.Array
    rho: Optional[jax.Array] = None


class Consts(NamedTuple):
    """Constant per-particle data: is_fluid (N,) bool; normal (N, dim) only for repulsive walls."""
    is_fluid: jax.Array
    normal: Optional[jax.Array] = None
