import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsph.kernels import KERNELS


def _integral(k, dim, h=1.0, n=4000):
    """Integral of W over R^dim by radial quadrature (midpoint rule)."""
    R = k.support * h
    r = (np.arange(n) + 0.5) * R / n
    w = np.asarray(k.w(jnp.asarray(r), h, dim), float)
    shell = {1: 2.0, 2: 2 * math.pi * r, 3: 4 * math.pi * r**2}[dim]
    return float(np.sum(w * shell) * R / n)


@pytest.mark.parametrize("name", sorted(KERNELS))
@pytest.mark.parametrize("dim", [1, 2, 3])
def test_normalisation(name, dim):
    assert abs(_integral(KERNELS[name], dim, h=0.7) - 1.0) < 2e-4


@pytest.mark.parametrize("name", sorted(KERNELS))
@pytest.mark.parametrize("dim", [1, 2, 3])
def test_gradient_is_derivative(name, dim):
    k = KERNELS[name]
    h = 0.013
    r = jnp.linspace(0.01, 0.999, 97) * k.support * h
    auto = jax.vmap(jax.grad(lambda x: k.w(x, h, dim)))(r)
    np.testing.assert_allclose(np.asarray(k.dw(r, h, dim)), np.asarray(auto), rtol=1e-4,
                               atol=1e-6 * float(jnp.max(jnp.abs(auto))))


def test_seed_cubic_values():
    # 001 eq. 10: W(0) = 10/(7 pi h^2) in 2-D, W(h) = 10/(7 pi h^2) / 4
    k = KERNELS["cubic"]
    h = 0.5
    assert float(k.w(jnp.asarray(0.0), h, 2)) == pytest.approx(10 / (7 * math.pi * h * h), rel=1e-6)
    assert float(k.w(jnp.asarray(h), h, 2)) == pytest.approx(10 / (7 * math.pi * h * h) / 4, rel=1e-6)
    # 000's form: support h, 3-D W(0) = 8 / (pi h^3)
    assert float(KERNELS["cubic_h"].w(jnp.asarray(0.0), h, 3)) == pytest.approx(8 / (math.pi * h**3), rel=1e-6)
