"""``jaxsph validate`` on the measured-reference cases (dam_break_height, buchner_pressure, lobovsky_pressure): one
coarse run each through ``jaxsph.cli.main`` (module fixture), the keys, that the
metric is scored against the reference data (perturbed references move it as the formulas say), that ``passed``
is the comparison with issue 19's targets, and which cases ``validate all`` runs."""

import contextlib
import io
import json

import numpy as np
import pytest

from jaxsph import cli
from jaxsph.apps import measured as M
from jaxsph.apps import validate as v

# a/8 and H/8 (a fifth coarser than the quick study's coarsest) at the largest allowed CFL number: the runs are
# there to test the pipeline, not the engine's accuracy (``validate all`` and the convergence study do that)
TINY = {"dam_break_height": M.MM_A / 8, "buchner_pressure": M.BUCHNER_H / 8, "lobovsky_pressure": M.LOBOVSKY_H / 8}
COMMON = ("case", "metric", "error", "tolerance", "passed", "n_particles", "n_steps", "wall_time_s", "compile_time_s")
PRESSURE_KEYS = ("criteria", "failed", "dp", "peak", "peak_measured", "peak_error", "peak_tolerance", "arrival_T",
                 "arrival_T_measured", "arrival_error", "arrival_tolerance", "filter", "probe", "reference", "series")


def _cli_json(*argv):
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = cli.main([str(a) for a in argv])
    assert code in (0, None, 1), buf.getvalue()
    return json.loads(buf.getvalue())


# one run per case, made when a test first asks for it; the Lobovsky run is marked slow (the three runs together
# take about 35 CPU-s, over the default suite's budget; Lobovsky shares every line of code with Buchner but the
# setup, and its reference is scored below without a run)
RUN_CASES = ["dam_break_height", "buchner_pressure", pytest.param("lobovsky_pressure", marks=pytest.mark.slow)]


@pytest.fixture(scope="module")
def runs():
    cache = {}

    def get(name):
        if name not in cache:
            cache[name] = _cli_json("validate", name, "--json", "--set", f"dp={TINY[name]!r}", "--set", "cfl=0.4")
        return cache[name]
    return get


@pytest.mark.parametrize("name", RUN_CASES)
def test_keys_and_the_spacing_set(runs, name):
    r = runs(name)
    assert r["case"] == name and all(k in r for k in COMMON), sorted(r)
    assert r["dp"] == pytest.approx(TINY[name]) and r["n_particles"] > 100 and r["n_steps"] > 100
    assert np.isfinite(r["error"]) and r["error"] > 0
    if name == "dam_break_height":
        assert r["tolerance"] == 0.05 and r["reference"] == M.HEIGHT_REFERENCE
        assert r["probe"]["band_width_dp"] == M.BAND and len(r["series"]["tau"]) == len(r["series"]["H"]) > 100
    else:
        assert all(k in r for k in PRESSURE_KEYS), sorted(r)
        assert (r["tolerance"], r["peak_tolerance"], r["arrival_tolerance"]) == (0.20, 0.15, 0.03)  # issue 19's targets
        assert r["filter"] == {"kind": "centred moving average", "width_T": 0.1}
        assert r["probe"]["method"] == "shepard" and r["probe"]["point_m"][1] == M.PRESSURE_SETUPS[name][3]


@pytest.mark.parametrize("name", RUN_CASES)
def test_passed_is_the_comparison_with_the_targets(runs, name):
    r = runs(name)
    if name == "dam_break_height":
        want = {"rms": r["error"] <= 0.05}
    else:
        assert r["peak_error"] == pytest.approx((r["peak"] - r["peak_measured"]) / r["peak_measured"])
        assert r["arrival_error"] == pytest.approx((r["arrival_T"] - r["arrival_T_measured"]) / r["arrival_T_measured"])
        want = {"rms": r["error"] <= 0.20, "peak": abs(r["peak_error"]) <= 0.15,
                "arrival": abs(r["arrival_error"]) <= 0.03}
    assert r["criteria"] == want
    assert r["passed"] == all(want.values()) and r["failed"] == [k for k, ok in want.items() if not ok]


@pytest.mark.parametrize("name", ["buchner_pressure", "lobovsky_pressure"])
def test_pressure_metric_is_scored_against_the_measured_record(name):
    Tr, Pr = M.pressure_reference(name)
    assert Tr.max() <= M.PRESSURE_T_END and np.all(np.diff(Tr) >= 0)
    # a record with one sample per time (Lobovsky's digitised rise repeats T = 2.435) scored against itself
    _, first = np.unique(Tr, return_index=True)
    Tr, Pr = Tr[first], Pr[first]
    exact = M.pressure_scores(Tr, Pr, Tr, Pr)
    assert exact["error"] == 0.0 and exact["peak_error"] == 0.0 and exact["arrival_error"] == 0.0
    assert M.pressure_criteria(exact) == {"rms": True, "peak": True, "arrival": True}
    scaled = M.pressure_scores(Tr, 1.2 * Pr, Tr, Pr)  # 20 % too high everywhere
    assert scaled["peak_error"] == pytest.approx(0.2)
    assert scaled["error"] == pytest.approx(0.2 * np.sqrt(np.mean(Pr ** 2)) / Pr.max())
    assert not M.pressure_criteria(scaled)["peak"]
    late = M.pressure_scores(1.05 * Tr, Pr, Tr, Pr)  # the same record 5 % later
    assert late["arrival_error"] == pytest.approx(0.05) and not M.pressure_criteria(late)["arrival"]


@pytest.mark.parametrize("name", RUN_CASES[1:])
def test_reported_pressure_scores_come_from_the_run_and_the_record(runs, name):
    Tr, Pr = M.pressure_reference(name)
    r = runs(name)
    assert r["peak_measured"] == pytest.approx(M.first_peak(Tr, Pr, M.arrival(Tr, Pr)))
    assert r["arrival_T_measured"] == pytest.approx(M.arrival(Tr, Pr))
    s = r["series"]  # the filtered simulated signal, subsampled: scored again it gives the reported RMS
    again = M.pressure_scores(np.asarray(s["T"]), np.asarray(s["P"]), Tr, Pr)
    assert again["error"] == pytest.approx(r["error"], rel=0.03)


def test_height_metric_is_scored_against_table_6(runs):
    ref = M.reference_csv(M.HEIGHT_REFERENCE)
    assert M.height_error(ref["tau"], ref["H"]) == 0.0
    assert M.height_error(ref["tau"], 1.1 * ref["H"]) == pytest.approx(0.1)
    r = runs("dam_break_height")
    again = M.height_error(np.asarray(r["series"]["tau"]), np.asarray(r["series"]["H"]))
    assert again == pytest.approx(r["error"], rel=0.03)


def test_validate_all_leaves_out_the_slow_cases_unless_asked(monkeypatch, capsys):
    def fake(name, ok):
        return lambda overrides=None, progress=False: dict(case=name, error=0.0, tolerance=1.0, passed=ok)
    monkeypatch.setattr(v, "CASES", {"hydrostatic": fake("hydrostatic", True), "buchner_pressure":
                                     fake("buchner_pressure", False), "spheric2": fake("spheric2", True)})
    monkeypatch.setattr(cli, "validate_dem_impact", lambda overrides=None: dict(case="dem_impact", passed=True))
    monkeypatch.setattr(cli, "validate_dem_chung_ooi", lambda: dict(case="dem_chung_ooi", passed=True))
    monkeypatch.setattr(cli, "enable_x64", lambda: None)
    cli.main(["validate", "all", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert [c["case"] for c in out["cases"]] == ["hydrostatic", "buchner_pressure", "dem_impact", "dem_chung_ooi"]
    assert out["skipped"] == ["spheric2"] and out["failed"] == ["buchner_pressure"] and out["passed"] is False
    assert out["command"] == "jaxsph validate all --json" and out["git_commit"] and out["cpu_model"]
    cli.main(["validate", "all", "--include-slow", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert "spheric2" in [c["case"] for c in out["cases"]] and out["skipped"] == []
    assert cli.main(["validate", "buchner_pressure", "--include-slow"]) == 2
    assert "--include-slow" in capsys.readouterr().err


@pytest.mark.parametrize("name", list(TINY))
def test_bad_spacing_is_refused_naming_dp(name, capsys):
    assert cli.main(["validate", name, "--set", "dp=-1"]) == 2
    err = capsys.readouterr().err
    assert "dp" in err and len([ln for ln in err.splitlines() if ln.strip()]) == 1
