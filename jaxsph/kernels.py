"""Smoothing kernels W(r, h) and their radial derivatives dW/dr, in 1, 2 and 3 dimensions.

Every kernel is a scalar function of the distance r (m) and smoothing length h (m); ``Kernel`` carries the
support radius in units of h so neighbour lists can be sized.  Units of W: 1/m^dim; of dW/dr: 1/m^(dim+1).

Sources
- ``cubic``: cubic B-spline as written in the waterfall seed (001, eqs. 10-11), support 2h; normalisation
  2/(3h), 10/(7 pi h^2), 1/(pi h^3) (Monaghan & Lattanzio 1985).
- ``cubic_h``: the same spline in the form of the SPH course notes (000), support h, 3-D factor 8/(pi h^3);
  1-D 4/(3h), 2-D 40/(7 pi h^2).  Identical to ``cubic`` with h -> h/2.
- ``wendland_c2``: Wendland (1995) C2, support 2h; 1-D 5/(8h) (C2 in 1-D: (1-q/2)^3 (1.5q+1)),
  2-D 7/(4 pi h^2), 3-D 21/(16 pi h^3), with (1-q/2)^4 (2q+1).
- ``quintic``: quintic spline (Morris et al. 1997), support 3h; 1-D 1/(120h), 2-D 7/(478 pi h^2),
  3-D 1/(120 pi h^3) (the often-quoted 3/(359 pi) integrates to 1.0028).
"""

from __future__ import annotations

import math
from typing import Callable, NamedTuple

import jax.numpy as jnp


class Kernel(NamedTuple):
    name: str
    support: float  # support radius in units of h
    w: Callable  # w(r, h, dim) -> W
    dw: Callable  # dw(r, h, dim) -> dW/dr


def _cubic_shape(q):
    return jnp.where(q < 1.0, 1.0 - 1.5 * q**2 + 0.75 * q**3,
                     jnp.where(q < 2.0, 0.25 * jnp.clip(2.0 - q, 0.0) ** 3, 0.0))


def _cubic_dshape(q):
    return jnp.where(q < 1.0, -3.0 * q + 2.25 * q**2,
                     jnp.where(q < 2.0, -0.75 * jnp.clip(2.0 - q, 0.0) ** 2, 0.0))


def _cubic_sigma(h, dim):
    return {1: 2.0 / 3.0 / h, 2: 10.0 / (7.0 * math.pi) / h**2, 3: 1.0 / math.pi / h**3}[dim]


def cubic_w(r, h, dim):
    """Cubic spline of 001 eq. 10: W = sigma_d/h^d * {1 - 1.5q^2 + 0.75q^3 | 0.25(2-q)^3 | 0}, q = r/h."""
    return _cubic_sigma(h, dim) * _cubic_shape(r / h)


def cubic_dw(r, h, dim):
    """Derivative of 001 eq. 11 (with the 1/h of the chain rule)."""
    return _cubic_sigma(h, dim) * _cubic_dshape(r / h) / h


def cubic_h_w(r, h, dim):
    """Cubic spline of 000 with support h: 8/(pi h^3) {1 - 6q^2 + 6q^3 | 2(1-q)^3}, q = r/h (3-D)."""
    return cubic_w(r, 0.5 * h, dim)


def cubic_h_dw(r, h, dim):
    return cubic_dw(r, 0.5 * h, dim)


def _wendland_sigma(h, dim):
    return {1: 5.0 / 8.0 / h, 2: 7.0 / (4.0 * math.pi) / h**2, 3: 21.0 / (16.0 * math.pi) / h**3}[dim]


def wendland_c2_w(r, h, dim):
    """Wendland C2: sigma (1-q/2)^4 (2q+1) in 2-D/3-D, sigma (1-q/2)^3 (1.5q+1) in 1-D; support 2h."""
    q = r / h
    t = jnp.clip(1.0 - 0.5 * q, 0.0)
    shape = t**3 * (1.5 * q + 1.0) if dim == 1 else t**4 * (2.0 * q + 1.0)
    return _wendland_sigma(h, dim) * shape


def wendland_c2_dw(r, h, dim):
    q = r / h
    t = jnp.clip(1.0 - 0.5 * q, 0.0)
    dshape = -3.0 * q * t**2 if dim == 1 else -5.0 * q * t**3
    return _wendland_sigma(h, dim) * dshape / h


def _quintic_sigma(h, dim):
    return {1: 1.0 / 120.0 / h, 2: 7.0 / (478.0 * math.pi) / h**2, 3: 1.0 / (120.0 * math.pi) / h**3}[dim]


def quintic_w(r, h, dim):
    """Quintic spline (Morris 1997): sigma [(3-q)^5 - 6(2-q)^5 + 15(1-q)^5]_+ terms, support 3h."""
    q = r / h
    t3, t2, t1 = (jnp.clip(a - q, 0.0) for a in (3.0, 2.0, 1.0))
    return _quintic_sigma(h, dim) * (t3**5 - 6.0 * t2**5 + 15.0 * t1**5)


def quintic_dw(r, h, dim):
    q = r / h
    t3, t2, t1 = (jnp.clip(a - q, 0.0) for a in (3.0, 2.0, 1.0))
    return _quintic_sigma(h, dim) * (-5.0 * t3**4 + 30.0 * t2**4 - 75.0 * t1**4) / h


KERNELS = {
    "cubic": Kernel("cubic", 2.0, cubic_w, cubic_dw),
    "cubic_h": Kernel("cubic_h", 1.0, cubic_h_w, cubic_h_dw),
    "wendland_c2": Kernel("wendland_c2", 2.0, wendland_c2_w, wendland_c2_dw),
    "quintic": Kernel("quintic", 3.0, quintic_w, quintic_dw),
}


def get_kernel(name: str) -> Kernel:
    if name not in KERNELS:
        raise ValueError(f"kernel: unknown '{name}', allowed: {', '.join(KERNELS)}")
    return KERNELS[name]
