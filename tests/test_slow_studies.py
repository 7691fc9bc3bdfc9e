"""Long runs, on request only: ``python -m pytest -m slow``."""

import math

import pytest


@pytest.mark.slow
def test_paper_resolution_waterfall_main_job(tmp_path):
    from jaxsph.apps.waterfall_study import run_waterfall
    s = run_waterfall({}, tmp_path, progress=True)
    assert "failed" not in s or not s["failed"], s.get("failed")
    assert math.isfinite(s["E_mean"]) and s["max_wall_crossings"] == 0
    # inflow feed: 7 284 fluid rows (4 232 of them the parked reserve at t = 0), 47 611 steps
    assert s["n_fluid"] == 7284 and s["n_steps"] > 45_000
    assert s["E_in_end"] > 0 and s["E_dissipated_end"] > 0 and s["flags_seen"] == "none"


@pytest.mark.slow
def test_fine_dam_break_front():
    from jaxsph.apps.validate import validate_dam_break
    r = validate_dam_break({"dp": str(0.05715 / 50)})
    assert r["error"] < 0.10, r
