"""CLI: bad input exits 2 with one line naming the field, and writes nothing; --json prints one object.

Every check but one calls ``jaxsph.cli.main(argv)`` in the test process (stdout and stderr through capsys); one
smoke test starts the installed ``jaxsph`` entry point.
"""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import pytest

from jaxsph import cli
from jaxsph.config import ConfigError, override
from jaxsph.scenes import dem_bounce, hydrostatic


def jaxsph(capsys, *args):
    """``jaxsph ARGS`` in process: (exit code, stdout, stderr)."""
    code = cli.main([str(a) for a in args])
    out = capsys.readouterr()
    return code, out.out, out.err


def one_error_line(err):
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("jaxsph: error: ") and "Traceback" not in err, err
    return lines[0]


@pytest.mark.parametrize("args, field", [
    (["run", "dam_break", "--set", "dp=-1"], "dp"),
    (["run", "dam_break", "--set", "dp=0"], "dp"),
    (["run", "dam_break", "--set", "nonsense=1"], "nonsense"),
    (["run", "dam_break", "--set", "rho0=-5"], "rho0"),
    (["run", "dam_break", "--set", "c0=0"], "c0"),
    (["run", "hydrostatic", "--set", "t_end=0"], "t_end"),
    (["run", "no_such_scene"], "scene"),
    (["run", "dam_break", "--set", "dt=0.5"], "dt"),
    (["run", "dam_break", "--set", "kernel=gauss"], "kernel"),
    (["run", "dam_break", "--config", "missing.toml"], "--config"),
    pytest.param(["run", "dem_bounce", "--set", "restitution=0.001"], "restitution",  # below the Hertz table
                 marks=pytest.mark.x64),  # float64 by default: the CLI switches x64 on (conftest restores it)
    (["sweep", "waterfall", "--heights", "abc"], "--heights"),
    (["sweep", "waterfall", "--batching", "map"], "--batching"),  # map gives no autodiff
    (["sweep", "waterfall", "--batching", "tile", "--no-autodiff"], "--batching"),  # no longer offered
    (["validate", "nope"], "case"),
    (["run", "dam_break", "--resume", "empty"], "--resume"),  # a directory without a run
])
def test_bad_input_exits_2_with_one_line_and_writes_nothing(tmp_path, monkeypatch, capsys, args, field):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "empty").mkdir()
    out = tmp_path / "out"
    code, stdout, stderr = jaxsph(capsys, *args, "--out", out, "--json")
    assert code == 2, stderr
    assert field in one_error_line(stderr) and stdout == ""
    assert not out.exists() and list((tmp_path / "empty").iterdir()) == []


def test_config_with_wrong_type(tmp_path, capsys):
    cfg = tmp_path / "bad.toml"
    cfg.write_text('dp = "coarse"\n')
    code, _, err = jaxsph(capsys, "run", "hydrostatic", "--config", cfg, "--out", tmp_path / "o")
    assert code == 2 and "dp" in one_error_line(err)
    assert not (tmp_path / "o").exists()


def test_the_library_refuses_float64_while_x64_is_off():
    assert not jax.config.jax_enable_x64
    cfg = override(hydrostatic.HydrostaticConfig(), {"dtype": "float64"})
    with pytest.raises(ConfigError, match=r"^dtype=float64 needs jaxsph.enable_x64\(\) before any array is created$"):
        hydrostatic.build(cfg)
    with pytest.raises(ConfigError, match="needs jaxsph.enable_x64"):
        dem_bounce.build(dem_bounce.DemBounceConfig())  # float64 by default
    assert not jax.config.jax_enable_x64  # refused, not switched


@pytest.mark.x64
def test_the_cli_switches_x64_on_for_float64(tmp_path, capsys):
    """``--set dtype=float64`` switches x64 on at argument parsing: the scene build gets past the dtype check to
    the next refusal (a spacing too coarse for one particle row).  The dem_bounce case of the bad-input test does the
    same for a scene whose default dtype is float64 (its refusal is the restitution, not the dtype)."""
    jax.config.update("jax_enable_x64", False)
    code, out, err = jaxsph(capsys, "run", "hydrostatic", "--set", "dtype=float64", "--set", "dp=5", "--out",
                            tmp_path / "h", "--json")
    assert code == 2 and "holds under 1 particle row" in one_error_line(err) and "enable_x64" not in err
    assert jax.config.jax_enable_x64 and jnp.zeros(1).dtype == jnp.float64
    assert not (tmp_path / "h").exists()


def test_the_installed_entry_point_prints_one_json_object(tmp_path):
    """Smoke test of the ``jaxsph`` console script (the one fresh Python process of this module)."""
    exe = shutil.which("jaxsph", path=str(Path(sys.executable).parent))
    assert exe, f"no jaxsph entry point next to {sys.executable} (pip install -e .)"
    r = subprocess.run([exe, "validate", "poiseuille", "--json", "--set", "t_end=0.3"], capture_output=True,
                       text=True, cwd=tmp_path, timeout=600)
    assert r.returncode == 0, r.stderr
    obj = json.loads(r.stdout)
    for key in ("case", "metric", "error", "tolerance", "passed", "n_particles", "n_steps", "wall_time_s",
                "compile_time_s"):
        assert key in obj
    assert obj["case"] == "poiseuille"


def test_run_writes_frames_summary_and_config(tmp_path, capsys):
    out = tmp_path / "run"
    code, stdout, err = jaxsph(capsys, "run", "hydrostatic", "--set", "dp=0.03", "--set", "t_end=0.05", "--out", out,
                               "--json", "--frames", "3", "--animate")
    assert code == 0, err
    summary = json.loads(stdout)
    from PIL import Image
    with Image.open(out / "animation.gif") as gif:  # matplotlib's PillowWriter, one image per frame
        assert gif.format == "GIF" and gif.n_frames >= 3
    assert summary["n_steps"] > 0 and summary["config"]["dtype"] == "float32"
    assert (out / "summary.json").exists() and (out / "config.toml").exists() and (out / "particles.pvd").exists()
    assert len(list((out / "frames").glob("*.vtu"))) >= 3
    # the resolved config reproduces the run
    code, stdout2, err = jaxsph(capsys, "run", "hydrostatic", "--config", out / "config.toml", "--out",
                                tmp_path / "again", "--json", "--frames", "3")
    assert code == 0, err
    assert json.loads(stdout2)["n_steps"] == summary["n_steps"]
