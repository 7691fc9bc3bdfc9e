"""Sweeps sharded over devices (4 fake CPU devices) and over processes (2 x 2 CPU devices, jax.distributed).

Every check runs in a subprocess: the device count is fixed when jax's backend starts, and the in-process
jax of the test session has one device.
"""

import json
import os
import socket
import subprocess
import sys
import textwrap
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from jaxsph import sharding

ROOT = Path(__file__).resolve().parents[1]
SCALES = [0.6, 0.8, 1.0]  # sound-speed factors of the demo dam break: 3 members, padded to 4 devices

FOUR_DEVICES = textwrap.dedent("""
    import json, sys, time
    import os
    import jax
    import numpy as np
    from jaxsph.apps import sweep_demo  # jaxsph/__init__ adds its XLA flag to ours before the backend starts
    out = {"device_count": jax.device_count(), "xla_flags": os.environ["XLA_FLAGS"]}
    from jaxsph.run import simulate_fixed
    from jaxsph.scenes.dam_break import front_observer
    scales = json.loads(sys.argv[1])

    def run(scale, shard):
        setup, p, s, c = sweep_demo.demo_inputs(scale)
        r = simulate_fixed(setup._replace(params=p, state0=s, consts=c), observe=front_observer(setup), batched=True,
                           shard=shard)
        return setup, r

    def arrays(r):
        return {"pos": np.asarray(r[0].pos).tolist(), "rho": np.asarray(r[0].rho).tolist(),
                "front": np.asarray(r[1]["front"]).tolist(), "flags": np.asarray(r[2].flags).tolist()}

    t = time.perf_counter()
    setup, ref = run(scales, False)
    out["ref"] = arrays(ref)
    out["ref_devices"] = len(ref[0].pos.sharding.device_set)
    out["demo_result"] = sweep_demo.demo_result(scales, setup, ref[0], ref[1], ref[2], 1)
    out["t_unsharded_s"] = time.perf_counter() - t
    t = time.perf_counter()
    _, pad = run(scales, None)  # None: shard, 4 devices are present
    out["padded"] = arrays(pad)
    out["padded_devices"] = len(pad[0].pos.sharding.device_set)
    out["t_sharded_padded_s"] = time.perf_counter() - t
    t = time.perf_counter()
    _, full = run(scales + [0.7], True)  # 4 members: no padding, the outputs stay split over the devices
    out["full"] = arrays(full)
    out["full_spec"] = [str(x.sharding.spec) for x in (full[0].pos, full[1]["front"], full[2].flags, full[3].idx)]
    out["full_shard_rows"] = sorted({x.data.shape[0] for x in full[0].pos.addressable_shards})
    out["full_devices"] = len(full[0].pos.sharding.device_set)
    out["t_sharded_full_s"] = time.perf_counter() - t

    import jaxsph
    jaxsph.enable_x64()  # the bounce scene is float64; the SPH runs above stay float32, so it runs last
    from jaxsph.apps.dem_validate import sweep_dem_bounce
    t = time.perf_counter()
    out["dem"] = [sweep_dem_bounce([0.4], {"contact_law": "hertz"}, shard=s) for s in (False, True)]
    out["t_dem_s"] = time.perf_counter() - t
    print("RESULT" + json.dumps(out))
""")


def test_padding_helpers():
    assert [sharding.pad_count(n, 4) for n in (0, 1, 3, 4, 5, 8)] == [0, 3, 1, 0, 3, 0]
    tree = {"a": jnp.arange(3.0), "b": (jnp.arange(6).reshape(3, 2), None)}
    padded = sharding.pad_batch(tree, 2)
    assert padded["a"].tolist() == [0.0, 1.0, 2.0, 2.0, 2.0]  # the last member repeated
    assert padded["b"][0].tolist() == [[0, 1], [2, 3], [4, 5], [4, 5], [4, 5]] and padded["b"][1] is None
    back = sharding.unpad(padded, 2)
    assert back["a"].tolist() == tree["a"].tolist() and back["b"][0].tolist() == tree["b"][0].tolist()
    assert sharding.shard_batch(tree, None) == (tree, 0)  # no mesh: untouched
    with pytest.raises(ValueError):
        sharding.batch_size({"a": jnp.arange(3.0), "b": jnp.arange(4.0)})
    with pytest.raises(ValueError):
        sharding.batch_size({"a": jnp.arange(3.0), "s": jnp.float32(1.0)})  # a scalar has no batch axis
    assert sharding.use_sharding(None, ["one device"]) is False and sharding.use_sharding(None, [0, 1]) is True
    assert sharding.use_sharding(True, ["one device"]) is True


def _env(n_devices):
    """The device count added to the suite's XLA flags (tests/conftest.py), without jaxsph's own flag, which the
    child's ``import jaxsph`` must append itself."""
    inherited = [f for f in os.environ.get("XLA_FLAGS", "").split() if "ynn_fusion" not in f]
    flags = " ".join(inherited + [f"--xla_force_host_platform_device_count={n_devices}"])
    env = dict(os.environ, XLA_FLAGS=flags, JAX_PLATFORMS="cpu")
    env.pop("JAXSPH_NO_XLA_FLAGS", None)
    return env


def _result(stdout: str) -> dict:
    line = [x for x in stdout.splitlines() if x.startswith("RESULT")]
    assert line, stdout[-3000:]
    return json.loads(line[-1][len("RESULT"):])


@pytest.fixture(scope="module")
def four():
    p = subprocess.run([sys.executable, "-c", FOUR_DEVICES, json.dumps(SCALES)], cwd=ROOT, env=_env(4),
                       capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr[-4000:]
    return _result(p.stdout)


def test_four_fake_devices_and_both_xla_flags(four):
    assert four["device_count"] == 4
    assert "--xla_force_host_platform_device_count=4" in four["xla_flags"]  # ours, kept by jaxsph/__init__
    assert "--xla_cpu_experimental_ynn_fusion_type=" in four["xla_flags"]  # jaxsph's own, appended


def test_sharded_padded_simulate_fixed_equals_unsharded(four):
    ref, pad = four["ref"], four["padded"]
    assert four["ref_devices"] == 1 and four["padded_devices"] == 4
    assert np.asarray(pad["pos"]).shape[0] == len(SCALES)  # the padded member is dropped
    np.testing.assert_allclose(pad["pos"], ref["pos"], rtol=0, atol=1e-6)
    np.testing.assert_allclose(pad["rho"], ref["rho"], rtol=1e-6)
    np.testing.assert_allclose(pad["front"], ref["front"], rtol=0, atol=1e-6)
    assert pad["flags"] == ref["flags"] == [0] * len(SCALES)
    rho = np.asarray(ref["rho"])
    assert np.abs(rho[0] - rho[-1]).max() > 0.1  # the members differ (c0 x 0.6 vs x 1.0): a mix-up would show


def test_sharded_outputs_are_split_over_the_devices(four):
    from jax.sharding import PartitionSpec
    assert four["full_spec"] == [str(PartitionSpec("batch"))] * 4  # state, observables, health, neighbour list
    assert four["full_shard_rows"] == [1] and four["full_devices"] == 4  # one member on each device
    np.testing.assert_allclose(np.asarray(four["full"]["pos"])[:3], four["ref"]["pos"], rtol=0, atol=1e-6)
    np.testing.assert_allclose(np.asarray(four["full"]["rho"])[:3], four["ref"]["rho"], rtol=1e-6)


def test_dem_bounce_sweep_sharded_equals_unsharded(four):
    ref, sh = four["dem"]
    assert (ref["n_devices"], sh["n_devices"]) == (1, 4)
    assert sh["n_members"] == ref["n_members"] == 3  # e, e + h, e - h: padded to 4 on the devices
    for k in ("rebound_height", "d_rebound_d_e_autodiff", "d_rebound_d_e_fd"):
        np.testing.assert_allclose(sh[k], ref[k], rtol=1e-9, atol=0, err_msg=k)
    assert sh["flags"] == 0 and sh["in_flight_at_end"]


def _free_port():
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def test_two_processes_gather_the_unsharded_result(four, tmp_path):
    """2 processes x 2 CPU devices through jax.distributed (gloo): each builds its own members, process 0
    writes the gathered JSON, which equals the single-process unsharded run."""
    port = _free_port()
    out = tmp_path / "sweep.json"
    cmd = [sys.executable, "-m", "jaxsph.apps.sweep_demo", "--coordinator", f"localhost:{port}", "--num-processes", "2",
           "--c0-scale", ",".join(map(str, SCALES)), "--out", str(out)]
    procs = [subprocess.Popen(cmd + ["--process-id", str(i)], cwd=ROOT, env=_env(2), stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for i in range(2)]
    logs = []
    try:
        for p in procs:
            logs.append(p.communicate(timeout=900))
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    assert [p.returncode for p in procs] == [0, 0], "\n".join(e[-3000:] for _, e in logs)
    got, ref = json.loads(out.read_text()), four["demo_result"]
    assert got["n_processes"] == 2 and got["n_devices"] == 4
    assert got["members_per_process"] == [[0, 1], [2]]  # member 2 and its pad copy on process 1
    np.testing.assert_allclose(got["pos_end"], ref["pos_end"], rtol=0, atol=1e-6)
    np.testing.assert_allclose(got["front"], ref["front"], rtol=0, atol=1e-6)
    assert got["flags"] == ref["flags"] == [0, 0, 0]
    assert got["c0"] == ref["c0"]


WATERFALL = textwrap.dedent("""
    import json
    import numpy as np
    from jaxsph.apps.waterfall_study import sweep_waterfall
    kw = dict(overrides={"dp": 0.025, "t_end": 0.004}, fd_step=0.01, progress=False)
    print("RESULT" + json.dumps([sweep_waterfall([0.4, 0.5], shard=s, **kw) for s in (False, True)]))
""")


@pytest.mark.slow
def test_waterfall_sweep_sharded_equals_unsharded():
    """2 heights (padded to 4) with jvp tangents + 4 FD members (one per device); ~45 s on 2 cores."""
    p = subprocess.run([sys.executable, "-c", WATERFALL], cwd=ROOT, env=_env(4), capture_output=True, text=True,
                       timeout=900)
    assert p.returncode == 0, p.stderr[-4000:]
    ref, sh = json.loads([x for x in p.stdout.splitlines() if x.startswith("RESULT")][-1][6:])
    assert (ref["n_devices"], sh["n_devices"]) == (1, 4)
    for k in ("E_mean_smooth", "dE_dH_autodiff", "dE_dH_fd", "E_mean_smooth_fd_members"):
        np.testing.assert_allclose(sh[k], ref[k], rtol=1e-5, atol=1e-7, err_msg=k)
    assert ref["dE_dH_autodiff"][0] != ref["dE_dH_autodiff"][1]
