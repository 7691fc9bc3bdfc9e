"""Angular momentum of fluid + rigid bodies in free space (no walls, gravity or periodic images): the set-up of
studies/bodies_angmom.py, a rotating fluid disc with a disc body inside and a tilted box at its edge, each body
spinning at its own rate, so that fluid and bodies exchange angular momentum through the pressure and
artificial-viscosity pairs (studies/results/bodies_angmom.json)."""

from __future__ import annotations

import jax.numpy as jnp
import pytest

import studies.bodies_angmom as sa


def _check(obs, tol):
    rel_l, rel_scale, bodies = sa.drift(obs)
    print(f"L drift {rel_l:.2e} of |L0|, {rel_scale:.2e} of sum |terms|; bodies' L change {bodies:.2e} of |L0|")
    assert obs["r_max"].max() < 0.3  # m from the centre: nothing comes near the edge of the 1 m cell grid
    assert bodies > 1e-3  # the bodies really trade angular momentum with the fluid
    assert rel_scale < tol


def test_angular_momentum_free_space_float32():
    """Total L = sum_f m r x v + sum_b (I omega + M R x V) about the disc's centre drifts by < 4e-6 of the sum of
    the moduli of its terms over 1 000 float32 steps: measured 3.7e-7 to 4.5e-7 (study, test XLA flags), the
    float32 round-off of 1 000 steps; a torque of the wrong sign drifts 1.6e-2, none 4.2e-3, lever arms 10 %
    long 2.0e-4 (studies/results/bodies_angmom.json, "perturbed_float32")."""
    obs, _ = sa.run(jnp.float32, 1000)
    _check(obs, 4e-6)


@pytest.mark.x64
def test_angular_momentum_free_space_float64():
    """The same in float64 over 300 steps: < 1e-13 (measured 7e-16 over 300 steps, 9e-16 over 1 000)."""
    obs, _ = sa.run(jnp.float64, 300)
    _check(obs, 1e-13)
