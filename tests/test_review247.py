"""review247: the TF's control points as kernel literals, a user's choice (``kernel_tf``), and the exact
compositing's pieces (issue 19, throughput).

A user who renders one TF many times (a CLI render, a sweep over the camera, a flythrough) could not have the
march's TF compiled in: review234's ``rcq.volume.classify.LITERAL_TF`` (the same bits, the throughput frame 0.85 to
0.94 of the opaque one's time) was a module switch only. ``kernel_tf="literal"`` now asks for it per scene; the
default ``"parameter"`` keeps one kernel per number of points (``tests/march/test_kernel_reuse.py``). A TF edit
through ``mi.traverse`` under ``"literal"`` compiles a new kernel and renders the new TF, never the old one.
"""

from __future__ import annotations

from pathlib import Path

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from rcq.errors import OptionError
from rcq.io.scene import render
from rcq.options import RaycastOptions
from tests.conftest import grid_scene

_TF5 = "0 0 0 0 0; 0.15 0.2 0.3 0.8 0.02; 0.5 0.9 0.6 0.3 0.1; 0.9 1 1 0.9 0.5; 1 1 1 1 0.7"


def _grid(rng, shape=(18, 15, 13)):
    """Values in [0, 1.2) with exact zeros, exact control-point values (0.5, 0.15, 1) and ties."""
    data = rng.uniform(0.0, 1.2, shape).astype(np.float32)
    data[rng.uniform(size=shape) < 0.15] = 0.0
    data[rng.uniform(size=shape) < 0.1] = 0.5
    data[rng.uniform(size=shape) < 0.05] = np.float32(0.15)
    data[rng.uniform(size=shape) < 0.05] = 1.0
    data[:3] = 0.0
    return data


def _march_kernels(fn):
    """(result of fn, [(hash, cache_hit)] of the march kernels fn launched)."""
    dr.kernel_history()
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
        out = fn()
        dr.sync_thread()
        hist = dr.kernel_history((dr.KernelType.JIT,))
    seen = []
    for h in hist:
        ir = h.get("ir")
        ir = ir if ir is None or isinstance(ir, str) else ir.getvalue()
        if ir is not None and "rcq_march" in ir:
            seen.append((h["hash"], bool(h.get("cache_hit"))))
    return out, seen


def _scene(data, **options):
    integ = {"type": "raycast", "samples_per_voxel": 1.7, "tf": "linear", "tf_points": _TF5, **options}
    return mi.load_dict(grid_scene(data, integrator=integ, res=(17, 14), env=[0.3, 0.4, 0.5]))


@pytest.mark.parametrize("options", [{}, {"samples_per_voxel": 0.7, "termination": 0.2}, {"jitter": True}])
def test_literal_option_same_image_own_kernel(rng, options):
    """``kernel_tf="literal"`` renders the image of ``"parameter"`` bit for bit (the same float32 points in the same
    operations) with a march kernel of its own (the points are in it: the option is taken). Checked to fail with
    the classifier not reading the option (the two kernels' hashes were then equal)."""
    data = _grid(rng)
    before, k_before = _march_kernels(lambda: np.array(render(_scene(data, **options))))
    now, k_now = _march_kernels(lambda: np.array(render(_scene(data, kernel_tf="literal", **options))))
    assert np.array_equal(now, before) and np.any(before > 0.0)
    assert k_before and k_now and {h for h, _ in k_now}.isdisjoint({h for h, _ in k_before})


def test_literal_tf_edit_through_traverse_compiles_and_renders_the_new_tf(rng):
    """Under ``"literal"`` a TF edit through ``mi.traverse`` + ``params.update()`` compiles a new march kernel (another
    hash) and renders the new TF: the image equals a fresh scene's with the edited TF
    rendered under ``"parameter"``, and differs from the old TF's (the edit halves the opacities); a second edit
    alike. ``"parameter"`` on the same edit keeps one kernel (the kernel-reuse property). Checked to fail with the
    classifier's literal points taken from the TF of the first render (a stale image: the edit changed nothing)."""
    data = _grid(rng)
    scene = _scene(data, kernel_tf="literal")
    first, k_first = _march_kernels(lambda: np.array(render(scene)))
    params = mi.traverse(scene)
    alpha0 = np.array(params["integrator.tf_points_alpha"])
    params["integrator.tf_points_alpha"] = mi.Float(alpha0 * 0.5)
    params.update()
    edited, k_edited = _march_kernels(lambda: np.array(render(scene)))
    pts = scene.integrator().options.tf.points
    assert np.allclose(pts[:, 4], alpha0 * 0.5)
    fresh = np.array(render(_scene(data, tf_points="; ".join(" ".join(repr(float(x)) for x in r) for r in pts))))
    assert np.array_equal(edited, fresh)
    assert np.abs(edited - first).max() > 1e-3  # the new TF's image, not the stale one
    # (a hash, not Dr.Jit's cache_hit: the kernel cache on disk keeps a kernel of an earlier run of this test)
    assert k_edited and {h for h, _ in k_edited}.isdisjoint({h for h, _ in k_first})
    # a second edit: again a new kernel, again the new TF's image
    params["integrator.tf_points_alpha"] = mi.Float(alpha0 * 0.25)
    params.update()
    again, k_again = _march_kernels(lambda: np.array(render(scene)))
    pts = scene.integrator().options.tf.points
    fresh = np.array(render(_scene(data, tf_points="; ".join(" ".join(repr(float(x)) for x in r) for r in pts))))
    assert np.array_equal(again, fresh) and np.abs(again - edited).max() > 1e-3
    assert {h for h, _ in k_again}.isdisjoint({h for h, _ in k_edited} | {h for h, _ in k_first})
    # the default: the same edits, one kernel
    scene_p = _scene(data)
    _, k_p = _march_kernels(lambda: render(scene_p))
    params_p = mi.traverse(scene_p)
    params_p["integrator.tf_points_alpha"] = mi.Float(alpha0 * 0.5)
    params_p.update()
    img_p, k_p2 = _march_kernels(lambda: np.array(render(scene_p)))
    assert np.array_equal(img_p, edited)
    assert {h for h, _ in k_p2} == {h for h, _ in k_p} and all(hit for _, hit in k_p2)


@pytest.mark.parametrize("key", ["integrator.tf_points_alpha", "integrator.tf_points_color"])
def test_literal_gradients_wrt_the_tf_are_the_parameter_ones(rng, key):
    """Gradients w.r.t. the TF under ``"literal"``: a gradient's kernels take the points as attached arrays (the
    classifier's ``eval_arrays``), so they are ``"parameter"``'s, and not zero. Equal within a relative 1e-5, not
    bit for bit: the gradient's scatter-adds of every lane into the 5 points are summed in the threads' order
    (one run of this test differed in the last bit of one colour entry, 0.01871858 against 0.01871857; run alone,
    the two are equal bit for bit)."""
    data = _grid(rng)
    grads = []
    for kernel in ("parameter", "literal"):
        scene = _scene(data, kernel_tf=kernel)
        params = mi.traverse(scene)
        dr.enable_grad(params[key])
        params.update()
        img = mi.render(scene, params, spp=1, seed=0)
        dr.backward(dr.mean(img, axis=None))
        grads.append(np.array(dr.grad(params[key])))
    assert np.allclose(grads[1], grads[0], rtol=1e-5, atol=1e-5 * np.abs(grads[0]).max())
    assert np.abs(grads[0]).max() > 0.0


def test_kernel_tf_is_validated_and_documented():
    """A wrong value names the option and what it takes; set_options and the XML name take it; the README's table
    is generated from the declaration (tests/test_options.py keeps it equal); ``unused`` says where it changes
    nothing."""
    with pytest.raises(OptionError, match=r"'kernel_tf' must be one of 'parameter', 'literal' \(got 'literals'\)"):
        RaycastOptions(tf="linear", tf_points=_TF5, kernel_tf="literals")
    o = RaycastOptions(tf="linear", tf_points=_TF5)
    assert o.kernel_tf == "parameter" and o.unused("kernel_tf") is None
    assert o.with_(kernel_tf="literal").kernel_tf == "literal"
    for other in ({"order": "pre"}, {"shading": "phong"}, {"order": "preintegrated"}):
        assert RaycastOptions(tf="linear", tf_points=_TF5, **other).unused("kernel_tf")
    assert RaycastOptions(tf="window", tf_lo=0.1, tf_hi=0.5).unused("kernel_tf")
    long = "; ".join(f"{i / 40} 0.5 0.5 0.5 0.1" for i in range(40))
    assert RaycastOptions(tf="linear", tf_points=long).unused("kernel_tf")
    # (the checkout's README, as UTF-8 whatever the locale: test_review14's GDCM writer sets the C locale, and
    # in that order the default ascii decoding failed on the first non-ASCII character)
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text(encoding="utf-8")
    assert "| `kernel_tf` | string | `parameter`, `literal` | `parameter` |" in readme


def test_set_options_literal_on_a_loaded_scene(rng):
    """``scene.integrator().set_options(kernel_tf="literal")`` on a loaded scene: the next render uses a new kernel,
    the same image."""
    data = _grid(rng)
    scene = _scene(data)
    before, k0 = _march_kernels(lambda: np.array(render(scene)))
    scene.integrator().set_options(kernel_tf="literal")
    now, k1 = _march_kernels(lambda: np.array(render(scene)))
    assert np.array_equal(now, before)
    assert {h for h, _ in k1}.isdisjoint({h for h, _ in k0})


def _fog(rng):
    """review247's fog: 160^3 values in [0.2, 0.8], a TF of constant opacity a_h = 1 - (1 - 1e-6)^64 per voxel and
    colours varying with the value, f = 64: 1e-6 an opacity a sample, 10240 samples along each of 64 rays (+z, the
    chord 2 world units = 160 voxels), no termination."""
    from rcq.volume.grid import Grid

    M = np.eye(4)
    M[:3, :3] *= 0.5
    M[:3, 3] = 0.5  # world [-1, 1]^3 -> the unit cube
    grid = Grid(data=rng.uniform(0.2, 0.8, (160, 160, 160)).astype(np.float32), to_local=M)
    grid.store()
    a_h = 1.0 - (1.0 - 1e-6) ** 64
    opts = RaycastOptions(tf="linear", tf_points=f"0 1 0 0 {a_h!r}; 1 0 0.5 1 {a_h!r}", samples_per_voxel=64.0,
                          termination=0.0)
    xy = rng.uniform(-0.9, 0.9, (64, 2))
    return grid, opts, np.column_stack([xy, np.full(64, -3.0)]), np.tile([0.0, 0.0, 1.0], (64, 1))


def test_each_exact_piece_guards_thin_fog(monkeypatch):
    """The exact compositing's pieces, each stripped by its test-only switch (BENCHMARKS.md "review247": none of
    them is where the throughput frame's time goes), against the float64 twin (``march_ref``, which shares no code
    with the kernel) in fog of 1e-6 a sample over 10240 samples (the opacity 1 - T = 0.0102): as shipped the
    opacity is within 9.5e-7 relatively and the colour within 5.3e-7 (seeds 1 to 3; the float32 T = 0.99 itself
    holds A to 3e-6). Without the logarithm's series (``LOG1M_SERIES``: ``1 - a`` rounds each sample's 1e-6) both
    are 2.7e-4 off; without the depth's compensation (``COMPENSATED_DEPTH``) the opacity 7.1e-5; without the
    colours' (``COMPENSATED_COLOR``) the colour 4.1e-6 to 5.3e-6; with the weight ``T_k - T_{k+1}`` for thin
    samples too (``WEIGHT_SERIES``: it cancels) the colour 4.5e-6 to 5.0e-6. The splits, 1e-5 and 2e-6, lie
    between."""
    import rcq.optics.composite.floating as floating
    import rcq.optics.opacity as opacity
    from rcq.march.march import march
    from rcq.march.march_ref import march_ref
    from rcq.renderer import make_plan

    grid, opts, o, d = _fog(np.random.default_rng(247))
    C_ref, T_ref = march_ref(grid, opts, o, d)
    A_ref = 1.0 - T_ref
    assert np.all((A_ref > 0.0101) & (A_ref < 0.0103))  # 1 - (1 - 1e-6)^10240 = 0.01019

    def errors():
        C, T, _ = march(make_plan(grid, opts), mi.Point3f(*o.T.astype(np.float32)),
                        mi.Vector3f(*d.T.astype(np.float32)), mi.Float(np.inf), True)
        C, T = np.array(C, np.float64).T, np.array(T, np.float64)
        return np.max(np.abs((1.0 - T) - A_ref) / A_ref), np.max(np.abs(C - C_ref) / C_ref)

    a_err, c_err = errors()
    assert a_err < 1e-5 and c_err < 2e-6, (a_err, c_err)
    for module, switch, which, split in ((opacity, "LOG1M_SERIES", 0, 1e-4), (floating, "COMPENSATED_DEPTH", 0, 1e-5),
                                         (floating, "COMPENSATED_COLOR", 1, 2e-6),
                                         (floating, "WEIGHT_SERIES", 1, 2e-6)):
        with monkeypatch.context() as m:
            m.setattr(module, switch, False)
            assert errors()[which] > split, switch
