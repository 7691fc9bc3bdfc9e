"""Drop on a floor: rebound against the continuous model (the contact ODE with gravity, ``rebound_oracle``) over the
whole accepted range e in [0.01, 1], d(rebound)/de by AD against the oracle's derivative and finite differences
(one vmapped batch)."""

import numpy as np
import pytest

from jaxsph.apps.dem_validate import sweep_dem_bounce
from jaxsph.config import ConfigError, override
from jaxsph.scenes import dem_bounce as db

pytestmark = pytest.mark.x64  # float64 throughout (tests/conftest.py)

ES = [0.01, 0.05, 0.1, 0.3, 0.6, 0.9, 1.0]


@pytest.fixture(scope="module")
def hertz():
    return sweep_dem_bounce(ES, {"contact_law": "hertz"})


def test_rebound_ratio_matches_the_continuous_model(hertz):
    """Within 2 % of the oracle at every e (measured worst 0.8 % at e = 0.01 over eight contact-onset phases);
    the oracle is e^2 within 0.1 % for e >= 0.3 and lower at small e, where gravity acts through a contact that
    outlasts a good part of the rebound."""
    r = hertz
    assert r["in_flight_at_end"] and r["flags"] == 0
    ratio, exp, e2 = (np.array(r[k]) for k in ("rebound_ratio", "expected", "e_squared"))
    assert np.all(np.abs(ratio / exp - 1) < 0.02), ratio / exp
    assert np.all(np.abs(exp / e2 - 1)[np.array(ES) >= 0.3] < 1e-3)
    assert 0.75 < exp[0] / e2[0] < 0.8 and 0.98 < exp[1] / e2[1] < 0.99  # -22 % at 0.01, -1.7 % at 0.05


def test_oracle_without_gravity_is_e_squared():
    cfg = override(db.DemBounceConfig(), {"g": "1e-6"})  # contact time / rebound time -> 0
    for e in (0.05, 0.5):
        assert abs(db.rebound_oracle(cfg, e) / e ** 2 - 1) < 2e-3


def test_ad_gradient_matches_exact_hertz(hertz):
    sel = np.array(ES) < 1.0  # e + h beyond 1 is clamped by the calibration: no central difference at e = 1
    ad, ex, fd = (np.array(hertz[k])[sel] for k in ("d_rebound_d_e_autodiff", "d_rebound_d_e_exact",
                                                      "d_rebound_d_e_fd"))
    assert np.all(np.abs(ad / ex - 1) < 0.05), ad / ex
    assert np.all(np.abs(ad / fd - 1) < 0.02), ad / fd


def test_restitution_outside_the_accepted_range_refused():
    with pytest.raises(ConfigError, match="restitution"):
        sweep_dem_bounce([0.005])


def test_impulse_law_exact():
    r = sweep_dem_bounce([0.2, 0.6], {"contact_law": "impulse"})
    assert np.allclose(r["rebound_ratio"], r["expected"], rtol=2e-3)
    assert np.allclose(r["d_rebound_d_e_autodiff"], r["d_rebound_d_e_exact"], rtol=2e-3)


def test_formula_damping_overshoots():
    r = sweep_dem_bounce([0.3], {"contact_law": "linear", "damping": "formula"})
    assert r["rebound_ratio"][0] > 1.3 * r["e_squared"][0]  # clipping raises the measured e above the input
    assert abs(r["rebound_ratio"][0] / r["expected"][0] - 1) < 0.02  # the oracle solves the same clipped law
