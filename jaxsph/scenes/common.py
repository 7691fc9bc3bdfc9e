"""Settings shared by the SPH scenes, and the ``Setup`` a scene's ``build`` returns."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np

from jaxsph import eos
from jaxsph.config import ConfigError, setting
from jaxsph.integrate import choose_dt
from jaxsph.params import SPHParams
from jaxsph.sph.physics import Physics
from jaxsph.sph.state import Consts, State


@dataclass(frozen=True)
class SPHSettings:
    dp: float = setting(0.01, "m", 0.0, None, "particle spacing")
    t_end: float = setting(1.0, "s", 0.0, None, "end time")
    rho0: float = setting(1000.0, "kg/m^3", 0.0, None, "reference density")
    c0: Optional[float] = setting(None, "m/s", 0.0, None, "sound speed (auto: 10 x the reference speed)")
    c0_factor: float = setting(10.0, "-", 0.0, None, "auto sound speed = c0_factor x reference speed")
    gamma: float = setting(7.0, "-", 0.0, None, "Tait exponent")
    p_atm: float = setting(0.0, "Pa", 0.0, None, "background pressure P_atm of the EOS (001 eq. 16)", lo_open=False)
    eos: str = setting("tait", choices=("tait", "linear"), doc="equation of state")
    kernel: str = setting("cubic", choices=("cubic", "cubic_h", "wendland_c2", "quintic"), doc="kernel")
    h_factor: float = setting(1.3, "-", 0.5, 3.0, "smoothing length h = h_factor dp")
    viscosity: str = setting("artificial", choices=("artificial", "laminar", "none"), doc="viscosity model")
    alpha: float = setting(0.02, "-", 0.0, 10.0, "artificial viscosity", lo_open=False)
    nu: float = setting(1.0e-6, "m^2/s", 0.0, None, "kinematic viscosity (laminar)")
    density_diffusion: bool = setting(True, doc="delta-SPH density diffusion")
    delta: float = setting(0.1, "-", 0.0, 1.0, "delta-SPH coefficient", lo_open=False)
    xsph: bool = setting(False, doc="XSPH velocity correction (001 eq. 18)")
    eps_xsph: float = setting(0.5, "-", 0.0, 1.0, "XSPH epsilon", lo_open=False)
    wall: str = setting("dummy", choices=("dummy", "repulsive"), doc="wall model")
    wall_coef: float = setting(0.01, "-", 0.0, None, "repulsive wall strength A = wall_coef c0^2/h")
    g: float = setting(9.81, "m/s^2", 0.0, None, "gravity", lo_open=False)
    cfl: float = setting(0.25, "-", 0.0, 0.4, "time step factor dt = cfl h/(c0+v_ref)")
    dt: Optional[float] = setting(None, "s", 0.0, None, "forced time step (auto when unset)")
    dtype: str = setting("float32", choices=("float32", "float64"), doc="floating point precision")
    diffusion_gradient: bool = setting(False, doc="density diffusion with the renormalised density gradient "
                                       "(Antuono et al. 2010, jaxsph.sph.renormalised_diffusion)")
    shifting: str = setting("none", choices=("none", "delta_plus"), doc="particle shifting with free-surface "
                            "detection (delta_plus: Sun et al. 2017, jaxsph.sph.shifting)")
    shift_coef: float = setting(4.0, "-", 0.0, 50.0, "shifting coefficient C of dr = -C h U dt sum [..] V grad W")
    pressure_probe: str = setting("shepard", choices=("shepard", "wall", "linear"), doc="how a wall pressure probe "
                                  "reads the fluid (observables.pressure_probe): shepard kernel average, wall the "
                                  "Adami 2012 extrapolation to the wall point, linear the mDBC first-order one")
    seed_faithful: bool = setting(False, doc="the waterfall paper's settings: c=sqrt(gH), no viscosity, repulsive walls")


class Setup(NamedTuple):
    model: object
    params: SPHParams
    state0: State
    consts: Consts
    n_steps: int
    meta: dict


def physics_from(cfg: SPHSettings, **kw) -> Physics:
    visc = None if cfg.viscosity == "none" else cfg.viscosity
    if cfg.shifting != "none" and kw.get("wall", cfg.wall) == "repulsive":
        raise ConfigError(f"shifting: '{cfg.shifting}' needs wall=dummy (repulsive walls take no part in the SPH "
                          "sums, so the fluid along them would be taken for free surface); allowed: none")
    base = dict(dim=2, dp=cfg.dp, h_factor=cfg.h_factor, kernel=cfg.kernel, eos=cfg.eos, viscosity=visc,
                xsph=cfg.xsph, density_diffusion=cfg.density_diffusion, wall=cfg.wall,
                shifting=None if cfg.shifting == "none" else cfg.shifting, diffusion_gradient=cfg.diffusion_gradient)
    base.update(kw)
    return Physics(**base)


def params_from(cfg: SPHSettings, physics: Physics, v_ref: float, **kw):
    """SPHParams with the sound speed and time step resolved; returns (params, dt_auto_info)."""
    c0 = cfg.c0 if cfg.c0 is not None else cfg.c0_factor * v_ref
    nu = cfg.nu if physics.viscosity == "laminar" else None
    dt = choose_dt(physics.h, c0, v_ref, cfg.g, nu, cfg.cfl, cfg.dt)
    p = SPHParams(c0=c0, rho0=cfg.rho0, gamma=cfg.gamma, alpha=cfg.alpha, eps_xsph=cfg.eps_xsph, delta=cfg.delta,
                  nu=cfg.nu, p_atm=cfg.p_atm, g=cfg.g, body=kw.pop("body", 0.0), wall_coef=cfg.wall_coef, dt=dt,
                  shift=cfg.shift_coef)
    return p._replace(**kw)


MAX_STEPS = 2**31 - 1  # the step counter of a run is an int32


def n_steps_for(t_end: float, dt: float) -> int:
    """Steps of ``dt`` (s) to reach ``t_end`` (s); ``ConfigError`` naming ``t_end`` when none or more than an
    int32 counts (a spacing so fine that the time step is tiny ends here too)."""
    n = int(math.ceil(t_end / dt - 1e-9))
    if n < 1:
        raise ConfigError(f"t_end: {t_end} s gives no step with dt = {dt:.3g} s")
    if n > MAX_STEPS:
        raise ConfigError(f"t_end: {t_end:g} s needs {n:,} steps of dt = {dt:.3g} s, more than a run counts; allowed: "
                          f"t_end <= {MAX_STEPS * dt:.3g} s (or a coarser dp)")
    return n


def hydrostatic_density(physics: Physics, p: SPHParams, depth_below_surface):
    """rho(P) with P = P_atm + rho0 g d for the scene's EOS (kg/m^3): a start in equilibrium under a free surface
    at P_atm.  rho0 g d is the weight (per area) of the lattice above a particle d (m) below the surface, whose
    particles each carry rho0 dp^dim.  Works on numpy and traced arrays."""
    return eos.density(physics.eos, p.p_atm + p.rho0 * p.g * depth_below_surface, p)


def cast_state(state: State, consts: Consts, params: SPHParams, dtype):
    dt = jnp.dtype(dtype)
    st = State(*(None if x is None else jnp.asarray(x, dt if jnp.issubdtype(jnp.asarray(x).dtype, jnp.floating)
                                                   else None) for x in state))
    cs = Consts(jnp.asarray(consts.is_fluid, bool), None if consts.normal is None else jnp.asarray(consts.normal, dt))
    if consts.bodies is not None:
        cs = cs._replace(bodies=jax.tree_util.tree_map(
            lambda x: jnp.asarray(x, dt) if jnp.issubdtype(jnp.asarray(x).dtype, jnp.floating) else x, consts.bodies))
    return st, cs, SPHParams(*(jnp.asarray(v, dt) for v in params))


X64_NEEDED = "dtype=float64 needs jaxsph.enable_x64() before any array is created"


def require_x64():
    """Refuse float64 while JAX runs in float32 (``jax_enable_x64`` off): ConfigError.  The library never
    switches x64 itself; ``jaxsph.enable_x64()`` (or ``jaxsph ... --set dtype=float64``) does."""
    if not jax.config.jax_enable_x64:
        raise ConfigError(X64_NEEDED)


def check_dtype(cfg):
    """``cfg.dtype == "float64"`` needs x64 on (``require_x64``)."""
    if cfg.dtype == "float64":
        require_x64()


def snapped(field: str, value: float, dp: float, rows: int = 1) -> float:
    """``value`` (m) snapped down to whole particle rows (a multiple of ``dp``); ``ConfigError`` naming ``field``
    when fewer than ``rows`` rows fit, before anything is placed or divided by."""
    if not (dp > 0 and math.isfinite(dp)):
        raise ConfigError(f"dp: must be a positive number of metres, got {dp!r}")
    n = math.floor(value / dp + 1e-6)
    if n < rows:
        raise ConfigError(f"{field}: {value:g} m holds under {rows} particle row{'s' if rows > 1 else ''} at dp = "
                          f"{dp:g} m; allowed: {field} >= {rows * dp:g} m (or a smaller dp)")
    return n * dp


def fluid_count_error(n, what):
    if n < 1:
        raise ConfigError(f"dp: too coarse, the {what} holds no particle")
    return n


def frame_fields(physics):
    """Per-frame particle fields for output: position, velocity, density, pressure, speed, kind."""
    def fields(state, p, consts):
        rho = state.rho if state.rho is not None else jnp.full(consts.is_fluid.shape, p.rho0)
        prs = eos.pressure(physics.eos, rho, p)
        return {"pos": np.asarray(state.pos), "vel": np.asarray(state.vel), "rho": np.asarray(rho),
                "pressure": np.asarray(prs), "speed": np.asarray(jnp.linalg.norm(state.vel, axis=-1)),
                "is_fluid": np.asarray(consts.is_fluid)}
    return fields


def with_energy_diagnostics(setup: Setup) -> Setup:
    """``setup`` with ``Physics(energy_diagnostics=True)``: the same scene whose step also integrates the work of
    each non-conservative term into ``State.work`` (``jaxsph.sph.energy``); the scene's check is kept."""
    import dataclasses

    from jaxsph.sph import energy
    from jaxsph.sph.step import make_model

    m = setup.model
    ph = dataclasses.replace(m.physics, energy_diagnostics=True)
    eng = make_model(ph, m.spec, n_fluid=m.spec.wall_from)
    model = m._replace(physics=ph, step=eng.step, rates=eng.rates)
    return setup._replace(model=model, state0=energy.with_work(setup.state0, ph))


def energy_observer(setup: Setup):
    """observe(state, params, consts) -> {E_total, E_kin, E_elastic, W_<term>} (J/m in 2-D): the fluid's
    mechanical energy (y from the scene's origin), its elastic energy and, with energy diagnostics, the
    cumulative work of each term of ``jaxsph.sph.energy`` (the series ``observables.energy_budget`` takes)."""
    from jaxsph import observables as ob
    from jaxsph.sph import energy

    ph = setup.model.physics
    y0 = float(np.asarray(setup.meta.get("origin", (0.0, 0.0)))[-1])

    def observe(state, p, consts):
        m = p.rho0 * ph.dp ** ph.dim
        fl = consts.is_fluid
        out = {"E_total": ob.mechanical_energy(state.pos, state.vel, fl, m, p.g, y0),
               "E_kin": ob.kinetic_energy(state.vel, fl, m),
               "E_elastic": ob.elastic_energy(state.rho, fl, m, p, ph.eos)}
        if state.work is not None:
            out.update({f"W_{k}": v for k, v in energy.work_dict(state.work, ph).items()})
        return out
    return observe
