"""jaxsph: differentiable SPH (free-surface water) and DEM (granular matter) in JAX for parameter studies."""

from jaxsph.flags import Flag, SimulationError
from jaxsph.params import SPHParams

__version__ = "0.1.0"


def enable_x64(on: bool = True):
    """Switch JAX to float64 (validation and gradient checks); call before building arrays."""
    import jax
    jax.config.update("jax_enable_x64", on)


__all__ = ["Flag", "SimulationError", "SPHParams", "enable_x64"]
