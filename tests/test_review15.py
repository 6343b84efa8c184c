r"""A user's review with big and awkward sizes: 256^3 to 512^3 scans at 1024^2, many samples, every option
that costs memory or time. Each test's docstring says what the user did, what happened before and what
happens now, with the numbers measured at the big size (2-core Xeon, 24 GiB, llvm_ad_rgb, shared with other
work: times are ratios within one run)."""

from __future__ import annotations

import re
import tracemalloc
from types import SimpleNamespace

import mitsuba as mi
import numpy as np
import pytest

from rcq import cli
from rcq.march import adaptive
from rcq.march.skip import _block_extrema
from tests.conftest import grid_scene


def _old_derivative_bounds(data, to_local, resolution, k=8):
    """derivative_bounds as it was (each term from a float64 copy of the whole grid): the reference."""
    def max_abs_diff(axes):
        d = np.asarray(data, np.float64)
        for ax in axes:
            d = np.diff(d, axis=ax)
            pad = [(0, 0)] * 3
            pad[ax] = (0, 1)
            d = np.pad(d, pad, mode="edge")
        return _block_extrema(np.abs(d), k)[1]

    M = np.asarray(to_local, np.float64)[:3, :3]
    r = np.linalg.norm(M, axis=1) * np.array(resolution, np.float64)
    ax = {0: 2, 1: 1, 2: 0}
    G = sum(r[i] * max_abs_diff((ax[i],)) for i in range(3))
    H = sum(2.0 * r[i] * r[j] * max_abs_diff((ax[i], ax[j])) for i in range(3) for j in range(i + 1, 3))
    F = sum(r[i] ** 2 * max_abs_diff((ax[i], ax[i])) for i in range(3))
    return G, H, F, float(r.sum())


def _grid(data, to_local=None):
    """What derivative_bounds reads of a Grid."""
    shape = data.shape
    return SimpleNamespace(block_bounds={}, data_format="float32", stored_data=lambda: data,
                           stored_slab=lambda lo, hi: data[lo:hi],
                           to_local=np.eye(4) if to_local is None else to_local,
                           resolution=(shape[2], shape[1], shape[0]))


@pytest.mark.parametrize("shape", [(2, 2, 2), (3, 5, 4), (9, 17, 12), (33, 10, 8), (65, 17, 9), (70, 24, 41)])
def test_error_targets_derivative_bounds_are_the_whole_grids_bit_for_bit(rng, shape):
    """The slab-by-slab derivative bounds (see the test below) are those of the whole grid's differences,
    bit for bit, on grids whose z extent is below, at and beyond a slab and a block (``L % 8 == 1``
    included: a last block of one slice) and an anisotropic ``to_local``."""
    data = rng.normal(size=shape).astype(np.float32)
    to_local = np.diag([0.5, 1.3, 2.0, 1.0])
    got = adaptive.derivative_bounds(_grid(data, to_local))
    want = _old_derivative_bounds(data, to_local, (shape[2], shape[1], shape[0]))
    for g, w in zip(got[:3], want[:3], strict=True):
        assert g.shape == w.shape and g.dtype == w.dtype
        assert np.array_equal(g, w)
    assert got[3] == want[3]


def test_error_targets_derivative_bounds_take_a_slab_of_the_grid_at_a_time(rng):
    """A user renders a 512^3 scan with ``error_target=0.001``. Before, the first frame (64^2, 1 spp) took
    49 s, about 45 of them in ``derivative_bounds`` (the blocks' bounds on the data's first and second
    differences, cProfile), and peaked at 5.19 GiB resident for a 0.5 GiB grid (the same frame without
    error_target: 2.67 GiB):
    each of the 9 terms made a float64 copy of the whole grid, its difference, a padded copy and its
    magnitude, then the min and max of every block though only the max is used (24 bytes per voxel in
    NumPy's arrays at the peak, whatever the size). Now the differences are made one slab of z-slices at
    a time and reduced over x and y at once (the z reduction runs on arrays of 1/64 of the grid): the same
    bounds bit for bit (test above); at 512^3 the first frame takes 36 s and peaks at 2.67 GiB, what the
    frame without error_target peaks at (BENCHMARKS.md, "error_target's set-up on a 512^3 grid"). 128^3:
    NumPy's peak is asserted below 12 bytes per voxel (6.3 measured; 24.1 before)."""
    n = 128
    data = rng.random((n, n, n), dtype=np.float32)
    tracemalloc.start()
    try:
        adaptive.derivative_bounds(_grid(data))
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak / n**3 < 12.0, f"{peak / n**3:.1f} bytes per voxel"


@pytest.mark.parametrize("fmt", ["float16", "uint8"])
def test_error_target_on_a_float16_or_uint8_grid_keeps_no_float64_copy(rng, fmt):
    """A user stores a 256^3 scan as ``data_format="uint8"`` (a quarter of float32's memory, README "Speed")
    and renders it with ``error_target=0.001``. Before, the resident set after the frame was 0.50 GiB
    against 0.40 GiB without error_target (0.1 GiB = 8 bytes per voxel: 1 GiB at 512^3, for a uint8
    grid whose device copy is 138 MiB): the derivative bounds read ``Grid.stored_data()``, the whole
    grid's stored values in float64, which the grid then kept for the session. Now the bounds decode
    one slab at a time (``Grid.stored_slab``): the grid holds no float64 copy after the frame, and the
    bounds are those of ``stored_data()``'s values, bit for bit."""
    z, y, x = np.mgrid[0:20, 0:12, 0:10] / 10.0
    data = (np.exp(-((x - .5) ** 2 + (y - .6) ** 2 + (z - 1.0) ** 2) / 0.2)
            + 0.05 * rng.random((20, 12, 10))).astype(np.float32)
    integ = {"type": "raycast", "tf": "linear", "tf_points": "0 0 0 0 0; 1 1 1 1 0.8", "data_format": fmt,
             "error_target": 1e-3}
    scene = mi.load_dict(grid_scene(data, integrator=integ, env=[1, 1, 1]))
    mi.render(scene, spp=1)
    grid = scene.integrator().renderer.grid(scene)
    assert grid.data_format == fmt
    assert ("deriv", 8, fmt) in grid.block_bounds  # the pass ran
    assert not grid._stored, "a float64 copy of the whole grid is kept"
    got = grid.block_bounds[("deriv", 8, fmt)]
    want = _old_derivative_bounds(grid.stored_data(), grid.to_local, grid.resolution)
    for g, w in zip(got[:3], want[:3], strict=True):
        assert np.array_equal(g, w)


def test_a_render_is_refused_for_its_pixels_and_mitsubas_lane_limit_not_per_sample(monkeypatch):
    """A user renders the demo at 2048^2 with 48 spp (``rcq render demo -D res=2048 --spp 48``). Before, it
    was refused: "2048x2048 pixels x 48 samples = 2.01e+08 samples at once need about 24 GiB, 22.9 GiB are
    available" (128 bytes taken per sample), yet ``mi.render`` renders it in 57 s with a peak of 0.29 GiB
    (0.17 GiB at 256^2, 1 spp): the march is one symbolic kernel and the film's adds are in it, so a sample
    holds no memory (1024^2 at 16 spp peaks where 256^2 at 1 spp does, 0.17 GiB, for the demo, iso,
    absorb, scatter, ``pre`` with Phong, preintegrated, fixed point back to front). What grows is the
    pixels: 104 bytes each through ``rcq render`` (1.97 GiB at 4096^2 against 0.26 at 512^2). Now the
    memory check counts 128 bytes per pixel, and the samples are bounded by the 2^32 lanes Mitsuba traces
    in one pass. Here with 4 GiB available: 2048^2 x 48 spp passes (was refused), 8192^2 (8.6 GB of
    pixels) and 2048^2 x 1024 spp (2^32 lanes) are refused, each saying what to lower."""
    import rcq.scenes
    from rcq.errors import OptionError
    from rcq.io import volfile
    from rcq.io.scene import check_scene

    monkeypatch.setattr(volfile, "available_memory", lambda: 4 * 2**30)
    demo = rcq.scenes.path("demo.xml")
    check_scene(mi.load_file(demo, res="2048"), spp=48)
    with pytest.raises(OptionError, match=r"8192x8192 pixels need about 8 GiB, 4 GiB are available: lower the "
                                          r"image size"):
        check_scene(mi.load_file(demo, res="8192"), spp=1)
    with pytest.raises(OptionError, match=r"2048x2048 pixels x 1024 samples = 4.29e\+09 samples at once: "
                                          r"mi.render traces at most 2\^32"):
        check_scene(mi.load_file(demo, res="2048"), spp=1024)


def test_the_grid_memory_check_counts_what_order_post_adds_and_refuses_pre_by_name(tmp_path, monkeypatch):
    """A user with a 1024^3 scan (4 GiB in float32) on a 24 GiB machine renders it in the default
    ``order="post"``. Before, every grid was checked at 24 bytes per voxel for what rcq adds (its copy, the
    lookup and a pre-classified RGBA grid, whatever the order) and at 28 from a ``.vol`` header with
    Mitsuba's copy: 24 GiB for 1024^3, refused, though post adds 6.5 to 7.4 bytes per voxel from 384^3 to
    512^3 (benchmarks/memory.py: 0.68 and 1.15 GiB added; 9.2 to 10.2 in all at 512^3); ``order="pre"``
    adds 34 to 38 per voxel (1.99 and 4.11 GiB), more than the 24 checked, so a grid that passed could
    still exhaust the memory while classifying. Now the grid is checked at 12 bytes per voxel (16 from a
    header), and ``order="pre"`` at 32 more per padded voxel just before it classifies, refused with an
    OptionError naming ``order='post'``. Here: a 16^3 grid given 100 KB renders in post (49 KB checked;
    before, 98 KB, and 115 KB from the header), and pre (340 KB) is refused before classifying."""
    from rcq.errors import OptionError, SceneError
    from rcq.io import volfile
    from rcq.io.scene import render

    data = np.linspace(0, 1, 16**3, dtype=np.float32).reshape(16, 16, 16)
    vol = tmp_path / "g.vol"
    volfile.write_vol(str(vol), data)
    # (review74: 8.5 bytes per voxel, 34.8 KB, besides RENDER_BYTES, 40 MiB for any render, left out here;
    # review15's 16 counted a host copy review70 removed; pre's 24 bytes per padded voxel: 255 KB)
    monkeypatch.setattr(volfile, "RENDER_BYTES", 0)
    volfile.check_vol(str(vol), memory=100_000)
    with pytest.raises(SceneError, match="8.5 bytes per voxel"):
        volfile.check_vol(str(vol), memory=30_000)
    monkeypatch.setattr(volfile, "available_memory", lambda: 100_000)
    integ = {"type": "raycast", "tf": "linear", "tf_points": "0 0 0 0 0; 1 1 1 1 0.8"}
    img = render(mi.load_dict(grid_scene(data, integrator=integ, env=[1, 1, 1])), spp=1)
    assert np.isfinite(img).all()
    scene = mi.load_dict(grid_scene(data, integrator={**integ, "order": "pre"}, env=[1, 1, 1]))
    with pytest.raises(Exception) as info:  # from inside mi.render: Dr.Jit's RuntimeError around it
        render(scene, spp=1)
    chain, exc = [], info.value
    while exc is not None:
        chain.append(exc)
        exc = exc.__cause__ or exc.__context__
    ours = [e for e in chain if isinstance(e, OptionError)]
    assert ours, chain
    assert re.match(r"order='pre' classifies the 16x16x16 grid into an RGBA grid, about .* GiB more \(24 bytes "
                    r"per voxel\), but .* GiB are available: use order='post'", str(ours[0]))
    assert cli._friendly(info.value).startswith("order='pre' classifies")  # rcq's one line


def test_the_exact_reference_integrates_a_chunk_of_rays_at_a_time(rng, monkeypatch):
    """A user runs ``rcq compare`` on their own 256^3 absorption grid (the absorb scene's XML pointing at
    it); the exact float64 reference (``rcq_exact``) of a 48^2 image at 4 spp peaked at 1.83 GiB resident
    and took 10.3 s (raycast: 0.47 GiB): ``optical_depth_exact`` made every ray's X + Y + Z + 2 plane
    crossings at once, float64 arrays of rays x 770 points (and three coordinates each in the trilinear
    lookup), so the memory grew with the pixels times the resolution (a 256^2 image on a 512^3 grid: tens
    of GiB). Now the rays are integrated in chunks of 2^18 points: 0.59 GiB and 5.4 s, the same EXR byte
    for byte. Here: 16000 rays on a 40^3 grid, NumPy's peak (tracemalloc) under 64 MB (49.5 MB at 6000
    rays, where it was 136 MB, in proportion to the rays), and each ray's depth the same bit for bit as
    all rays at once."""
    from rcq.march import exact
    from rcq.volume.grid import find_grid

    data = rng.random((40, 40, 40)).astype(np.float32)
    grid = find_grid(mi.load_dict(grid_scene(data)))
    n = 16000
    o = np.tile([0.1, -0.2, 4.0], (n, 1)) + rng.uniform(-0.3, 0.3, (n, 3))
    d = np.tile([0.0, 0.0, -1.0], (n, 1)) + rng.uniform(-0.3, 0.3, (n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    tracemalloc.start()
    try:
        tau = exact.optical_depth_exact(grid, o, d)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert (tau > 0).mean() > 0.5  # most rays cross the grid
    assert peak < 64e6, f"{peak / 1e6:.0f} MB"
    monkeypatch.setattr(exact, "_CHUNK_POINTS", 1 << 40)  # all rays at once, as before
    assert np.array_equal(tau, exact.optical_depth_exact(grid, o, d))


def test_a_turntable_says_each_frame_as_it_is_done(tmp_path, capsys):
    """A user renders a turntable of a 256^3 scan, ``rcq render scan.npy -o turn.mp4 --orbit 72 --res 1024
    --spp 16``; one such frame takes 57 to 75 s here, so the command ran over an hour. Before, it said
    nothing until the movie was written: ``render_orbit`` takes a ``progress`` callback that the command
    line never passed (``-q``, "no per-step lines", had nothing to turn off). Now each frame is a line on
    stdout as it is done (``frame k/n: azimuth ... in ... s``, as sweep's), and ``-q`` turns them off."""
    from rcq import cli

    z, y, x = np.mgrid[0:12, 0:12, 0:12] / 11.0
    scan = tmp_path / "blob.npy"
    np.save(scan, np.exp(-((x - .5) ** 2 + (y - .5) ** 2 + (z - .5) ** 2) / 0.1).astype(np.float32))
    args = ["render", str(scan), "-o", str(tmp_path / "turn.gif"), "--orbit", "3", "--res", "16", "--spp", "1"]
    assert cli.main(args) == 0
    out = capsys.readouterr().out
    assert [line.split(":")[0] for line in out.splitlines() if line.startswith("frame ")] == \
        ["frame 1/3", "frame 2/3", "frame 3/3"], out
    assert cli.main([*args, "-q"]) == 0
    assert "frame 1/3" not in capsys.readouterr().out
