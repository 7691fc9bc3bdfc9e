"""jax 0.10.2 miscompiles jitted vmapped reductions over more than 32768 rows on CPU (jax-ml/jax#39103)."""

import jax
import jax.numpy as jnp
import numpy as np


def test_jax_version_is_not_the_broken_one():
    assert jax.__version__ != "0.10.2"


def test_vmapped_reduction_over_many_rows():
    rows = 40_000
    x = np.random.default_rng(0).random((3, rows, 4)).astype(np.float32)
    got = np.asarray(jax.jit(jax.vmap(lambda a: jnp.sum(a, axis=0)))(x))
    np.testing.assert_allclose(got, x.astype(np.float64).sum(axis=1), rtol=1e-4)
