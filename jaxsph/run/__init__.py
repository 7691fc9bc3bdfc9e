"""The runner: a run is ``scan(step, state_0)``.

- ``rollout`` (pure; jit, vmap, grad, jvp) and ``batched_rollout`` (B members, one rebuild test) with
  reverse-mode memory options ``Remat`` (``jaxsph.run.remat``);
- ``simulate(setup, ...)``: the host driver (chunks, flags raised as ``SimulationError``, neighbour overflow
  recovered per chunk, ``Frames``, ``Restart`` files, batched runs member after member);
- ``simulate_fixed(setup, ...)``: one jitted run with a host-sized list, regrown on overflow;
- ``sweep(setup, c0=[...], ...)``: one batched run over any traced parameters;
- ``RunDir``: the output directory of a run (settings, frames, restart file, final state, summary);
- ``Health`` and the flags carried through the scan (``jaxsph.run.health``).
"""

from jaxsph.run.batched import batched_rollout
from jaxsph.run.body import Carry
from jaxsph.run.driver import Frames, Restart, RunResult, simulate, simulate_fixed
from jaxsph.run.health import FATAL_DEFAULT, Health, healthy, merge_flags, merge_health, raise_on
from jaxsph.run.remat import REMAT_POLICIES, Remat, choose_remat, default_memory_budget_gb, remat_costs, reverse_memory
from jaxsph.run.pure import rollout
from jaxsph.run.rundir import RunDir
from jaxsph.run.sweep import SweepResult, sweep

__all__ = ["FATAL_DEFAULT", "REMAT_POLICIES", "Carry", "Frames", "Health", "Remat", "Restart", "RunDir", "RunResult",
           "batched_rollout", "choose_remat", "default_memory_budget_gb", "healthy", "merge_flags", "merge_health",
           "raise_on", "remat_costs", "reverse_memory", "rollout", "simulate", "simulate_fixed", "sweep", "SweepResult"]
