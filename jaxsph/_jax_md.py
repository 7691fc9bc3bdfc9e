"""The three jax-md modules jaxsph uses (``partition``, ``space``, ``dataclasses``), imported without running the
jax-md package's ``__init__``.

``import jax_md`` imports every submodule (rigid bodies, energies with their e3nn / NequIP networks, simulate,
...) and evaluates arrays at module level: 8.6 CPU s on the 2-core AMD EPYC machine (5.6 s with a warm
compilation cache), against 1.7 s for these three (``/usr/bin/time python -c "import jax_md"``), paid by every
``jaxsph`` command and by every process of the test suite.  While the three load, ``jax_md`` is a bare package
module (its ``__path__``, no ``__init__``); it is removed afterwards, so a later ``import jax_md`` runs the real
``__init__``, which finds these same module objects in ``sys.modules``.  If jax-md is imported already, its
modules are used as they are.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
import types


def _load():
    if "jax_md" in sys.modules:
        return tuple(importlib.import_module(f"jax_md.{m}") for m in ("partition", "space", "dataclasses"))
    spec = importlib.util.find_spec("jax_md")
    bare = types.ModuleType("jax_md")
    bare.__path__ = list(spec.submodule_search_locations)
    bare.__spec__ = spec
    sys.modules["jax_md"] = bare
    try:
        return tuple(importlib.import_module(f"jax_md.{m}") for m in ("partition", "space", "dataclasses"))
    finally:
        del sys.modules["jax_md"]


partition, space, dataclasses = _load()

__all__ = ["partition", "space", "dataclasses"]
