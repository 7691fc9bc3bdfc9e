"""Whole-run gradients (float64): AD against central finite differences through 200 steps of a small dam break
for c0, rho0, alpha and the column height; grad of vmap = vmap of grad; checkpointed = plain gradients;
truncation changes only the gradient, not the values."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsph import gradients as G
from jaxsph import neighbors as nb
from jaxsph.config import override
from jaxsph.scenes import dam_break
from jaxsph.run import Remat, choose_remat, remat_costs, reverse_memory

N_STEPS = 200


@pytest.fixture(scope="module")
def problem():
    """float64 arrays: only for x64-marked tests."""
    cfg = override(dam_break.DamBreakConfig(), {"dp": 0.05715 / 8, "dtype": "float64"})
    s = dam_break.build(cfg)
    observe = dam_break.probe_observer(s, probes=[[0.5 * cfg.dp, 0.2 * s.meta["H"]], [0.5 * s.meta["a"], 0.5 * cfg.dp]])
    nbrs = G.allocate_neighbors(s, 1.5)

    def loss_of_obs(obs, state):
        return jnp.mean(obs["front"]) / s.meta["a"] + jnp.mean(obs["pressure"]) / 1000.0

    theta = {"c0": s.params.c0, "rho0": s.params.rho0, "alpha": s.params.alpha,
             "height": jnp.asarray(s.meta["H"], jnp.float64)}
    return s, observe, nbrs, loss_of_obs, theta


@pytest.mark.x64  # the float64 dam break of `problem` (AD = FD, equalities to 1e-9)
def test_initial_state_matches_scene(problem):
    s, *_ = problem
    st = dam_break.column_state(s, s.params)
    np.testing.assert_allclose(np.asarray(st.pos), np.asarray(s.state0.pos), atol=1e-12)
    np.testing.assert_allclose(np.asarray(st.rho), np.asarray(s.state0.rho), rtol=1e-12)


@pytest.mark.x64  # the float64 dam break of `problem` (AD = FD, equalities to 1e-9)
def test_ad_matches_central_fd(problem):
    s, observe, nbrs, loss_of_obs, theta = problem
    loss = G.make_loss(s, N_STEPS, loss_of_obs, observe, nbrs=nbrs, initial_state=dam_break.column_state_fn(s), with_aux=True)
    f = jax.jit(lambda th: loss(th)[0])
    (val, (obs, health, overflow)), g = jax.jit(jax.value_and_grad(loss, has_aux=True))(theta)
    assert not bool(overflow) and int(health.step) < 0
    assert obs["front"].shape == (N_STEPS,)
    # the front moved and the pressure probe saw the column: the gradients are not trivially zero
    assert float(obs["front"][-1]) > float(obs["front"][0])
    for k in ("c0", "rho0", "alpha", "height"):
        fd = G.central_fd(f, theta, k, 1e-5)
        rel = abs(float(g[k]) - fd) / abs(fd)
        assert rel < 1e-4, (k, float(g[k]), fd, rel)
    # forward-mode agrees with reverse mode (jvp along c0)
    tangent = {k: jnp.zeros_like(v) for k, v in theta.items()}
    tangent["c0"] = jnp.ones_like(theta["c0"])
    _, dv = jax.jit(lambda th, t: jax.jvp(f, (th,), (t,)))(theta, tangent)
    assert abs(float(dv) - float(g["c0"])) <= 1e-8 * abs(float(g["c0"]))
    # G.value_and_grad in forward mode (4 tangents in one vmap, the primal once) = reverse mode, aux included
    loss_fwd = G.make_loss(s, N_STEPS, loss_of_obs, observe, nbrs=nbrs, initial_state=dam_break.column_state_fn(s), remat="none", with_aux=True)
    (vf, (obs_f, health_f, _)), gf = jax.jit(G.value_and_grad(loss_fwd, mode="forward", has_aux=True))(theta)
    assert G.gradient_mode("auto", 2) == "forward" and G.gradient_mode("auto", len(theta)) == "reverse"
    assert G.gradient_mode("auto", 4, 416) == "forward" and G.gradient_mode("auto", 5, 416) == "reverse"
    assert G.gradient_mode("auto", 3, 3056) == "reverse" and G.gradient_mode("auto", 2, 3056) == "forward"
    assert float(vf) == pytest.approx(float(val), rel=1e-12) and int(health_f.step) < 0
    np.testing.assert_allclose(np.asarray(obs_f["front"]), np.asarray(obs["front"]), rtol=1e-12)
    for k in theta:
        assert float(gf[k]) == pytest.approx(float(g[k]), rel=1e-8), k


@pytest.mark.x64  # the float64 dam break of `problem` (AD = FD, equalities to 1e-9)
def test_checkpointed_equal_plain_and_truncation(problem):
    s, observe, nbrs, loss_of_obs, theta = problem
    th = {"c0": theta["c0"], "alpha": theta["alpha"]}
    grads = {}
    # "auto" with a 20 MB budget cannot store every step's residuals (about 1 GB here): it picks step or nested.
    # "nested" runs 14 chunks of 14 steps and the 4 left over (the remainder path, shared with "block"); "block" 25
    # blocks of 8 (a chunk of 7 compiles the remainder once more: 26 against 15 CPU s)
    for cp, chunk, budget in (("none", None, None), ("step", None, None), ("nested", None, None), ("block", 8, None),
                              ("auto", None, 0.02)):
        loss = G.make_loss(s, N_STEPS, loss_of_obs, observe, nbrs=nbrs, initial_state=dam_break.column_state_fn(s),
                           remat=Remat(policy=cp, chunk=chunk, memory_budget_gb=budget))
        v, g = jax.jit(jax.value_and_grad(loss))(th)
        grads[cp] = (float(v), {k: float(x) for k, x in g.items()})
    assert choose_remat(s.model, s.params, s.state0, s.consts, nbrs, N_STEPS, observe, 0.02)[0] != "none"
    for cp in ("step", "nested", "block", "auto"):
        assert grads[cp][0] == pytest.approx(grads["none"][0], rel=1e-12)
        for k in th:
            assert grads[cp][1][k] == pytest.approx(grads["none"][1][k], rel=1e-9), (cp, k)
    # truncated backward pass: same value, different (finite) gradient; "auto" resolved once for the horizon
    gt = {}
    for cp in ("none", "auto"):
        loss_t = G.make_loss(s, N_STEPS, loss_of_obs, observe, nbrs=nbrs, initial_state=dam_break.column_state_fn(s), truncate=50,
                             remat=Remat(policy=cp, memory_budget_gb=0.02))
        v, g = jax.jit(jax.value_and_grad(loss_t))(th)
        assert float(v) == pytest.approx(grads["none"][0], rel=1e-12)
        assert all(np.isfinite(float(x)) for x in g.values())
        assert float(g["c0"]) != pytest.approx(grads["none"][1]["c0"], rel=1e-6)
        gt[cp] = g
    for k in th:
        assert float(gt["auto"][k]) == pytest.approx(float(gt["none"][k]), rel=1e-9)


def _count_in_scans(jaxpr, primitive, reverse=None, inside=False):
    """Number of ``primitive`` equations inside ``scan`` bodies of a jaxpr (recursively); ``reverse=True``:
    only inside reversed scans (the backward pass of a scan is one)."""
    n = 0
    for eqn in jaxpr.eqns:
        if eqn.primitive.name == primitive and inside:
            n += 1
        here = eqn.primitive.name == "scan" and (reverse is None or eqn.params["reverse"] == reverse)
        for sub in jax.core.jaxprs_in_params(eqn.params):
            n += _count_in_scans(sub, primitive, reverse, inside or here)
    return n


@pytest.mark.x64  # the float64 dam break of `problem` (AD = FD, equalities to 1e-9)
def test_per_step_checkpointing_does_not_recompute_the_neighbour_update(problem):
    """With remat="step" only the physics step is rematerialised: the neighbour update (a cond whose
    rebuild branch sorts the particles into cells) is in the forward scan alone, not in the backward scan;
    rematerialising the whole step (the layout before) puts it in both."""
    s, observe, nbrs, loss_of_obs, theta = problem
    th = {"c0": theta["c0"], "alpha": theta["alpha"]}
    loss = G.make_loss(s, 5, loss_of_obs, observe, nbrs=nbrs, initial_state=dam_break.column_state_fn(s), remat="step")
    jaxpr = jax.make_jaxpr(jax.value_and_grad(loss))(th).jaxpr
    assert _count_in_scans(jaxpr, "sort", reverse=False) >= 1
    assert _count_in_scans(jaxpr, "sort", reverse=True) == 0
    import jaxsph.run.pure as R

    def whole_step_remat(model, params, consts, observe_, fatal, compact=False):  # the whole step rematerialised
        return jax.checkpoint(R.body_fn(model, params, consts, observe_, fatal, compact=compact), prevent_cse=False)

    remat_body, R.remat_body_fn = R.remat_body_fn, whole_step_remat
    try:
        jaxpr = jax.make_jaxpr(jax.value_and_grad(loss))(th).jaxpr
        assert _count_in_scans(jaxpr, "sort", reverse=True) >= 1
    finally:
        R.remat_body_fn = remat_body


@pytest.mark.x64  # the float64 dam break of `problem` (AD = FD, equalities to 1e-9)
def test_grad_of_vmap_equals_vmap_of_grad(problem):
    s, observe, nbrs, loss_of_obs, theta = problem
    n = 100  # the vmapped gradient is the costly compile; the identity does not depend on the horizon
    loss = G.make_loss(s, n, loss_of_obs, observe, nbrs=nbrs, initial_state=dam_break.column_state_fn(s))
    batch = {"c0": theta["c0"] * jnp.array([1.0, 1.1]), "alpha": theta["alpha"] * jnp.array([1.0, 2.0]),
             "height": theta["height"] * jnp.array([1.0, 0.98])}
    g_of_vmap = jax.jit(jax.grad(lambda b: jnp.sum(jax.vmap(loss)(b))))(batch)
    vmap_of_g = jax.jit(jax.vmap(jax.grad(loss)))(batch)
    for k in batch:
        np.testing.assert_allclose(np.asarray(g_of_vmap[k]), np.asarray(vmap_of_g[k]), rtol=1e-10)
    # and each member equals its own unbatched gradient
    g1 = jax.jit(jax.grad(loss))({k: v[1] for k, v in batch.items()})
    for k in batch:
        assert float(vmap_of_g[k][1]) == pytest.approx(float(g1[k]), rel=1e-9)


def test_windowed_mse():
    a = jnp.arange(8.0)
    b = jnp.zeros(8)
    assert float(G.windowed_mse(a, b)) == pytest.approx(float(jnp.mean(a * a)))
    assert float(G.windowed_mse(a, b, 4)) == pytest.approx(0.5 * (np.mean(np.arange(4.0) ** 2)
                                                                   + np.mean(np.arange(4.0, 8.0) ** 2)))


@pytest.mark.x64  # the float64 dam break of `problem` (AD = FD, equalities to 1e-9)
def test_auto_checkpoint_picks_the_fastest_option_that_fits(problem):
    s, observe, nbrs, _, _ = problem
    carry, step = reverse_memory(s.model, s.params, s.state0, s.consts, nbrs, observe)
    assert 0 < carry < step  # a step saves more than the state it starts from
    costs = remat_costs(N_STEPS, carry, step)
    assert costs["none"]["bytes"] == N_STEPS * step
    assert costs["nested"]["bytes"] < costs["block"]["bytes"] <= costs["step"]["bytes"] < costs["none"]["bytes"]
    gb = 2.0 ** 30

    def pick(budget_bytes):
        return choose_remat(s.model, s.params, s.state0, s.consts, nbrs, N_STEPS, observe, budget_bytes / gb)[0]
    assert pick(costs["none"]["bytes"]) == "none"
    assert pick(costs["none"]["bytes"] - 1) == "step"
    assert pick(costs["step"]["bytes"] - 1) == "nested"


@pytest.mark.x64  # the float64 dam break of `problem` (AD = FD, equalities to 1e-9)
def test_an_overflowed_list_gives_a_nan_loss_not_a_wrong_one(problem):
    """A list too small for the run drops neighbours: without aux the loss and its gradient are NaN; with aux the
    flag is set."""
    s, observe, _, loss_of_obs, theta = problem
    small = nb.allocate(nb.make(s.model.spec), s.state0.pos, s.model.spec, capacity=6)
    loss = G.make_loss(s, 20, loss_of_obs, observe, nbrs=small, initial_state=dam_break.column_state_fn(s))
    assert np.isnan(float(jax.jit(loss)(theta)))
    g = jax.jit(jax.grad(loss))(theta)
    assert all(np.isnan(float(v)) for v in g.values()), g
    val, (_, _, overflow) = jax.jit(G.make_loss(s, 20, loss_of_obs, observe, nbrs=small, initial_state=dam_break.column_state_fn(s),
                                          with_aux=True))(theta)
    assert bool(overflow) and np.isfinite(float(val))
    fits = G.make_loss(s, 20, loss_of_obs, observe, nbrs=G.allocate_neighbors(s, 1.5),
                        initial_state=dam_break.column_state_fn(s))
    assert np.isfinite(float(jax.jit(fits)(theta)))
