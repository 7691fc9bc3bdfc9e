"""The benchmark pieces run and report their fields (figures are printed by `jaxsph bench`, never asserted)."""

from jaxsph.apps.bench import bench_batched, bench_grad, bench_sph_3d


def test_sph_3d_bench_reports_a_rate_without_overflow():
    r = bench_sph_3d(1_000, steps=3)
    assert r["n_particles"] == 1_000 and not r["overflow"]
    assert r["particle_steps_per_s"] > 0 and r["neighbor_capacity"] >= 60  # ~100 neighbours in 3-D at 2.9 dp


def test_grad_bench_forward_and_reverse_agree_on_the_setup():
    rows = [bench_grad(300, steps=5, gradient=g) for g in ("reverse", "forward")]
    assert [r["gradient"] for r in rows] == ["reverse", "forward"]
    assert rows[1]["remat"] == "none" and all(r["grad_over_forward"] > 0 for r in rows)


def test_batched_bench_reports_per_member_time_and_ratio():
    rows = bench_batched(300, (1, 2), steps=5)
    assert [r["batch"] for r in rows] == [1, 2]
    assert all(r["time_per_member_s"] > 0 and r["ratio_over_b_singles"] > 0 for r in rows)
