"""review63: set-up costs before the first frame (big grids, long-lived sessions)."""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from rcq.volume import placement as PL

S = mi.ScalarTransform4f


def _medium(data, to_world, **volume):
    data = np.asarray(data, np.float32)
    return mi.load_dict({
        "type": "heterogeneous",
        "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(data[..., None] if data.ndim == 3 else data),
                    "to_world": to_world, **volume},
    })


def _status(field: str) -> int:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith(field):
                return int(line.split()[1]) * 1024
    raise KeyError(field)


def _evaluated_ramp_for(self, axis):
    """The probe's ramp as it was before review63: evaluated, a grid-sized array per axis."""
    ramp = _LAZY(self, axis)
    dr.eval(ramp)
    return ramp


_LAZY = PL._Probe._ramp_for


PLACEMENTS = {
    "rotated": ((20, 17, 23), S().translate([0.3, -1.2, 2.0]).rotate([0.6, 0.8, 0.0], 37).scale([0.6, 1.1, 2.4]),
                {}),
    "shear_repeat": ((16, 16, 16), S([[1, 0.5, 0.2, 0.1], [0, 1.2, 0.3, 0], [0.1, 0, 0.8, 0.4], [0, 0, 0, 1]]),
                     {"wrap_mode": "repeat"}),
    "mirror_far": ((12, 24, 9), S().translate([900.0, -400.0, 250.0]).rotate([0, 0, 1], 30).scale([2, 4, 6]),
                   {"wrap_mode": "mirror"}),
    "nearest": ((18, 21, 15), S().translate([0.5, 0, -1]).rotate([0, 0, 1], 30).scale([1, 2, 3]),
                {"filter_type": "nearest"}),
    "three_channels": ((10, 14, 12, 3), S().rotate([1, 1, 0], 25).scale([1.5, 0.7, 1.0]), {}),
    "one_voxel_axis": ((1, 32, 24), S().rotate([0, 0, 1], 20).scale([0.01, 1.0, 1.5]), {}),
}


@pytest.mark.parametrize("name", sorted(PLACEMENTS))
def test_placement_from_unevaluated_ramp_is_the_evaluated_ones_bit_for_bit(name, monkeypatch):
    """User: any scene with a gridvolume (its placement is read by ``grid_to_local`` at the first render).
    The probe's ramp tangent is now left unevaluated (only the voxels the lookups read are computed); the
    placement it decides must be the one the evaluated ramp decided, bit for bit, for trilinear and nearest
    filters, clamp/repeat/mirror, several channels, a grid far from the origin and a one-voxel axis. (Also
    checked at 256^3 and 512^3 with the rotated placement of benchmarks/placement_cost.py: equal.)"""
    shape, T, kw = PLACEMENTS[name]
    rng = np.random.default_rng(5)
    params = mi.traverse(_medium(rng.uniform(0.1, 2.0, shape), T, **kw))
    lazy = PL.grid_to_local(params)
    monkeypatch.setattr(PL._Probe, "_ramp_for", _evaluated_ramp_for)
    evaluated = PL.grid_to_local(params)
    np.testing.assert_array_equal(lazy.view(np.uint64), evaluated.view(np.uint64))


def test_placement_probe_allocates_no_grid_sized_ramp():
    """User: a scene with a big grid, first render (the placement probe runs once per grid). Before, the
    probe wrote one evaluated ramp per axis, each as large as the grid: at 512^3 three 512 MiB first-touch
    writes, grid_to_local 6.6-9.2 s of a loaded 2-core machine's first call (5.7 s of it the ramps) and +514
    MiB peak resident; after, 1.7 s (1.1 s of which is Mitsuba's two params.update() of the data) and +16 MiB.
    256^3: 0.74-1.6 s -> 0.5-0.7 s, +66 MiB -> +16 MiB. Here: a 160^3 grid (16 MiB per ramp); the peak
    resident memory the call adds must stay below a quarter of one ramp."""
    try:
        open("/proc/self/clear_refs", "w").close()
    except OSError:
        pytest.skip("no /proc/self/clear_refs to reset the peak resident set")
    n = 160
    i = dr.arange(mi.UInt32, n**3)
    data = mi.TensorXf(mi.Float(i % 7) * 0.1 + 0.05, (n, n, n, 1))
    T = S().translate([0.3, -1.2, 2.0]).rotate([0.6, 0.8, 0.0], 37).scale([0.6, 1.1, 2.4])
    med = mi.load_dict({"type": "heterogeneous", "sigma_t": {"type": "gridvolume", "data": data, "to_world": T}})
    del data, i
    params = mi.traverse(med)
    PL.grid_to_local(params)  # kernels compiled, Python-side caches warm
    dr.sync_thread()
    dr.flush_malloc_cache()  # no reuse of freed blocks: what the call allocates shows
    before = _status("VmRSS")
    with open("/proc/self/clear_refs", "w") as fh:
        fh.write("5")
    L = PL.grid_to_local(params)
    dr.sync_thread()
    added = _status("VmHWM") - before
    ramp = 4 * n**3
    assert added < ramp / 4, f"grid_to_local added {added / 2**20:.1f} MiB at peak (one ramp {ramp / 2**20:.0f} MiB)"
    err = np.abs(L - np.array(T.inverse().matrix, dtype=np.float64)).max()
    assert err < 1e-5


def _slab_render(integrator_type: str = "raycast"):
    from tests.conftest import grid_scene

    scene = mi.load_dict(grid_scene(np.full((4, 4, 4), 0.5), integrator={"type": integrator_type},
                                    env=[1.0, 1.0, 1.0], res=(4, 4)))
    return np.array(mi.render(scene, spp=1))


def test_variant_round_trip_keeps_the_plugin_classes_and_renders():
    """User: a notebook session with rcq imported that switches variants, scalar_rgb -> llvm_ad_rgb ->
    llvm_ad_mono -> llvm_ad_rgb -> llvm_ad_rgb. Before, each switch between JIT variants re-executed both plugin
    modules (importlib.reload: 18-24 ms of rcq's per switch, on top of Mitsuba's own 0.17-0.3 s reload of its AD
    integrators, which rcq does not cause; scalar <-> llvm switches cost rcq 20 us already), and the reload made
    new classes: a raycast integrator loaded before the round trip was no longer an instance of
    ``rcq.plugins.raycast.RaycastIntegrator``. Now a module runs once per variant and its namespace is put
    back on return (rcq's part of a switch 36 us); the classes derive from the current variant's base, and
    both plugins render the slab's exp(-1) in each variant."""
    from rcq.plugins import exact, raycast

    before = mi.load_dict({"type": "raycast"})
    cls_rgb = raycast.RaycastIntegrator
    try:
        mi.set_variant("scalar_rgb")
        with pytest.raises(Exception, match="not a JIT variant"):
            mi.load_dict({"type": "raycast"})
        mi.set_variant("llvm_ad_rgb")
        assert raycast.RaycastIntegrator is cls_rgb and raycast.VARIANT == "llvm_ad_rgb"
        np.testing.assert_allclose(_slab_render(), np.exp(-1.0), atol=1e-5)
        mi.set_variant("llvm_ad_mono")
        assert raycast.VARIANT == exact.VARIANT == "llvm_ad_mono"
        assert raycast.RaycastIntegrator.__mro__[1] is mi.SamplingIntegrator
        assert exact.ExactAbsorptionIntegrator.__mro__[1] is mi.SamplingIntegrator
        assert isinstance(mi.load_dict({"type": "raycast"}), raycast.RaycastIntegrator)
        np.testing.assert_allclose(_slab_render(), np.exp(-1.0), atol=1e-5)
        np.testing.assert_allclose(_slab_render("rcq_exact"), np.exp(-1.0), atol=1e-5)
        cls_mono = raycast.RaycastIntegrator
    finally:
        mi.set_variant("llvm_ad_rgb")
    mi.set_variant("llvm_ad_rgb")
    assert raycast.VARIANT == exact.VARIANT == "llvm_ad_rgb"
    assert raycast.RaycastIntegrator is cls_rgb and cls_mono is not cls_rgb
    assert raycast.RaycastIntegrator.__mro__[1] is mi.SamplingIntegrator
    assert isinstance(before, raycast.RaycastIntegrator)
    assert isinstance(mi.load_dict({"type": "raycast"}), raycast.RaycastIntegrator)
    np.testing.assert_allclose(_slab_render(), np.exp(-1.0), atol=1e-5)
    np.testing.assert_allclose(_slab_render("rcq_exact"), np.exp(-1.0), atol=1e-5)


def _origins_ref(sensor):
    """sensor_ray_origins as it was before review63: each origin against each kept one with np.allclose."""
    from rcq.march.extent import sensor_position

    p = sensor_position(sensor)
    out = [p]
    grid = np.linspace(0.0, 1.0, 9)
    u = [0.5, 0.0, 1.0, 0.0, 1.0] + list(np.repeat(grid, 9))
    v = [0.5, 0.0, 0.0, 1.0, 1.0] + list(np.tile(grid, 9))
    ray, _ = sensor.sample_ray(mi.Float(0.0), mi.Float(0.5), mi.Point2f(u, v), mi.Point2f(0.5, 0.5))
    o = np.array([np.asarray(ray.o.x), np.asarray(ray.o.y), np.asarray(ray.o.z)], dtype=np.float64).T
    for q in o.reshape(-1, 3):
        if np.all(np.isfinite(q)) and not any(np.allclose(q, r, rtol=0.0, atol=1e-6) for r in out):
            out.append(q)
    return out


@pytest.mark.parametrize("sensor", [
    {"type": "perspective", "fov": 40, "near_clip": 0.5},
    {"type": "perspective", "fov": 40, "near_clip": 1e-7},
    {"type": "orthographic"},
    {"type": "orthographic", "to_world": S().look_at([0, 0, 5], [0, 0, 0], [0, 1, 0]) @ S().scale([1e-7, 1e-7, 1])},
])
def test_sensor_ray_origins_are_the_pairwise_ones(sensor):
    """User: the first frame of any scene (and every new pose of a fly-through): raycast checks whether the
    camera's ray origins lie inside a volume. Its de-duplication of those 86 origins compared each with each
    kept one through np.allclose (3600 calls with a near_clip: sensor_ray_origins 0.35-0.41 s of a loaded
    2-core machine's first frame, _warn_camera_outside 0.36-0.42 s); now one array comparison per origin,
    0.008-0.013 s for both. The points kept, and their order, must be those of the pairwise loop: all 86 on a
    near plane, one for a pinhole with a tiny near_clip, clusters within 1e-6 merged."""
    from rcq.march.extent import sensor_ray_origins

    d = dict(sensor)
    d.setdefault("to_world", S().look_at([0.3, 0.2, 4], [0, 0, 0], [0, 1, 0]))
    d["film"] = {"type": "hdrfilm", "width": 16, "height": 12}
    cam = mi.load_dict(d)
    got, ref = sensor_ray_origins(cam), _origins_ref(cam)
    assert len(got) == len(ref)
    np.testing.assert_array_equal(np.array(got), np.array(ref))


def _tfs():
    from rcq.optics import transfer

    tfs = [transfer.LinearTF([[0.0, 0, 0, 0, 0.0], [0.3, 1, 0, 0, 0.2], [0.7, 0, 1, 0, 0.9], [1.0, 0, 0, 1, 0.4]]),
           transfer.LinearTF([[5.0, 1, 1, 1, 0.5]]),
           transfer.WindowTF(lo=0.1, hi=0.6, color=(1.0, 0.5, 0.2), alpha=0.7)]
    try:  # a TF built in code whose positions tie in float32 (eval_ref's other branch)
        tfs.append(transfer.LinearTF([[0.0, 0, 0, 0, 0.0], [1.0, 1, 0, 0, 0.3], [1.0 + 2**-40, 0, 1, 0, 0.8],
                                      [2.0, 0, 0, 1, 1.0]]))
    except Exception:  # noqa: BLE001 - refused at construction: nothing to check there
        pass
    return tfs


def test_tf_alpha_ref_is_eval_refs_alpha_bit_for_bit():
    """The TF checks of a scan (``rcq render scan.nii.gz``: tf_warnings) read opacities only; they now take
    ``alpha_ref``, which must give eval_ref's opacities exactly: values inside, beyond both ends, on the
    points, float32 ties, NaN and +-inf."""
    v = np.r_[np.linspace(-1.0, 3.0, 4001), 0.1, 0.6, np.float32(0.1), 1.0, 1.0 + 2**-40, 5.0, np.nan, np.inf, -np.inf,
              1e300]
    for tf in _tfs():
        a = tf.alpha_ref(v)
        b = tf.eval_ref(v)[1]
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(tf.alpha_ref(v.reshape(-1, 1)), b.reshape(-1, 1))


def test_scan_tf_checks_compute_no_colours(monkeypatch):
    """User: ``rcq render scan.nii.gz -o x.png`` of a 256^3 int16 scan (preset mr-generic): before its first
    frame, tf_warnings evaluated the TF's float64 twin on 2M sampled voxels three times, each with colours
    (three np.interp and a (2M, 3) float64 np.stack) that it threw away: 2.05 s of a loaded 2-core machine's
    set-up (0.46 s warm); now 0.43 s (0.17 s warm), the same warnings. Checked here: no colour is computed,
    and the warnings are those of eval_ref's opacities (a thin window that only interpolated values reach)."""
    from rcq.optics import transfer
    from rcq.scan import check

    rng = np.random.default_rng(3)
    data = rng.integers(0, 100, (20, 24, 28)).astype(np.float32)
    data[::2] = 0.0
    window = transfer.WindowTF(lo=0.25, hi=0.5, color=(1.0, 1.0, 1.0), alpha=1.0)  # no voxel inside
    linear = transfer.LinearTF([[0.0, 0, 0, 0, 0.0], [50.0, 1, 1, 1, 0.5], [99.0, 1, 1, 1, 1.0]])
    expected = {id(tf): check.tf_warnings(data, tf) for tf in (window, linear)}
    assert "only values interpolated" in " ".join(expected[id(window)])

    def colours(self, v):
        raise AssertionError("tf_warnings evaluated the TF's colours")

    monkeypatch.setattr(transfer.LinearTF, "eval_ref", colours)
    monkeypatch.setattr(transfer.WindowTF, "eval_ref", colours)
    for tf in (window, linear):
        assert check.tf_warnings(data, tf) == expected[id(tf)]


def test_scene_tf_checks_read_the_grid_without_copying_it():
    """User: ``rcq render scene.xml -o x.png`` of a scene with a big grid (``rcq render`` checks the scene's TF
    against its grid before rendering: scan.check.scene_warnings). Before, the check made a float32 host copy
    of the whole grid (np.array of the tensor) before the render made its own: 256^3, scene_warnings 3.4 s of
    a loaded 2-core machine (np.array alone 1.0-2.4 s: first touch of 64 MiB); now it reads the tensor's
    memory in place (np.asarray, on the CPU a view), 1.15 s, and its peak adds only the checks' strided
    sample. Here a 200^3 grid (31 MiB): the peak the call added was 52.6 MiB, now 21.9 MiB (the sample and its
opacities, float64); it must stay below the grid's size."""
    from rcq.scan.check import scene_warnings
    from tests.conftest import grid_scene

    try:
        open("/proc/self/clear_refs", "w").close()
    except OSError:
        pytest.skip("no /proc/self/clear_refs to reset the peak resident set")
    n = 200
    i = dr.arange(mi.UInt32, n**3)
    d = grid_scene(np.zeros((2, 2, 2)), integrator={"type": "raycast", "tf": "window", "tf_lo": 0.2, "tf_hi": 0.4})
    d["cube"]["interior"]["sigma_t"]["data"] = mi.TensorXf(mi.Float(i % 11) * 0.1, (n, n, n, 1))
    del i
    scene = mi.load_dict(d)
    expected = scene_warnings(scene)  # warm: imports, the TF's tables
    dr.sync_thread()
    dr.flush_malloc_cache()
    before = _status("VmRSS")
    with open("/proc/self/clear_refs", "w") as fh:
        fh.write("5")
    found = scene_warnings(scene)
    added = _status("VmHWM") - before
    grid = 4 * n**3
    assert found == expected
    assert added < grid, f"scene_warnings added {added / 2**20:.1f} MiB at peak (grid {grid / 2**20:.0f} MiB)"


def _block_bound_ref(values, k, wrap, op):
    """rcq.march.skip._block_bound as it was before review63: x, then y, then z over the whole grid."""
    from rcq.march.skip import _block_reduce, _outside_ends

    out = values
    for axis in (2, 1, 0):
        before, after = _outside_ends(out, axis, k, wrap)
        out = op(_block_reduce(out, axis, k, op), op(before, after))
    return out


@pytest.mark.parametrize("shape", [(37, 50, 61), (9, 17, 3), (1, 5, 8), (8, 8, 8), (16, 9, 1), (2, 2, 2), (17, 1, 33)])
def test_block_bounds_by_rows_are_the_whole_grid_ones(shape):
    """User: the first frame of any grid scene (empty-space skipping reads per-block bounds, computed once per
    grid: rcq.march.skip.data_bounds). They are now computed one row of blocks at a time (256^3: 0.76-1.5 s ->
    0.10 s on a loaded 2-core machine); the bounds must be the whole-grid passes' for every wrap mode, block
    size, ragged last blocks and one-voxel axes."""
    from rcq.march.skip import _block_bound, _block_extrema

    values = np.random.default_rng(sum(shape)).normal(size=shape).astype(np.float32)
    for wrap in ("clamp", "repeat", "mirror"):
        for k in (1, 2, 4, 8, 16):
            for op in (np.minimum, np.maximum):
                ref = _block_bound_ref(values, k, wrap, op)
                got = _block_bound(values, k, wrap, op)
                assert got.dtype == ref.dtype and got.shape == ref.shape
                np.testing.assert_array_equal(got, ref)
            lo, hi = _block_extrema(values, k, wrap)
            assert np.all(lo <= hi)


def test_placement_probe_kernels_are_the_same_on_every_call():
    """User: any grid scene's first render in a new process (``rcq render``, a notebook restarted): Dr.Jit's
    kernel cache on disk should make the placement probe compile nothing there. Dr.Jit writes a NumPy input's
    alignment into the kernel, and the probe's points were wherever NumPy put them, so with the ramp's
    arithmetic inside the probe's kernels (review63's first fix) 3 of its 6 kernels were compiled again in
    every process (warm cache: grid_to_local of an 83^3 grid 0.30-0.41 s, 0.22-0.3 s of it compiling); the
    points are now 64-byte aligned: nothing compiled, 0.04-0.06 s. Checked: three calls run the same kernels
    (the same hashes)."""
    T = S().translate([0.3, -1.2, 2.0]).rotate([0.6, 0.8, 0.0], 37).scale([0.6, 1.1, 2.4])
    params = mi.traverse(_medium(np.random.default_rng(0).random((11, 13, 17)), T))
    calls = []
    for _ in range(3):
        dr.set_flag(dr.JitFlag.KernelHistory, True)
        try:
            PL.grid_to_local(params)
            dr.sync_thread()
            calls.append([k["hash"] for k in dr.kernel_history() if str(k.get("type")) == "KernelType.JIT"])
        finally:
            dr.set_flag(dr.JitFlag.KernelHistory, False)
    assert calls[0] and calls[0] == calls[1] == calls[2]


def test_grid_checks_share_one_min_max_pass(monkeypatch):
    """User: the first frame of a big grid (and every step of a data fit, whose grid is rebound each
    iteration): the checks of a new grid (finite values, float32 range, the lookup tolerance) each took the
    data's min and max again, six passes over the grid (512^3: 0.69-0.75 s on a loaded 2-core machine), and
    the grid's value_range() two more later. Now one (min, max) is taken and shared, and kept as the grid's
    value_range (0.23-0.26 s). Checked: one extremes pass per new or rebound grid, the range kept is the data's,
    and NaN / Inf / out-of-range data are still refused."""
    from rcq.errors import SceneError
    from rcq.volume import grid as G
    from tests.conftest import grid_scene

    calls = []
    real = G._extremes
    monkeypatch.setattr(G, "_extremes", lambda data: calls.append(data.shape) or real(data))
    data = np.random.default_rng(2).uniform(0.1, 3.0, (12, 10, 14)).astype(np.float32)
    scene = mi.load_dict(grid_scene(data))
    (grid,) = G.find_grids(scene)
    assert calls == [(12, 10, 14)]
    assert grid._value_range == (float(data.min()), float(data.max())) == grid.value_range()
    params = mi.traverse(scene)
    key = next(k for k in params.keys() if k.endswith("sigma_t.data"))
    params[key] = mi.TensorXf(data[..., None] * 2)
    params.update()
    (rebound,) = G.find_grids(scene, previous=[grid])
    assert calls == [(12, 10, 14)] * 2 and rebound.value_range() == (2 * float(data.min()), 2 * float(data.max()))
    for bad, match in ((np.nan, "NaN/Inf"), (np.inf, "NaN/Inf"), (3e38, "float32 lookups hold")):
        d = data.copy()
        d[3, 4, 5] = bad
        with pytest.raises(SceneError, match=match):
            G.find_grids(mi.load_dict(grid_scene(d)))


def test_mitsuba_lookup_check_kernels_are_the_same_on_every_call():
    """User: ``rcq render scan.nii.gz`` in a new process (warm ~/.drjit cache): the check of rcq's grid against
    Mitsuba's lookups (189 points) passed float64 NumPy columns, read in place with their alignment written
    into the kernel, so it was compiled again in 2 of 3 processes (43-69 ms of a loaded machine); its points are
    now 64-byte aligned float32 copies: 0 of 4 processes compiled anything. Checked: five calls run the same
    kernel hashes."""
    from rcq.volume import grid as G
    from tests.conftest import grid_scene

    T = S().rotate([0, 0, 1], 20)
    (grid,) = G.find_grids(mi.load_dict(grid_scene(np.random.default_rng(4).random((9, 11, 13)), to_world=T)))
    calls = []
    for _ in range(5):
        dr.set_flag(dr.JitFlag.KernelHistory, True)
        try:
            assert G._check_against_mitsuba(grid, grid.medium) in (True, False)
            dr.sync_thread()
            calls.append([k["hash"] for k in dr.kernel_history() if str(k.get("type")) == "KernelType.JIT"])
        finally:
            dr.set_flag(dr.JitFlag.KernelHistory, False)
    assert calls[0] and all(c == calls[0] for c in calls)
    assert (grid.filter, grid.wrap) == ("trilinear", "clamp")
