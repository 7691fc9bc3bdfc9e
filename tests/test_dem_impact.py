"""Chung & Ooi impact tests against the Hertz oracle (float64), restitution per input e, time-step refusal."""

import jax

jax.config.update("jax_enable_x64", True)

import math  # noqa: E402

import pytest  # noqa: E402

from jaxsph.config import ConfigError, override  # noqa: E402
from jaxsph.dem import contact as cl  # noqa: E402
from jaxsph.apps.dem_validate import validate_dem_impact  # noqa: E402
from jaxsph.scenes import dem_impact as di  # noqa: E402

ORACLE = {1: (274.1e-6, 10.70e3, 40.34e-6), 2: (49.74e-6, 11.37e3, 732e-6), 3: (8.09e-6, 615.0, 6.11e-6)}


@pytest.mark.parametrize("test", [1, 2, 3])
def test_oracle_formulas_match_readme(test):
    d, f, t = di.oracle(di.DemImpactConfig(test=test))
    rd, rf, rt = ORACLE[test]
    assert abs(d / rd - 1) < 2e-3 and abs(f / rf - 1) < 2e-3 and abs(t / rt - 1) < 2e-3


@pytest.fixture(scope="module")
def report3():
    return validate_dem_impact(overrides={"test": "3"})


def test_hertz_peak_overlap_force_duration(report3):
    r = report3
    assert r["delta_max"]["rel_error"] < 0.01
    assert r["force_max"]["rel_error"] < 0.01
    assert r["contact_time"]["rel_error"] < 0.02
    assert abs(r["delta_max"]["hertz"] / ORACLE[3][0] - 1) < 2e-3


def test_measured_restitution_equals_input(report3):
    for row in report3["restitution"]:
        assert row["rel_error"] < 0.01, row
    assert report3["passed"]


def test_two_sphere_2d_and_formula_convention():
    r = validate_dem_impact(overrides={"test": "1", "dim": "2", "damping": "formula"})
    assert r["delta_max"]["rel_error"] < 0.01 and r["contact_time"]["rel_error"] < 0.02
    e02 = r["restitution"][0]
    # clipped textbook Tsuji damping: 0.2 measures about 0.33 (reference README)
    assert 0.31 < e02["measured"] < 0.34
    assert not r["passed"]


def test_calibration_table_inverts():
    for law in ("hertz", "linear"):
        for e in (0.1, 0.3, 0.7, 0.95):
            c = float(cl.damping(law, jax.numpy.asarray(e)))
            assert abs(cl.measured_restitution(law, c) / e - 1) < 2e-3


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
