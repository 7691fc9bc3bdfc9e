"""CLI: bad input exits 2 with one line naming the field, and writes nothing; --json prints one object."""

import json
import subprocess
import sys

import pytest


def jaxsph(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "jaxsph.cli", *args], capture_output=True, text=True, cwd=cwd,
                          timeout=600)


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
    (["sweep", "waterfall", "--heights", "abc"], "--heights"),
    (["sweep", "waterfall", "--batching", "map"], "--batching"),  # map gives no autodiff
    (["sweep", "waterfall", "--batching", "tile", "--no-autodiff"], "--batching"),  # no longer offered
    (["validate", "nope"], "case"),
])
def test_bad_input_exits_2_with_one_line_and_writes_nothing(tmp_path, args, field):
    out = tmp_path / "out"
    r = jaxsph(*args, "--out", str(out), "--json", cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and field in lines[0], r.stderr
    assert "Traceback" not in r.stderr and r.stdout == ""
    assert not out.exists()


def test_config_with_wrong_type(tmp_path):
    cfg = tmp_path / "bad.toml"
    cfg.write_text('dp = "coarse"\n')
    r = jaxsph("run", "hydrostatic", "--config", str(cfg), "--out", str(tmp_path / "o"), cwd=tmp_path)
    assert r.returncode == 2 and "dp" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()


def test_validate_json_is_one_object(tmp_path):
    r = jaxsph("validate", "poiseuille", "--json", "--set", "t_end=0.3", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    obj = json.loads(r.stdout)
    for key in ("case", "metric", "error", "tolerance", "passed", "n_particles", "n_steps", "wall_time_s",
                "compile_time_s"):
        assert key in obj
    assert obj["case"] == "poiseuille"


def test_run_writes_frames_summary_and_config(tmp_path):
    out = tmp_path / "run"
    r = jaxsph("run", "hydrostatic", "--set", "dp=0.03", "--set", "t_end=0.05", "--out", str(out), "--json",
               "--frames", "3", "--animate", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    from PIL import Image
    with Image.open(out / "animation.gif") as gif:  # matplotlib's PillowWriter, one image per frame
        assert gif.format == "GIF" and gif.n_frames >= 3
    assert summary["n_steps"] > 0
    assert (out / "summary.json").exists() and (out / "config.toml").exists() and (out / "particles.pvd").exists()
    assert len(list((out / "frames").glob("*.vtu"))) >= 3
    # the resolved config reproduces the run
    r2 = jaxsph("run", "hydrostatic", "--config", str(out / "config.toml"), "--out", str(tmp_path / "again"),
                "--json", "--frames", "3", cwd=tmp_path)
    assert r2.returncode == 0, r2.stderr
    assert json.loads(r2.stdout)["n_steps"] == summary["n_steps"]
