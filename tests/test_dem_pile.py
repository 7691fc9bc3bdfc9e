"""Pile measurements on synthetic packings (the 5000-particle collapse itself is run by ``run_dem_pile``)."""

import numpy as np
import pytest

from jaxsph.config import ConfigError, override
from jaxsph.scenes import dem_pile as dp


def fake_setup(R):
    return type("S", (), {"meta": dict(origin=0.0, radius=R, depth=None)})()


def test_packing_fraction_hexagonal_and_square():
    R = 0.005
    s = fake_setup(R)
    # square lattice of touching discs: pi/4, filling a 40 R x 40 R block
    g = np.stack(np.meshgrid(np.arange(40), np.arange(40), indexing="ij"), -1).reshape(-1, 2)
    pos = (g + 0.5) * 2 * R
    m = dp.measure(s, pos, np.full(len(pos), R))
    assert abs(m["packing_fraction"] / (np.pi / 4) - 1) < 0.05
    # hexagonal: pi / (2 sqrt 3) = 0.9069
    rows = []
    for j in range(40):
        for i in range(40):
            rows.append(((i + 0.5 * (j % 2) + 0.5) * 2 * R, (0.5 + j * np.sqrt(3) / 2) * 2 * R + R))
    m = dp.measure(s, np.array(rows), np.full(len(rows), R))
    assert abs(m["packing_fraction"] / 0.9069 - 1) < 0.05


@pytest.mark.parametrize("angle", [20.0, 30.0])
def test_angle_of_repose_of_a_triangle(angle):
    R = 0.002
    s = fake_setup(R)
    h = 0.2
    L = h / np.tan(np.radians(angle))
    pts = []
    for x in np.arange(R, L + 0.1, 2 * R):
        top = h if x < 0.05 else max(0.0, h - (x - 0.05) * np.tan(np.radians(angle)))
        for z in np.arange(R, top - R + 1e-12, 2 * R):
            pts.append((x, z))
    m = dp.measure(s, np.array(pts), np.full(len(pts), R))
    assert abs(m["angle_of_repose_deg"] - angle) < 1.5


def test_pile_config_and_build():
    cfg = override(dp.DemPileConfig(), {"n_particles": "300", "friction": "0.3"})
    setup = dp.build(cfg)
    assert setup.state0.pos.shape == (300, 2) and setup.state0.hist is not None
    assert setup.state0.pos.dtype == setup.params.dt.dtype == np.float32  # the float32 default
    assert setup.meta["dt"] <= 0.05 * setup.meta["contact_time"]
    with pytest.raises(ConfigError):
        override(dp.DemPileConfig(), {"friction": "-1"})
