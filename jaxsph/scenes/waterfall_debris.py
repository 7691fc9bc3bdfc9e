"""Rocks in the waterfall (``jaxsph run waterfall --set debris=N``): N rigid bodies (``jaxsph.sph.bodies``) carried
by the inflow over the ledge into the pool.

Placement (t = 0): the rocks (discs of diameter ``debris_size``, or boxes of that side) sit in the inflow channel
on the ledge, their bottom on the shelf's surface (y = H), the first one dp upstream of the edge and the next
ones one pitch (``debris_spacing``, default 2 ``debris_size``) further upstream each, all moving with the stream
at ``inflow_velocity``.  A rock must fit under the stream's surface (``debris_size`` <= ``inflow_depth``) and the
row must leave one dp before the inflow buffer; the fluid cells within dp/2 of a rock start parked in the reserve lot instead
(``Layout.covered``), so the particle count does not change with N.

Contacts with the walls (``jaxsph.dem.walls.Segment``, at the fluid's wall surfaces, physical coordinates): the
back wall x = 0 above the shelf, the shelf y = H from the back wall to the edge x_e, the ledge face x = x_e from
H down to the floor (its top end given to the shelf, so a rock rolling over the edge touches the rounded corner
once), the floor y = 0 from the face to the right wall x = L, and at x = L a debris screen from the floor to the
top of the box: the water leaves over the weir, the rocks stay in the pool (no rock is lost through the outflow).
Segments against plain planes: the ledge's shelf and face are finite walls, which planes cannot represent.

The ledge segments are built at ``height``: with debris the model holds one H (a height sweep rebuilds it).
"""

from __future__ import annotations

import math

import numpy as np

from jaxsph.config import ConfigError
from jaxsph.dem.walls import Segment
from jaxsph.sph import bodies as bd

SHAPES = ("disc", "box")


def rocks(cfg, lay, H: float):
    """The rocks (``bodies.Body``, physical coordinates at ledge height ``H``) of ``cfg.debris`` (module doc);
    refuses (ConfigError) a row that does not fit the channel."""
    n, s, dp = cfg.debris, cfg.debris_size, cfg.dp
    if n == 0:
        return []
    if cfg.feed != "inflow":
        raise ConfigError("debris: rocks enter with the inflow; allowed only with feed=inflow")
    if cfg.seed_faithful or cfg.wall != "dummy":
        raise ConfigError("debris: the rigid bodies need dummy walls (wall=dummy, seed_faithful=false)")
    if s > cfg.inflow_depth + 1e-9 * dp:
        raise ConfigError(f"debris_size: {s:g} m does not fit under the stream (inflow_depth = "
                          f"{cfg.inflow_depth:g} m); allowed: <= {cfg.inflow_depth:g} m")
    if s < 2 * dp - 1e-9 * dp:
        raise ConfigError(f"debris_size: {s:g} m is under two particle spacings (dp = {dp:g} m)")
    pitch = cfg.debris_spacing or 2.0 * s
    if pitch < s + dp - 1e-9 * dp:
        raise ConfigError(f"debris_spacing: {pitch:g} m lets the rocks touch; allowed: >= debris_size + dp = "
                          f"{s + dp:g} m (or 0)")
    x0 = lay.n_buf * dp  # the channel's upstream end
    room = lay.x_edge - x0 - 2 * dp
    if (n - 1) * pitch + s > room + 1e-9 * dp:
        n_max = int(math.floor((room - s) / pitch + 1e-9)) + 1 if room >= s else 0
        raise ConfigError(f"debris: {n} rocks of {s:g} m do not fit the inflow channel ({room:g} m from the buffer "
                          f"to the edge at a pitch of {pitch:g} m); allowed: 0 .. {n_max}")
    size = (0.5 * s,) if cfg.debris_shape == "disc" else (s, s)
    xs = lay.x_edge - dp - 0.5 * s - pitch * np.arange(n)
    return [bd.Body(cfg.debris_shape, (float(x), H + 0.5 * s), size, cfg.debris_density,
                    velocity=(cfg.inflow_velocity, 0.0)) for x in xs]


def covered(lay, rocks_, fluid_xy):
    """(n_fluid,) bool: the fluid rows (``fluid_xy`` (n_fluid, 2), physical, at the rocks' H) whose cell centre
    lies within dp/2 of a rock's outline; only rows of the stream (buffer and channel) can be."""
    mask = np.zeros(len(fluid_xy), bool)
    for r in rocks_:
        mask |= r.contains(fluid_xy, 0.5 * lay.dp * (1.0 - 1e-6))
    return mask


def segments(lay, H: float, y_top: float, origin):
    """The contact segments (module doc) in box coordinates (physical + ``origin``); ``y_top`` (m, physical): the
    top of the back wall and of the debris screen."""
    o = np.asarray(origin, float)
    x_e, L = lay.x_edge, lay.tank_length

    def seg(a, b, cap_a=True, cap_b=True):
        return Segment(tuple(float(v) for v in np.asarray(a) + o), tuple(float(v) for v in np.asarray(b) + o),
                       cap_a, cap_b)
    top_back = H + lay.n_back * lay.dp
    return (seg((0.0, top_back), (0.0, H)), seg((0.0, H), (x_e, H)), seg((x_e, H), (x_e, 0.0), cap_a=False),
            seg((x_e, 0.0), (L, 0.0), cap_a=False), seg((L, 0.0), (L, y_top), cap_a=False))
