"""review177: the march loop's per-sample work that the scene's options do not call for (issue 19, throughput).

Counted in the throughput render's march loop (LLVM 19 -O3, ``benchmarks/kernel_asm.py``; BENCHMARKS.md,
"review177"): with the read-ahead on, each sample computed its segment's bounds twice (once for its own length,
once, an iteration earlier, for the read-ahead's point), the linear TF guarded against v = +-inf, which a lookup of
a finite grid never gives, and the optical depth clipped an opacity the TF had just clipped and clamped a depth no
opacity reaches, and its logarithm handled zeros, infinities and NaN that its argument never is.
``rcq.march.march.LEAN`` (on) carries the read-ahead's length and uses the TF's finite-value form
(:meth:`rcq.optics.transfer.LinearTF.eval` ``finite=True``) and :func:`rcq.optics.opacity.neg_log1m`
``clipped=True`` (with :func:`rcq.optics.opacity.log_normal`): 438 -> 403 instructions a sample there, the same
bits.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from rcq.io.scene import render
from tests.conftest import grid_scene

_TF = "0 0 0 0 0; 0.5 1 0.5 0 0.4; 3 0 0.5 1 0.9"


def _render(scene):
    """(image, per-ray sample counts, the largest kernel's operation count) of one render."""
    renderer = scene.integrator().renderer
    renderer.count_samples = True
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history()
        img = render(scene)
        ops = max(k.get("operation_count", 0) for k in dr.kernel_history())
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    return np.array(img), np.array(renderer.last_steps), ops


def _grid(rng, shape=(9, 14, 12)):
    """Random values in [0, 3) with exact zeros, exact TF control points (0.5, 3 is above the range's top), ties
    and an empty slab (skipping has gaps to jump)."""
    data = rng.uniform(0.0, 3.0, shape).astype(np.float32)
    data[rng.uniform(size=shape) < 0.15] = 0.0
    data[rng.uniform(size=shape) < 0.1] = 0.5
    data.reshape(-1)[1:4] = data.reshape(-1)[0]
    data[:, :, :4] = 0.0
    return data


# slow tier (session 35): [options2], [options4] (each option of [options3] alone), [options5], [options6],
# [options10], [options11]; the default run keeps the lean loop's bits and sample counts in the ten others here:
# every loop (post, back to front, fixed point, error_target, uint8, float16, physical with and without a source,
# Phong, pre), skipping and per-sample jumps on in each
_SLOW_177 = pytest.mark.slow


@pytest.mark.parametrize("options", [
    {},
    {"compositing": "back_to_front", "jitter": True},
    pytest.param({"accumulation_bits": 12}, marks=_SLOW_177),
    {"accumulation_bits": 12, "opacity_correction": False},
    pytest.param({"opacity_correction": False}, marks=_SLOW_177),
    pytest.param({"empty_space_skipping": False}, marks=_SLOW_177),
    pytest.param({"per_sample_jumps": True}, marks=_SLOW_177),
    {"error_target": 1.0 / 255.0, "samples_per_voxel": 0.5},
    {"data_format": "uint8", "jitter": True},
    {"data_format": "float16", "samples_per_voxel": 0.6},
    pytest.param({"opacity_unit_distance": 0.3, "early_ray_termination": 0.05}, marks=_SLOW_177),
    pytest.param({"tf": "none", "per_sample_jumps": True, "compositing": "back_to_front"}, marks=_SLOW_177),
    {"tf": "none", "jitter": True},
    {"tf": "none", "albedo": 0.7},
    {"shading": "phong"},
    {"order": "pre"},
])
def test_lean_loop_changes_no_pixel_and_no_sample(rng, monkeypatch, options):
    """A user renders with any option set; the lean loop (review177) gives the image and every ray's sample count
    of the loop before it bit for bit. Before, the post-classified unshaded loop computed each segment's bounds twice
    and guarded and clipped what the TF had already made finite and clipped, and its logarithm handled arguments it
    never gets (the throughput loop: 438 instructions); now those go (403), so its kernel is another, smaller one
    (fewer operations); where the march does
    not read ahead (shaded, pre-classified) or reads the segment's midpoint (single scattering's source) the kernel is
    the same."""
    import rcq.march.march as march
    from rcq.march.skip import Skipper

    options = dict(options)
    albedo = options.pop("albedo", 0.0)
    monkeypatch.setattr(Skipper, "per_sample", options.pop("per_sample_jumps", False))
    early = options.pop("early_ray_termination", None)
    integ = {"type": "raycast", "samples_per_voxel": 1.7, "tf": "linear", **options}
    if early is not None:
        integ["termination"] = early
    if integ["tf"] != "none":
        integ["tf_points"] = _TF
    d = grid_scene(_grid(rng), integrator=integ, res=(16, 16), albedo=albedo, env=[0.3, 0.4, 0.5])
    d["sun"] = {"type": "directional", "direction": [-0.4, -1.0, -0.6]}
    scene = mi.load_dict(d)
    lean, lean_steps, lean_ops = _render(scene)
    monkeypatch.setattr(march, "LEAN", False)
    before, before_steps, before_ops = _render(scene)
    assert np.abs(before).max() > 0 and before_steps.sum() > 0
    np.testing.assert_array_equal(lean, before)
    np.testing.assert_array_equal(lean_steps, before_steps)
    # the read-ahead's loops without a single-scattering source (which reads the segment's midpoint) change
    changes = options.get("shading", "none") == "none" and options.get("order", "post") == "post" and not albedo
    if changes:
        assert lean_ops < before_ops
    else:
        assert lean_ops == before_ops


def test_neg_log1m_clipped_is_the_same_bits():
    """``neg_log1m(a, clipped=True)`` (no clip, no TAU_MAX clamp, ``log_normal`` for ``dr.log``) for an opacity
    already in [0, 1]: the same float32 bits as ``neg_log1m(a)`` at the hard values (0, the smallest normal, the
    series' switch 1/16 and its neighbours, 1/2, the last float below 1, 1) and at 20000 clipped random ones; at
    most 16.7 below 1 (-ln 2^-24), so the dropped clamp at TAU_MAX = 1e6 never acted. Before review177 there was no
    such form: the march clipped the TF's opacity twice and took every special case of the logarithm."""
    from rcq.optics.opacity import TAU_MAX, neg_log1m

    f32 = np.float32
    hard = [0.0, 2.0**-126, 1e-30, np.nextafter(f32(1 / 16), f32(0)), 1 / 16, np.nextafter(f32(1 / 16), f32(1)),
            0.5, np.nextafter(f32(1), f32(0)), 1.0]
    rand = np.random.default_rng(177).uniform(-0.2, 1.2, 20000).clip(0.0, 1.0)
    a_np = np.concatenate([np.array(hard, dtype=np.float32), rand.astype(np.float32)])
    a = mi.Float(a_np)
    full, lean = np.array(neg_log1m(a)), np.array(neg_log1m(a, clipped=True))
    np.testing.assert_array_equal(full.view(np.uint32), lean.view(np.uint32))
    assert lean[a_np < 1.0].max() <= 16.7 < TAU_MAX
    assert lean[a_np == 1.0][0] == np.float32(TAU_MAX)


def test_log_normal_is_dr_log_for_normal_floats():
    """``log_normal`` (Dr.Jit 1.5's Cephes logarithm without its special cases) equals ``dr.log`` bit for bit on
    every kind of positive normal float32: the smallest normal, 2^-24 (the march's smallest 1 - a below a = 1), the
    fold's edge 1/sqrt(2) and its float neighbours, 1/2, 1 and its neighbour, the largest float, and 200000 random
    bit patterns across every exponent."""
    from rcq.optics.opacity import log_normal

    f32 = np.float32
    edge = f32(0.7071067811865476)
    hard = [2.0**-126, 2.0**-24, np.nextafter(edge, f32(0)), edge, np.nextafter(edge, f32(1)), 0.5, 1.0,
            np.nextafter(f32(1), f32(0)), np.finfo(np.float32).max]
    bits = np.random.default_rng(19).integers(0x00800000, 0x7F800000, 200000, dtype=np.uint32)
    x = mi.Float(np.concatenate([np.array(hard, dtype=np.float32), bits.view(np.float32)]))
    np.testing.assert_array_equal(np.array(dr.log(x)).view(np.uint32), np.array(log_normal(x)).view(np.uint32))


def test_tf_finite_form_is_the_same_bits():
    """``LinearTF.eval(v, finite=True)`` (no guard for v = +-inf) gives ``eval(v)``'s colour and opacity bit for
    bit at every finite v: below the first point, exactly at each control point, between, past the last, and at
    float32's largest values; the guarded form alone maps +-inf to the end values (what the guard is for)."""
    from rcq.optics.transfer import LinearTF

    tf = LinearTF(np.array([[0.0, 0, 0, 0, 0], [0.5, 1, 0.5, 0, 0.4], [3.0, 0, 0.5, 1, 0.9]]))
    big = float(np.finfo(np.float32).max)
    v_np = np.array([-big, -1.0, 0.0, 1e-30, 0.25, 0.5, np.nextafter(np.float32(0.5), np.float32(1)), 2.999, 3.0,
                     7.0, big], dtype=np.float32)
    v_np = np.concatenate([v_np, np.random.default_rng(5).uniform(-1, 4, 5000).astype(np.float32)])
    v = mi.Float(v_np)
    (c0, a0), (c1, a1) = tf.eval(v), tf.eval(v, finite=True)
    for x, y in [(c0[0], c1[0]), (c0[1], c1[1]), (c0[2], c1[2]), (a0, a1)]:
        np.testing.assert_array_equal(np.array(x).view(np.uint32), np.array(y).view(np.uint32))
    _, a_inf = tf.eval(mi.Float([np.inf, -np.inf]))
    np.testing.assert_array_equal(np.array(a_inf), np.array([0.9, 0.0], dtype=np.float32))


def test_grid_near_float32s_top_keeps_the_guard(monkeypatch):
    """A grid whose values reach 1e38 (here -1.5e38 and 1.5e38 side by side, near the 1.7e38 that rcq accepts, where
    the trilinear lerp's difference is 3e38, a step from float32's 3.4e38) is not given the TF's finite form: only
    grids below 1e38 are, where no lerp can come near infinity. Its image is the loop before review177's bit for
    bit (the carried length still applies: a smaller kernel)."""
    import rcq.march.march as march

    data = np.zeros((6, 6, 6), dtype=np.float32)
    data[:, :, 3:] = 1.5e38
    data[:, :, :3] = -1.5e38
    data[2:4, 2:4, :] = 0.25
    integ = {"type": "raycast", "samples_per_voxel": 1.3, "tf": "linear", "tf_points": _TF}
    scene = mi.load_dict(grid_scene(data, integrator=integ, res=(12, 12), env=[0.3, 0.4, 0.5]))
    renderer = scene.integrator().renderer
    lean, _, lean_ops = _render(scene)
    assert getattr(renderer.plan(scene).classify, "from_finite_value", None) is None
    monkeypatch.setattr(march, "LEAN", False)
    before, _, before_ops = _render(scene)
    assert np.abs(before).max() > 0
    np.testing.assert_array_equal(lean, before)
    assert lean_ops < before_ops
    data[:] = np.clip(data, -0.9e38, 0.9e38)  # below 1e38: the finite form
    scene = mi.load_dict(grid_scene(data, integrator=integ, res=(12, 12), env=[0.3, 0.4, 0.5]))
    assert scene.integrator().renderer.plan(scene).classify.from_finite_value is not None
