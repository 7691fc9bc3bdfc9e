"""Packaging: the wheel builds, holds the package and its reference data, and imports in a fresh interpreter;
``jaxsph --version`` prints the installed distribution's version."""

import json
import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
VERSION = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
REFERENCE_CSVS = sorted(p.name for p in (ROOT / "jaxsph" / "data" / "reference").glob("*.csv"))


def test_version_flag_prints_the_distribution_version():
    from importlib.metadata import version

    r = subprocess.run([sys.executable, "-m", "jaxsph.cli", "--version"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == f"jaxsph {version('jaxsph')}"


def test_wheel_builds_and_imports_from_a_fresh_interpreter(tmp_path):
    # build from a copy of the sources, so a stale build/ folder of the checkout cannot leak into the wheel
    src = tmp_path / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    shutil.copytree(ROOT / "jaxsph", src / "jaxsph", ignore=shutil.ignore_patterns("__pycache__"))
    dist = tmp_path / "dist"
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(dist),
                        str(src)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    (wheel,) = dist.glob("jaxsph-*.whl")
    assert wheel.name.startswith(f"jaxsph-{VERSION}-")

    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        z.extractall(tmp_path / "site")
    assert REFERENCE_CSVS, "no reference CSVs in the checkout"
    for csv in REFERENCE_CSVS:
        assert f"jaxsph/data/reference/{csv}" in names
    assert "jaxsph/cli.py" in names and not any(n.startswith(("tests/", "studies/", "docs/")) for n in names)
    meta = next(n for n in names if n.endswith(".dist-info/METADATA"))
    metadata = (tmp_path / "site" / meta).read_text()
    assert "Requires-Python: >=3.11" in metadata and "License-Expression: MIT" in metadata

    # a fresh interpreter with only the unpacked wheel in front of site-packages, outside the checkout
    probe = ("import json, importlib.metadata as md, importlib.resources as r, jaxsph, jaxsph.cli;"
             "ref = r.files('jaxsph.data') / 'reference';"
             "print(json.dumps({'file': jaxsph.__file__, 'version': md.version('jaxsph'),"
             "'csvs': sorted(p.name for p in ref.iterdir() if p.name.endswith('.csv'))}))")
    env = {"PYTHONPATH": str(tmp_path / "site"), "JAX_PLATFORMS": "cpu", "PATH": "/usr/bin:/bin"}
    r = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, cwd=tmp_path, env=env, timeout=120)
    assert r.returncode == 0, r.stderr
    got = json.loads(r.stdout.strip().splitlines()[-1])
    assert Path(got["file"]).is_relative_to(tmp_path / "site")
    assert got["version"] == VERSION
    assert got["csvs"] == REFERENCE_CSVS
