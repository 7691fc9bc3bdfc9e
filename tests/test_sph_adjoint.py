"""The hand-written VJP of the SPH step (sph/adjoint.py) equals jax AD's, in float64, for the state and every
parameter, on a dam break that has moved (walls engaged) for three sets of terms; physics it does not cover
gets none; forward mode still works with the options that use it."""

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import pytest  # noqa: E402

from jaxsph import gradients as G  # noqa: E402
from jaxsph.config import override  # noqa: E402
from jaxsph.run import rollout  # noqa: E402
from jaxsph.scenes import dam_break  # noqa: E402

CASES = {
    "default (Tait, artificial viscosity, diffusion, cubic)": {},
    "linear EOS, no diffusion, Wendland": {"eos": "linear", "density_diffusion": False, "kernel": "wendland_c2"},
    "no viscosity, quintic": {"viscosity": "none", "kernel": "quintic"},
}


def _moved(over):
    cfg = override(dam_break.DamBreakConfig(), {"dp": 0.05715 / 8, "dtype": "float64", **over})
    s = dam_break.build(cfg)
    nbrs = G.allocate_neighbors(s, 1.5)
    state, _, _, nbrs = jax.jit(lambda st: rollout(s.model, s.params, st, s.consts, nbrs, 300))(s.state0)
    return s, state, nbrs.update(state.pos)


@pytest.mark.parametrize("over", list(CASES.values()), ids=list(CASES))
def test_hand_vjp_equals_ad(over):
    s, state, nbrs = _moved(over)
    m = s.model
    assert m.step_vjp is not None
    # every parameter away from its default, so that no term vanishes (p_atm, delta, gamma)
    p = s.params._replace(alpha=0.05, delta=0.1, gamma=7.0, p_atm=50.0)
    p = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float64), p)
    k = jax.random.split(jax.random.PRNGKey(0), 3)
    ct = state._replace(pos=jax.random.normal(k[0], state.pos.shape), vel=jax.random.normal(k[1], state.vel.shape),
                        rho=jax.random.normal(k[2], state.rho.shape))

    def vjp_of(step):
        return jax.jit(lambda st, q, c: jax.vjp(lambda a, b: step(a, nbrs, b, s.consts), st, q)[1](c))(state, p, ct)

    (sa, pa), (sh, ph) = vjp_of(m.step), vjp_of(m.step_vjp)
    assert float(jnp.max(jnp.abs(state.vel))) > 0.3  # the column has collapsed onto the floor
    for name in ("pos", "vel", "rho"):
        a, b = getattr(sa, name), getattr(sh, name)
        assert float(jnp.max(jnp.abs(a - b))) <= 1e-11 * float(jnp.max(jnp.abs(a))), name
    for name in p._fields:
        a, b = float(getattr(pa, name)), float(getattr(ph, name))
        assert b == pytest.approx(a, rel=1e-9, abs=1e-300), name
    # the primal is the plain step's
    y1 = jax.jit(lambda st: m.step(st, nbrs, p, s.consts))(state)
    y2 = jax.jit(lambda st: m.step_vjp(st, nbrs, p, s.consts))(state)
    for a, b in zip(jax.tree_util.tree_leaves(y1), jax.tree_util.tree_leaves(y2)):
        assert bool(jnp.all(a == b))


def test_uncovered_physics_has_no_hand_vjp():
    for over in ({"xsph": True}, {"viscosity": "laminar"}, {"wall": "repulsive"}):
        cfg = override(dam_break.DamBreakConfig(), {"dp": 0.05715 / 4, **over})
        assert dam_break.build(cfg).model.step_vjp is None, over


def test_forward_mode_through_the_checkpointed_options():
    """gradients.value_and_grad in forward mode traces the plain step (jvp cannot go through the custom_vjp)
    and gives the reverse-mode gradient of the "step" option."""
    cfg = override(dam_break.DamBreakConfig(), {"dp": 0.05715 / 4, "dtype": "float64"})
    s = dam_break.build(cfg)
    observe = G.observer(s, probes=[[0.5 * cfg.dp, 0.2 * s.meta["H"]]])
    loss = G.make_loss(s, 20, lambda obs, st: jnp.mean(obs["pressure"]) / 1000.0, observe,
                       nbrs=G.allocate_neighbors(s, 1.5), checkpoint="step")
    theta = {"c0": s.params.c0, "alpha": s.params.alpha}
    vr, gr = jax.jit(G.value_and_grad(loss, mode="reverse"))(theta)
    vf, gf = jax.jit(G.value_and_grad(loss, mode="forward"))(theta)
    assert float(vf) == pytest.approx(float(vr), rel=1e-12)
    for k in theta:
        assert float(gf[k]) == pytest.approx(float(gr[k]), rel=1e-9), k
