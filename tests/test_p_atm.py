"""The EOS's background pressure P_atm (001 eq. 16) is honoured: hydrostatic starts at P_atm + rho0 g d, a free
surface stays at P_atm, and P_atm shifts every pressure but no motion (the momentum equation sees P - P_atm)."""

import numpy as np
import pytest

from jaxsph import eos
from jaxsph.apps.validate import validate_hydrostatic
from jaxsph.config import override
from jaxsph.run import simulate
from jaxsph.scenes import dam_break, hydrostatic

P_ATM = 1.0e5  # Pa, the atmosphere: 34 x rho0 g H of the 0.3 m tank


def _tank(p_atm):
    cfg = override(hydrostatic.HydrostaticConfig(alpha=0.1), {"dp": "0.03", "p_atm": repr(p_atm), "t_end": "0.5"})
    return cfg, hydrostatic.build(cfg)


def test_hydrostatic_start_is_p_atm_plus_the_weight_above():
    cfg, s = _tank(P_ATM)
    f = np.asarray(s.consts.is_fluid)
    prs = np.asarray(eos.pressure(s.model.physics.eos, s.state0.rho, s.params), float)[f]
    depth = s.meta["depth"] - (np.asarray(s.state0.pos, float)[f, 1] - s.meta["origin"][1])
    scale = cfg.rho0 * cfg.g * s.meta["depth"]
    np.testing.assert_allclose((prs - P_ATM) / scale, cfg.rho0 * cfg.g * depth / scale, atol=2e-4)
    assert float(s.params.p_atm) == P_ATM


def test_p_atm_shifts_the_pressure_and_not_the_motion():
    runs = {}
    for p_atm in (0.0, P_ATM):
        cfg, s = _tank(p_atm)
        res = simulate(s)
        f = np.asarray(s.consts.is_fluid)
        runs[p_atm] = (s, res, np.asarray(eos.pressure(s.model.physics.eos, res.state.rho, s.params), float)[f])
    (s0, r0, p0), (s1, r1, p1) = runs[0.0], runs[P_ATM]
    scale = 1000.0 * 9.81 * s0.meta["depth"]
    # float32: P_atm = 1e5 Pa rounds the pressures to about 1e-2 Pa, 3e-6 of rho0 g H
    np.testing.assert_allclose(np.asarray(r1.state.pos), np.asarray(r0.state.pos), rtol=0, atol=1e-5)
    np.testing.assert_allclose((p1 - P_ATM) / scale, p0 / scale, atol=1e-4)
    # the free surface stays at P_atm: the top row's pressure is P_atm + the half spacing of water above it
    f = np.asarray(s1.consts.is_fluid)
    y = np.asarray(r1.state.pos, float)[f, 1] - s1.meta["origin"][1]
    H, dp = s1.meta["depth"], s1.model.physics.dp
    top = y > H - dp
    assert top.sum() == round(s1.meta["n_fluid"] / (H / dp))  # one whole row
    np.testing.assert_allclose((p1[top] - P_ATM) / scale, (H - y[top]) / H, atol=0.02)


def test_hydrostatic_validation_with_p_atm():
    r = validate_hydrostatic({"dp": "0.03", "p_atm": repr(P_ATM)})
    assert r["passed"] and r["error"] < 0.005, r


def test_the_probe_reads_p_atm_where_no_fluid_is():
    from jaxsph.observables import pressure_probe
    cfg = override(dam_break.DamBreakConfig(), {"dp": repr(0.05715 / 8), "p_atm": repr(P_ATM)})
    s = dam_break.build(cfg)
    probe = pressure_probe(s, [[s.meta["L"], 0.01], [0.5 * s.meta["a"], 0.5 * cfg.dp]])
    got = np.asarray(probe(s.state0, s.params), float)
    assert got[0] == pytest.approx(P_ATM)  # the far wall, dry at t = 0
    assert got[1] > P_ATM + 0.5 * 1000 * 9.81 * s.meta["H"]  # under the column: P_atm + about rho0 g H
