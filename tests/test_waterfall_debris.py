"""Rocks in the waterfall (jaxsph/scenes/waterfall_debris.py): they go over the ledge into the pool, mass is
conserved, the frames and the snapshot carry them, debris=0 traces none of the coupling, bad input is refused;
the wall segments' contact geometry (jaxsph/dem/walls.py)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsph import neighbors as nb
from jaxsph.apps.waterfall_study import _frame_fields
from jaxsph.config import ConfigError
from jaxsph.dem.walls import Segment, segment_geometry
from jaxsph.io.plots import BODY_COLOR, draw_particles, new_figure
from jaxsph.run.driver import simulate
from jaxsph.scenes.common import Setup
from jaxsph.scenes.waterfall import Waterfall, WaterfallConfig
from jaxsph.sph import bodies as bd
from jaxsph.sph.step import TRACE_COUNTS

SMALL = dict(dp=0.025, height=0.2, height_max=0.2, tank_length=0.8, zone_length=0.3, debris_shape="box",
             debris_size=0.05, debris_spacing=0.075)


def _step_jaxpr(wf):
    s0 = wf.initial_state(wf.cfg.height)
    fn = nb.make(wf.model.spec)
    nbrs = nb.allocate(fn, s0.pos, wf.model.spec)
    return str(jax.make_jaxpr(wf.model.step)(s0, nbrs, wf.params(), wf.consts))


def test_rocks_go_over_the_ledge_mass_conserved():
    """Two box rocks (2 rho0, 5 cm) in the inflow channel at t = 0 are carried over the edge: at 0.18 s both
    centres lie past the edge and below the ledge top, inside the tank; no flag; the total mass (every fluid
    particle, whatever its status, plus the rocks) is the start's; no flowing fluid particle sits inside a rock
    (outline shrunk by dp/4)."""
    cfg = WaterfallConfig(t_end=0.18, debris=2, **SMALL)
    wf = Waterfall(cfg)
    lay, dp = wf.layout, cfg.dp
    s0 = wf.initial_state(cfg.height)
    assert lay.n_body > 0 and s0.bodies.shape == (2, bd.N_COLS) and lay.i_shelf == lay.n_fluid + lay.n_body
    assert float(wf.height_of(s0)) == pytest.approx(cfg.height, abs=1e-6)
    traced = TRACE_COUNTS.get("bodies", 0)
    res = simulate(Setup(wf.model, wf.params(), s0, wf.consts, wf.n_steps, {}), observe=wf.observer(),
                   progress=False)
    assert TRACE_COUNTS["bodies"] > traced  # the rocks' coupling is in the step
    assert int(res.health.flags) == 0
    end = np.asarray(res.observables["body_pos"][-1])
    print("rock centres at 0.18 s (m):", end.round(4).tolist())
    assert np.all(end[:, 0] > lay.x_edge) and np.all(end[:, 1] < cfg.height)
    assert np.all(end[:, 0] < cfg.tank_length) and np.all(end[:, 1] > 0.0)
    bc = wf.consts.bodies
    m_f = cfg.rho0 * dp ** 2

    def total_mass(state):
        return m_f * state.status[:lay.n_fluid].shape[0] + float(jnp.sum(bc.rho * bc.area))
    assert total_mass(res.state) == pytest.approx(total_mass(s0), rel=1e-12)
    assert float(jnp.sum(bc.rho * bc.area)) == pytest.approx(2 * 2000.0 * 0.05 ** 2, rel=1e-6)
    st = np.asarray(res.state.status[:lay.n_fluid])
    assert np.sum(st == 1) == lay.n_buf * lay.n_y
    pos = wf.to_physical(res.state.pos[:lay.n_fluid])[st == 2]
    b = np.asarray(res.state.bodies)
    for k, r in enumerate(lay.rocks):
        rock = bd.Body(r.shape, tuple(end[k]), r.size, r.density, float(b[k, bd.THETA]))
        assert not rock.contains(pos, -0.25 * dp).any()


def test_debris_zero_traces_no_coupling_and_frames_carry_rocks():
    """debris=0: no body in the state or consts, the step never traces the coupling (trace counter; no cos/sin
    in its jaxpr; the run test sees debris=2 trace it); the waterfall's frames carry body_id / body_vel /
    body_force on the rock's rows and the snapshot draws them."""
    before = TRACE_COUNTS.get("bodies", 0)
    plain = Waterfall(WaterfallConfig(t_end=0.01, **SMALL))
    assert plain.physics.bodies is None and plain.consts.bodies is None and plain.layout.n_body == 0
    assert plain.initial_state(0.2).bodies is None and not plain.layout.covered.any()
    text = _step_jaxpr(plain)
    assert TRACE_COUNTS.get("bodies", 0) == before
    assert " cos " not in text and " sin " not in text
    wf = Waterfall(WaterfallConfig(t_end=0.01, debris=1, **SMALL))
    assert wf.layout.n_fluid == plain.layout.n_fluid and wf.layout.covered.sum() > 0  # covered cells parked
    s0 = wf.initial_state(0.2)
    assert np.all(np.asarray(s0.status[:wf.layout.n_fluid])[wf.layout.covered] == 0)
    with pytest.raises(ConfigError, match="height sweeps"):  # the wall segments hold one H
        wf.initial_state(0.19)
    f = _frame_fields(wf)(s0, wf.params(), wf.consts)
    rows = slice(wf.layout.n_fluid, wf.layout.n_fluid + wf.layout.n_body)
    assert np.all(f["body_id"][rows] == 0) and np.all(f["body_id"][:wf.layout.n_fluid] == -1)
    assert np.allclose(f["body_vel"][rows], [wf.cfg.inflow_velocity, 0.0])
    fig, ax = new_figure()
    draw_particles(ax, f["pos"], f["speed"], is_fluid=f["is_fluid"], body_id=f["body_id"])
    colours = [tuple(np.round(c.get_facecolor()[0][:3], 3)) for c in ax.collections]
    brown = tuple(np.round(np.array([0x8b, 0x45, 0x13]) / 255.0, 3))
    assert BODY_COLOR == "#8b4513" and brown in colours


@pytest.mark.parametrize("sets, field", [(["debris=-1"], "debris"), (["debris=30"], "debris"),
                                         (["debris=1", "debris_density=0"], "debris_density"),
                                         (["debris=1", "debris_size=0.08"], "debris_size"),
                                         (["debris=1", "feed=reservoir"], "debris")])
def test_bad_debris_input_exit_2(sets, field, capsys):
    from jaxsph.cli import main
    args = ["run", "waterfall", "--out", "/nonexistent/never"]
    for s in sets:
        args += ["--set", s]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"jaxsph: error: {field}:")


def test_segment_geometry():
    """Overlap and normal against a segment: interior (the perpendicular distance), a rounded capped end, an
    uncapped end (no contact), and a convex corner of a polyline touched once."""
    segs = (Segment((0.0, 0.0), (1.0, 0.0)), Segment((1.0, 0.0), (1.0, -1.0), cap_a=False))
    pos = jnp.asarray([[0.5, 0.3], [1.3, 0.4], [1.2, -0.5], [-0.3, 0.0]])
    delta, nrm, t = segment_geometry(segs, pos, jnp.full((4,), 0.6))
    d = np.asarray(delta)
    assert d[0, 0] == pytest.approx(0.3) and np.allclose(nrm[0, 0], [0.0, 1.0])
    assert d[1, 0] == pytest.approx(0.1) and np.allclose(nrm[1, 0], [0.6, 0.8])  # the corner, once
    assert d[1, 1] < 0.0
    assert d[2, 1] == pytest.approx(0.4) and np.allclose(nrm[2, 1], [1.0, 0.0])
    assert d[3, 0] == pytest.approx(0.3) and np.allclose(nrm[3, 0], [-1.0, 0.0])
    with pytest.raises(ConfigError):
        Waterfall(WaterfallConfig(t_end=0.01, debris=8, **SMALL))
    with pytest.raises(ConfigError, match='debris_spacing'):
        Waterfall(WaterfallConfig(t_end=0.01, debris=2, **dict(SMALL, debris_spacing=0.06)))
