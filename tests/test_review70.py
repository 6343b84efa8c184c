"""review70: set-up costs of big grids left after review63 (benchmarks/first_frame.py)."""

from __future__ import annotations

import os
import tempfile

import numpy as np


def _ct(n=40, nz=24):
    """A CT phantom in HU, (Z, Y, X) int16: air, a soft-tissue body (40) and a bone rod (1200)."""
    z, y, x = np.mgrid[0:nz, 0:n, 0:n].astype(np.float64)
    c = (n - 1) / 2
    a = np.full((nz, n, n), -1000, np.int16)
    a[np.hypot((x - c) / (0.35 * n), (y - c) / (0.25 * n)) < 1] = 40
    a[np.hypot((x - c) / (0.1 * n), (y - c - 0.1 * n) / (0.1 * n)) < 1 + 0.02 * (z - nz / 2)] = 1200
    return a


def test_a_scans_render_writes_no_volume_file_and_renders_the_written_scenes_image(tmp_path, monkeypatch):
    r"""``rcq render scan.nii.gz -o scan.png``. Before: the scan was written as a float32 ``.vol`` into a
    temporary folder beside its scene XML (64 MiB, 0.8-1.1 s at 256^3), which Mitsuba then read and parsed
    again (scene load 2.9-3.2 s in all, 1.4-4.7 s measured across sessions), before the render. Now the same
    XML is parsed by Mitsuba's parser with the scan's values given to the gridvolume as a tensor: nothing is
    written (no temporary folder either), the scene loads in 0.16-0.43 s, the whole render of a 256^3 NIfTI at
    64^2 in 1.7-3.3 s, before 5.7-7.0 s (alternating runs, loaded 2-core VM). The image is the one the written
    scene renders (``rcq scene`` then ``rcq render scene.xml``), bit for bit, RGB and alpha; here with a
    mirroring direction and anisotropic voxels."""
    import rcq.scan.scene as scene_module
    from rcq import scan as rs
    from rcq.io.readers import Scan
    from rcq.io.scene import load_scene, render

    direction = np.array([[-1.0, 0, 0], [0, 0.8, -0.6], [0, 0.6, 0.8]])  # det -1: stored left-handed
    scan = Scan(data=_ct(), spacing=np.array([0.7, 0.9, 2.0]), origin=np.array([10.0, -4.0, 3.0]),
                direction=direction, source="ct", format="npy")
    prep = rs.prepare(scan, res=32, warn=lambda line: None)
    written = []
    real = scene_module.write_vol
    monkeypatch.setattr(scene_module, "write_vol", lambda p, d: (written.append(p), real(p, d)))
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(tmp))
    img = np.array(rs.render_scan(prep))
    assert written == [] and os.listdir(tmp) == [], (written, os.listdir(tmp))
    assert img[..., 3].max() > 0.2 and img[..., :3].std() > 1e-3
    # the scene rcq scene writes, rendered as rcq render scene.xml renders it
    centred = rs.render.dataclasses.replace(prep, scan=rs.render.centred(prep.scan))
    xml = rs.write(centred, str(tmp_path / "scene.xml"))
    assert len(written) == 1
    ref = np.array(render(load_scene(xml), spp=prep.settings.spp))
    assert ref.shape == img.shape and np.array_equal(ref, img), np.abs(ref - img).max()


def test_a_scans_loaded_grid_keeps_its_values_when_the_scan_changes(tmp_path):
    """The tensor given to the gridvolume is rcq's own float32 copy: Dr.Jit reads NumPy memory in place, so a
    tensor of the scan's own float32 array would change with it. Changing the scan's array after the scene is
    loaded changes nothing in the scene (its grid equals the values at loading)."""
    import mitsuba as mi

    from rcq import scan as rs
    from rcq.io.readers import Scan
    from rcq.scan.scene import load_scene

    data = (_ct(16, 12).astype(np.float32) + 1000.0) / 10.0
    scan = Scan(data=data, spacing=np.ones(3), origin=np.zeros(3), direction=np.eye(3), source="f", format="npy")
    prep = rs.prepare(scan, res=16, warn=lambda line: None)
    scene = load_scene(scan, prep.tf, prep.settings)
    before = data.copy()
    data[...] = -5.0
    grid = np.array(mi.traverse(scene)["scan.interior_medium.sigma_t.data"])
    assert grid.shape == before.shape + (1,) and np.array_equal(grid[..., 0], before)


def test_a_scans_serial_orbit_writes_no_volume_file_and_keeps_the_written_scenes_key(tmp_path, monkeypatch):
    r"""``rcq render scan.nii.gz --orbit 2 -o turn.gif`` (no workers). Before: as a single render, the scan was
    written as a float32 ``.vol`` into a temporary folder (0.8-1.1 s at 256^3), hashed for the frames' key,
    then read and parsed by Mitsuba (2.9-3.2 s with the write, 256^3). Now the scene is loaded as
    ``render_scan`` loads it (nothing written) and the frames' key is computed from the XML text and the
    SHA-256 of the bytes the ``.vol`` would hold: the same key as the written scene's (an orbit interrupted
    before resumes with its frames); a second run renders the same frames."""
    import rcq.scan.scene as scene_module
    from rcq import scan as rs
    from rcq.io.readers import Scan
    from rcq.scan import render as R

    scan = Scan(data=_ct(24, 16), spacing=np.array([0.7, 0.7, 2.0]), origin=np.zeros(3), direction=np.eye(3),
                source="ct", format="npy")
    prep = rs.prepare(scan, res=16, warn=lambda line: None)
    centred = R.dataclasses.replace(prep, scan=R.centred(prep.scan))
    looks = [[[0.0, -100.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 1.0]]]
    xml = rs.write(centred, str(tmp_path / "w" / "scene.xml"))
    assert R._scan_orbit_key(centred, {"shading": "none"}, 1, looks) == R._orbit_key(xml, {"shading": "none"}, 1,
                                                                                      looks)
    written = []
    real = scene_module.write_vol
    monkeypatch.setattr(scene_module, "write_vol", lambda p, d: (written.append(p), real(p, d)))
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(tmp))
    out = str(tmp_path / "turn.gif")
    first = R.render_orbit(prep, out, 2, keep_frames=True)
    assert written == [] and os.listdir(tmp) == [], (written, os.listdir(tmp))
    assert first["kept"] == 0 and all(f is not None and f.std() > 0 for f in first["images"])
    again = R.render_orbit(prep, out, 2, keep_frames=True)
    assert again["kept"] == 0  # the movie was written, its frames' store removed: rendered again, alike
    assert all(np.array_equal(a, b) for a, b in zip(first["images"], again["images"], strict=True))


def test_a_grid_is_read_in_place_not_copied_and_later_writes_do_not_reach_it(tmp_path):
    r"""``rcq render scene.xml`` of a big grid, or ``rcq render scan.nii.gz``: rcq's grid reader made a host copy of
    the gridvolume's tensor (``np.array``, 4 bytes per voxel: 0.9-1.0 s at 256^3 where a loaded VM backs fresh
    memory lazily, 0.06 s once it is backed; and for a scan a second copy of rcq's own float32 copy). Now, on
    LLVM, the grid reads the tensor's own memory, read-only, holding the tensor's array: the memory stays
    valid when the scene and its tensor are gone, and a later ``dr.scatter`` into the scene's tensor (or into
    ``mi.traverse``'s parameter, then ``params.update()``) writes into a copy (Dr.Jit's copy on write): the
    grid keeps the values it was read with, as its copy did. Measured (benchmarks/first_frame.py, 256^3):
    see the commit."""
    import gc

    import drjit as dr
    import mitsuba as mi

    from rcq import scan as rs
    from rcq.io.readers import Scan
    from rcq.scan.scene import load_scene
    from rcq.volume.grid import find_grids

    data = (_ct(16, 12).astype(np.float32) + 1000.0) / 10.0
    scan = Scan(data=data, spacing=np.ones(3), origin=np.zeros(3), direction=np.eye(3), source="f", format="npy")
    prep = rs.prepare(scan, res=16, warn=lambda line: None)
    scene = load_scene(scan, prep.tf, prep.settings)
    tensor = mi.traverse(scene)["scan.interior_medium.sigma_t.data"]
    (grid,) = find_grids(scene)
    assert np.shares_memory(grid.data, tensor.numpy()) and not grid.data.flags.writeable
    assert np.array_equal(grid.data, data) and not np.shares_memory(grid.data, data)
    # a scene of the user's tensor, written into afterwards, then gone
    S = mi.ScalarTransform4f
    user = mi.load_dict({"type": "scene", "cube": {"type": "cube", "bsdf": {"type": "null"}, "interior": {
        "type": "heterogeneous", "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(data[..., None]),
                                             "to_world": S().translate([-1, -1, -1]).scale(2)}}}})
    params = mi.traverse(user)
    key = "cube.interior_medium.sigma_t.data"
    (mine,) = find_grids(user)
    assert np.shares_memory(mine.data, params[key].numpy()) and np.array_equal(mine.data, data)
    dr.scatter(params[key].array, mi.Float(-7.0), mi.UInt32(0, 5, 99))
    params.update()
    dr.eval(params[key])
    assert float(params[key].array[5]) == -7.0 and np.array_equal(mine.data, data)
    dr.scatter_reduce(dr.ReduceOp.Add, tensor.array, mi.Float(3.0), mi.UInt32(1))
    dr.eval(tensor)
    assert np.array_equal(grid.data, data)
    del user, params, scene, tensor
    gc.collect()
    junk = [dr.full(mi.Float, 123.0, data.size) + float(i) for i in range(8)]  # the freed memory reused
    dr.eval(junk)
    assert np.array_equal(mine.data, data) and np.array_equal(grid.data, data)


def test_an_albedo_grid_is_read_without_a_host_copy():
    r"""A medium whose albedo is a ``gridvolume`` (a cloud with a grey albedo grid, 48^3): find_grids read its
    range and mean from a host copy of it (``np.array``, 4 bytes per voxel and channel: 432 KiB here, 512 MiB
    for a 512^3 grid). Now it reads the tensor's memory in place: NumPy's peak while reading the grids stays
    below the albedo grid's size (before: above it), with the same range, mean and grey flag."""
    import tracemalloc

    import drjit as dr
    import mitsuba as mi

    from rcq.volume.grid import find_grids

    n = 48
    z, y, x = np.mgrid[0:n, 0:n, 0:n].astype(np.float32) / n
    sigma = np.ascontiguousarray((1.0 + x + y * z)[..., None], np.float32)
    albedo = np.ascontiguousarray((0.2 + 0.6 * x * y)[..., None], np.float32)
    S = mi.ScalarTransform4f
    to_world = S().translate([-1, -1, -1]).scale(2)
    scene = mi.load_dict({"type": "scene", "cube": {"type": "cube", "bsdf": {"type": "null"}, "interior": {
        "type": "heterogeneous",
        "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(sigma), "to_world": to_world},
        "albedo": {"type": "gridvolume", "data": mi.TensorXf(albedo), "to_world": to_world}}}})
    dr.eval()
    find_grids(scene)  # kernels and imports once
    tracemalloc.start()
    try:
        (grid,) = find_grids(scene)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < albedo.nbytes, (peak, albedo.nbytes)
    (res, lo, hi, mean, grey) = grid.albedo_grid
    assert res == (n, n, n) and grey and grid.albedo is None
    assert (lo, hi) == (float(albedo.min()), float(albedo.max()))
    assert mean == float(albedo.mean(dtype=np.float64))
