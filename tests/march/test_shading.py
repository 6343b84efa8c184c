"""Shaded rendering: an analytic case, and what the kernel holds."""

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from rcq.analysis.kernels import largest
from rcq.errors import OptionError, SceneError
from rcq.io.scene import render
from tests.conftest import grid_scene

BG = [0.1, 0.2, 0.3]


def _ramp_scene(order="post", interpolation="trilinear", specular=0.0, alpha=0.2):
    # v = i along x on 8^3 voxels over [-1, 1]^3: gradient 1 per voxel = 4 per
    # world unit along +x. The TF is constant (colour c, opacity alpha), so
    # the slab integral is as in test_slab, with c replaced by the shaded c'.
    data = np.broadcast_to(np.arange(8, dtype=np.float32), (8, 8, 8)).copy()
    integ = {"type": "raycast", "order": order, "interpolation": interpolation,
             "samples_per_voxel": 2.0, "termination": 0.0, "tf": "linear",
             "tf_points": f"-1 1 0.5 0.25 {alpha}; 20 1 0.5 0.25 {alpha}",
             "shading": "phong", "ambient": 0.1, "diffuse": 0.6, "specular": specular,
             "shininess": 8.0}
    d = grid_scene(data, integrator=integ, env=BG, res=(6, 6))
    # Light travelling along (-1, 0, -1)/sqrt2: towards the light L = (1, 0, 1)/sqrt2.
    d["sun"] = {"type": "directional", "direction": [-1, 0, -1],
                "irradiance": {"type": "rgb", "value": [2.0, 2.0, 2.0]}}
    return mi.load_dict(d)


@pytest.mark.parametrize("order, interpolation", [("post", "trilinear"), ("pre", "trilinear"),
                                                  ("pre", "goss")])
@pytest.mark.parametrize("specular", [0.0, 0.5])
def test_shaded_slab_is_analytic(order, interpolation, specular):
    # The orthographic camera looks down -z: V = (0, 0, 1), and it sees
    # x in [-0.5, 0.5], more than one voxel from the border where the clamped
    # central difference is halved. Normal n = +x (n.V = 0: not flipped).
    # c' = c (ka + kd (n.L) E) + ks (n.H)^s E with n.L = 1/sqrt2,
    # H = (L + V)/|L + V|, E = 2.
    img = render(_ramp_scene(order, interpolation, specular), spp=1)
    L = np.array([1, 0, 1]) / np.sqrt(2)
    V = np.array([0, 0, 1.0])
    H = (L + V) / np.linalg.norm(L + V)
    c = np.array([1, 0.5, 0.25])
    shaded = c * (0.1 + 0.6 * (L[0]) * 2.0) + specular * H[0] ** 8 * 2.0
    T = (1 - 0.2) ** 8
    expected = shaded * (1 - T) + np.array(BG) * T
    assert np.abs(img - expected).max() < 1e-5


def _kernel(scene):
    return largest(lambda: dr.eval(mi.render(scene, spp=1)))


def test_unused_options_cost_nothing_in_the_kernel():
    data = np.random.default_rng(1).uniform(0, 1, (8, 8, 8))
    tf = {"tf": "linear", "tf_points": "0 0 0 0 0; 1 1 1 1 0.5"}
    sun = {"type": "directional", "direction": [0, -1, -1]}

    def scene(env=True, **integ):
        d = grid_scene(data, integrator={"type": "raycast", **integ}, env=BG if env else None, res=(4, 4))
        d["sun"] = sun
        return mi.load_dict(d)

    none = _kernel(scene(**tf))
    phong = _kernel(scene(**tf, shading="phong"))
    # A trilinear lookup is 8 gathers; shading reads the central differences'
    # stencil: the cell's 8 voxels plus 8 beyond it on each side along each
    # axis, 24 more gathers (rcq.volume.lookup), none of them there without it.
    # Unshaded, the march reads ahead (rcq.march.march.READ_AHEAD): its kernel
    # holds the lookup twice, the first segment's before the loop and the
    # next one's inside it; shaded, once.
    loop_none = none["gathers"] - 8
    assert phong["gathers"] - loop_none >= 3 * 8
    assert none["gathers"] < 3 * 8
    # A 2D TF (value x gradient magnitude) gets its gradient even unshaded:
    # gradients are computed whenever the TF or the shading needs them, so a
    # 2D TF "without gradients" cannot arise.
    levoy = _kernel(scene(tf="levoy", tf_iso=0.5))
    assert levoy["gathers"] - loop_none >= 3 * 8
    # Physical mode has no colour work; no environment, no background lookup.
    physical = _kernel(scene())
    assert physical["operation_count"] < none["operation_count"]
    no_env = _kernel(scene(env=False, **tf))
    assert no_env["operation_count"] < none["operation_count"]
    # Float accumulation has no quantization: the fixed-point buffer's exact
    # products are 64-bit integer multiplies; the float kernel has only the
    # sampler's (PCG32 steps its 64-bit state by a multiply).
    fixed = _kernel(scene(**tf, accumulation_bits=16))
    assert none["int64_muls"] <= 2 and fixed["int64_muls"] >= none["int64_muls"] + 10, (none, fixed)


def test_shading_errors():
    with pytest.raises(RuntimeError, match="'shading' must be one of 'none', 'phong'"):
        mi.load_dict({"type": "raycast", "tf": "window", "tf_lo": 0.0, "tf_hi": 1.0, "shading": "gouraud"})
    with pytest.raises(RuntimeError, match="physical mode"):
        mi.load_dict({"type": "raycast", "shading": "phong"})
    d = grid_scene(np.ones((4, 4, 4)), integrator={"type": "raycast", "tf": "window", "tf_lo": 0.0,
                                                   "tf_hi": 2.0, "shading": "phong"})
    with pytest.raises(SceneError, match="needs a 'directional', 'point' or 'spot' emitter"):
        render(mi.load_dict(d))
    # a spot light shades (review59; it was refused, 'not SpotLight'): its projected texture alone is refused
    d["spot"] = {"type": "spot", "to_world": mi.ScalarTransform4f().look_at([0, 0, 3], [0, 0, 0], [0, 1, 0]),
                 "texture": {"type": "bitmap", "data": mi.TensorXf(np.ones((2, 2, 3), np.float32))}}
    with pytest.raises(SceneError, match="shading takes a spot light of one intensity and no projected texture"):
        render(mi.load_dict(d))
    with pytest.raises(OptionError, match="radius"):
        from rcq.optics.transfer import LevoyTF

        LevoyTF(1.0, radius=0.0)


def test_pre_classified_grid_is_built_once_per_tf():
    from rcq.io.scene import load_scene
    from rcq.optics.transfer import WindowTF
    from tests.conftest import scene_path

    scene = load_scene(scene_path("iso.xml"), order="pre", res="8")
    renderer = scene.integrator().renderer
    render(scene)
    first = renderer.caches["classified"].value
    assert first is not None
    render(scene)
    assert renderer.caches["classified"].value is first  # reused, not rebuilt
    renderer.set_options(tf=WindowTF(40.0, 60.0))
    render(scene)
    second = renderer.caches["classified"].value  # rebuilt for the new TF, the old one dropped
    assert second is not first and second is not None
