"""review124: error_target with order='pre' (trilinear and Goss) and 'preintegrated' (issue 19).

Before, ``RaycastOptions(order="pre", error_target=1/255)`` and ``order="preintegrated"`` raised
OptionError ("it cannot be used with order='pre' (the bound needs the TF of the value)" / "(its table
holds one step length)"). Now pre takes the bound of its classified grid's own channels
(:func:`rcq.march.adaptive.pre_block_rates`) and pre-integration the bound of the linear-data
assumption, with a table per power-of-two step (:class:`rcq.volume.preintegrate.LeveledTable`).
"""

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from rcq.errors import OptionError
from rcq.io.scene import load_scene, render
from rcq.options import RaycastOptions
from tests.conftest import grid_scene

LSB = 1.0 / 255.0

#: TFs of the tests (value, r, g, b, alpha): smooth ramps; opacity 0 to 0.3 over 5 % of the range (steep);
#: opacity 0 to 0.99 over half the range, then 0.99 (near opaque)
TFS = {"smooth": [[0.0, 0, 0, 0, 0], [0.3, 0.2, 0.5, 0.9, 0.05], [0.7, 1.0, 0.6, 0.2, 0.3], [1.0, 1.0, 1.0, 1.0, 0.5]],
       "steep": [[0.0, 0, 0, 0, 0], [0.4, 0.1, 0.2, 0.9, 0.0], [0.45, 1.0, 0.6, 0.2, 0.3], [1.0, 1.0, 1.0, 1.0, 0.3]],
       "opaque": [[0.0, 0, 0, 0, 0], [0.1, 0.9, 0.5, 0.2, 0.0], [0.6, 0.2, 0.9, 0.4, 0.99], [1.0, 0.2, 0.9, 0.4, 0.99]]}
MODES = {"pre": {"order": "pre"}, "pre_goss": {"order": "pre", "interpolation": "goss"},
         "preintegrated": {"order": "preintegrated"}}


def _scene(tf_points, mode, n=16, res=16, seed=4):
    rng = np.random.default_rng(seed)
    z, y, x = np.meshgrid(*(np.linspace(0, 1, n),) * 3, indexing="ij")
    data = np.zeros((n, n, n))
    for _ in range(3):  # smooth blobs
        c = rng.uniform(0.25, 0.75, 3)
        data += 0.6 * np.exp(-((x - c[0]) ** 2 + (y - c[1]) ** 2 + (z - c[2]) ** 2) / 0.04)
    T4 = mi.ScalarTransform4f().rotate([1.0, 0.6, 0.2], 37.0)  # oblique rays: the cross terms count
    integ = {"type": "raycast", "tf": "linear", "tf_points": "; ".join(" ".join(map(str, p)) for p in tf_points),
             "termination": 0.0, **MODES[mode]}
    scene = mi.load_dict(grid_scene(np.minimum(data, 1.0).astype(np.float32), integrator=integ, to_world=T4,
                                    res=(res, res)))
    scene.integrator().renderer.count_samples = True
    return scene, scene.integrator().renderer


def _shot(scene, r, **opts):
    r.set_options(**opts)
    img = np.array(render(scene, seed=1), np.float64)[..., :3]
    return img, float(dr.sum(r.last_steps)[0])


#: (tf, mode) -> the target (LSB) at which the rays' steps differ from the h/64 clamp's (measured: the
#: adaptive render takes 0.16 to 0.65 of the f = 64 render's samples there); None: every ray at the clamp
#: at 1 to 16 LSB (the near-opaque TF's factors 1/(1 - alpha)^2; the bound is worst case)
TARGETS = {("smooth", "pre"): 1, ("smooth", "pre_goss"): 1, ("smooth", "preintegrated"): 1,
           ("steep", "pre"): 4, ("steep", "pre_goss"): 4, ("steep", "preintegrated"): 16}


#: (session 34) the default run's cases: each TF and each mode once
_TARGET_KEPT = {("opaque", "pre_goss"), ("smooth", "preintegrated"), ("steep", "pre")}


# slow tier (session 34): the default run keeps each TF (smooth, steep, near-opaque) and each mode under the target in
# tests/test_review124.py::test_target_met_against_the_converged_render's cases of _TARGET_KEPT
@pytest.mark.parametrize("tf, mode", [
    (tf, mode) if (tf, mode) in _TARGET_KEPT else pytest.param(tf, mode, marks=pytest.mark.slow)
    for tf in sorted(TFS) for mode in sorted(MODES)], ids=lambda v: v)
def test_target_met_against_the_converged_render(mode, tf):
    """A user renders a small oblique volume (16^3, three smooth blobs) with order=pre (trilinear or Goss) or
    preintegrated and error_target (samples_per_voxel=0.5, so the step may grow to 2h), under a smooth, a steep
    (opacity 0 to 0.3 over 5 % of the range) and a near-opaque TF (0.99). Before: OptionError. Now the largest
    pixel error against the f = 64 render is under the target (measured: 0.0015 to 0.03 LSB at 1 to 16 LSB);
    the uniform f = 0.5 misses it (8.6 to 81 LSB: the check can fail), and where the bound lets the steps grow
    the adaptive render takes at most 0.7 of the f = 64 render's samples. The near-opaque TF keeps every ray at
    the h/64 clamp (0.99 to 1.00 of the samples): there the check is of the clamp's own step and level table."""
    scene, r = _scene(TFS[tf], mode)
    r.count_samples = True
    eps = TARGETS.get((tf, mode), 1) * LSB
    ref, n_ref = _shot(scene, r, samples_per_voxel=64.0, error_target=0.0)
    img, n_ad = _shot(scene, r, samples_per_voxel=0.5, error_target=eps)
    coarse, _ = _shot(scene, r, samples_per_voxel=0.5, error_target=0.0)
    err = np.abs(img - ref).max()
    assert err <= eps, err / LSB
    assert np.abs(coarse - ref).max() > eps
    if (tf, mode) in TARGETS:
        assert n_ad < 0.7 * n_ref, (n_ad, n_ref)


# slow tier (session 34): the default run keeps pre's block rates against the twin in
# tests/test_review124.py::test_step_sequence_follows_the_float64_twin[pre_goss] (the same pre_block_rates)
@pytest.mark.parametrize("mode", [pytest.param("pre", marks=pytest.mark.slow), "pre_goss", "preintegrated"])
def test_step_sequence_follows_the_float64_twin(rng, mode):
    """The float64 twin (rcq.march.march_ref) walks the blocks on its own, takes the rates of its own classified
    grid (pre) and rounds the step to a table's (h/f) 2^-k (preintegrated): the kernel's sample count per ray,
    ceil((t1 - t0) / dt), agrees with the twin's to one at a ceil, and the images agree (99 % of the rays within
    2e-4). Before: OptionError for both orders."""
    from rcq.march.intervals import local_ray
    from rcq.march.march_ref import adaptive_step_ref, march_ref
    from rcq.optics.transfer import LinearTF
    from rcq.volume.classify import classify_voxels_ref
    from tests.march.test_adaptive import _grid, _march, _rays

    grid = _grid(rng)
    tf = LinearTF(TFS["smooth"])
    o, d = _rays(rng, 1500, grid)
    ak, bk, hit, tn, tf_ = local_ray(grid.to_local, mi.Point3f(*o.T.astype(np.float32)),
                                     mi.Vector3f(*d.T.astype(np.float32)))
    a, b = (np.array(v, np.float64).T for v in (ak, bk))
    t0, t1 = np.maximum(np.array(tn, np.float64), 0.0), np.array(tf_, np.float64)
    active = np.array(hit) & (t1 > t0)
    opts = RaycastOptions(tf=tf, termination=0.0, error_target=LSB, samples_per_voxel=0.5,
                          empty_space_skipping=False, **MODES[mode])
    rgba = classify_voxels_ref(grid, opts, (), (0.0, 0.0, 1.0)).astype(np.float32) if mode != "preintegrated" \
        else None
    dt = adaptive_step_ref(grid, opts, a, b, np.where(active, t0, 0), np.where(active, t1, 0), active, 0.0, rgba)
    h = grid.voxel_length
    # the steps differ between rays (the blob's placement sets by how much: over 340 seeds the ratio of the least
    # step to the largest was at most 0.67 in pre and Goss, 0.5 in preintegrated; CI met 0.65 against an old 0.6)
    assert dt[active].min() < 0.9 * dt[active].max()
    if mode == "preintegrated":  # a table's step: (h/f) 2^-k
        k = np.log2(2 * h / dt[active])
        assert np.allclose(k, np.round(k), atol=1e-9) and k.max() <= 7
    C, T, steps = _march(grid, opts, o, d)
    n_ref = np.where(active, np.ceil((t1 - t0) / dt), 0)
    assert np.mean(np.abs(steps - n_ref) > 1) < 0.002
    C_ref, T_ref = march_ref(grid, opts, o, d)
    assert np.quantile(np.abs(T - T_ref), 0.99) < 2e-4
    assert np.quantile(np.abs(C - C_ref).max(axis=1), 0.99) < 2e-4


_SKIP_OPTIONS = [{}, {"compositing": "back_to_front"}, {"accumulation_bits": 16}, {"jitter": True}]
#: (session 34) the default run's cases: each mode and each option once (each case its own kernels)
_SKIP_KEPT = {("pre_goss", 0), ("pre", 1), ("preintegrated", 2), ("pre", 3)}


# slow tier (session 34): the default run keeps every mode and every option of skipping under error_target in
# tests/test_review124.py::test_skipping_changes_no_bit's four cases of _SKIP_KEPT
@pytest.mark.parametrize("mode, options", [
    pytest.param(mode, options, id=f"options{i}-{mode}",
                 marks=() if (mode, i) in _SKIP_KEPT else pytest.mark.slow)
    for i, options in enumerate(_SKIP_OPTIONS) for mode in sorted(MODES)])
def test_skipping_changes_no_bit(mode, options):
    """Empty-space skipping with error_target in pre and preintegrated, both orders of compositing, fixed point
    and jitter: the same image bit for bit with skipping on and off, in fewer samples (iso.xml, 24 px; session 37:
    was 40, for the default run's time, 4.4 s cold in [options2-preintegrated]). Before: OptionError."""
    from tests.conftest import scene_path

    scene = load_scene(scene_path("iso.xml"), res="24")
    r = scene.integrator().renderer
    r.count_samples = True
    scene.integrator().set_options(error_target=LSB, samples_per_voxel=0.5, **MODES[mode], **options)
    out = {}
    for skip in (False, True):
        r.set_options(empty_space_skipping=skip)
        out[skip] = (np.array(render(scene, seed=2)), float(dr.sum(r.last_steps)[0]))
    print("samples, skipping on / off", out[True][1] / out[False][1])
    assert np.array_equal(out[False][0], out[True][0])
    assert out[True][1] < 0.8 * out[False][1]


# slow tier (session 34): the default run keeps fixed point and jitter under the target in
# tests/test_review124.py::test_fixed_point_and_jitter_keep_the_target[pre_goss] (pre's bound, Goss's lookups)
@pytest.mark.parametrize("mode", [pytest.param("pre", marks=pytest.mark.slow), "pre_goss", "preintegrated"])
def test_fixed_point_and_jitter_keep_the_target(mode):
    """Fixed point (16 bits) and jitter with error_target: the image stays within the target (4 LSB) of the
    converged one of the same settings (f = 64; 16-bit rounding adds at most 3e-4 on these steps, review36)."""
    scene, r = _scene(TFS["smooth"], mode)
    for extra in ({"accumulation_bits": 16}, {"jitter": True}):
        ref, _ = _shot(scene, r, samples_per_voxel=64.0, error_target=0.0, **extra)
        img, _ = _shot(scene, r, samples_per_voxel=0.5, error_target=4 * LSB, **extra)
        assert np.abs(img - ref).max() <= 4 * LSB, (extra, np.abs(img - ref).max() / LSB)
        r.set_options(accumulation_bits=0, jitter=False)


@pytest.mark.parametrize("mode", sorted(MODES))
def test_refusal_gone_and_bad_values_still_refused(mode):
    """RaycastOptions(order=pre / preintegrated, error_target=1/255) raised OptionError before; now it is
    taken. A value outside (0, 1] (negative, above 1, not a number) is still refused naming error_target,
    and so are opacity_correction=false and (post) a levoy TF."""
    opts = RaycastOptions(tf="window", tf_lo=0.2, tf_hi=0.5, error_target=LSB, **MODES[mode])
    assert opts.error_target == LSB
    for bad in (-1.0, 2.0, "abc", float("nan")):
        with pytest.raises(OptionError, match="error_target"):
            RaycastOptions(tf="window", tf_lo=0.2, tf_hi=0.5, error_target=bad, **MODES[mode])
    with pytest.raises(OptionError, match="opacity_correction"):
        RaycastOptions(tf="window", tf_lo=0.2, tf_hi=0.5, error_target=LSB, opacity_correction=False, **MODES[mode])
    with pytest.raises(OptionError, match="levoy"):
        RaycastOptions(tf="levoy", tf_iso=0.5, error_target=LSB)


def test_pre_with_shading_meets_the_target():
    """Pre-classified shading is baked into the classified colours, so pre's bound covers it (post's does
    not): the demo (24 px) with order=pre, shading=phong and error_target=4/255 is 0.0026 LSB from the f = 64
    render (1/255: 0.001 LSB), where the uniform f = 0.5 is 10 LSB off, in fewer samples than f = 64.
    Before: OptionError. (Session 35: at 16 px, not 24; measured there 0.0016 and 0.0009 LSB, the uniform
    f = 0.5 8.8 LSB off.)"""
    from tests.conftest import scene_path

    scene = load_scene(scene_path("demo.xml"), res="16", spp="1")
    r = scene.integrator().renderer
    r.count_samples = True
    ref, n_ref = _shot(scene, r, order="pre", shading="phong", samples_per_voxel=64.0, jitter=False)
    for eps in (4 * LSB, LSB):
        img, n = _shot(scene, r, samples_per_voxel=0.5, error_target=eps)
        assert np.abs(img - ref).max() <= eps and n < n_ref
    coarse, _ = _shot(scene, r, samples_per_voxel=0.5, error_target=0.0)
    assert np.abs(coarse - ref).max() > 4 * LSB
