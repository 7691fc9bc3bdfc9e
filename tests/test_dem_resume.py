"""DEM pile runs write their outputs and resume: a run killed after a checkpoint and resumed ends bit for bit
where an uninterrupted run ends (positions, velocities, rotation and the tangential contact history)."""

import contextlib
import io
import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from jaxsph import cli
from jaxsph.config import ConfigError, override
from jaxsph.io.frames import read_frame, read_pvd
from jaxsph.run import Restart, simulate
from jaxsph.scenes import dem_pile as dp

SMALL = {"n_particles": "200", "t_end": "0.05"}  # 1711 steps; contacts, friction, rolling, one neighbour regrow
CLI_SETS = ["--set", "n_particles=200", "--set", "t_end=0.1"]  # 3421 steps: 12 segments with --frames 10
MEASURED = ("packing_fraction", "angle_of_repose_deg", "pile_height", "runout", "max_speed_end", "n_in_sample")
HISTORY = ("pos", "vel", "acc", "omega", "alpha", "hist", "hist_j", "whist")


def _setup(**kw):
    return dp.build(override(dp.DemPileConfig(), {**SMALL, **kw}))


def _run(s, n_steps, **kw):
    return simulate(s._replace(n_steps=n_steps), progress=False, chunk=100, segment_steps=500,
                    capacity=12, **kw)  # 12 slots: no regrow (one compile per call)


def test_dem_resume_in_process_is_bit_for_bit(tmp_path):
    s = _setup()
    assert s.state0.hist is not None and s.state0.omega is not None  # friction: the history is part of the state
    full = _run(s, s.n_steps)
    ck = tmp_path / "ck.npz"
    _run(s, 1000, restart=Restart(path=ck))
    z = np.load(ck)
    assert int(z["k"]) == 1000 and {f"state.{k}" for k in HISTORY} <= set(z.files)
    resumed = _run(s, s.n_steps, restart=Restart(path=ck, resume=True))
    a, b = full.state, resumed.state
    for k in HISTORY:
        x, y = np.asarray(getattr(a, k)), np.asarray(getattr(b, k))
        assert x.dtype == y.dtype and np.array_equal(x, y), k
    assert a.pos.dtype == a.hist.dtype == np.float32  # the float32 default
    hj = np.asarray(a.hist_j)
    assert (hj < hj.shape[0]).sum() > 100 and np.abs(np.asarray(a.hist)).max() > 0  # contacts carry history
    assert np.abs(np.asarray(a.omega)).max() > 0
    assert (full.regrows, full.capacity) == (resumed.regrows, resumed.capacity)
    assert int(full.health.flags) == int(resumed.health.flags)
    # a checkpoint of another run is refused before anything runs
    other = _setup(n_particles="150")
    with pytest.raises(ConfigError, match="does not match"):
        _run(other, other.n_steps, restart=Restart(path=ck, resume=True))


def _cli(*args):
    return [sys.executable, "-m", "jaxsph.cli", "run", *args]


def _cli_in_process(*args):
    """``jaxsph run ARGS --json`` through ``cli.main`` in this process: the printed summary."""
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = cli.main(["run", *map(str, args), "--json"])
    assert code == 0
    return json.loads(buf.getvalue())


def _measurement(summary):
    return {k: summary[k] for k in MEASURED}


@pytest.fixture(scope="module")
def ref_run(tmp_path_factory):
    """An uninterrupted CLI run of a small pile with 10 frames."""
    out = tmp_path_factory.mktemp("dem") / "ref"
    return out, _cli_in_process("dem_pile", *CLI_SETS, "--out", out, "--frames", "10")


def test_cli_dem_pile_writes_outputs(ref_run):
    out, summary = ref_run
    for name in ("config.toml", "run.json", "summary.json", "particles.pvd", "final.png", "final_state.npz",
                 "checkpoint.npz"):
        assert (out / name).is_file(), name
    assert (out / "config.toml").read_text().startswith("# scene: dem_pile")
    assert json.loads((out / "run.json").read_text()) == {"scene": "dem_pile", "frames": 10}
    on_disk = json.loads((out / "summary.json").read_text())
    assert _measurement(on_disk) == _measurement(summary) and on_disk["config"]["n_particles"] == 200
    assert 0.5 < summary["packing_fraction"] < 0.95 and summary["n_particles"] == 200 and summary["n_steps"] == 3421
    assert summary["config"]["dtype"] == "float32" and np.load(out / "final_state.npz")["pos"].dtype == np.float32
    entries = read_pvd(out / "particles.pvd")
    vtu = sorted((out / "frames").glob("*.vtu"))
    # t = 0, then every ceil(n_steps / 10) steps rounded up to the runner's 100-step chunks, and the end
    assert len(entries) == len(vtu) == summary["frames"] == 10
    assert [t for t, _ in entries] == sorted(t for t, _ in entries)
    assert abs(entries[-1][0] - summary["t_end"]) < summary["dt"]
    last = read_frame(entries[-1][1])
    fin = np.load(out / "final_state.npz")
    assert np.array_equal(last["pos"], fin["pos"]) and np.array_equal(last["vel"], fin["vel"])
    assert {"speed", "radius", "omega", "contacts"} <= set(last) and last["omega"].shape == (200,)


def test_cli_dem_pile_from_its_config_killed_and_resumed_ends_bit_for_bit(ref_run, tmp_path):
    """The run is restarted from the reference's resolved config.toml (no --set), killed after its first
    checkpoint (a child process) and resumed with ``jaxsph run --resume DIR`` (in process): it ends bit for bit where the reference ends, so both
    --config and --resume reproduce the run and its measurement."""
    ref, ref_summary = ref_run
    out = tmp_path / "run"
    proc = subprocess.Popen(_cli("dem_pile", "--config", str(ref / "config.toml"), "--out", str(out), "--frames", "10",
                                 "--json"), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    ck = out / "checkpoint.npz"
    t0 = time.time()
    while not ck.exists() and proc.poll() is None and time.time() - t0 < 300:
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert ck.exists(), proc.stderr.read()
    killed_at = int(np.load(ck)["k"])
    assert 0 < killed_at < ref_summary["n_steps"], "the run ended before it was killed"
    assert not (out / "summary.json").exists()
    summary = _cli_in_process("--resume", out)
    assert summary["resumed"] is True and _measurement(summary) == _measurement(ref_summary)
    assert summary["config"] == ref_summary["config"]
    a, b = np.load(ref / "final_state.npz"), np.load(out / "final_state.npz")
    assert set(a.files) == set(b.files) >= set(HISTORY)
    for k in a.files:
        assert np.array_equal(a[k], b[k]), k
    # the frames written before the kill and after the resume make one complete series
    ref_frames = [p.name for _, p in read_pvd(ref / "particles.pvd")]
    assert [p.name for _, p in read_pvd(out / "particles.pvd")] == ref_frames
    assert sorted(p.name for p in (out / "frames").glob("*.vtu")) == sorted(ref_frames)
