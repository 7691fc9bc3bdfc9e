"""jax 0.10.2 miscompiles jitted vmapped reductions over more than 32768 rows on CPU (jax-ml/jax#39103)."""

import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np

REDUCTION = """
import jax, jax.numpy as jnp, numpy as np
x = np.random.default_rng(0).random((3, 40_000, 4)).astype(np.float32)
got = np.asarray(jax.jit(jax.vmap(lambda a: jnp.sum(a, axis=0)))(x))
np.testing.assert_allclose(got, x.astype(np.float64).sum(axis=1), rtol=1e-4)
"""


def test_jax_version_is_not_the_broken_one():
    assert jax.__version__ != "0.10.2"


def test_vmapped_reduction_over_many_rows():
    """In the test process, compiled with the suite's XLA flags (tests/conftest.py)."""
    rows = 40_000
    x = np.random.default_rng(0).random((3, rows, 4)).astype(np.float32)
    got = np.asarray(jax.jit(jax.vmap(lambda a: jnp.sum(a, axis=0)))(x))
    np.testing.assert_allclose(got, x.astype(np.float64).sum(axis=1), rtol=1e-4)


def test_vmapped_reduction_over_many_rows_with_xla_defaults():
    """The same reduction compiled with XLA's default CPU flags, the ones users' runs get."""
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    env["JAX_PLATFORMS"] = "cpu"
    r = subprocess.run([sys.executable, "-c", REDUCTION], env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
