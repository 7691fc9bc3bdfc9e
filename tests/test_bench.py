"""The benchmark pieces run and report their fields (figures are printed by `jaxsph bench`, never asserted)."""

from jaxsph.apps.bench import bench_batched, bench_grad, bench_sph_3d, without_bodies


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



def test_coupled_bench_compares_the_same_scene_without_its_bodies():
    """The ``coupled`` row's baseline (``without_bodies``): the debris dam break with its block's particles and
    the coupling removed, the fluid and walls unchanged (the row's timing itself runs in ``jaxsph bench``)."""
    from jaxsph.scenes import dam_break_debris as dbd
    setup = dbd.build(dbd.DamBreakDebrisConfig(dp=0.025, n_blocks=1))
    model, state, consts = without_bodies(setup)
    n_f, n_b = setup.meta["n_fluid"], setup.meta["n_body_particles"]
    assert n_b == 4 and state.pos.shape[0] == setup.state0.pos.shape[0] - n_b  # a 5 cm block at 2.5 cm: 2 x 2
    assert model.physics.bodies is None and consts.bodies is None and state.bodies is None
    assert (state.pos[:n_f] == setup.state0.pos[:n_f]).all() and (state.pos[n_f:] == setup.state0.pos[n_f + n_b:]).all()
    assert int(consts.is_fluid.sum()) == n_f
