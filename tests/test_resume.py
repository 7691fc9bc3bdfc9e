"""A run killed after a checkpoint and resumed ends bit for bit where an uninterrupted run ends."""

import os
import signal
import subprocess
import sys
import time

import numpy as np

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


def test_cli_resume_after_kill(tmp_path):
    out = tmp_path / "run"
    args = [sys.executable, "-m", "jaxsph.cli", "run", "dam_break", "--set", f"dp={0.05715 / 10}", "--set",
            "t_end=0.12", "--out", str(out), "--frames", "12", "--json"]
    ref = subprocess.run(args[:-3] + ["--out", str(tmp_path / "ref"), "--frames", "12", "--json"],
                         capture_output=True, text=True, timeout=600)
    assert ref.returncode == 0, ref.stderr
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    ck = out / "checkpoint.npz"
    t0 = time.time()
    while not ck.exists() and time.time() - t0 < 300:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert ck.exists()
    r = subprocess.run([sys.executable, "-m", "jaxsph.cli", "run", "dam_break", "--resume", str(out), "--json"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    a = np.load(tmp_path / "ref" / "final_state.npz")
    b = np.load(out / "final_state.npz")
    assert np.array_equal(a["pos"], b["pos"]) and np.array_equal(a["rho"], b["rho"])


def test_resume_of_a_directory_without_a_run_exits_2(tmp_path):
    (tmp_path / "empty").mkdir()
    r = subprocess.run([sys.executable, "-m", "jaxsph.cli", "run", "dam_break", "--resume", str(tmp_path / "empty")],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "--resume" in r.stderr
    assert os.listdir(tmp_path / "empty") == []
