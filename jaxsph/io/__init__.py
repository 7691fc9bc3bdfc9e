"""Output layer: atomic files and JSON, VTK frames + ParaView .pvd index, PNG plots, GIF/MP4 animations."""

from jaxsph.io.animation import animate_particles
from jaxsph.io.atomic import atomic_path, atomic_write_bytes, atomic_write_text, to_jsonable, write_json
from jaxsph.io.frames import FrameWriter, read_frame, read_frames, read_pvd, write_frame, write_pvd
from jaxsph.io.plots import plot_particles, plot_series, plot_xy

__all__ = [
           "FrameWriter",
           "animate_particles",
           "atomic_path",
           "atomic_write_bytes",
           "atomic_write_text",
           "plot_particles",
           "plot_series",
           "plot_xy",
           "read_frame",
           "read_frames",
           "read_pvd",
           "to_jsonable",
           "write_frame",
           "write_json",
           "write_pvd",
]
