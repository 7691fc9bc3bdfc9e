"""A run killed after a checkpoint and resumed ends bit for bit where an uninterrupted run ends."""

import json
import signal
import subprocess
import sys
import time

import numpy as np

from jaxsph import cli
from jaxsph.config import override
from jaxsph.run import Restart, simulate
from jaxsph.scenes import dam_break
from jaxsph.scenes.dam_break import front_observer


def _setup():
    return dam_break.build(override(dam_break.DamBreakConfig(), {"dp": str(0.05715 / 10), "t_end": "0.06"}))


def test_resume_in_process_is_bit_for_bit(tmp_path):
    s = _setup()
    full = simulate(s, observe=front_observer(s), progress=False,
                    segment_steps=100)
    ck = tmp_path / "ck.npz"
    half = (s.n_steps // 200) * 100 + 100
    simulate(s._replace(n_steps=half), observe=front_observer(s), progress=False,
             segment_steps=100, restart=Restart(path=ck))
    resumed = simulate(s, observe=front_observer(s),
                       progress=False, segment_steps=100, restart=Restart(path=ck, resume=True))
    assert np.array_equal(np.asarray(full.state.pos), np.asarray(resumed.state.pos))
    assert np.array_equal(np.asarray(full.state.rho), np.asarray(resumed.state.rho))
    assert np.array_equal(full.observables["front"], resumed.observables["front"])


def test_cli_resume_after_kill(tmp_path, capsys):
    """The reference and the resumed run go through ``cli.main`` in process; the killed run is a child process
    (SIGKILL once its first restart file is on disk).  The restart file must show a step 0 < k < n_steps, so the
    kill landed mid-run and the resumed run starts from k, not from 0 and not from the end."""
    sets = ["--set", f"dp={0.05715 / 10}", "--set", "t_end=0.12", "--frames", "12", "--json"]
    assert cli.main(["run", "dam_break", *sets, "--out", str(tmp_path / "ref")]) == 0
    n_steps = json.loads(capsys.readouterr().out)["n_steps"]
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "jaxsph.cli", "run", "dam_break", *sets, "--out", str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    ck = out / "checkpoint.npz"
    t0 = time.time()
    while not ck.exists() and proc.poll() is None and time.time() - t0 < 300:
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert ck.exists(), proc.stderr.read()
    killed_at = int(np.load(ck)["k"])
    assert 0 < killed_at < n_steps, f"the run was not killed mid-run (restart file at step {killed_at} of {n_steps})"
    assert not (out / "final_state.npz").exists() and not (out / "summary.json").exists()
    assert cli.main(["run", "dam_break", "--resume", str(out), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["n_steps"] == n_steps
    a = np.load(tmp_path / "ref" / "final_state.npz")
    b = np.load(out / "final_state.npz")
    assert np.array_equal(a["pos"], b["pos"]) and np.array_equal(a["rho"], b["rho"])
    assert a["pos"].dtype == np.float32  # the float32 default
