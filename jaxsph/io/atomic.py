"""Atomic file output: write to a temporary file in the target's directory, then ``os.replace`` it.

A reader never sees a half-written file; a failed or interrupted write leaves the previous file (or
none) in place.  A hard kill (SIGKILL, power loss) may leave a stray ``.<name>.tmp-*`` file, never a
truncated target.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _fsync_path(path: Path) -> None:
    with open(path, "rb") as f:
        os.fsync(f.fileno())


@contextlib.contextmanager
def atomic_path(path, fsync: bool = True) -> Iterator[Path]:
    """Yield a temporary path next to ``path`` (same suffix); ``os.replace`` it onto ``path`` on success.

    On any exception (KeyboardInterrupt included) the temporary file is removed and the exception
    re-raised; ``path`` is left untouched.  Parent directories are created.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.tmp-", suffix=path.suffix)
    os.close(fd)
    tmp = Path(tmp)
    try:
        yield tmp
        if fsync:
            _fsync_path(tmp)
        os.chmod(tmp, 0o666 & ~_umask())   # mkstemp makes 0600; give the usual permissions
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise


def atomic_write_bytes(path, data: bytes, fsync: bool = True) -> Path:
    """Write ``data`` to ``path`` atomically; returns ``path``."""
    path = Path(path)
    with atomic_path(path, fsync=fsync) as tmp:
        tmp.write_bytes(data)
    return path


def atomic_write_text(path, text: str, encoding: str = "utf-8", fsync: bool = True) -> Path:
    """Write ``text`` to ``path`` atomically; returns ``path``."""
    return atomic_write_bytes(path, text.encode(encoding), fsync=fsync)


def to_jsonable(obj: Any) -> Any:
    """Plain-Python copy of ``obj``: numpy/JAX arrays to lists, numpy scalars to int/float/bool,
    NamedTuples and dataclasses to dicts, tuples/sets to lists, Paths to str, non-finite floats to None."""
    if isinstance(obj, dict):
        return {_key(k): to_jsonable(v) for k, v in obj.items()}
    if hasattr(obj, "_asdict"):                                   # NamedTuple (e.g. SPHParams)
        return to_jsonable(obj._asdict())
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return to_jsonable({f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)})
    if isinstance(obj, (list, tuple, set, frozenset)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, (bool, int, str)) or obj is None:
        return obj
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, np.generic):
        return to_jsonable(obj.item())
    if isinstance(obj, np.ndarray) or hasattr(obj, "__array__"):   # numpy and JAX arrays
        arr = np.asarray(obj)
        return to_jsonable(arr.item() if arr.ndim == 0 else arr.tolist())
    raise TypeError(f"write_json: cannot serialise {type(obj).__name__}")


def _key(k):
    if isinstance(k, str):
        return k
    if isinstance(k, np.generic):
        k = k.item()
    return k if isinstance(k, (int, float, bool)) or k is None else str(k)


def write_json(path, obj: Any, fsync: bool = True) -> Path:
    """Write ``obj`` as indented (2) strict JSON atomically; see :func:`to_jsonable` for conversions."""
    text = json.dumps(to_jsonable(obj), indent=2, allow_nan=False) + "\n"
    return atomic_write_text(path, text, fsync=fsync)


__all__ = ["atomic_path", "atomic_write_bytes", "atomic_write_text", "to_jsonable", "write_json"]
