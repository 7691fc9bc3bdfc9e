"""The convergence study's pieces: observed orders, the pressure filter and arrival, the weakly compressible
hydrostatic reference (against its ODE), and the study's JSON at a tiny size."""

import json
import math

import numpy as np
import pytest

from jaxsph.apps import convergence as C
from jaxsph.apps import measured as M
from jaxsph.config import override
from jaxsph.scenes import hydrostatic


def test_observed_order_is_log2_of_successive_error_ratios():
    assert C.observed_orders([0.04, 0.01, 0.005]) == pytest.approx([2.0, 1.0])
    assert C.observed_orders([0.01, 0.0, 0.001]) == [None, None]  # a zero error has no order
    assert C.observed_orders([0.01, float("nan")]) == [None]


def test_moving_average_arrival_and_first_peak():
    t = np.arange(0.0, 10.0, 0.01)
    np.testing.assert_allclose(M.moving_average(t, np.full_like(t, 3.0), 0.1), 3.0)  # edges renormalised
    p = np.where(t >= 2.0, 1.0, 0.0) + np.where((t >= 2.2) & (t < 2.3), 1.0, 0.0)
    f = M.moving_average(t, p, 0.1)
    assert M.arrival(t, p) == pytest.approx(2.0)
    assert abs(M.arrival(t, f) - 2.0) <= 0.05  # a centred window moves a step by at most half its width
    assert M.first_peak(t, p, 2.0) == pytest.approx(2.0)
    assert M.first_peak(t, f, M.arrival(t, f)) == pytest.approx(2.0)  # the 0.1-wide bump survives a 0.1 filter


@pytest.mark.parametrize("eos_kind", ["tait", "linear"])
def test_compressible_hydrostatic_profile_solves_dp_dy_equal_minus_rho_g(eos_kind):
    cfg = override(hydrostatic.HydrostaticConfig(), {"eos": eos_kind, "p_atm": "5000", "c0_factor": "3"})
    s = hydrostatic.build(cfg)
    p, H = s.params, 0.3
    g, rho0 = float(p.g), float(p.rho0)  # the float32 parameters as the scene holds them
    D = hydrostatic.compressible_depth(eos_kind, p, H)
    assert 0.97 * H < D < 0.985 * H  # compressed by about g H / (2 c0^2) = 2.8 % at c0 = 3 sqrt(2 g H)
    y = np.linspace(0.0, D, 2001)
    P = hydrostatic.compressible_pressure(eos_kind, p, H, y)
    assert P[-1] == pytest.approx(5000.0, abs=1e-6)  # the free surface at P_atm
    assert P[0] == pytest.approx(5000.0 + rho0 * g * H, rel=1e-9)  # the floor carries the weight
    from jaxsph import eos
    exact = p._replace(**{k: float(v) for k, v in p._asdict().items()})
    rho = np.asarray(eos.density(eos_kind, P, exact), float)
    dPdy = np.gradient(P, y)
    np.testing.assert_allclose(dPdy[1:-1], -rho[1:-1] * g, rtol=1e-5)
    # the incompressible profile is off by about g H / (2 c0^2) of rho0 g H (here 2.8 %)
    inc = 5000.0 + rho0 * g * (H - y)
    gap = np.max(np.abs(P - inc)) / (rho0 * g * H)
    assert gap == pytest.approx(g * H / (2 * float(p.c0) ** 2), rel=0.2)


def test_quick_study_json_and_plots_at_a_tiny_size(tmp_path):
    res = C.convergence(quick=True, cases=["hydrostatic"], overrides={"t_end": "0.05"}, out_dir=tmp_path,
                        log=lambda m: None)
    case = res["cases"]["hydrostatic"]
    assert set(res["cases"]) == {"hydrostatic"} and case["metric"].startswith("max |P - P_ref(y)|")
    rows = case["rows"]
    assert [r["dp"] for r in rows] == pytest.approx([0.03, 0.015, 0.0075])
    for r in rows:
        assert {"dp", "error", "wall_time_s", "n_particles", "n_steps"} <= set(r) and r["error"] < 0.02
    assert rows[2]["n_particles"] > 3 * rows[0]["n_particles"] and rows[2]["n_steps"] > rows[0]["n_steps"]
    assert case["observed_order"] == pytest.approx([math.log2(rows[0]["error"] / rows[1]["error"]),
                                                    math.log2(rows[1]["error"] / rows[2]["error"])])
    saved = json.loads((tmp_path / "convergence_quick.json").read_text())
    assert saved["cases"]["hydrostatic"]["rows"][0]["dp"] == pytest.approx(0.03) and "cpu_model" in saved
    assert (tmp_path / "convergence_quick_hydrostatic.png").stat().st_size > 1000
    assert set(C.CASE_NAMES) == {"hydrostatic", "poiseuille", "dam_break_front", "dam_break_height",
                                 "buchner_pressure", "lobovsky_pressure"}


@pytest.mark.slow
def test_full_study_poiseuille_converges_and_the_dam_break_front_self_converges(tmp_path):
    """The full study (about 40 minutes on 2 cores): the targets it meets.  Poiseuille at L/40 within 0.3 % of
    the series, converging at order 1.5 (measured 1.67 and 1.51 on the AMD EPYC machine; 1.45 allows for
    another CPU's rounding); the dam-break front's difference between successive resolutions falls; every case
    has three rows."""
    res = C.convergence(quick=False, out_dir=tmp_path, log=lambda m: None)
    for name in C.CASE_NAMES:
        assert len(res["cases"][name]["rows"]) == 3, name
    po = res["cases"]["poiseuille"]
    assert po["rows"][-1]["error"] <= 0.003 and all(p >= 1.45 for p in po["observed_order"]), po
    fr = res["cases"]["dam_break_front"]["rows"]
    assert fr[2]["self_difference"] < fr[1]["self_difference"], fr
