"""Chung & Ooi impact tests against the Hertz oracle (float64), restitution per input e, time-step refusal."""

import math

import jax.numpy as jnp
import pytest

from jaxsph.config import ConfigError, override
from jaxsph.dem import contact as cl
from jaxsph.apps.dem_validate import validate_dem_impact
from jaxsph.scenes import dem_impact as di

ORACLE = {1: (274.1e-6, 10.70e3, 40.34e-6), 2: (49.74e-6, 11.37e3, 732e-6), 3: (8.09e-6, 615.0, 6.11e-6)}


@pytest.mark.parametrize("test", [1, 2, 3])
def test_oracle_formulas_match_readme(test):
    d, f, t = di.oracle(di.DemImpactConfig(test=test))
    rd, rf, rt = ORACLE[test]
    assert abs(d / rd - 1) < 2e-3 and abs(f / rf - 1) < 2e-3 and abs(t / rt - 1) < 2e-3


@pytest.fixture(scope="module")
def report3():
    return validate_dem_impact(overrides={"test": "3"})


@pytest.mark.x64
def test_hertz_peak_overlap_force_duration(report3):
    r = report3
    assert r["delta_max"]["rel_error"] < 0.01
    assert r["force_max"]["rel_error"] < 0.01
    assert r["contact_time"]["rel_error"] < 0.02
    assert abs(r["delta_max"]["hertz"] / ORACLE[3][0] - 1) < 2e-3


@pytest.mark.x64
def test_measured_restitution_equals_input(report3):
    for row in report3["restitution"]:
        assert row["rel_error"] < 0.01, row
    assert report3["passed"]


@pytest.mark.x64
def test_two_sphere_2d_and_formula_convention():
    r = validate_dem_impact(overrides={"test": "1", "dim": "2", "damping": "formula"})
    assert r["delta_max"]["rel_error"] < 0.01 and r["contact_time"]["rel_error"] < 0.02
    e02 = r["restitution"][0]
    # clipped textbook Tsuji damping: 0.2 measures about 0.33 (reference README)
    assert 0.31 < e02["measured"] < 0.34
    assert not r["passed"]


def test_linear_closed_form_equals_the_solve():
    """The clipped spring-dashpot's closed-form e(zeta) against the ODE solve (rtol 1e-11): 1e-9 relative."""
    for z in (0.05, 0.7, 1.0, 3.0):
        assert cl.linear_restitution(z) == pytest.approx(cl.measured_restitution("linear", z), rel=1e-9)


def test_hertz_table_rows_equal_the_solve():
    """Rows of the stored table against a fresh solve (the file stores 17 digits): 1e-9 relative."""
    a, e = cl.calibration_table("hertz")
    for i in (10, 200, 390):
        assert e[i] == pytest.approx(cl.measured_restitution("hertz", float(a[i])), rel=1e-9)


def test_calibrated_damping_inverts_the_measured_restitution():
    """jnp.interp between table rows: the measured e of the interpolated damping is within 3e-4 of the input
    for e in [0.1, 1] (measured: hertz 2.0e-4 at e = 0.1, linear 5.3e-5); float32 interpolation."""
    for law in ("hertz", "linear"):
        for e in (0.1, 0.3, 0.7, 0.95):
            c = cl.damping(law, jnp.asarray(e))
            assert c.dtype == jnp.float32
            assert abs(cl.measured_restitution(law, float(c)) / e - 1) < 3e-4, (law, e)


def test_a_restitution_outside_the_table_or_a_law_without_one_is_refused():
    lo, hi = cl.restitution_range("hertz")
    assert 0.005 < lo < 0.006 and hi == 1.0
    with pytest.raises(ConfigError, match=r"restitution: 0.001 outside the calibrated range \[0.00551, 1\]"):
        cl.damping("hertz", 0.001)
    with pytest.raises(ConfigError, match="no restitution table for 'impulse', allowed: linear, hertz"):
        cl.damping("impulse", 0.5)
    with pytest.raises(ConfigError, match="restitution: 0.002 outside"):
        di.build(override(di.DemImpactConfig(), {"restitution": "0.002", "dtype": "float32"}))
    cl.check_restitution("hertz", 0.002, mode="formula")  # the textbook formula covers every e in (0, 1]


@pytest.mark.x64
def test_dt_above_limit_refused():
    setup = di.build(di.DemImpactConfig(test=3))
    tc = setup.meta["oracle"]["contact_time"]
    cfg = override(di.DemImpactConfig(), {"test": "3", "dt": str(0.1 * tc)})
    with pytest.raises(ConfigError, match="critical time step"):
        di.build(cfg)
    with pytest.raises(ConfigError):
        override(di.DemImpactConfig(), {"dt_factor": "0.2"})
    with pytest.raises(ConfigError):
        validate_dem_impact(overrides={"no_such_key": "1"})
    assert math.isclose(di.build(override(di.DemImpactConfig(), {"test": "3", "dt": str(0.04 * tc)})).meta["dt"],
                        0.04 * tc)
