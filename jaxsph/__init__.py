"""jaxsph: differentiable SPH (free-surface water) and DEM (granular matter) in JAX for parameter studies."""

import os as _os

# This XLA CPU flag makes the neighbour kernels 1.3-2x faster (docs/performance.md).
# Set JAXSPH_NO_XLA_FLAGS=1 to keep XLA's defaults.  Effective only if jax's backend is not started yet.
if not _os.environ.get("JAXSPH_NO_XLA_FLAGS") and "ynn_fusion" not in _os.environ.get("XLA_FLAGS", ""):
    _os.environ["XLA_FLAGS"] = (_os.environ.get("XLA_FLAGS", "") + " --xla_cpu_experimental_ynn_fusion_type=").strip()

import jax  # noqa: E402

from jaxsph.flags import Flag, SimulationError  # noqa: E402
from jaxsph.params import SPHParams  # noqa: E402

__version__ = "0.1.0"


# The runner is loaded on first use (``jaxsph.simulate``, ...), not at ``import jaxsph``: importing jax-md starts
# the XLA backend, and a multi-process job must call ``jax.distributed.initialize`` before that
# (``jaxsph.apps.sweep_demo``; tests/test_sharding.py runs one).
_RUNNER = ("Frames", "Remat", "Restart", "rollout", "simulate", "sweep")


def __getattr__(name):
    if name in _RUNNER:
        import jaxsph.run
        return getattr(jaxsph.run, name)
    raise AttributeError(f"module 'jaxsph' has no attribute {name!r}")


def enable_x64(on: bool = True):
    """Switch JAX to float64 (validation and gradient checks); call before building arrays."""
    jax.config.update("jax_enable_x64", on)


__all__ = ["Flag", "Frames", "Remat", "Restart", "SimulationError", "SPHParams", "enable_x64", "rollout", "simulate",
           "sweep"]
