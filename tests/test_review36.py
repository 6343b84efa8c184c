"""Review 36: numerical stability on hard cases, through the integrator as a user sets it up.

Each case is a scene of ``mi.load_dict`` (or an XML file) rendered by ``mi.render`` and checked against
an analytic value derived in the docstring or against the float64 twin :func:`rcq.march.march_ref.march_ref`
(:func:`rcq.optics.composite.twins.composite_int_ref` for fixed point) on the camera's rays. The camera is
orthographic along -z through a box of [-1, 1]^3 whose data varies along z alone, so every pixel's ray
sees the same profile and the twin's ray through (0.1, 0.05) stands for all of them.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from rcq.march.march_ref import march_ref
from rcq.volume.grid import find_grid

BG = np.array([0.9, 0.7, 0.5])
C0 = np.array([1.0, 0.5, 0.25])


def _scene(data, integrator, env=True, lights=None, res=4):
    """One cube of gridvolume ``data`` (Z, Y, X) filling [-1, 1]^3, seen head-on along -z."""
    d = {
        "type": "scene",
        "integrator": {"type": "raycast", "termination": 0.0, **integrator},
        "sensor": {
            "type": "orthographic",
            "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 5], target=[0, 0, 0], up=[0, 1, 0])
            @ mi.ScalarTransform4f().scale([0.5, 0.5, 1]),
            "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}},
            "sampler": {"type": "independent", "sample_count": 1},
        },
        "cube": {
            "type": "cube", "bsdf": {"type": "null"},
            "interior": {
                "type": "heterogeneous", "albedo": 0.0,
                "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(np.asarray(data, np.float32)[..., None]),
                            "to_world": mi.ScalarTransform4f().translate([-1, -1, -1]).scale(2)},
            },
        },
    }
    if env:
        d["env"] = {"type": "constant", "radiance": {"type": "rgb", "value": BG.tolist()}}
    for k, light in enumerate(lights or []):
        d[f"light{k}"] = light
    return d


def _profile(zvals, xy=4):
    """Data varying along z alone: (Z, xy, xy)."""
    z = np.asarray(zvals, np.float32)
    return np.broadcast_to(z[:, None, None], (len(z), xy, xy)).copy()


def _render(d, spp=1, seed=0):
    scene = mi.load_dict(d)
    return scene, np.array(mi.render(scene, spp=spp, seed=seed), dtype=np.float64)


def _twin(scene, env=True, lights=()):
    """The float64 twin's radiance on the ray through (0.1, 0.05), with the scene's resolved options."""
    C, T = march_ref(find_grid(scene), scene.integrator().options, np.array([[0.1, 0.05, 5.0]]),
                     np.array([[0.0, 0.0, -1.0]]), lights=lights, view=(0.0, 0.0, 1.0))
    C = np.zeros(3) if C is None else C[0]
    return C + T[0] * (BG if env else 0.0), T[0]


def _flat_tf(alpha, c=C0):
    a = float(np.float32(alpha))
    return f"0 {c[0]} {c[1]} {c[2]} {a!r}; 10 {c[0]} {c[1]} {c[2]} {a!r}"


# --------------------------------------------------------------------------
# Phong: a backlight straight along the view, and a zero gradient


@pytest.mark.parametrize("order", ["post", "pre"])
@pytest.mark.parametrize("shininess", [32.0, 7.5])
@pytest.mark.parametrize("data", ["ramp", "constant"])
def test_phong_backlight_along_the_view_is_finite(order, shininess, data):
    """A directional light shining straight into the camera (``direction`` (0, 0, 1), the camera on +z
    looking down -z: L = -V at every sample) behind a shaded volume.

    User's steps: ``mi.load_dict`` of a grid with ``tf=linear``, ``shading=phong`` and a
    ``directional`` emitter of direction (0, 0, 1); ``mi.render``.

    Before: every pixel NaN with an integral shininess (the default 32): the half vector
    ``dr.normalize(L + V)`` of L + V = 0 is 0 * inf; 7.5 hid it behind a select. The float64 twin was NaN
    too. After: the half vector is 0 there (no highlight), and n, turned towards V, gives n . L <= 0 (no
    diffuse): only the ambient term, c' = 0.2 c. Analytic: 8 voxels of opacity 0.3 head-on,
    C = 0.2 c (1 - 0.7^8) + BG 0.7^8; measured equal to 3e-8, and to the twin to 3e-8. A zero gradient
    (constant data) gives the same ambient-only colour.
    """
    prof = np.linspace(0.0, 1.0, 8) if data == "ramp" else np.full(8, 0.5)
    sun = {"type": "directional", "direction": [0.0, 0.0, 1.0], "irradiance": {"type": "rgb", "value": [1, 1, 1]}}
    integ = {"tf": "linear", "tf_points": _flat_tf(0.3), "shading": "phong", "shininess": shininess,
             "order": order, "samples_per_voxel": 2.0}
    scene, img = _render(_scene(_profile(prof), integ, lights=[sun]))
    assert np.all(np.isfinite(img))
    T = (1.0 - float(np.float32(0.3)))**8  # the TF's opacity as the scene holds it (float32)
    expected = 0.2 * C0 * (1 - T) + BG * T
    assert np.abs(img[..., :3] - expected).max() < 1e-6
    from rcq.optics.shade import Light
    twin, _ = _twin(scene, lights=[Light("directional", (0.0, 0.0, 1.0), (1.0, 1.0, 1.0))])
    assert np.abs(twin - expected).max() < 1e-12


def test_phong_backlight_gradient_is_finite():
    """The Phong coefficients' gradient under the same backlight (through Dr.Jit's AD).

    User's steps: the scene above (post, shininess 32), ``dr.enable_grad`` on ``integrator.specular`` and
    ``integrator.ambient``, ``dr.backward`` of the image's mean. Before the fix the image was NaN while
    these gradients were not (measured: specular 0, ambient 0.549705); checked here so that the fix keeps
    them: d/d specular = 0 (no highlight), d/d ambient = mean over channels of c (1 - T) = (1 + 0.5 +
    0.25)/3 (1 - 0.7^8),
    measured within 1e-6.
    """
    sun = {"type": "directional", "direction": [0.0, 0.0, 1.0], "irradiance": {"type": "rgb", "value": [1, 1, 1]}}
    integ = {"tf": "linear", "tf_points": _flat_tf(0.3), "shading": "phong", "samples_per_voxel": 2.0}
    scene = mi.load_dict(_scene(_profile(np.linspace(0.0, 1.0, 8)), integ, lights=[sun]))
    params = mi.traverse(scene)
    keys = {name: next(k for k in params.keys() if k.endswith("." + name)) for name in ("specular", "ambient")}
    for k in keys.values():
        dr.enable_grad(params[k])
    params.update()
    img = mi.render(scene, params=params, spp=1, seed=1)
    dr.backward(dr.mean(img, axis=None))
    g = {name: float(np.ravel(dr.grad(params[k]))[0]) for name, k in keys.items()}
    assert np.isfinite(g["specular"]) and np.isfinite(g["ambient"])
    assert g["specular"] == 0.0
    T = (1.0 - float(np.float32(0.3)))**8
    assert abs(g["ambient"] - C0.mean() * (1 - T)) < 1e-6


# --------------------------------------------------------------------------
# opacity correction under sub- and supersampling; the twin without it


@pytest.mark.parametrize("mode", ["linear", "physical"])
@pytest.mark.parametrize("f", [0.5, 4.0])
@pytest.mark.parametrize("corrected", [True, False])
def test_opacity_correction_under_sub_and_supersampling_matches_the_twin(mode, f, corrected):
    """A smooth z profile (8 voxels, 0.5 + 0.4 sin 6z) at f = 0.5 and 4, with and without
    ``opacity_correction``, against :func:`march_ref` on the camera's ray; a uniform slab against the
    analytic value.

    User's steps: ``mi.load_dict`` with ``samples_per_voxel`` f and ``opacity_correction`` (a TF, or
    physical mode); ``mi.render``; the twin with ``scene.integrator().options``.

    Before: ``march_ref`` ignored ``opacity_correction=false`` (it weighed every sample by its length):
    it disagreed with the kernel by 0.060 (TF, f = 0.5), 0.0016 (TF, f = 4), 0.21 and 0.32 (physical,
    f = 0.5 and 4; the kernel's T at f = 4 is 0.017, the twin's 0.33). After: every sample weighs one
    voxel length h in the twin too: agreement within 3e-8 in all eight cases (measured). The uniform
    slab (opacity a = 0.3, 8 voxels, head-on): n = 8 f samples; corrected T = 0.7^8 at any f,
    uncorrected T = 0.7^n (n = 4 at f = 0.5: 0.24; 32 at f = 4: 1.1e-5).
    """
    prof = 0.5 + 0.4 * np.sin(6 * np.linspace(0.0, 1.0, 8))
    integ = {"samples_per_voxel": f, "opacity_correction": corrected}
    if mode == "linear":
        integ.update(tf="linear", tf_points="0 1 0.5 0.25 0.3; 1 0.2 0.5 1 0.6")
    scene, img = _render(_scene(_profile(prof), integ))
    assert np.all(np.isfinite(img))
    twin, _ = _twin(scene)
    assert np.abs(img[..., :3] - twin).max() < 1e-6
    if mode == "linear":
        scene, img = _render(_scene(_profile(np.full(8, 0.5)), {**integ, "tf_points": _flat_tf(0.3)}))
        a = float(np.float32(0.3))
        T = (1 - a) ** (8 if corrected else 8 * f)
        assert np.abs(img[..., :3] - (C0 * (1 - T) + BG * T)).max() < 1e-6
        assert np.abs(_twin(scene)[1] - T) < 1e-12
