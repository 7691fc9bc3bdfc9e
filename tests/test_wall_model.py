"""The wall model's pressure: the dummy walls' extrapolated pressure (Adami, Hu & Adams 2012, eq. 27) carries the
body-force term with the right sign, and the wall pressure probes (``observables.pressure_probe``) read the
floor's pressure of a tank at rest; the probe setting never reaches the step."""

import jax
import numpy as np
import pytest

from jaxsph import eos
from jaxsph import neighbors as nb
from jaxsph.apps.validate import floor_pressures
from jaxsph.config import override
from jaxsph.observables import PROBES, pressure_probe
from jaxsph.scenes import dam_break, hydrostatic


@pytest.fixture(scope="module")
def tank():
    cfg = override(hydrostatic.HydrostaticConfig(alpha=0.1), {"dp": "0.03"})
    return cfg, hydrostatic.build(cfg)


def test_dummy_wall_pressure_is_the_hydrostatic_head_below_the_fluid(tank):
    """At the hydrostatic start (P_f = rho0 g (H - y_f)) every wall particle with fluid in its support gets
    P_w = rho0 g (H - y_w), also below the floor (y_w < 0), to 0.3 % of rho0 g H: the residue is
    (rho_f - rho0) g (y_f - y_w), at most g H / c0^2 x 2.6 dp / H (measured 0.09 %).  The same sums without the
    body-force term put the wetted rows up to 20 % low (dp = H / 10), with its sign flipped 40 %."""
    cfg, s = tank
    fn = nb.make(s.model.spec)
    nbrs = nb.allocate(fn, s.state0.pos, s.model.spec)
    _, _, prs, _ = jax.jit(s.model.rates)(s.state0, nbrs, s.params, s.consts)
    pos = np.asarray(s.state0.pos, float) - s.meta["origin"]
    f = np.asarray(s.consts.is_fluid)
    d = np.linalg.norm(pos[~f][:, None, :] - pos[f][None, :, :], axis=-1)
    wetted = d.min(1) < s.model.physics.cutoff
    H, scale = s.meta["depth"], cfg.rho0 * cfg.g * s.meta["depth"]
    y_w = pos[~f][wetted, 1]
    err = (np.asarray(prs, float)[~f][wetted] - cfg.rho0 * cfg.g * (H - y_w)) / scale
    assert y_w.min() < -cfg.dp and wetted.sum() > 30
    assert np.max(np.abs(err)) < 3e-3, np.max(np.abs(err))


def test_wall_probes_read_the_floor_pressure_at_rest(tank):
    """The floor's pressure (P_atm + rho0 g H, the weight per area) read at the start: the Adami extrapolation
    and the first-order one within 0.05 % of rho0 g H; the Shepard average of the fluid within 2h of the floor
    reads the pressure about 1.1 dp up, 6 % low at dp = H / 10."""
    cfg, s = tank
    ref = float(hydrostatic.compressible_pressure(s.model.physics.eos, s.params, s.meta["depth"], 0.0))
    scale = cfg.rho0 * cfg.g * s.meta["depth"]
    err = {m: np.abs(v - ref).max() / scale for m, v in floor_pressures(s, s.state0).items()}
    assert err["wall"] < 5e-4 and err["linear"] < 5e-4, err
    assert 0.03 < err["shepard"] < 0.1, err


@pytest.fixture(scope="module")
def column():
    cfg = override(dam_break.DamBreakConfig(), {"dp": repr(0.05715 / 8)})
    return cfg, dam_break.build(cfg)


def test_linear_probe_is_exact_for_a_linear_field_and_falls_back_to_shepard(column):
    """P = P0 + a x + b y imposed on the column: the first-order probe on its floor and on the back wall
    returns it (float32); with a single fluid particle in the support the matrix is singular (det 0) and the
    probe returns that particle's pressure (the Shepard value)."""
    cfg, s = column
    pos = np.asarray(s.state0.pos, float) - s.meta["origin"]
    prs = 2000.0 + 3.0e4 * pos[:, 0] - 5.0e4 * pos[:, 1]
    rho = np.asarray(eos.density(s.model.physics.eos, prs, s.params), np.float32)
    state = s.state0._replace(rho=rho)
    pts = np.array([[0.5 * s.meta["a"], 0.0], [0.0, 0.5 * s.meta["H"]], [0.3 * s.meta["a"], 0.2 * s.meta["H"]]])
    got = np.asarray(jax.jit(pressure_probe(s, pts, "linear"))(state, s.params), float)
    np.testing.assert_allclose(got, 2000.0 + 3.0e4 * pts[:, 0] - 5.0e4 * pts[:, 1], rtol=2e-4)
    f = np.asarray(s.consts.is_fluid)
    lone = np.flatnonzero(f)[0]
    far = np.where(f[:, None] & (np.arange(len(f)) != lone)[:, None], 10.0, 0.0)  # every other fluid particle away
    state1 = state._replace(pos=(np.asarray(s.state0.pos) + far).astype(np.float32))
    pt = pos[lone][None, :] + np.array([[0.5 * cfg.dp, 0.0]])
    one = np.asarray(jax.jit(pressure_probe(s, pt, "linear"))(state1, s.params), float)
    p_lone = float(eos.pressure(s.model.physics.eos, rho[lone], s.params))
    assert one[0] == pytest.approx(p_lone, rel=1e-4)  # float32 EOS round trip


def test_probe_jit_equals_eager(column):
    cfg, s = column
    pts = [[0.5 * s.meta["a"], 0.0], [0.0, 0.3 * s.meta["H"]], [s.meta["L"], 0.01]]
    probes = {m: pressure_probe(s, pts, m) for m in PROBES}

    def read(state, params):
        return {m: f(state, params) for m, f in probes.items()}
    jitted, eager = jax.jit(read)(s.state0, s.params), read(s.state0, s.params)
    for m in PROBES:
        np.testing.assert_allclose(np.asarray(jitted[m]), np.asarray(eager[m]), rtol=1e-5, atol=1e-3, err_msg=m)


def test_the_probe_setting_does_not_reach_the_step(column):
    """``pressure_probe`` is a reading: the scene's Physics (which terms the step traces) is the default one."""
    base = column[1]
    for m in PROBES:
        s = dam_break.build(override(dam_break.DamBreakConfig(), {"dp": repr(0.05715 / 8), "pressure_probe": m}))
        assert s.model.physics == base.model.physics
    with pytest.raises(Exception, match="pressure_probe"):
        override(dam_break.DamBreakConfig(), {"pressure_probe": "nearest"})
    with pytest.raises(ValueError, match="method"):
        pressure_probe(base, [[0.0, 0.0]], "nearest")
