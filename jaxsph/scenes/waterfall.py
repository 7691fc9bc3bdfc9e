"""2-D waterfall (seed 001): water on a ledge of height H falls over the edge into a tank.

Two feeds (``feed``): "inflow" (default), a steady stream enters on the ledge at the back wall and leaves over a
weir at the right wall (open boundaries with fixed shapes: ``Waterfall.feed``); "reservoir", a closed tank in which
a water column on the ledge collapses like a dam break and pours over the edge.

Geometry (physical coordinates: x = 0 at the back wall's surface, y = 0 at the floor's surface; metres)

    - ledge (solid shelf): ``wall_layers`` rows at y = H - (k + 1/2) dp from the back wall to the edge
      x_e = ``ledge_length`` (0.46 m, so the seed's calculation zone starts at the edge), and a vertical face of
      ``wall_layers`` columns at x = x_e - (i + 1/2) dp with a FIXED number ``ceil(height_max / dp)`` of particles
      placed downward from the shelf; for H < height_max the lowest ones sit inside the floor block or below it
      (a "basement" with no fluid, more than one cutoff away from any fluid: harmless);
    - back wall above the ledge (a fixed number of rows upward from H), floor from the edge to the right wall,
      right wall at x = ``tank_length`` up to ``tank_height`` (inflow: the weir, up to ``weir_height``); floor and
      right wall do not depend on H;
    - inflow feed: a buffer of ``n_buf`` columns x ``inflow_depth`` against the back wall on the ledge, the stream
      on the rest of the ledge moving at ``inflow_velocity``, the pool brim-full at ``weir_height``, and a reserve
      lot of parked particles right of the weir (one slot per fluid row);
    - reservoir: a ``reservoir_width`` x ``reservoir_height`` water column on the ledge against the back wall
      (lattice offset by H), hydrostatic density; it collapses like a dam break, spreads along the ledge and
      pours over the edge;
    - pool: ``pool_depth`` of water at rest on the floor between the ledge face and the right wall.

Every particle COUNT depends on dp and the fixed sizes only, never on H, and every position is an affine
function of H (``initial_state(H)`` is written in jax.numpy), so heights can be vmapped and differentiated.

Calculation zone (001 section 4): x in [x_e, x_e + 0.74] = [0.46, 1.2] m, y in [H - 0.1, H] m.

Settings
    default: Tait EOS, c0 = c0_factor * v_ref with v_ref = sqrt(2 g (height_max + reservoir_height)) (the
        largest fall in any member, so c0 >= 10 v_max and c0, dt do not depend on H), artificial viscosity,
        delta-SPH, dummy walls (Adami 2012), 3 wall layers.
    seed_faithful: 001's choices: linear EOS, c = sqrt(g H) (traced: depends on H), no artificial viscosity, XSPH
        eps = 0.5, no density diffusion, cubic kernel, repulsive walls (eq. 24) with normals, 1 wall layer, the
        density check widened to [seed_rho_lo, seed_rho_hi] rho0.  dt is fixed from height_max.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from jaxsph import observables as ob
from jaxsph.config import ConfigError, setting
from jaxsph.flags import Flag
from jaxsph.integrate import choose_dt
from jaxsph.neighbors import NeighborSpec
from jaxsph.params import SPHParams
from jaxsph.scenes.geometry import check_particle_budget
from jaxsph.scenes import waterfall_debris as wd
from jaxsph.scenes.common import Setup, SPHSettings, check_dtype, hydrostatic_density, n_steps_for, physics_from
from jaxsph.scenes.tank_bodies import contact_stiffness
from jaxsph.sph import bodies as bd
from jaxsph.sph import energy
from jaxsph.sph.state import Consts, State
from jaxsph.sph.step import make_model

PAPER = {"heights": [0.35, 0.45, 0.55], "E_mean": [18.95, 21.17, 23.83], "slope_J_per_m": 24.4,
         "n_fluid": 10216, "n_solid": 2563, "dp": 0.00625, "t_end": 2.2}


@dataclass(frozen=True)
class WaterfallConfig(SPHSettings):
    height: float = setting(0.55, "m", 0.0, None, "waterfall height H (top of the ledge above the floor)")
    height_max: float = setting(0.65, "m", 0.0, None, "largest H the geometry supports (ledge face length; "
                                "also sets c0 and dt so they do not depend on H)")
    ledge_length: float = setting(0.46, "m", 0.0, None, "ledge length = x of the edge (zone starts here)")
    reservoir_width: float = setting(0.40, "m", 0.0, None, "width of the water column on the ledge")
    reservoir_height: float = setting(0.6125, "m", 0.0, None, "height of the water column on the ledge")
    pool_depth: float = setting(0.10, "m", 0.0, None, "depth of the pool on the floor (0: dry floor)",
                                lo_open=False)
    tank_length: float = setting(2.0, "m", 0.0, None, "tank length (right wall position)")
    tank_height: float = setting(1.0, "m", 0.0, None, "right wall height")
    zone_length: float = setting(0.74, "m", 0.0, None, "calculation zone length from the edge (0.46..1.2 m)")
    zone_depth: float = setting(0.10, "m", 0.0, None, "calculation zone depth below H")
    window_dp: float = setting(2.0, "-", 0.0, None, "smooth zone window width in dp (ramp width at each edge)")
    wall_layers: int = setting(0, "-", None, None, "wall layers (0: auto, 3 dummy / 1 repulsive)")
    feed: str = setting("inflow", choices=("inflow", "reservoir"),
                        doc="inflow: a steady stream enters on the ledge at the back wall and leaves over a weir at "
                            "the right wall (open boundaries, fixed-capacity particle pool); reservoir: a closed "
                            "tank, a water column on the ledge collapses and pours over the edge")
    inflow_velocity: float = setting(1.5, "m/s", 0.0, None, "inflow: speed of the stream entering on the ledge")
    inflow_depth: float = setting(0.05, "m", 0.0, None, "inflow: depth of the entering stream (8 dp at 0.00625)")
    weir_height: float = setting(0.06, "m", 0.0, None, "inflow: height of the outlet weir (right wall); the pool "
                                 "starts brim-full at this depth (pool_depth is the reservoir feed's)")
    inflow_reserve: float = setting(1.0, "-", 0.0, None, "inflow: reserve pool size as a fraction of the particles "
                                    "that enter in t_end (1: never runs dry; parked outflow is reused)")
    seed_rho_lo: float = setting(0.5, "-", 0.0, 1.0, "seed_faithful: density check lower bound / rho0")
    seed_rho_hi: float = setting(3.5, "-", 1.0, None, "seed_faithful: density check upper bound / rho0")
    dp: float = setting(0.00625, "m", 0.0, None, "particle spacing (001: 0.00625 m)")
    t_end: float = setting(2.2, "s", 0.0, None, "end time (001: 2.2 s)")
    g: float = setting(9.8, "m/s^2", 0.0, None, "gravity (001: 9.8)", lo_open=False)
    alpha: float = setting(0.05, "-", 0.0, 10.0, "artificial viscosity", lo_open=False)
    debris: int = setting(0, "-", 0, None, "rigid rocks carried in by the inflow over the ledge (0: none, "
                          "nothing of the coupling traced; jaxsph.scenes.waterfall_debris)", lo_open=False)
    debris_shape: str = setting("disc", choices=wd.SHAPES, doc="debris: rock shape (disc or square box)")
    debris_size: float = setting(0.03, "m", 0.0, None, "debris: rock diameter (disc) or side (box, whole "
                                 "particles); at most inflow_depth")
    debris_density: float = setting(2000.0, "kg/m^3", 0.0, None, "debris: rock density")
    debris_spacing: float = setting(0.0, "m", 0.0, None, "debris: distance between the rocks' centres along the "
                                    "channel (0: twice debris_size; at least debris_size + dp)", lo_open=False)
    debris_restitution: float = setting(0.3, "-", 0.0, 1.0, "debris: restitution coefficient of the contacts")
    debris_friction: float = setting(0.0, "-", 0.0, None, "debris: friction coefficient mu (0: no friction "
                                     "traced)", lo_open=False)

    def validate(self):
        inflow = self.feed == "inflow"
        floor_water = self.weir_height if inflow else self.pool_depth
        if inflow and self.inflow_depth < 2 * self.dp - 1e-12:
            raise ConfigError(f"inflow_depth: {self.inflow_depth} m is under two particle spacings "
                              f"(dp = {self.dp} m); allowed: >= {2 * self.dp} m")
        if inflow and self.weir_height < self.dp - 1e-12:
            raise ConfigError(f"weir_height: {self.weir_height} m is under one particle spacing (dp = {self.dp} m)")
        if self.height > self.height_max + 1e-12:
            raise ConfigError(f"height: {self.height} m is above height_max = {self.height_max} m (the ledge face "
                              "would not reach the floor); raise height_max")
        if self.height <= floor_water + self.zone_depth:
            raise ConfigError(f"height: {self.height} m leaves no room for the zone above the pool "
                              f"({'weir_height' if inflow else 'pool_depth'} + zone_depth = "
                              f"{floor_water + self.zone_depth} m)")
        if not inflow and self.reservoir_width > self.ledge_length:
            raise ConfigError(f"reservoir_width: {self.reservoir_width} m is longer than the ledge "
                              f"({self.ledge_length} m)")
        if self.ledge_length + self.zone_length > self.tank_length:
            raise ConfigError("zone_length: the zone ends beyond the right wall")


def resolved(cfg: WaterfallConfig) -> WaterfallConfig:
    """The config with the seed-faithful switches applied (physics choices of 001)."""
    if not cfg.seed_faithful:
        return cfg
    return dataclasses.replace(cfg, eos="linear", viscosity="none", alpha=0.0, xsph=True, eps_xsph=0.5,
                               density_diffusion=False, wall="repulsive", kernel="cubic")


class Layout:
    """Static sizes (counts and fixed offsets) of the waterfall for one dp; positions come from ``positions(H)``."""

    def __init__(self, cfg: WaterfallConfig, cutoff: float):
        dp = self.dp = cfg.dp
        L = self.layers = cfg.wall_layers or (1 if cfg.wall == "repulsive" else int(math.ceil(cutoff / dp - 1e-9)))
        self.inflow = cfg.feed == "inflow"
        self.x_edge = cfg.ledge_length
        self.tank_length = cfg.tank_length
        self.n_pool_x = int(math.floor((cfg.tank_length - cfg.ledge_length) / dp + 1e-9))
        self.n_shelf_x = int(math.ceil(cfg.ledge_length / dp - 1e-9)) + L
        self.n_face = int(math.ceil(cfg.height_max / dp - 1e-9))
        self.n_floor_x = int(math.ceil((cfg.tank_length + L * dp - cfg.ledge_length) / dp - 1e-9))
        if self.inflow:
            self.n_y = int(round(cfg.inflow_depth / dp))  # rows of the entering stream
            self.n_buf = int(math.ceil(cutoff / dp - 1e-9)) + 1  # buffer columns: a full kernel support
            self.n_chan_x = int(round(cfg.ledge_length / dp)) - self.n_buf
            self.n_res_x = self.n_res_y = 0
            self.n_pool_y = int(round(cfg.weir_height / dp))
            n_cols = int(math.ceil(cfg.inflow_velocity * cfg.t_end / dp - 1e-9)) + 1
            self.n_reserve = int(math.ceil(cfg.inflow_reserve * n_cols * self.n_y - 1e-9))
            self.n_back = int(math.ceil((cfg.inflow_depth + 0.1) / dp))
            self.n_right_y = int(math.ceil(cfg.weir_height / dp - 1e-9))
            self.blocks = [("buffer", self.n_buf * self.n_y), ("channel", self.n_chan_x * self.n_y),
                           ("pool", self.n_pool_x * self.n_pool_y), ("reserve", self.n_reserve)]
        else:
            self.n_res_x = int(round(cfg.reservoir_width / dp))
            self.n_res_y = int(round(cfg.reservoir_height / dp))
            self.n_pool_y = int(round(cfg.pool_depth / dp))
            self.n_back = int(math.ceil((cfg.reservoir_height + 0.1) / dp))
            self.n_right_y = int(math.ceil(cfg.tank_height / dp - 1e-9))
            self.blocks = [("reservoir", self.n_res_x * self.n_res_y), ("pool", self.n_pool_x * self.n_pool_y)]
        self.n_fluid = int(sum(n for _, n in self.blocks))
        walls = [self.n_shelf_x * L, L * self.n_face, L * self.n_back, self.n_floor_x * L, L * self.n_right_y]
        self.n_wall = int(sum(walls))
        self.n_body = 0  # rocks (debris), set below
        self.n = self.n_fluid + self.n_wall
        check_particle_budget(self.n, 2, dp, "the waterfall")
        if self.n_fluid < 1:
            raise ConfigError(f"dp: {dp:g} m is too coarse, the waterfall's fluid holds no particle")
        # Index of the first top-row shelf particle: its y is H - dp/2 (used to read H back from a state).
        self.i_shelf = self.n_fluid + self.n_body
        # Physical -> box offsets: x margin for the back wall, y margin for the face's basement.
        margin = L * dp + cutoff
        self.origin = np.array([margin, margin + cfg.height_max + L * dp])
        if self.inflow:
            y_top = max(cfg.weir_height, cfg.height_max + self.n_back * dp)
        else:
            y_top = max(cfg.tank_height, cfg.height_max + self.n_back * dp, cfg.height_max + cfg.reservoir_height)
        box_y = float(self.origin[1] + y_top + 0.25 + cutoff)
        x_right = cfg.tank_length + margin
        if self.inflow:
            # outlet: fluid past the weir's outer face is parked in the reserve lot, a lattice of one slot per fluid
            # row, more than a cutoff + skin right of the weir (no pair between parked and flowing particles)
            self.x_out = cfg.tank_length + L * dp
            self.x_lot = self.x_out + 2.0 * (cutoff + 0.3 * dp)
            self.y_lot = -float(self.origin[1]) + cutoff + dp
            self.n_lot_y = int(math.floor((box_y - 2.0 * (cutoff + dp)) / dp))
            self.n_lot_x = int(math.ceil(self.n_fluid / self.n_lot_y))
            x_right = self.x_lot + self.n_lot_x * dp + cutoff + dp
        self.box = (float(self.origin[0] + x_right), box_y)
        # rocks (debris): body particles after the fluid rows, before the walls (jaxsph.scenes.waterfall_debris)
        self.y_top = box_y - float(self.origin[1]) - cutoff
        self.rocks = wd.rocks(cfg, self, cfg.height)
        self.covered = np.zeros(self.n_fluid, bool)
        if self.rocks:
            self.body_parts = bd.place(self.rocks, dp, L)
            self.n_body = len(self.body_parts[0])
            self.covered = wd.covered(self, self.rocks, np.asarray(self._lattices(cfg.height, 0.0, 0.0)[0]))
            self.n = self.n_fluid + self.n_body + self.n_wall
            check_particle_budget(self.n, 2, dp, "the waterfall")
            self.i_shelf = self.n_fluid + self.n_body

    def fluid_status(self):
        """(n_fluid,) int8 initial status: 0 parked (reserve, and the cells a rock covers), 1 inflow buffer,
        2 flowing (3: left the tank)."""
        st = np.concatenate([np.full(n, {"reserve": 0, "buffer": 1}.get(name, 2), np.int8)
                             for name, n in self.blocks])
        return np.where(self.covered, np.int8(0), st)

    def lot_physical(self):
        """(n_fluid, 2) physical parking slot of every fluid row (inflow feed)."""
        i = np.arange(self.n_fluid)
        return np.stack([self.x_lot + self.dp * (i // self.n_lot_y + 0.5),
                         self.y_lot + self.dp * (i % self.n_lot_y + 0.5)], -1)

    def fluid_physical(self, H, u_in: float = 0.0, d_in: float = 0.0):
        """(n_fluid, 2) physical positions, depths below the local free surface, (n_fluid, 2) initial velocities;
        the cells a rock covers start parked on their slot of the reserve lot."""
        pos, depth, vel = self._lattices(H, u_in, d_in)
        if self.covered.any():
            c = self.covered
            pos = jnp.where(jnp.asarray(c)[:, None], jnp.asarray(self.lot_physical(), pos.dtype), pos)
            depth = np.where(c, 0.0, depth)
            vel = np.where(c[:, None], 0.0, vel)
        return pos, depth, vel

    def _lattices(self, H, u_in: float = 0.0, d_in: float = 0.0):
        """``fluid_physical`` before the rocks' cells are parked."""
        dp = self.dp

        def lattice(nx, ny, x0, y0, y_h, depth, u):
            ix, iy = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
            x, y = x0 + dp * (ix.ravel() + 0.5), y0 + dp * (iy.ravel() + 0.5)
            vel = np.zeros((x.size, 2))
            vel[:, 0] = u
            return jnp.asarray(x), jnp.asarray(y) + (H if y_h else 0.0), depth - (y - y0), vel

        if self.inflow:
            parts = [lattice(self.n_buf, self.n_y, 0.0, 0.0, True, d_in, u_in),
                     lattice(self.n_chan_x, self.n_y, self.n_buf * dp, 0.0, True, d_in, u_in),
                     lattice(self.n_pool_x, self.n_pool_y, self.x_edge, 0.0, False, self.n_pool_y * dp, 0.0)]
            lot = self.lot_physical()[self.n_fluid - self.n_reserve:]
            parts.append((jnp.asarray(lot[:, 0]), jnp.asarray(lot[:, 1]), np.zeros(len(lot)), np.zeros((len(lot), 2))))
        else:
            parts = [lattice(self.n_res_x, self.n_res_y, 0.0, 0.0, True, self.n_res_y * dp, 0.0),
                     lattice(self.n_pool_x, self.n_pool_y, self.x_edge, 0.0, False, self.n_pool_y * dp, 0.0)]
        x = jnp.concatenate([q[0] for q in parts])
        y = jnp.concatenate([q[1] for q in parts])
        depth = np.concatenate([q[2] for q in parts])
        vel = np.concatenate([q[3] for q in parts])
        return jnp.stack([x, y], -1), depth, vel

    def walls_physical(self, H):
        """(n_wall, 2) physical positions and (n_wall, 2) inward normals (repulsive walls)."""
        dp, L = self.dp, self.layers
        xs, ys, nx, ny = [], [], [], []

        def block(x, y_const, y_h, normal):
            x, yc = np.broadcast_arrays(np.asarray(x, float), np.asarray(y_const, float))
            xs.append(jnp.asarray(x.ravel()))
            ys.append(jnp.asarray(yc.ravel()) + (H if y_h else 0.0))
            nrm = np.broadcast_to(np.asarray(normal, float), (x.size, 2))
            nx.append(nrm[:, 0])
            ny.append(nrm[:, 1])

        i, k = np.meshgrid(np.arange(self.n_shelf_x), np.arange(L), indexing="ij")
        shelf_x = self.x_edge - dp * (i + 0.5)
        # shelf: top surface normal +y; its last column (at the edge) also faces +x
        block(shelf_x, -dp * (k + 0.5), True, (0.0, 1.0))
        i, k = np.meshgrid(np.arange(L), np.arange(self.n_face), indexing="ij")
        block(self.x_edge - dp * (i + 0.5), -dp * (L + k + 0.5), True, (1.0, 0.0))
        i, k = np.meshgrid(np.arange(L), np.arange(self.n_back), indexing="ij")
        block(-dp * (i + 0.5), dp * (k + 0.5), True, (1.0, 0.0))
        i, k = np.meshgrid(np.arange(self.n_floor_x), np.arange(L), indexing="ij")
        block(self.tank_length + L * dp - dp * (i + 0.5), -dp * (k + 0.5), False, (0.0, 1.0))
        i, k = np.meshgrid(np.arange(L), np.arange(self.n_right_y), indexing="ij")
        block(self.tank_length + dp * (i + 0.5), dp * (k + 0.5), False, (-1.0, 0.0))
        pos = jnp.stack([jnp.concatenate(xs), jnp.concatenate(ys)], -1)
        normal = np.stack([np.concatenate(nx), np.concatenate(ny)], -1)
        # the edge corner of the shelf's top layer points diagonally out
        normal[0] = (math.sqrt(0.5), math.sqrt(0.5))
        return pos, normal


def physics_for(cfg: WaterfallConfig):
    cfg = resolved(cfg)
    kw = {}
    if cfg.seed_faithful:
        kw["rho_range"] = (cfg.seed_rho_lo, cfg.seed_rho_hi)
    return physics_from(cfg, **kw)


def v_ref_of(cfg: WaterfallConfig) -> float:
    """Largest free-fall speed of any member: from the top of the water on the ledge at height_max to the floor
    (inflow: starting at the inflow speed)."""
    if cfg.feed == "inflow":
        return math.sqrt(cfg.inflow_velocity ** 2 + 2.0 * cfg.g * (cfg.height_max + cfg.inflow_depth))
    return math.sqrt(2.0 * cfg.g * (cfg.height_max + cfg.reservoir_height))


def params_for(cfg: WaterfallConfig, physics, H=None) -> SPHParams:
    """SPHParams; c0 is traced in H for seed_faithful (c = sqrt(g H)); dt never depends on H."""
    cfg = resolved(cfg)
    v_ref = v_ref_of(cfg)
    if cfg.seed_faithful:
        c_max = math.sqrt(cfg.g * cfg.height_max) if cfg.c0 is None else cfg.c0
    else:
        c_max = cfg.c0 if cfg.c0 is not None else cfg.c0_factor * v_ref
    dt = choose_dt(physics.h, c_max, v_ref, cfg.g, None, cfg.cfl, cfg.dt)
    H = cfg.height if H is None else H
    c0 = jnp.sqrt(cfg.g * jnp.asarray(H)) if (cfg.seed_faithful and cfg.c0 is None) else c_max
    return SPHParams(c0=c0, rho0=cfg.rho0, gamma=cfg.gamma, alpha=cfg.alpha, eps_xsph=cfg.eps_xsph,
                     delta=cfg.delta, nu=cfg.nu, p_atm=cfg.p_atm, g=cfg.g, body=0.0, wall_coef=cfg.wall_coef, dt=dt,
                     shift=cfg.shift_coef)


class Waterfall:
    """Everything H-independent of a waterfall (model, layout, static params) plus jnp builders in H."""

    def __init__(self, cfg: WaterfallConfig, energy_diagnostics: bool = False):
        """``energy_diagnostics``: the step integrates each non-conservative term's work into ``State.work``
        (``jaxsph.sph.energy``) and the observer reports it (W_<term>); off, nothing of it is traced."""
        check_dtype(cfg)
        cfg.validate()
        self.cfg = cfg
        self.rcfg = resolved(cfg)
        self.physics = dataclasses.replace(physics_for(cfg), energy_diagnostics=bool(energy_diagnostics))
        self.layout = Layout(self.rcfg, self.physics.cutoff)
        self.dtype = jnp.dtype(cfg.dtype)
        self.spec = NeighborSpec(box=self.layout.box, cutoff=self.physics.cutoff, skin=0.3 * cfg.dp)
        body_consts = None
        if self.layout.rocks:
            if energy_diagnostics:
                raise ConfigError("debris: the energy diagnostics do not cover rigid bodies; run with debris=0")
            body_consts = self._rocks_model()
        self.engine = make_model(self.physics, self.spec,
                                 self.make_outside(),
                                 n_fluid=self.layout.n_fluid)
        self.model = self.with_feed(self.engine)
        self.mass = cfg.rho0 * cfg.dp ** 2
        is_fluid = np.arange(self.layout.n) < self.layout.n_fluid
        w0, normal = self.layout.walls_physical(0.0)
        # d y / dH of every wall particle (positions are affine in H): 1 on the ledge walls, 0 on floor and weir
        self._wall_dh = np.asarray(self.layout.walls_physical(1.0)[0])[:, 1] - np.asarray(w0)[:, 1]
        nrm = None
        if self.physics.wall == "repulsive":
            nrm = np.zeros((self.layout.n, 2))
            nrm[~is_fluid] = normal
            nrm = jnp.asarray(nrm, self.dtype)
        self.consts = Consts(jnp.asarray(is_fluid), nrm) if body_consts is None else \
            Consts(jnp.asarray(is_fluid), nrm, body_consts)
        self.n_steps = n_steps_for(cfg.t_end, float(params_for(cfg, self.physics).dt))

    def _rocks_model(self):
        """Declare the rocks in ``self.physics`` (``bodies.BodyModel`` with the ledge's contact segments) and
        return their ``BodyConsts`` (linear contact, stiffness whose contact lasts 2 CONTACT_STEPS steps)."""
        cfg, lay = self.cfg, self.layout
        org = lay.origin
        rocks = [bd.Body(r.shape, tuple(np.asarray(r.centre) + org), r.size, r.density, r.angle, r.velocity)
                 for r in lay.rocks]
        segs = wd.segments(lay, cfg.height, lay.y_top, org)
        bm = bd.BodyModel(len(rocks), lay.n_body, "linear", cfg.debris_friction > 0.0, (), len(rocks) > 1,
                          segments=segs)
        self.physics = dataclasses.replace(self.physics, bodies=bm)
        dt = float(params_for(cfg, self.physics).dt)
        k, lim = contact_stiffness(bm, rocks, cfg.dp, dt, v_ref_of(self.rcfg), None, 0.0, 0.3,
                                   cfg.debris_restitution, prefix="debris_")
        self.rock_stiffness, self.rock_dt_limit = k, lim
        _, owner, offset, surface, _ = lay.body_parts
        return bd.body_consts(rocks, owner, offset, surface, cfg.dp, k, 0.0, 0.3, cfg.debris_restitution,
                              cfg.debris_friction, self.dtype)

    def make_outside(self, H=None):
        """Fluid inside a wall: more than one spacing past its surface, i.e. beyond the first wall layer.
        Inflow feed: the right wall is the weir (up to weir_height), and the reserve lot right of it is no wall.
        ``H`` None: the ledge height is read from the positions (the top shelf row, as ``height_of``), so one
        model serves every member of a height sweep."""
        lay, dp = self.layout, self.cfg.dp
        ox, oy = lay.origin
        x_e, L = lay.x_edge, lay.tank_length
        weir = self.cfg.weir_height
        H_given = H

        def outside(x):
            px, py = x[:, 0] - ox, x[:, 1] - oy
            H = jax.lax.stop_gradient(py[lay.i_shelf] + 0.5 * dp) if H_given is None else H_given
            if not lay.inflow:
                return (py < -dp) | (px > L + dp) | (px < -dp) | ((px < x_e - dp) & (py < H - dp))
            weir_wall = (px > L + dp) & (px < lay.x_out) & (py < weir - dp)
            return (((py < -dp) & (px < lay.x_out)) | weir_wall | (px < -dp) | ((px < x_e - dp) & (py < H - dp)))
        return outside

    # ------------------------------------------------------------------------------------- open boundaries

    def feed(self, new: State, old: State, p) -> State:
        """Inflow and outflow after one SPH step (inflow feed; fixed shapes, status per particle, 0 parked,
        1 buffer, 2 flowing):

        1. buffer particles (a lattice ``n_buf`` columns wide against the back wall, ``inflow_depth`` deep on the
           ledge) move rigidly at the inflow speed U with the hydrostatic density of their depth;
        2. a buffer column that reaches x_rel = (n_buf + 1/2) dp is released (status 2) and one column of
           ``n_y`` parked particles (lowest rank among the parked) is placed one dp behind the last column;
        3. flowing fluid past the weir's outer face x_out leaves the flow (status 3: booked as outflow, no longer
           counted, still stepped as it falls outside the tank) and is parked at the next spawn step: put on its
           own slot in the reserve lot (zero velocity, rho0), more than a cutoff from everything else.  Parking
           only when a column spawns keeps the jumps, each of which forces a neighbour rebuild, to one step in
           dp / (U dt).
        The buffer moves at a speed that does not depend on H and new columns are placed at y = H + (k + 1/2) dp,
        so release and spawn times do not depend on H and positions stay affine in H (jvp and grad through them).
        ``ledger`` accumulates the released particles' energy m (g y + U^2/2) and the parked ones' m (g y + v^2/2)
        (J/m).  Source: buffer-zone inlets of Federico et al. 2012 / Tafuni et al. 2018, simplified to one
        prescribed velocity."""
        nf = self.layout.n_fluid
        rho = None if new.rho is None else new.rho[:nf]
        pos, vel, r_f, st, ledger = self.feed_fluid(new.pos[:nf], new.vel[:nf], rho, old.status[:nf], old.pos[:nf],
                                                    self.height_of(old), old.ledger, p)
        full = lambda a, b: jnp.concatenate([a.astype(b.dtype), b[nf:]])
        work = new.work
        if self.physics.energy_diagnostics:
            # the elastic energy m e(rho) that enters the flowing fluid with the released particles and leaves it
            # with those past the outlet (the mechanical part is the ledger's)
            st0, kind, m = old.status[:nf], self.physics.eos, p.rho0 * self.cfg.dp ** 2
            e_in = ob.elastic_energy(rho, (st0 != 2) & (st == 2), m, p, kind)
            e_out = ob.elastic_energy(rho, (st0 == 2) & (st != 2), m, p, kind)
            k = energy.terms(self.physics, True).index("feed_elastic")
            work = work.at[k].add((e_in - e_out).astype(work.dtype))
        return State(full(pos, new.pos), full(vel, new.vel), None if rho is None else full(r_f, new.rho),
                     full(st, old.status), ledger, work, new.bodies)

    def feed_fluid(self, pos, vel, rho, st, old_pos, H, ledger, p):
        """``feed`` on the fluid rows only: (pos, vel, rho, status, ledger) after the open boundaries."""
        lay, cfg = self.layout, self.cfg
        dp = lay.dp
        dt_ = old_pos.dtype
        org = jnp.asarray(lay.origin, dt_)
        u = jnp.asarray([cfg.inflow_velocity, 0.0], dt_)
        m = p.rho0 * dp ** 2
        tol = 1e-3 * dp

        def energy(x, v):
            return m * (p.g * (x[:, 1] - org[1]) + 0.5 * jnp.sum(v * v, -1))

        buf = (st == 1)[:, None]
        pos = jnp.where(buf, old_pos + p.dt * u, pos)
        vel = jnp.where(buf, u, vel)
        px = pos[:, 0] - org[0]
        released = (st == 1) & (px >= (lay.n_buf + 0.5) * dp - tol)
        st = jnp.where(released, 2, st).astype(jnp.int8)
        e_in = jnp.sum(jnp.where(released, energy(pos, vel), 0.0))
        gone = (st == 2) & (px > lay.x_out)
        e_out = jnp.sum(jnp.where(gone, energy(pos, vel), 0.0))
        st = jnp.where(gone, 3, st).astype(jnp.int8)
        x_back = jnp.min(jnp.where(st == 1, px, jnp.inf))
        need = x_back >= 1.5 * dp - tol
        # particles past the outlet keep falling outside the tank and are parked only at a spawn step, which
        # rebuilds the neighbour list anyway (a jump of one particle forces a rebuild of all)
        st = jnp.where(need & (st == 3), 0, st).astype(jnp.int8)
        parked = st == 0
        rank = jnp.cumsum(parked) - 1
        take = parked & (rank < lay.n_y) & need
        k = jnp.clip(rank, 0, lay.n_y - 1).astype(dt_)
        spawn = jnp.stack([jnp.broadcast_to(x_back - dp, k.shape), H + (k + 0.5) * dp], -1) + org
        pos = jnp.where(take[:, None], spawn.astype(dt_), pos)
        vel = jnp.where(take[:, None], u, vel)
        st = jnp.where(take, 1, st).astype(jnp.int8)
        parked = (st == 0)[:, None]
        pos = jnp.where(parked, jnp.asarray(lay.lot_physical(), dt_) + org, pos)
        vel = jnp.where(parked, 0.0, vel)
        if rho is not None:
            depth = cfg.inflow_depth - (pos[:, 1] - org[1] - H)
            rho = jnp.where(st == 1, hydrostatic_density(self.physics, p, depth), rho)
            rho = jnp.where(st == 0, p.rho0, rho)
        ledger = ledger + jnp.stack([e_in, e_out]).astype(ledger.dtype)
        return pos, vel, rho, st, ledger

    def with_feed(self, engine):
        """The model with ``feed`` after each step and the INFLOW flag in its check (inflow feed; else
        ``engine``)."""
        if not self.layout.inflow:
            return engine
        lay = self.layout
        nf, n_buffer = lay.n_fluid, lay.n_buf * lay.n_y

        def step(state, nbrs, p, consts):
            new = engine.step(state, nbrs, p, consts)
            return self.feed(new._replace(status=state.status, ledger=state.ledger), state, p)

        def check(state, p, consts):
            flags, first, crossings = engine.check(state, p, consts)
            dry = jnp.sum(state.status[:nf] == 1) < n_buffer
            flags = flags | jnp.where(dry, jnp.int32(Flag.INFLOW), 0)
            first = jnp.where(dry & (first < 0), 0, first)
            return flags, first, crossings

        return engine._replace(step=step, check=check)

    def params(self, H=None) -> SPHParams:
        return SPHParams(*(jnp.asarray(v, self.dtype) for v in params_for(self.cfg, self.physics, H)))

    def initial_state(self, H) -> State:
        """State at t = 0 as a jnp function of (a possibly traced) H; positions in box coordinates.  Inflow feed:
        the buffer and the stream on the ledge move at the inflow speed, the reserve sits parked in its lot."""
        lay, cfg = self.layout, self.cfg
        if lay.n_body and (isinstance(H, jax.core.Tracer) or abs(float(H) - cfg.height) > 1e-9):
            raise ConfigError("debris: the rocks' wall segments are built at the configured height; height sweeps "
                              "and height gradients need debris=0")
        H = jnp.asarray(H, self.dtype)
        fluid, depth, vel = lay.fluid_physical(H, cfg.inflow_velocity, cfg.inflow_depth)
        walls, _ = lay.walls_physical(H)
        parts, vparts, body0 = [fluid], [vel], None
        if lay.n_body:  # the rocks ride on the ledge: y + (H - height)
            pos_b, owner, _, _, b0 = lay.body_parts
            lift = jnp.stack([jnp.zeros_like(H), H - cfg.height])
            parts.append(jnp.asarray(pos_b) + lift)
            vparts.append(b0[owner][:, bd.V])
            body0 = jnp.asarray(b0, self.dtype)
            body0 = body0.at[:, bd.X].set(body0[:, bd.X] + (jnp.asarray(lay.origin) + lift).astype(self.dtype))
        parts.append(walls)
        pos = jnp.concatenate(parts).astype(self.dtype) + jnp.asarray(lay.origin, self.dtype)
        vel = jnp.asarray(np.concatenate(vparts + [np.zeros((lay.n_wall, 2))]), self.dtype)
        p = params_for(self.cfg, self.physics, H)
        d = np.concatenate([depth, np.zeros(lay.n_body + lay.n_wall)])
        rho = hydrostatic_density(self.physics, p, jnp.asarray(d, self.dtype))
        rho = jnp.where(self.consts.is_fluid, rho, self.cfg.rho0).astype(self.dtype)
        rho = rho if self.physics.density == "continuity" else None
        if not lay.inflow:
            state = State(pos, vel, rho)
        else:
            status = jnp.asarray(np.concatenate([lay.fluid_status(), np.full(lay.n_body + lay.n_wall, 2, np.int8)]))
            state = State(pos, vel, rho, status, jnp.zeros((2,), self.dtype), bodies=body0)
        return energy.with_work(state, self.physics) if self.physics.energy_diagnostics else state

    def active(self, state: State, consts: Consts):
        """(N,) bool: flowing fluid (the buffer and the parked reserve excluded)."""
        if state.status is None:
            return consts.is_fluid
        return consts.is_fluid & (state.status == 2)

    def inflow_work(self, t):
        """Pressure work of the inlet on the fluid, rho0 g U d^2 / 2 per second (hydrostatic buffer), J/m."""
        c = self.cfg
        if not self.layout.inflow:
            return 0.0 * np.asarray(t)
        return 0.5 * c.rho0 * c.g * c.inflow_velocity * c.inflow_depth ** 2 * np.asarray(t)

    def height_of(self, state: State):
        """H read back from the state (the top shelf row sits at H - dp/2; walls never move): differentiable."""
        return state.pos[self.layout.i_shelf, 1] - self.layout.origin[1] + 0.5 * self.cfg.dp

    RESTARTS = ("nappe", "ledge", "zero")

    def height_tangent(self, state: State, p=None, kind: str = "nappe") -> State:
        """d state / dH with the flow held: the restart tangent of a window cut out of a run
        (``jaxsph.gradients.tangent_segments``).  The ledge walls (shelf, face, back wall) move with H as in
        ``initial_state`` (d y / dH = 1) and, by ``kind``:

        - "ledge": the water on the ledge (inflow buffer and flowing fluid left of the edge, above the shelf)
          rides on it as the start's stream does; everything else 0;
        - "nappe": also the falling water right of the edge: d y / dH = 1 down to one smooth-window width
          below the zone, then a linear ramp to 0 at 0.05 m above the weir crest (the pool does not move): a
          jet in free fall keeps its shape relative to the lip, so the zone sees the same water, raised;
        - "zero": the walls only.

        Velocities, densities and the energy ledger get 0; the reserve (parked) and outflow get 0.  Returns a
        State without ``status``."""
        if kind not in self.RESTARTS:
            raise ValueError(f"restart: unknown '{kind}', allowed: {', '.join(self.RESTARTS)}")
        if self.layout.n_body:
            raise ConfigError("debris: the height tangent holds no rocks; run the height gradients with debris=0")
        lay, cfg, dp = self.layout, self.cfg, self.cfg.dp
        dt_ = state.pos.dtype
        H = self.height_of(state)
        nf = lay.n_fluid
        px = state.pos[:nf, 0] - lay.origin[0]
        py = state.pos[:nf, 1] - lay.origin[1]
        st = state.status[:nf] if state.status is not None else jnp.full((nf,), 2, jnp.int8)
        flowing = (st == 1) | (st == 2)
        if kind == "zero":
            dyf = jnp.zeros((nf,), dt_)
        else:
            ledge = flowing & (px < lay.x_edge) & (py > H - dp)
            dyf = ledge.astype(dt_)
            if kind == "nappe":
                floor_water = cfg.weir_height if lay.inflow else cfg.pool_depth
                y_hi = H - cfg.zone_depth - cfg.window_dp * dp
                y_lo = jnp.minimum(floor_water + 0.05, y_hi - dp)
                ramp = jnp.clip((py - y_lo) / (y_hi - y_lo), 0.0, 1.0)
                dyf = jnp.where(flowing & (px >= lay.x_edge), ramp, dyf).astype(dt_)
        dy = jnp.concatenate([dyf, jnp.asarray(self._wall_dh, dt_)])
        dpos = jnp.stack([jnp.zeros_like(dy), dy], -1)
        z = lambda x: None if x is None else jnp.zeros_like(x)
        return State(dpos, jnp.zeros_like(state.vel), z(state.rho), None, z(state.ledger), z(state.work))

    def zone(self, H):
        """(x0, x1, y0, y1) of the calculation zone in physical coordinates (m)."""
        c = self.cfg
        return (c.ledge_length, c.ledge_length + c.zone_length, H - c.zone_depth, H)

    def to_physical(self, pos):
        return np.asarray(pos) - self.layout.origin

    def observer(self):
        """observe(state, params, consts) -> per-step scalars (J/m): E_zone (hard box), E_zone_smooth (window
        ``window_dp`` dp), E_total (all flowing fluid), E_kin, E_elastic, n_zone; inflow feed also E_in, E_out
        (cumulative energy released from the buffer and parked at the outlet) and n_flowing; with energy
        diagnostics W_<term>, the cumulative work of each term of ``jaxsph.sph.energy``.  H is read from the
        state."""
        lay, cfg, m = self.layout, self.cfg, self.mass
        org = jnp.asarray(lay.origin, self.dtype)
        width = cfg.window_dp * cfg.dp
        kind = self.physics.eos

        def observe(state, p, consts):
            H = self.height_of(state)
            pos = state.pos - org
            rect = self.zone(H)
            fl = self.active(state, consts)
            wh = ob.box_weight(pos, rect)
            out = {"E_zone": ob.mechanical_energy(pos, state.vel, fl, m, p.g, 0.0, wh),
                   "E_zone_smooth": ob.zone_energy(pos, state.vel, fl, m, p.g, rect, 0.0, width),
                   "E_total": ob.mechanical_energy(pos, state.vel, fl, m, p.g),
                   "E_kin": ob.kinetic_energy(state.vel, fl, m),
                   "n_zone": jnp.sum(jnp.where(fl, wh, 0.0))}
            if state.rho is not None:
                out["E_elastic"] = ob.elastic_energy(state.rho, fl, m, p, kind)
            if state.ledger is not None:
                out["E_in"], out["E_out"] = state.ledger[0], state.ledger[1]
                out["n_flowing"] = jnp.sum(fl.astype(pos.dtype))
            if state.work is not None:
                out.update({f"W_{k}": v for k, v in energy.work_dict(state.work, self.physics,
                                                                      state.status is not None).items()})
            if state.bodies is not None:
                out["body_pos"] = state.bodies[:, bd.X] - org
                out["body_vel"] = state.bodies[:, bd.V]
            return out
        return observe

    def meta(self):
        lay = self.layout
        out = dict(origin=lay.origin.tolist(), n_fluid=lay.n_fluid, n_wall=lay.n_wall, n_particles=lay.n,
                   wall_layers=lay.layers, box=list(lay.box), v_ref=v_ref_of(self.rcfg), mass=self.mass,
                   reservoir=[lay.n_res_x, lay.n_res_y], pool=[lay.n_pool_x, lay.n_pool_y],
                   n_face=lay.n_face, x_edge=lay.x_edge, feed=self.cfg.feed, fluid_blocks=dict(lay.blocks))
        if lay.inflow:
            out.update(n_buffer_columns=lay.n_buf, n_stream_rows=lay.n_y, n_reserve=lay.n_reserve, x_out=lay.x_out,
                       lot=[lay.n_lot_x, lay.n_lot_y], inflow_rate_m2_per_s=self.cfg.inflow_velocity * lay.n_y * lay.dp)
        return out


def build(cfg: WaterfallConfig) -> Setup:
    """The standard scene entry: a Setup at cfg.height (see module doc)."""
    wf = Waterfall(cfg)
    p = wf.params()
    state = wf.initial_state(cfg.height)
    meta = wf.meta()
    meta.update(c0=float(p.c0), dt=float(p.dt), waterfall=wf)
    return Setup(wf.model, p, state, wf.consts, wf.n_steps, meta)
