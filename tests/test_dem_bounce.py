"""Drop on a floor: rebound vs e^2 h0 and d(rebound)/de by AD against the exact 2 e h0 (one vmapped batch)."""

import numpy as np
import pytest

from jaxsph.dem.validate import sweep_dem_bounce

pytestmark = pytest.mark.x64  # float64 throughout (tests/conftest.py)

ES = [0.3, 0.5, 0.7, 0.9]


@pytest.fixture(scope="module")
def hertz():
    return sweep_dem_bounce(ES, {"contact_law": "hertz"})


def test_rebound_ratio(hertz):
    r = hertz
    assert r["in_flight_at_end"] and r["flags"] == 0
    ratio, exp = np.array(r["rebound_ratio"]), np.array(r["expected"])
    assert np.all(np.abs(np.sqrt(ratio / exp) - 1) < 0.03), ratio / exp


def test_ad_gradient_matches_exact_hertz(hertz):
    ad, ex, fd = (np.array(hertz[k]) for k in ("d_rebound_d_e_autodiff", "d_rebound_d_e_exact", "d_rebound_d_e_fd"))
    assert np.all(np.abs(ad / ex - 1) < 0.05), ad / ex
    assert np.all(np.abs(ad / fd - 1) < 0.02), ad / fd


def test_impulse_law_exact():
    r = sweep_dem_bounce([0.2, 0.6], {"contact_law": "impulse"})
    assert np.allclose(r["rebound_ratio"], r["expected"], rtol=2e-3)
    assert np.allclose(r["d_rebound_d_e_autodiff"], r["d_rebound_d_e_exact"], rtol=2e-3)


def test_formula_damping_overshoots():
    r = sweep_dem_bounce([0.3], {"contact_law": "linear", "damping": "formula"})
    assert r["rebound_ratio"][0] > 1.3 * r["expected"][0]  # clipping raises the measured e
