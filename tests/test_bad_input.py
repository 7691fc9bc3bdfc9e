"""Bad input of the whole class (a spacing that places no particle row, one that would not fit in memory, a
micrometre column, empty lists, a truncated or foreign restart file) ends in one line naming the field and the
allowed range, exit 2, no traceback, before anything is allocated or written.  In-process through cli.main."""

import json
import zipfile

import pytest

from jaxsph import cli
from jaxsph.config import to_toml
from jaxsph.scenes import dam_break, geometry


def run_cli(capsys, *args):
    code = cli.main(list(args))
    err = capsys.readouterr().err
    return code, [ln for ln in err.splitlines() if ln.strip()]


@pytest.mark.parametrize("args, field", [
    (["run", "dam_break", "--set", "dp=1"], "width"),              # coarser than the column: no particle row
    (["run", "dam_break", "--set", "width=1e-6"], "width"),        # a micrometre column
    (["run", "dam_break", "--set", "height_ratio=1e-4"], "height_ratio"),
    (["run", "dam_break", "--set", "dp=1e-7"], "dp"),              # 6.5e11 particles: terabytes
    (["run", "hydrostatic", "--set", "dp=1e-7"], "dp"),
    (["run", "hydrostatic", "--set", "depth=1e-6"], "depth"),
    (["run", "poiseuille", "--set", "dp=1e-8"], "dp"),
    (["run", "poiseuille", "--set", "dp=0.01"], "channel"),        # the 1 mm channel holds no row
    (["run", "waterfall", "--set", "dp=1e-6"], "dp"),
    (["run", "spheric2", "--set", "dp=1e-4"], "dp"),               # fitted 3-D walls: a per-axis spacing
    (["run", "dem_pile", "--set", "n_particles=1000000000000"], "n_particles"),
    (["run", "waterfall", "--set", "dim=3"], "dim"),               # a 2-D-only scene names itself and the dimension
    (["sweep", "waterfall", "--set", "dim=3"], "waterfall"),
    (["study", "convergence", "--quick", "--set", "dim=3"], "poiseuille"),  # refused before the first case runs
    (["run", "dam_break", "--set", "dp=nan"], "dp"),
    (["run", "dam_break", "--set", "dp=inf"], "dp"),
    (["sweep", "waterfall", "--heights="], "--heights"),           # an empty list is not the default sweep
    (["sweep", "waterfall", "--heights", "0.4,inf"], "--heights"),
    (["sweep", "dem_bounce", "--restitution="], "--restitution"),
])
def test_refused_in_one_line_before_anything_is_written(tmp_path, capsys, args, field):
    out = tmp_path / "out"
    code, lines = run_cli(capsys, *args, "--out", str(out), "--json")
    assert code == 2, lines
    assert len(lines) == 1 and lines[0].startswith("jaxsph: error: ") and field in lines[0], lines
    assert "allowed" in lines[0] or "expected" in lines[0] or "must be" in lines[0], lines
    assert not out.exists()


def _run_dir(tmp_path, restart_bytes: bytes):
    d = tmp_path / "run"
    d.mkdir()
    cfg = dam_break.DamBreakConfig(dp=0.05715 / 6, t_end=0.01)
    (d / "config.toml").write_text("# scene: dam_break\n" + to_toml(cfg))
    (d / "run.json").write_text(json.dumps({"scene": "dam_break", "frames": 2}))
    (d / "checkpoint.npz").write_bytes(restart_bytes)
    return d


@pytest.mark.parametrize("content, what", [
    (b"", "unreadable"),
    (b"not a zip file at all", "unreadable"),
    (None, "unreadable"),          # a real zip archive cut in half
    (b"EMPTYZIP", "missing"),      # a valid .npz without the restart fields
])
def test_resume_from_a_truncated_or_foreign_restart_file_is_refused(tmp_path, capsys, content, what):
    if content is None:
        src = tmp_path / "whole.zip"
        with zipfile.ZipFile(src, "w") as z:
            z.writestr("k.npy", b"\x93NUMPY" + b"\x00" * 200)
        data = src.read_bytes()
        content = data[: len(data) // 2]
    elif content == b"EMPTYZIP":
        src = tmp_path / "other.npz"
        import numpy as np
        np.savez(src, a=np.zeros(3))
        content = src.read_bytes()
    d = _run_dir(tmp_path, content)
    before = {p.name: p.read_bytes() for p in d.iterdir()}
    code, lines = run_cli(capsys, "run", "--resume", str(d), "--json")
    assert code == 2, lines
    assert len(lines) == 1 and "restart file" in lines[0] and what in lines[0], lines
    assert {p.name: p.read_bytes() for p in d.iterdir()} == before  # nothing written, nothing lost


def test_wall_budget_is_that_of_the_walls_kept():
    """The 3-D tank's fitted walls at dp = 0.026 m (about 80 k wall particles) fit; the solid block they are cut
    from (240 k points) would not, at 100 kB per particle, and is not what is simulated."""
    pts, _ = geometry.box_walls([0.0, 0.0, 0.0], [3.22, 1.0, 1.0], 0.026, 3, sides=(0, 1), fit=True)
    assert 30_000 < len(pts) < 150_000
