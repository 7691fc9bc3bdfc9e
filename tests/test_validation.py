"""The validation cases of issue 2 at the resolutions the default suite runs (tolerances as in the issue)."""

from jaxsph.apps import measured, validate


def test_hydrostatic_pressure_within_2_percent():
    r = validate.validate_hydrostatic()
    assert r["error"] < 0.02 and r["v_max"] < r["v_max_tolerance"], r
    assert r["passed"]
    # the floor's pressure after 1 s at rest (dp = H / 15): the Adami extrapolation to the floor reads it within
    # 0.3 % of rho0 g H (measured 0.09 %, the fluid's own profile error is 0.14 %), the first-order one within
    # 0.5 % (0.16 %); the Shepard average of the fluid within 2h reads about 1 dp up (4.3 % low)
    floor = r["error_bottom_wall_by_probe"]
    assert floor["wall"] < 0.003 and floor["linear"] < 0.005 and floor["shepard"] > 0.02, floor


def test_dam_break_front_against_martin_moyce():
    r = validate.validate_dam_break()
    assert r["error"] < 0.10 and 0.0 <= r["time_shift_T"] <= 0.2, r


def test_poiseuille_against_series_solution():
    r = validate.validate_poiseuille()
    assert r["error"] < 0.02, r


def test_reference_reader():
    ref = measured.reference_csv("martin_moyce_1952_table2_n2_2_front.csv")
    assert ref["T"][0] == 0.0 and ref["Z"][0] == 1.0 and len(ref["T"]) > 10
