"""Particle frames as VTK ``.vtu`` files (via meshio) plus a ParaView ``.pvd`` time-series index.

Layout of a run written by :class:`FrameWriter`::

    out_dir/particles.pvd                    # <Collection> of (time s, file), rewritten after every frame
    out_dir/frames/particles_000000.vtu      # one UnstructuredGrid of vertex cells per frame

Positions are padded to 3-D (z = 0 for 2-D runs), and so are (N, dim) vector fields, so ParaView sees
vectors; bool fields are stored as uint8.  Each ``.vtu`` also carries FieldData ``TimeValue`` (s), the
scalar (global) fields, and a small ``jaxsph_meta`` JSON blob (uint8) so :func:`read_frame` restores the
original dimension, shapes and dtypes exactly.
"""

from __future__ import annotations

import json
import math
import re
import xml.etree.ElementTree as ET
from pathlib import Path
from xml.sax.saxutils import quoteattr

import meshio
import numpy as np

from jaxsph.io.atomic import atomic_path, atomic_write_bytes

META = "jaxsph_meta"
_VTK_FLOAT = {np.dtype(np.float32): "Float32", np.dtype(np.float64): "Float64"}


def _as_point_array(name: str, value, n: int, dim: int, meta: dict) -> np.ndarray:
    arr = np.asarray(value)
    if arr.dtype == np.bool_:
        meta["bool"].append(name)
        arr = arr.astype(np.uint8)
    elif arr.dtype == np.float16:
        arr = arr.astype(np.float32)
    elif arr.dtype.kind not in "iuf":
        raise TypeError(f"frame field {name!r}: unsupported dtype {arr.dtype}")
    if arr.ndim > 2:                                  # tensors: flatten components for VTK
        meta["shape"][name] = list(arr.shape[1:])
        arr = arr.reshape(n, -1)
    elif arr.ndim == 2 and arr.shape[1] == dim and dim < 3:
        meta["padded"].append(name)
        arr = np.concatenate([arr, np.zeros((n, 3 - dim), arr.dtype)], axis=1)
    return np.ascontiguousarray(arr)


def _field_data_xml(time: float, scalars: dict, meta: dict) -> str:
    """A VTK ``<FieldData>`` block (ascii) with TimeValue, scalar globals and the meta blob."""
    rows = [f'<DataArray type="Float64" Name="TimeValue" NumberOfTuples="1" format="ascii">{time!r}</DataArray>']
    for k, v in scalars.items():
        rows.append(f'<DataArray type="Float64" Name={quoteattr(k)} NumberOfTuples="1" format="ascii">'
                    f"{float(v)!r}</DataArray>")
    blob = np.frombuffer(json.dumps(meta, separators=(",", ":")).encode(), np.uint8)
    rows.append(f'<DataArray type="UInt8" Name="{META}" NumberOfTuples="{blob.size}" format="ascii">'
                + " ".join(map(str, blob.tolist())) + "</DataArray>")
    return "<FieldData>\n" + "\n".join(rows) + "\n</FieldData>\n"


def write_frame(path, time: float, fields: dict, step: int | None = None, compression: str | None = "zlib"):
    """Write one particle frame to ``path`` (.vtu) atomically.

    ``fields["pos"]``: (N, dim) positions (m), dim 1..3.  Other entries: (N, ...) per-particle arrays
    (point data) or Python/0-d scalars (written as FieldData).  ``time`` in s.  Returns ``path``.
    """
    if "pos" not in fields:
        raise KeyError("frame fields need 'pos'")
    time = float(time)
    if not math.isfinite(time):
        raise ValueError(f"frame time must be finite, got {time}")
    pos = np.asarray(fields["pos"])
    if pos.ndim != 2 or not 1 <= pos.shape[1] <= 3:
        raise ValueError(f"'pos' must be (N, dim) with dim 1..3, got shape {pos.shape}")
    if pos.dtype not in _VTK_FLOAT:
        pos = pos.astype(np.float64)
    n, dim = pos.shape
    meta = {"dim": dim, "step": step, "time": time, "padded": [], "bool": [], "shape": {}, "global": []}
    points = np.concatenate([pos, np.zeros((n, 3 - dim), pos.dtype)], axis=1) if dim < 3 else pos
    point_data, scalars = {}, {}
    for name, value in fields.items():
        if name == "pos":
            continue
        if name in ("TimeValue", META):
            raise ValueError(f"frame field name {name!r} is reserved")
        arr = np.asarray(value)
        if arr.ndim == 0:
            if arr.dtype.kind not in "biuf":
                raise TypeError(f"frame field {name!r}: unsupported scalar {value!r}")
            meta["global"].append([name, arr.dtype.str])
            scalars[name] = arr.item()
        elif arr.shape[0] == n:
            point_data[name] = _as_point_array(name, arr, n, dim, meta)
        else:
            raise ValueError(f"frame field {name!r}: leading size {arr.shape[0]} != N = {n}")
    cells = [("vertex", np.arange(n, dtype=np.int64).reshape(-1, 1))]
    mesh = meshio.Mesh(np.ascontiguousarray(points), cells, point_data=point_data)
    path = Path(path)
    with atomic_path(path) as tmp:
        meshio.write(tmp, mesh, file_format="vtu", compression=compression)
        text = tmp.read_text(encoding="utf-8")
        tag = "<UnstructuredGrid>\n"
        i = text.index(tag) + len(tag)      # VTK puts FieldData first inside the grid element
        tmp.write_text(text[:i] + _field_data_xml(time, scalars, meta) + text[i:], encoding="utf-8")
    return path


def read_frame(path) -> dict:
    """Read a ``.vtu`` particle frame into ``{"pos": (N, dim), field: array, ...}`` (SI units).

    Frames written by jaxsph come back with their original dim, shapes, bool dtypes and scalar fields;
    other ``.vtu`` files come back as stored (pos (N, 3)).
    """
    mesh = meshio.read(path, file_format="vtu")
    fd = mesh.field_data
    meta = json.loads(np.asarray(fd[META], np.uint8).tobytes()) if META in fd else None
    dim = meta["dim"] if meta else 3
    out = {"pos": np.asarray(mesh.points)[:, :dim]}
    for name, arr in mesh.point_data.items():
        arr = np.asarray(arr)
        if meta:
            if name in meta["padded"]:
                arr = arr[:, :dim]
            if name in meta["shape"]:
                arr = arr.reshape(arr.shape[0], *meta["shape"][name])
            if name in meta["bool"]:
                arr = arr.astype(bool)
        out[name] = arr
    if meta:
        for name, dtype in meta["global"]:
            out[name] = np.asarray(fd[name]).reshape(()).astype(np.dtype(dtype))
    return out


def frame_time(path) -> float:
    """Time (s) stored in a frame's FieldData ``TimeValue``."""
    return float(np.asarray(meshio.read(path, file_format="vtu").field_data["TimeValue"]).reshape(-1)[0])


def pvd_text(entries) -> str:
    """ParaView collection XML for ``entries`` = iterable of (time s, relative file path)."""
    root = ET.Element("VTKFile", type="Collection", version="0.1", byte_order="LittleEndian")
    coll = ET.SubElement(root, "Collection")
    for t, f in entries:
        ET.SubElement(coll, "DataSet", timestep=repr(float(t)), group="", part="0", file=Path(f).as_posix())
    ET.indent(root)
    return '<?xml version="1.0"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def write_pvd(path, entries) -> Path:
    """Write a ``.pvd`` index atomically; ``entries`` = (time s, file path relative to the pvd)."""
    return atomic_write_bytes(path, pvd_text(entries).encode())


def read_pvd(path) -> list[tuple[float, Path]]:
    """``[(time s, absolute frame path), ...]`` in file order from a ``.pvd`` collection."""
    path = Path(path)
    root = ET.parse(path).getroot()
    return [(float(d.attrib["timestep"]), (path.parent / d.attrib["file"]).resolve())
            for d in root.iter("DataSet")]


def read_frames(pvd_path) -> list[tuple[float, dict]]:
    """All frames of a ``.pvd`` as ``[(time s, fields), ...]`` (the input of ``animate_particles``)."""
    return [(t, read_frame(f)) for t, f in read_pvd(pvd_path)]


class FrameWriter:
    """Writes ``out_dir/frames/{name}_{step:06d}.vtu`` and keeps ``out_dir/{name}.pvd`` current.

    The pvd is rewritten atomically after every frame, so a killed run leaves a valid index of the
    frames written so far.  ``append=True`` continues an existing pvd (restart); otherwise the index
    starts empty.  Rewriting a step replaces its entry.  Use as a context manager or call ``close()``.
    """

    def __init__(self, out_dir, name: str = "particles", compression: str | None = "zlib",
                 append: bool = False):
        if not re.fullmatch(r"[A-Za-z0-9_.\-]+", name):
            raise ValueError(f"FrameWriter name must be a plain file stem, got {name!r}")
        self.out_dir = Path(out_dir)
        self.name = name
        self.compression = compression
        self.frames_dir = self.out_dir / "frames"
        self.pvd_path = self.out_dir / f"{name}.pvd"
        self._entries: dict[int, tuple[float, str]] = {}
        self.closed = False
        self.frames_dir.mkdir(parents=True, exist_ok=True)
        if append and self.pvd_path.exists():
            pat = re.compile(rf"{re.escape(name)}_(\d+)\.vtu")
            for t, f in read_pvd(self.pvd_path):
                m = pat.fullmatch(f.name)
                if m:
                    self._entries[int(m.group(1))] = (t, f"frames/{f.name}")

    def frame_path(self, step: int) -> Path:
        return self.frames_dir / f"{self.name}_{step:06d}.vtu"

    @property
    def entries(self) -> list[tuple[int, float, Path]]:
        """``[(step, time s, frame path), ...]`` sorted by step."""
        return [(s, t, self.out_dir / f) for s, (t, f) in sorted(self._entries.items())]

    def write(self, step: int, time: float, fields: dict) -> Path:
        """Write frame ``step`` at ``time`` (s) and update the pvd; returns the ``.vtu`` path."""
        if self.closed:
            raise RuntimeError("FrameWriter is closed")
        step = int(step)
        if step < 0:
            raise ValueError(f"step must be >= 0, got {step}")
        path = write_frame(self.frame_path(step), time, fields, step=step, compression=self.compression)
        self._entries[step] = (float(time), f"frames/{path.name}")
        self._write_pvd()
        return path

    def _write_pvd(self) -> Path:
        return write_pvd(self.pvd_path, [(t, f) for _, (t, f) in sorted(self._entries.items())])

    def close(self, prune: bool = False) -> Path:
        """Write the final pvd (also when no frame was written); returns its path.  Idempotent.  ``prune`` (a
        finished run): delete ``frames/{name}_*.vtu`` files the pvd does not list (left by an earlier, longer
        run into the same directory)."""
        if not self.closed:
            self._write_pvd()
            self.closed = True
        if prune:
            keep = {Path(f).name for _, f in self._entries.values()}
            pat = re.compile(rf"{re.escape(self.name)}_\d+\.vtu")
            for f in self.frames_dir.iterdir():
                if pat.fullmatch(f.name) and f.name not in keep:
                    f.unlink()
        return self.pvd_path

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


__all__ = [
    "FrameWriter",
    "frame_time",
    "pvd_text",
    "read_frame",
    "read_frames",
    "read_pvd",
    "write_frame",
    "write_pvd",
]
