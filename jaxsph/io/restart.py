"""Restart files: the host driver's carry (state, flags, neighbour list, observables so far) as one ``.npz``.

Written atomically (``io.atomic``): a killed run leaves the last complete restart file.  ``read_restart``
checks the file before anything is allocated: a missing, truncated or foreign file raises ``ConfigError``
naming the file and what is wrong (the CLI turns it into one line and exit 2).
"""

from __future__ import annotations

import io
import zipfile
from pathlib import Path

import numpy as np

from jaxsph.config import ConfigError
from jaxsph.io.atomic import atomic_write_bytes

REQUIRED = ("k", "regrows", "nbrs.idx", "nbrs.reference_position", "nbrs.error", "nbrs.max_occupancy",
            "nbrs.cell_list_capacity")


def write_restart(path, arrays: dict) -> Path:
    """Write ``arrays`` (name -> numpy array) to ``path`` (.npz) atomically."""
    buf = io.BytesIO()
    np.savez(buf, **{k: np.asarray(v) for k, v in arrays.items()})
    return atomic_write_bytes(path, buf.getvalue())


def read_restart(path) -> dict:
    """name -> numpy array of a restart file; ``ConfigError`` if it is missing, unreadable or incomplete."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"restart file {path}: not found")
    try:
        with np.load(path) as z:
            data = {k: np.asarray(z[k]) for k in z.files}
    except (zipfile.BadZipFile, OSError, ValueError, EOFError, KeyError) as e:
        raise ConfigError(f"restart file {path}: unreadable ({type(e).__name__}: {e}); it is truncated or not a "
                          "restart file: start the run afresh") from None
    missing = [k for k in REQUIRED if k not in data]
    if missing:
        raise ConfigError(f"restart file {path}: not a jaxsph restart file (missing {', '.join(missing)})")
    return data
