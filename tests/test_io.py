"""Output layer: VTU/PVD round trips, atomic writes, JSON, PNG plots and GIF animation."""

import json
import os
import warnings
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from matplotlib.colors import to_rgb
from PIL import Image, ImageSequence

from jaxsph.io import (
    FrameWriter,
    animate_particles,
    atomic_path,
    atomic_write_text,
    plot_particles,
    plot_series,
    plot_xy,
    read_frame,
    read_frames,
    read_pvd,
    write_json,
)
from jaxsph.io.plots import BODY_COLOR

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
SMALL = {"figsize": (2.5, 2.0), "dpi": 50}


def make_frame(dim, n=40, seed=0):
    rng = np.random.default_rng(seed)
    fields = {
        "pos": rng.uniform(0.0, 1.0, (n, dim)),
        "vel": rng.normal(size=(n, dim)).astype(np.float32),
        "rho": 1000.0 + rng.normal(size=n),
        "pressure": rng.normal(size=n),
        "is_fluid": np.arange(n) >= n // 4,
    }
    fields["speed"] = np.linalg.norm(fields["vel"], axis=-1)
    return fields


def assert_fields_equal(got, want):
    assert set(got) == set(want)
    for k, v in want.items():
        v = np.asarray(v)
        assert got[k].shape == v.shape, k
        assert got[k].dtype == v.dtype, k
        np.testing.assert_array_equal(got[k], v, err_msg=k)


def no_temp_files(d):
    return [p for p in d.rglob("*") if ".tmp-" in p.name] == []


@pytest.mark.parametrize("dim", [2, 3])
def test_frame_roundtrip(tmp_path, dim):
    import meshio
    f = make_frame(dim)
    if dim == 3:                                   # DEM-style extras
        f["radius"] = np.full(len(f["pos"]), 0.01)
        f["omega"] = np.zeros((len(f["pos"]), 3))
    f["energy"] = 1.25                             # a scalar goes to FieldData
    with FrameWriter(tmp_path, name="p") as w:
        path = w.write(3, 0.5, f)
    assert path == tmp_path / "frames" / "p_000003.vtu"
    assert_fields_equal(read_frame(path), {**f, "energy": np.float64(1.25)})
    raw = meshio.read(path)                        # what ParaView sees: 3-D points, vectors, uint8 flags
    assert raw.points.shape == (len(f["pos"]), 3)
    np.testing.assert_array_equal(raw.points[:, dim:], 0.0)
    assert raw.point_data["vel"].shape[1] == 3 and raw.point_data["is_fluid"].dtype == np.uint8
    assert raw.cells[0].type == "vertex"
    assert float(raw.field_data["TimeValue"][0]) == 0.5
    assert no_temp_files(tmp_path)


def test_pvd_lists_frames_and_is_updated_each_frame(tmp_path):
    times = [0.0, 0.0125, 0.1 / 3, 1.0]
    w = FrameWriter(tmp_path)
    for k, t in enumerate(times):
        w.write(10 * k, t, make_frame(2, seed=k))
        root = ET.parse(tmp_path / "particles.pvd").getroot()          # valid after every frame
        assert root.tag == "VTKFile" and root.attrib["type"] == "Collection"
        assert len(root.find("Collection").findall("DataSet")) == k + 1
    w.close()
    entries = read_pvd(tmp_path / "particles.pvd")
    assert [t for t, _ in entries] == times                            # times exact (repr round trip)
    assert [p.name for _, p in entries] == [f"particles_{10 * k:06d}.vtu" for k in range(len(times))]
    assert all(p.is_file() for _, p in entries)
    frames = read_frames(tmp_path / "particles.pvd")
    np.testing.assert_array_equal(frames[2][1]["pos"], make_frame(2, seed=2)["pos"])
    # restart: append continues the index; rewriting a step replaces its entry
    with FrameWriter(tmp_path, append=True) as w2:
        w2.write(30, 1.0, make_frame(2))
        w2.write(40, 2.0, make_frame(2))
    assert [t for t, _ in read_pvd(tmp_path / "particles.pvd")] == times + [2.0]


def test_atomic_path_interrupted_leaves_nothing(tmp_path):
    target = tmp_path / "out.txt"
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_text("half written")
        raise RuntimeError("killed")
    assert not target.exists()
    assert list(tmp_path.iterdir()) == []
    atomic_write_text(target, "old")                                  # an existing file survives too
    with pytest.raises(KeyboardInterrupt), atomic_path(target) as tmp:
        tmp.write_text("new")
        raise KeyboardInterrupt
    assert target.read_text() == "old"
    assert list(tmp_path.iterdir()) == [target]
    assert (os.stat(target).st_mode & 0o777) == 0o666 & ~_umask()


def _umask():
    m = os.umask(0)
    os.umask(m)
    return m


def test_write_json(tmp_path):
    from jaxsph import SPHParams
    obj = {"a": np.arange(3), "b": np.float32(0.5), "c": {np.int64(2): np.bool_(True)}, "p": SPHParams(),
           "nan": float("nan"), "t": (1, 2.0)}
    path = write_json(tmp_path / "r" / "x.json", obj)
    text = path.read_text()
    assert text.startswith('{\n  "a"')
    back = json.loads(text)
    assert back["a"] == [0, 1, 2] and back["b"] == 0.5 and back["c"] == {"2": True}
    assert back["p"]["c0"] == 20.0 and back["nan"] is None and back["t"] == [1, 2.0]


def test_plots_are_png(tmp_path):
    t = np.linspace(0, 1, 20)
    f = make_frame(2, n=60)
    paths = [
        plot_series(tmp_path / "s.png", t, {"p": np.sin(t), "q": t}, "time (s)", "p (Pa)", "series",
                    hlines={"analytic": 0.5}, **SMALL),
        plot_particles(tmp_path / "pp.png", f["pos"], f["speed"], "snap", is_fluid=f["is_fluid"],
                       xlim=(0, 1), ylim=(0, 1), rect=(0.2, 0.4, 0.1, 0.3), **SMALL),
        plot_particles(tmp_path / "p3.png", make_frame(3)["pos"], None, "3-D side view", **SMALL),
        plot_xy(tmp_path / "xy.png", [1, 2, 4], {"sim": [1.0, 0.5, 0.3], "own x": ([1, 3], [0.2, 0.1])},
                "height (m)", "energy (J)", "sweep", extra_points={"paper": ([1.5, 3], [0.6, 0.4])},
                loglog=True, **SMALL),
    ]
    for p in paths:
        data = p.read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 500, p
    assert no_temp_files(tmp_path)


def test_gif_animation(tmp_path):
    frames = []
    for k in range(4):
        f = make_frame(2, n=30, seed=k)
        del f["speed"]                                   # derived from vel
        frames.append((0.01 * k, f))
    path = animate_particles(tmp_path / "a.gif", frames, fps=10, figsize=(2.0, 1.6), dpi=40)
    data = path.read_bytes()
    assert data[:6] in (b"GIF87a", b"GIF89a") and len(data) > 200
    from PIL import Image
    with Image.open(path) as im:
        assert im.n_frames == 4
    assert no_temp_files(tmp_path)


def _body_frames():
    """Three frames of a body scene's fields: a fluid block, a wall row, and a 5 x 5 body (body_id 0) moving
    right by 0.2 m a frame."""
    g = np.stack(np.meshgrid(np.arange(5), np.arange(5), indexing="ij"), -1).reshape(-1, 2) * 0.02
    fluid, wall = g * 2 + [0.1, 0.3], np.c_[np.linspace(0, 1, 30), np.zeros(30)]
    frames = []
    for k in range(3):
        pos = np.concatenate([fluid, g + [0.1 + 0.2 * k, 0.1], wall])
        n_f, n_b = len(fluid), len(g)
        frames.append((0.1 * k, {"pos": pos, "vel": np.ones_like(pos), "is_fluid": np.arange(len(pos)) < n_f,
                                 "body_id": np.where((np.arange(len(pos)) >= n_f) & (np.arange(len(pos)) < n_f + n_b), 0, -1)}))
    return frames


def _brown_pixels(path):
    """Per GIF frame: (count, mean column) of the pixels within 20 of BODY_COLOR in each RGB channel (the
    palette keeps it exact; the colour bar's olive is 33 off in green)."""
    want = np.array(to_rgb(BODY_COLOR)) * 255
    out = []
    with Image.open(path) as im:
        for fr in ImageSequence.Iterator(im):
            a = np.asarray(fr.convert("RGB"), float)
            hit = np.all(np.abs(a - want) < 20, -1)
            out.append((int(hit.sum()), float(np.nonzero(hit)[1].mean()) if hit.any() else np.nan))
    return out


def test_gif_draws_bodies_in_body_colour(tmp_path):
    """The frames of a body scene carry body_id: every GIF frame has body-coloured pixels, and they move right
    with the body; read without body_id (``body_id_field=None``) the same frames have none (the body is a wall)."""
    frames = _body_frames()
    got = _brown_pixels(animate_particles(tmp_path / "b.gif", frames, figsize=(3.0, 2.0), dpi=50))
    assert len(got) == 3 and all(n > 20 for n, _ in got)
    assert got[0][1] < got[1][1] < got[2][1]
    plain = _brown_pixels(animate_particles(tmp_path / "w.gif", frames, figsize=(3.0, 2.0), dpi=50,
                                            body_id_field=None))
    assert all(n == 0 for n, _ in plain)


def test_mp4_falls_back_to_gif_without_ffmpeg(tmp_path):
    from matplotlib.animation import FFMpegWriter
    if FFMpegWriter.isAvailable():
        pytest.skip("ffmpeg present: no fallback to test")
    frames = [(0.0, make_frame(3, n=10)), (0.1, make_frame(3, n=10, seed=1))]
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        path = animate_particles(tmp_path / "a.mp4", frames, figsize=(2.0, 1.6), dpi=40)
    assert path == tmp_path / "a.gif" and path.read_bytes()[:3] == b"GIF"
    assert any("ffmpeg" in str(w.message) for w in rec)


def test_a_finished_run_prunes_an_earlier_runs_frames_only(tmp_path):
    """A new run into the directory of a longer earlier one: ``close(prune=True)`` removes the earlier run's
    frames the new pvd does not list, keeps the new frames and files of other names."""
    with FrameWriter(tmp_path) as w:
        for k in range(4):
            w.write(10 * k, 0.1 * k, make_frame(2, seed=k))
    (tmp_path / "frames" / "notes.txt").write_text("mine")
    w = FrameWriter(tmp_path)
    w.write(0, 0.0, make_frame(2))
    w.write(10, 0.1, make_frame(2))
    w.close(prune=True)
    names = sorted(f.name for f in (tmp_path / "frames").iterdir())
    assert names == ["notes.txt", "particles_000000.vtu", "particles_000010.vtu"]
    assert [p.name for _, p in read_pvd(tmp_path / "particles.pvd")] == names[1:]


def test_a_3d_projection_draws_only_the_walls_within_the_fluids_breadth():
    """x-z view of a box: the floor row under the fluid's y range is drawn, the side walls in front of and behind
    the fluid (y outside it) are not; in 2-D every wall particle is drawn."""
    import matplotlib.pyplot as plt
    from jaxsph.io.plots import draw_particles
    fluid = np.array([[x, y, z] for x in (0.1, 0.2) for y in (0.1, 0.2) for z in (0.1, 0.2)])
    floor = np.array([[x, y, 0.0] for x in (0.1, 0.2) for y in (0.1, 0.2)])
    sides = np.array([[x, y, z] for x in (0.1, 0.2) for y in (0.0, 0.3) for z in (0.1, 0.2)])
    pos = np.concatenate([fluid, floor, sides])
    is_fluid = np.arange(len(pos)) < len(fluid)
    fig, ax = plt.subplots()
    _, walls = draw_particles(ax, pos, is_fluid=is_fluid, colorbar=False)
    assert len(walls.get_offsets()) == len(floor)
    _, walls2 = draw_particles(ax, pos[:, [0, 2]], is_fluid=is_fluid, colorbar=False)
    assert len(walls2.get_offsets()) == len(floor) + len(sides)
    plt.close(fig)
