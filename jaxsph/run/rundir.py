"""The output directory of one ``jaxsph run`` (any scene): the one writer every run uses.

Layout (``RunDir(path, scene=, config=, frames=)``):

- ``config.toml``: the resolved settings (``--config`` reproduces the run) and ``run.json`` (scene, frames);
  both written when the run starts and kept on ``--resume``;
- ``particles.pvd`` + ``frames/*.vtu``: ParaView frames (``FrameWriter``), fed by ``rundir.frames(...)``;
- ``checkpoint.npz``: the restart file (``rundir.restart()``), written after every segment;
- ``final_state.npz``: every field of the final state; ``summary.json``: the run's figures.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from jaxsph.config import to_toml
from jaxsph.io.atomic import atomic_path, atomic_write_text, write_json
from jaxsph.io.frames import FrameWriter
from jaxsph.run.driver import Frames, Restart

RESTART_FILE = "checkpoint.npz"


class RunDir:
    """Files of one run in ``path``; ``resume=True`` appends to the frames of the run already there."""

    def __init__(self, path, *, scene: str, config, frames: int, resume: bool = False, frames_name: str = "particles"):
        self.path = Path(path)
        self.scene, self.resume = scene, bool(resume)
        self.path.mkdir(parents=True, exist_ok=True)
        if not resume:
            atomic_write_text(self.path / "config.toml", f"# scene: {scene}\n" + to_toml(config))
            write_json(self.path / "run.json", {"scene": scene, "frames": int(frames)})
        self.writer = FrameWriter(self.path, frames_name, append=resume) if frames else None

    @property
    def restart_path(self) -> Path:
        return self.path / RESTART_FILE

    def restart(self, every: int = 1):
        """The driver's ``Restart`` option for this directory."""
        return Restart(path=self.restart_path, every=every, resume=self.resume)

    def frames(self, every: int, fields: Callable):
        """The driver's ``Frames`` option writing here (frame 0 is not rewritten on resume), or None without frames."""
        if self.writer is None:
            return None

        def on_frame(step, frame):
            if not (self.resume and step == 0):
                self.writer.write(step, frame[0], frame[1])
        return Frames(every=every, fields=fields, on_frame=on_frame)

    def close(self, prune: bool = True):
        """Finish the frame series (``prune``: drop frames past the last one written, left by a killed run)."""
        if self.writer is not None:
            self.writer.close(prune=prune)

    def write_final_state(self, state):
        with atomic_path(self.path / "final_state.npz") as tmp:
            np.savez(tmp, **{k: np.asarray(v) for k, v in state._asdict().items() if v is not None})

    def write_summary(self, summary: dict):
        write_json(self.path / "summary.json", summary)
