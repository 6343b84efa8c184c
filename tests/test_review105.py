r"""review105: issue 17's gradients taken as a Mitsuba user takes them, checked afresh.

The user's steps: ``params = mi.traverse(scene)``, ``dr.enable_grad(params[key])``, ``params.update()``,
``img = mi.render(scene, params, spp=n, seed=s)``; reverse mode ``dr.backward(sum(W * img))`` and
``dr.grad(params[key])``; forward mode ``dr.set_grad(params[key], u)`` before the render and
``dr.forward_to(img)`` (or ``dr.forward(params[key])``, the direction of ones) and ``dr.grad(img)``.
For a random weight image W and a random direction u, the three numbers compared are

* fwd = sum(W * dimg/du) (forward mode),
* rev = sum(u * dL/dx) (reverse mode), L = sum(W * img),
* fd = (L(x + h u) - L(x - h u)) / (2 h), central differences of the float32 image ``mi.render`` gives,
  with the same seed (the same rays and jitter).

No float64 twin of ``mi.render`` exists (Mitsuba's pip wheel has no double variant, and
:func:`rcq.march.march_ref.march_ref` takes rays, not a sensor, sampler and reconstruction filter), so the
finite differences are of the float32 render, and their step and tolerance are derived here:

* truncation: the loss is smooth where the scene is chosen clear of kinks (no early termination, a linear
  TF of two points over data inside (0, 1), so no sample crosses a control point); its error is
  h^2 |L'''| / 6, measured from the spread of D(h) between h = 4e-3, 2e-3 and 1e-3: at most 2e-4 of |L'|
  (the largest, the Phong coefficients' and Goss's data), so at h = 1e-3 below 5e-5;
* rounding: each pixel is a float32 sum of some tens of samples (relative rounding about 1e-6); the loss
  difference over 2h carries it as about 1e-6 |L| / (2h) where the two renders' roundings were unrelated.
  They are not unrelated (the same rays, the same arithmetic, inputs 1e-3 apart), and the colours' FD, whose
  loss is linear in them (no truncation at all), measures the rounding's share: at most 3e-5 of |L'| here;
* so TOL_FD = 1e-3 of max(|fd|, |grad|): 2.6 times the largest error measured (3.8e-4, Phong's shininess;
  1.5e-4 the data of a post-classified TF) and well below the error of a wrong adjoint (a term of the chain
  left out errs by 1e-2 and more: tests/test_gradients.py's ``drop_rest`` by 0.1).

Forward and reverse mode differentiate the same float32 image by different arithmetic (a tangent carried
through the march against an adjoint replayed from its end), so they agree to float32 rounding, not
bit for bit: TOL_FR = 2e-5 (the largest measured, 9.1e-7, post-classified data; 2.9e-5 for
``order='preintegrated'``, whose table lookup's derivative is a cancelling sum of four corners times N,
is checked at 1e-4 in its own test).

Where the scene is not smooth, what is checked is said at the case (early termination moves its cut by
whole segments; the environment's single scattering differentiates an independent image; a voxel at 0 in
physical mode gets the clamped side's derivative). The measured errors are printed by ``-s``.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from rcq.errors import OptionError
from tests.conftest import grid_scene

T = mi.ScalarTransform4f
DATA = "sigma_t.data"
PTS = "0 0.1 0.2 0.9 0.05; 0.35 0.9 0.4 0.1 0.5; 0.7 0.3 0.8 0.5 0.25; 1 0.95 0.9 0.2 0.9"
TF2 = "0 0.1 0.2 0.9 0.0; 1 0.95 0.9 0.2 0.9"  # linear over [0, 1]: no kink for data inside (0, 1)
TFE = "0 0 0 0 0; 0.2 0.1 0.2 0.9 0.0; 1 0.95 0.9 0.2 0.9"  # opacity 0 up to 0.2: empty blocks at 0
WINDOW = {"tf": "window", "tf_lo": 0.3, "tf_hi": 0.6, "tf_alpha": 0.3}
SUN = {"type": "directional", "direction": [0.3, -0.5, -1.0], "irradiance": {"type": "rgb", "value": [1.5, 1.4, 1.2]}}
TOL_FD = 1e-3
TOL_FR = 2e-5
H = 1e-3

_RNG = np.random.default_rng(5)
SMOOTH = _RNG.uniform(0.05, 0.95, (6, 7, 8)).astype(np.float32)
RANDOM = np.random.default_rng(1).uniform(0, 1, (6, 7, 8)).astype(np.float32)
BLOCKS = _RNG.uniform(0.3, 0.95, (8, 8, 16)).astype(np.float32)
BLOCKS[:, :, :8] = 0.0  # one 8^3 block empty beside a full one
# every value inside a window [0.2, 0.7] (0.28 to 0.62): a ramp with a small wave, its gradient nowhere near 0
_Z, _Y, _X = np.meshgrid(*(np.linspace(-1, 1, n) for n in (6, 7, 8)), indexing="ij")
WIDE = (0.45 + 0.1 * _X + 0.05 * _Y + 0.02 * np.sin(2.0 * _Z + 1.3 * _Y)).astype(np.float32)
_B = np.linspace(-1, 1, 10)
BLOB = np.exp(-2 * sum(c**2 for c in np.meshgrid(_B, _B, _B, indexing="ij"))).astype(np.float32)
AT_POINT = SMOOTH.copy()
AT_POINT.flat[::3] = 0.35  # a third of the voxels exactly at PTS's second control point


def _persp(res=(16, 16), rfilter="box", spp=1, crop=None, origin=(0.6, 0.8, 4.0)):
    film = {"type": "hdrfilm", "width": res[0], "height": res[1]}
    if rfilter:
        film["rfilter"] = {"type": rfilter}
    film.update(crop or {})
    pose = T().look_at(origin=list(origin), target=[0, 0, 0], up=[0, 1, 0])
    return {"type": "perspective", "fov": 40, "to_world": pose, "film": film,
            "sampler": {"type": "independent", "sample_count": spp}}


def _scene(integ, data=RANDOM, light=False, albedo=0.0, sensor=None, shape="cube", two_sensors=False, grid=None):
    d = grid_scene(data, integrator={"type": "raycast", **integ}, env=[0.5, 0.7, 1.0], scale=2.0, albedo=albedo,
                   sensor=sensor or _persp(), to_world=T().translate([0.1, -0.2, 0.05]).scale([1.0, 0.8, 1.2]))
    d["cube"]["interior"]["sigma_t"].update(grid or {})  # the gridvolume's filter_type, wrap_mode
    if shape == "sphere":  # the medium in a sphere, its grid rotated inside it (not the shape's box)
        med = d.pop("cube")["interior"]
        med["sigma_t"]["to_world"] = (T().rotate([1, 0, 0], 20).rotate([0, 1, 0], 30).translate([-0.8, -0.8, -0.8])
                                      .scale(1.6))
        d["ball"] = {"type": "sphere", "bsdf": {"type": "null"}, "interior": med}
    if light:
        d["sun"] = SUN
    if two_sensors:
        d["second"] = _persp(origin=(-3.0, 1.0, 2.5))
    return mi.load_dict(d)


def _key(params, suffix):
    return next(k for k in params.keys() if k.endswith(suffix))


def _as(tp, x):
    return tp(np.asarray(x, dtype=np.float32))


def _three(scene, suffix, spp=1, sensor=0, h=H, umask=None, seed=3, fd_only=False):
    """(fwd, rev, fd) as the module docstring defines them, each from a fresh assignment of the parameter;
    ``fd_only``: (None, None, fd), the same fd (its renders take a fresh assignment, not the gradients')."""
    params = mi.traverse(scene)
    key = _key(params, suffix)
    tp = type(params[key])
    x0 = np.array(params[key], dtype=np.float64)
    rng = np.random.default_rng(7)
    u = rng.uniform(-1, 1, x0.shape) * (1.0 if umask is None else umask(x0))

    def assign(x):
        params[key] = _as(tp, x)
        params.update()

    assign(x0)
    img = mi.render(scene, params, spp=spp, seed=seed, sensor=sensor)
    W = rng.uniform(0, 1, np.array(img).shape)

    def loss():
        img = mi.render(scene, params, spp=spp, seed=seed, sensor=sensor)
        return float(np.sum(W * np.array(img, dtype=np.float64)))

    def central():
        assign(x0 + h * u)
        lp = loss()
        assign(x0 - h * u)
        lm = loss()
        assign(x0)
        return (lp - lm) / (2 * h)

    if fd_only:
        return None, None, central()

    assign(x0)
    dr.enable_grad(params[key])
    params.update()
    img = mi.render(scene, params, spp=spp, seed=seed, sensor=sensor)
    dr.backward(dr.sum(mi.TensorXf(W.astype(np.float32)) * img, axis=None))
    rev = float(np.sum(np.array(dr.grad(params[key]), dtype=np.float64) * u))

    assign(x0)
    dr.enable_grad(params[key])
    params.update()
    dr.set_grad(params[key], _as(tp, u))
    img = mi.render(scene, params, spp=spp, seed=seed, sensor=sensor)
    dr.forward_to(img)
    fwd = float(np.sum(W * np.array(dr.grad(img), dtype=np.float64)))
    return fwd, rev, central()


def _errors(fwd, rev, fd):
    scale = max(abs(fwd), abs(rev), abs(fd))
    return abs(fwd - fd) / scale, abs(rev - fd) / scale, abs(fwd - rev) / scale


def _nonzero(x):
    return (x != 0.0).astype(np.float64)


def _inside(x):  # the TF's points strictly inside (0, 1): a step stays in range
    return ((x > 0.0) & (x < 1.0)).astype(np.float64)


def _range_kept(x):  # the table's range (the data's least and largest value) unmoved
    return ((x != x.min()) & (x != x.max())).astype(np.float64)


TFD = {"tf": "linear", "tf_points": TF2, "termination": 0}
TFP = {"tf": "linear", "tf_points": PTS, "termination": 0}
GAUSS = _persp(rfilter=None)  # Mitsuba's default reconstruction filter (gaussian)
CROP = _persp(res=(24, 20), crop={"crop_offset_x": 5, "crop_offset_y": 3, "crop_width": 11, "crop_height": 9})

#: (id, scene arguments, parameter, render arguments of _three); fd: whether central differences apply
CASES = [
    ("physical-data", dict(integ={}), DATA, {}),
    ("physical-ss-data", dict(integ={"env_samples": 0}, light=True, albedo=0.6), DATA, {}),
    ("physical-ss-jitter-data", dict(integ={"env_samples": 0, "jitter": True}, light=True, albedo=0.6), DATA, {}),
    ("post-data", dict(integ=TFD, data=SMOOTH), DATA, {}),
    ("post-color", dict(integ=TFP), "tf_points_color", {}),
    ("post-alpha", dict(integ=TFP), "tf_points_alpha", {}),
    ("pre-data", dict(integ={**TFD, "order": "pre"}, data=SMOOTH), DATA, {}),
    ("pre-color", dict(integ={**TFP, "order": "pre"}), "tf_points_color", {}),
    ("pre-alpha", dict(integ={**TFP, "order": "pre"}), "tf_points_alpha", {}),
    ("goss-data", dict(integ={**TFD, "order": "pre", "interpolation": "goss"}, data=SMOOTH), DATA, {}),
    ("goss-color", dict(integ={**TFP, "order": "pre", "interpolation": "goss"}), "tf_points_color", {}),
    ("goss-alpha", dict(integ={**TFP, "order": "pre", "interpolation": "goss"}), "tf_points_alpha", {}),
    ("phong-post-color", dict(integ={**TFP, "shading": "phong"}, light=True), "tf_points_color", {}),
    ("phong-post-alpha", dict(integ={**TFP, "shading": "phong"}, light=True), "tf_points_alpha", {}),
    ("phong-post-ambient", dict(integ={**TFP, "shading": "phong"}, light=True), "ambient", {}),
    ("phong-post-diffuse", dict(integ={**TFP, "shading": "phong"}, light=True), "diffuse", {}),
    ("phong-post-specular", dict(integ={**TFP, "shading": "phong"}, light=True), "specular", {}),
    # shininess 32: its derivative is 1e-3 of the others', so the step is in its own units (h = 0.05)
    ("phong-post-shininess", dict(integ={**TFP, "shading": "phong"}, light=True), "shininess", {"h": 0.05}),
    ("phong-pre-data", dict(integ={**TFD, "order": "pre", "shading": "phong"}, data=SMOOTH, light=True), DATA, {}),
    ("phong-pre-color", dict(integ={**TFP, "order": "pre", "shading": "phong"}, light=True), "tf_points_color", {}),
    ("phong-pre-alpha", dict(integ={**TFP, "order": "pre", "shading": "phong"}, light=True), "tf_points_alpha", {}),
    ("phong-pre-specular", dict(integ={**TFP, "order": "pre", "shading": "phong"}, light=True), "specular", {}),
    ("phong-goss-color", dict(integ={**TFP, "order": "pre", "interpolation": "goss", "shading": "phong"}, light=True),
     "tf_points_color", {}),
    ("phong-goss-diffuse", dict(integ={**TFP, "order": "pre", "interpolation": "goss", "shading": "phong"},
                                light=True), "diffuse", {}),
    # awkward scenes
    ("sphere-physical-data", dict(integ={}, data=SMOOTH, shape="sphere"), DATA, {}),
    ("sphere-post-data", dict(integ=TFD, data=SMOOTH, shape="sphere"), DATA, {}),
    ("sphere-post-alpha", dict(integ=TFP, data=SMOOTH, shape="sphere"), "tf_points_alpha", {}),
    ("sphere-pre-color", dict(integ={**TFP, "order": "pre"}, data=SMOOTH, shape="sphere"), "tf_points_color", {}),
    ("point-at-value-pre-color", dict(integ={**TFP, "order": "pre"}, data=AT_POINT), "tf_points_color", {}),
    ("point-at-value-pre-alpha", dict(integ={**TFP, "order": "pre"}, data=AT_POINT), "tf_points_alpha", {}),
    ("point-at-value-post-alpha", dict(integ=TFP, data=AT_POINT), "tf_points_alpha", {}),
    ("point-at-value-goss-alpha", dict(integ={**TFP, "order": "pre", "interpolation": "goss"}, data=AT_POINT),
     "tf_points_alpha", {}),
    ("point-at-value-phong-pre-alpha", dict(integ={**TFP, "order": "pre", "shading": "phong"}, data=AT_POINT,
                                            light=True), "tf_points_alpha", {}),
    # a voxel at 0 gets the clamped side's derivative (README): the direction leaves the empty block alone
    ("skip-physical-data", dict(integ={}, data=BLOCKS), DATA, {"umask": _nonzero}),
    ("skip-post-data", dict(integ={**TFD, "tf_points": TFE}, data=BLOCKS), DATA, {"umask": _nonzero}),
    ("skip-post-alpha", dict(integ={**TFD, "tf_points": TFE}, data=BLOCKS), "tf_points_alpha", {"umask": _inside}),
    ("skip-pre-color", dict(integ={**TFD, "tf_points": TFE, "order": "pre"}, data=BLOCKS), "tf_points_color",
     {"umask": _inside}),
    # early termination: a colour moves no cut (T does not depend on it), so the image is smooth in it
    ("termination-post-color", dict(integ={**TFP, "termination": 0.3}), "tf_points_color", {}),
    ("termination-pre-color", dict(integ={**TFP, "termination": 0.3, "order": "pre"}), "tf_points_color", {}),
    ("jitter-physical-data", dict(integ={"jitter": True}), DATA, {}),
    ("jitter-post-alpha", dict(integ={**TFP, "jitter": True}), "tf_points_alpha", {}),
    ("jitter-pre-color", dict(integ={**TFP, "jitter": True, "order": "pre"}), "tf_points_color", {}),
    ("sensor1-physical-data", dict(integ={}, two_sensors=True), DATA, {"sensor": 1}),
    ("sensor1-post-alpha", dict(integ=TFP, two_sensors=True), "tf_points_alpha", {"sensor": 1}),
    ("sensor1-phong-pre-color", dict(integ={**TFP, "order": "pre", "shading": "phong"}, light=True,
                                     two_sensors=True), "tf_points_color", {"sensor": 1}),
    ("crop-physical-data", dict(integ={}, sensor=CROP), DATA, {}),
    ("crop-post-color", dict(integ=TFP, sensor=CROP), "tf_points_color", {}),
    ("crop-pre-alpha", dict(integ={**TFP, "order": "pre"}, sensor=CROP), "tf_points_alpha", {}),
    ("spp4-physical-data", dict(integ={}, sensor=_persp(spp=4)), DATA, {"spp": 4}),
    ("spp4-jitter-post-alpha", dict(integ={**TFP, "jitter": True}), "tf_points_alpha", {"spp": 4}),
    ("gaussian-physical-data", dict(integ={}, sensor=GAUSS), DATA, {}),
    ("gaussian-spp2-post-alpha", dict(integ=TFP, sensor=GAUSS), "tf_points_alpha", {"spp": 2}),
    ("gaussian-spp3-jitter-pre-color", dict(integ={**TFP, "jitter": True, "order": "pre"}, sensor=GAUSS),
     "tf_points_color", {"spp": 3}),
    ("gaussian-phong-post-diffuse", dict(integ={**TFP, "shading": "phong"}, light=True, sensor=GAUSS), "diffuse", {}),
    ("gaussian-ss-data", dict(integ={"env_samples": 0}, light=True, albedo=0.6, sensor=GAUSS), DATA, {}),
    ("nearest-physical-data", dict(integ={}, grid={"filter_type": "nearest"}), DATA, {}),
    ("nearest-pre-color", dict(integ={**TFP, "order": "pre"}, grid={"filter_type": "nearest"}), "tf_points_color", {}),
    ("repeat-physical-data", dict(integ={}, grid={"wrap_mode": "repeat"}), DATA, {}),
    ("repeat-pre-alpha", dict(integ={**TFP, "order": "pre"}, grid={"wrap_mode": "repeat"}), "tf_points_alpha", {}),
    ("levoy-post-data", dict(integ={"tf": "levoy", "tf_iso": 0.5, "tf_radius": 1.5, "termination": 0}, data=BLOB), DATA,
     {}),
    ("levoy-phong-pre-data", dict(integ={"tf": "levoy", "tf_iso": 0.5, "tf_radius": 1.5, "termination": 0,
                                         "order": "pre", "shading": "phong"}, data=SMOOTH, light=True), DATA,
     {"h": 3e-4}),  # (Levoy's 2D TF under Phong curves more: D(1e-3) is 1.0e-3 off, D(3e-4) 2.6e-4)
    ("opacity-aov-post-alpha", dict(integ={**TFP, "opacity_aov": True}), "tf_points_alpha", {}),
    ("error-target-post-alpha", dict(integ={**TFP, "error_target": 0.01}), "tf_points_alpha", {}),
]


#: review319: slow, each case a combination of a mode, a parameter and an awkward setting whose parts the default
#: run checks in the cases named (each case builds its own primal, reverse and forward kernels: 3 to 17 s a case on
#: a cold cache, load 17; the 14 here 146 of this test's 511 s on a fresh cache, load 23, but the cases left build
#: some kernels the 14 built before: the test 528 s -> 429 s on a fresh cache, load 21-25)
SLOW_CASES = {
    "physical-ss-jitter-data": "physical-ss-data, jitter-physical-data",
    "phong-goss-color": "goss-color, phong-goss-diffuse, phong-post-color",
    "phong-pre-color": "phong-pre-alpha, pre-color, phong-post-color",
    "phong-pre-data": "levoy-phong-pre-data (pre-classified Phong's data through its normals), pre-data",
    "phong-pre-specular": "phong-post-specular, phong-pre-alpha",
    "gaussian-phong-post-diffuse": "phong-post-diffuse, gaussian-physical-data, gaussian-spp2-post-alpha",
    "gaussian-spp3-jitter-pre-color": "gaussian-spp2-post-alpha, spp4-jitter-post-alpha, jitter-pre-color",
    "sphere-pre-color": "sphere-post-alpha, sphere-post-data, pre-color",
    "point-at-value-pre-color": "point-at-value-pre-alpha (a colour moves no kink), pre-color",
    "point-at-value-phong-pre-alpha": "point-at-value-pre-alpha, phong-pre-alpha",
    "termination-pre-color": "termination-post-color, test_early_termination_is_the_terminated_images_gradient",
    "sensor1-phong-pre-color": "sensor1-post-alpha, sensor1-physical-data, phong-post-color",
    "crop-pre-alpha": "crop-post-color, crop-physical-data, pre-alpha",
    "repeat-pre-alpha": "repeat-physical-data, pre-alpha",
    # slow tier (session 34): twelve more, each setting of which the default run keeps here, in the cases named
    "point-at-value-post-alpha": "point-at-value-pre-alpha, post-alpha",
    "point-at-value-goss-alpha": "point-at-value-pre-alpha, goss-alpha",
    "skip-post-data": "skip-physical-data, skip-post-alpha, post-data",
    "skip-pre-color": "skip-post-alpha, pre-color",
    "jitter-post-alpha": "jitter-physical-data, spp4-jitter-post-alpha",
    "phong-post-alpha": "phong-post-color, post-alpha",
    "nearest-pre-color": "nearest-physical-data, pre-color",
    "spp4-physical-data": "spp4-jitter-post-alpha, physical-data",
    "sphere-physical-data": "sphere-post-data, physical-data",
    "gaussian-ss-data": "gaussian-physical-data, physical-ss-data",
    "levoy-post-data": "levoy-phong-pre-data, post-data",
    "goss-data": "goss-alpha, pre-data",
}


@pytest.mark.parametrize("scene_kw,suffix,kw", [
    pytest.param(*c[1:], id=c[0], marks=[pytest.mark.slow] if c[0] in SLOW_CASES else []) for c in CASES])
def test_forward_reverse_and_central_differences_agree(scene_kw, suffix, kw):
    """A user's forward and reverse gradients through ``mi.render`` (module docstring) for every float mode and
    differentiable parameter the README lists, on tiny scenes (16^2 to 24x20, 6x7x8 and 8x8x16 grids) with the
    awkward settings named in the ids. Measured (this session, 63 cases): fwd vs rev at most 9.1e-7
    (post-classified data), fwd and rev vs central differences at most 3.8e-4 (Phong's shininess, its step
    0.05), 2.6e-4 (Phong's pre-classified data), 1.7e-4 (the opacity AOV), 1.5e-4 (post-classified data).
    No case of these was found wrong; the test keeps them so."""
    fwd, rev, fd = _three(_scene(**scene_kw), suffix, **kw)
    e_f, e_r, e_fr = _errors(fwd, rev, fd)
    print(f"fwd {fwd:+.6e} rev {rev:+.6e} fd {fd:+.6e}: fwd/fd {e_f:.1e} rev/fd {e_r:.1e} fwd/rev {e_fr:.1e}")
    assert fd != 0.0 and abs(fwd) > 0.0
    assert e_fr <= TOL_FR
    assert e_f <= TOL_FD and e_r <= TOL_FD


def test_forward_of_ones_is_the_sum_of_the_reverse_gradient():
    """``dr.forward(params[key])`` (the direction of ones, as Mitsuba's tutorials call it) then
    ``dr.grad(img)``: sum(W * dimg) equals sum(dL/dx) of the reverse pass (L = sum(W img)), to 1e-5."""
    scene = _scene({**TFP, "order": "pre"})
    params = mi.traverse(scene)
    key = _key(params, "tf_points_alpha")
    x0 = np.array(params[key])
    W = mi.TensorXf(np.random.default_rng(3).uniform(0, 1, (16, 16, 3)).astype(np.float32))
    dr.enable_grad(params[key])
    params.update()
    img = mi.render(scene, params, seed=2)
    dr.forward(params[key])
    fwd = float(np.sum(np.array(W) * np.array(dr.grad(img), dtype=np.float64)))
    params[key] = mi.Float(x0)
    dr.enable_grad(params[key])
    params.update()
    img = mi.render(scene, params, seed=2)
    dr.backward(dr.sum(W * img, axis=None))
    rev = float(np.sum(np.array(dr.grad(params[key]), dtype=np.float64)))
    assert abs(fwd - rev) <= 1e-5 * abs(rev)


def _pixel_derivatives(scene, suffix, h):
    """(forward-mode image of the derivative along u, central-difference image at step h, W): per pixel."""
    params = mi.traverse(scene)
    key = _key(params, suffix)
    tp = type(params[key])
    x0 = np.array(params[key], dtype=np.float64)
    rng = np.random.default_rng(7)
    u = rng.uniform(-1, 1, x0.shape)

    def image(x):
        params[key] = _as(tp, x)
        params.update()
        return np.array(mi.render(scene, params, seed=3), dtype=np.float64)

    image(x0)
    dr.enable_grad(params[key])
    params.update()
    dr.set_grad(params[key], _as(tp, u))
    img = mi.render(scene, params, seed=3)
    dr.forward_to(img)
    fwd = np.array(dr.grad(img), dtype=np.float64)
    fd = (image(x0 + h * u) - image(x0 - h * u)) / (2 * h)
    image(x0)
    return fwd, fd, rng.uniform(0, 1, fwd.shape)


# slow tier (session 36): [post-alpha]; the default run keeps the terminated image's gradient per pixel in
# [physical-data] and [pre-alpha], and post-classified termination against central differences in
# ::test_forward_reverse_and_central_differences_agree (its [termination-post-color])
@pytest.mark.parametrize("integ,suffix", [({"termination": 0.3}, DATA),
                                          pytest.param({**TFP, "termination": 0.3}, "tf_points_alpha",
                                                       marks=pytest.mark.slow),
                                          ({**TFP, "termination": 0.3, "order": "pre"}, "tf_points_alpha")],
                         ids=["physical-data", "post-alpha", "pre-alpha"])
def test_early_termination_is_the_terminated_images_gradient(integ, suffix):
    """Early termination at T < 0.3 (most rays cut): the image is piecewise smooth, its cut moving by whole
    segments, so a central difference is off wherever a ray's T lies within the step's reach of 0.3 (at
    h = 1e-4 on the physical view: -205.7 against -4.30, one ray's cut moved; at 3e-5, -4.296). Per pixel: the
    pixels whose difference jumps (off by more than a tenth of the largest derivative: a cut moved) are at most
    3 of the 256, and over all the others sum(W * fwd) agrees with sum(W * fd) to 1e-3 (measured:
    0 to 2 pixels; 1e-5 to 1e-4). Forward and reverse agree to 1e-6 over the whole image (measured 3.4e-9)."""
    scene = _scene(integ)
    fwd_s, rev_s, _ = _three(scene, suffix, h=1e-3)
    assert abs(fwd_s - rev_s) <= 1e-6 * abs(rev_s)
    fwd, fd, W = _pixel_derivatives(scene, suffix, h=1e-3)
    jumped = np.any(np.abs(fd - fwd) > 0.1 * np.abs(fwd).max(), axis=-1)  # pixels (a cut moves all channels)
    keep = ~jumped[..., None]
    a, b = np.sum(W * fwd * keep), np.sum(W * fd * keep)
    print(f"{int(jumped.sum())} pixels jumped; kept: fwd {a:+.6e} fd {b:+.6e} ({abs(a - b) / abs(b):.1e})")
    assert jumped.sum() <= 3
    assert abs(a - b) <= TOL_FD * abs(b)


@pytest.mark.parametrize("tf", [{"tf": "linear", "tf_points": TF2}, {**WINDOW, "tf_alpha": 0.05}],
                         ids=["linear", "window"])
def test_preintegrated_data_gradient(tf):
    """``order='preintegrated'``: the image is bilinear in each segment's end values within a table cell (256
    cells over the data's range here), so it has a kink at every cell's edge, 0.0035 apart in value, and a
    central difference of h = 1e-3 straddles several of them (it measures an averaged slope: 1e-2 off). At
    h = 1e-4 with the data's least and largest voxel left alone (the table's range, which the gradient holds
    fixed: the next test), forward and reverse agree with it to 5e-3 (measured 1.0e-3 linear, 1.6e-3 window),
    and with each other to 1e-4 (measured 2.9e-5 and 1.7e-6: the table lookup's derivative is a cancelling
    sum of four corners times N; at N = 1024 the 8x8 view's pixels differ by up to 6e-5 of the largest,
    spread over the pixels as rounding is)."""
    scene = _scene({**tf, "termination": 0, "order": "preintegrated"}, data=SMOOTH)
    fwd, rev, fd = _three(scene, DATA, h=1e-4, umask=_range_kept)
    e_fr = _errors(fwd, rev, fd)[2]
    # review233: the central difference is the mean of eight, at h = 1e-4 (1 + k/32), k = 0 .. 7. At one h it is a
    # draw of the float32 image's rounding (below): over 16 steps within 25 % of 1e-4 its error's sd measured
    # 1.1e-2 (PIECE_DEPTH 1) and 1.3e-2 (review233's table), against the 2e-2 held here, and a table's new bits
    # drew another (8.5e-3, 4.2e-2, 4.4e-3 at PIECE_DEPTH 1, 1/2, 1/4; 3.1e-2 at review233's); the mean's sd is a
    # third of that (measured 1.35e-3 and 3.4e-5 off). Its truncation is the steps' (within 25 % of 1e-4).
    fds = [fd] + [_three(scene, DATA, h=1e-4 * (1.0 + k / 32.0), umask=_range_kept, fd_only=True)[2]
                  for k in range(1, 8)]  # (review319: the other seven's fwd and rev, not used, not taken)
    e_f, e_r, _ = _errors(fwd, rev, float(np.mean(fds)))
    print(f"fwd/fd {e_f:.1e} rev/fd {e_r:.1e} fwd/rev {e_fr:.1e} (at h = 1e-4 alone: {_errors(fwd, rev, fd)[0]:.1e})")
    assert e_fr <= 1e-4
    # The float32 image's central difference at h = 1e-4 is near its rounding floor: after review120 (samples
    # marched from each interval's start) it measured 1.1e-2, 8.5e-3, 4.7e-3, 4.6e-3 off at h = 5e-5, 1e-4,
    # 2e-4, 3e-4 (before: 3.8e-3, 1.0e-3, 1.4e-3, 5.9e-3), falling as 1/h does: the float32 primal's rounding,
    # not the gradient, and this direction's draw of it (over 80 directions the error at h = 1e-4 has a median
    # of 1.1e-3 after review120, 8.5e-4 before; the image's noise is at its float32 floor either way:
    # tests/test_review129). So it is held to 2e-2 here, and the gradient itself is checked against the float64
    # twin's central difference (h = 1e-6, review117's), which has no such floor: 4e-5 apart (linear).
    assert e_f <= 2e-2 and e_r <= 2e-2
    from tests.test_review117 import _rays, _twin_directional

    rng = np.random.default_rng(11)
    o, d = _rays(rng, 200)
    dL = rng.uniform(0, 1, (200, 3))
    twin_scene = _scene({**tf, "termination": 0, "order": "preintegrated"}, data=SMOOTH)
    params = mi.traverse(twin_scene)
    key = _key(params, DATA)
    dr.enable_grad(params[key])
    params.update()
    ray = mi.Ray3f(mi.Point3f(*o.T.astype(np.float32)), mi.Vector3f(*d.T.astype(np.float32)))
    twin_scene.integrator().renderer.backward(twin_scene, ray, None, mi.Color3f(*dL.T.astype(np.float32)))
    g = np.array(dr.grad(params[key]), dtype=np.float64).reshape(SMOOTH.shape)
    u = np.random.default_rng(7).uniform(-1, 1, SMOOTH.shape) * _range_kept(SMOOTH.astype(np.float64))
    want = _twin_directional(twin_scene, SMOOTH, o, d, dL, u)
    got = float(np.sum(g * u))
    print(f"reverse {got:.6e} twin {want:.6e}")
    assert abs(got - want) <= 5e-4 * abs(want)


def test_preintegrated_gradient_holds_the_tables_range(monkeypatch):
    """The pre-integration table spans the data's range [least, largest value] (``make_table``): moving the
    least voxel moves every entry of the table, and the image with them by the table's resampling error. The
    gradient held the table fixed before review117 (4.57e-3 along the least voxel alone); it now has the range's
    share too (4.97e-3; checked against the float64 twin in tests/test_review117.py). A user's float32 central
    difference (h = 1e-3) along the least voxel cannot check that share: every rebuilt entry rounds afresh
    (5.27e-3 here, 6 % from the gradient; its quotient swings with h, test_review117's docstring). With the
    table's range held (made from the unperturbed data's range, widened by 0.01, so that no voxel holds an end
    and the gradient has no range share), the same difference is 4.61e-3, within 1 % of that gradient's
    4.57e-3."""
    from rcq import renderer
    from rcq.volume import preintegrate

    def least(x):
        return (x == x.min()).astype(np.float64)

    integ = {"tf": "linear", "tf_points": TF2, "termination": 0, "order": "preintegrated"}
    fwd, rev, fd = _three(_scene(integ, data=SMOOTH), DATA, umask=least)
    moved = abs(fd - rev) / abs(rev)
    lo, hi = float(SMOOTH.min()) - 0.01, float(SMOOTH.max()) + 0.01

    def held(grid, opts):
        n = opts.preintegration_table or preintegrate.auto_resolution(opts.tf, lo, hi)
        return preintegrate.PreintegrationTable(opts.tf, lo, hi, n, 1.0 / opts.samples_per_voxel)

    monkeypatch.setattr(renderer, "make_table", held)
    fwd_h, rev_h, fd_h = _three(_scene(integ, data=SMOOTH), DATA, umask=least)
    kept = abs(fd_h - rev_h) / abs(rev_h)
    print(f"range moving: rev {rev:.4e} fd {fd:.4e} ({moved:.1e}); held: rev {rev_h:.4e} fd {fd_h:.4e} ({kept:.1e})")
    assert abs(fwd - rev) <= 1e-4 * abs(rev) and abs(fwd_h - rev_h) <= 1e-4 * abs(rev_h)
    assert abs(rev - rev_h) > 0.05 * abs(rev_h)  # the range's share, in the gradient of the range that moves
    assert kept < 0.02


@pytest.mark.parametrize("order", ["post", "pre"])
def test_a_shaded_window_tf_keeps_its_data_gradient(order):
    """The window's refusal (test_refused_gradients_name_the_option_to_change) leaves Phong alone: its normals
    follow the data, so the data's gradient is not 0 there. Every value inside the window [0.2, 0.7] (a ramp
    with a small wave: no flat spot, whose normal's derivative grows like 1/|grad v|, README), sun-lit:
    forward and reverse agree to 1e-5 (measured 1.7e-7 post, 5.4e-8 pre) and are not 0. Central differences
    are not asserted: Phong's shading is steep here (post: 265, 310, 311, 183.0 at h = 1e-3, 3e-4, 1e-4, 3e-5
    against the gradient's 182.9; pre: -94, 274.36, 274.36, 274.48 against 274.38), as the README says of
    Phong's data gradients; the linear TF's Phong cases above check them against differences on random data."""
    integ = {**WINDOW, "tf_lo": 0.2, "tf_hi": 0.7, "shading": "phong", "termination": 0, "order": order}
    fwd, rev, _ = _three(_scene(integ, data=WIDE, light=True), DATA, h=3e-5)
    print(f"fwd {fwd:+.6e} rev {rev:+.6e}")
    assert abs(rev) > 1.0
    assert abs(fwd - rev) <= 1e-5 * abs(rev)


def test_environment_single_scattering_differentiates_an_independent_image():
    """Single scattering of the environment (env_samples 1, Monte Carlo directions): the README says the
    gradient is that of an independent image (other directions). Forward and reverse take the same one
    (measured 1.5e-7 apart); central differences of the rendered image differ from it by 4.5 % here, the
    independent image's own difference, not an error: without the environment's term (env_samples 0,
    ``physical-ss-data`` above) they agree to 1e-4."""
    fwd, rev, fd = _three(_scene({}, light=True, albedo=0.6), DATA)
    e_f, e_r, e_fr = _errors(fwd, rev, fd)
    print(f"fwd/fd {e_f:.1e} rev/fd {e_r:.1e} fwd/rev {e_fr:.1e}")
    assert e_fr <= TOL_FR
    assert e_f > 10 * TOL_FD  # the estimator the README describes, seen (were it the image's own, this fails)


@pytest.mark.parametrize("from_above", [True, False])
def test_an_empty_voxel_gets_the_clamped_sides_derivative_with_and_without_skipping(monkeypatch, from_above):
    """Physical mode, an 8^3 block of zeros beside a full one, skipping on and off alike. Since review289
    (``rcq.optics.clamp.DENSITY_SLOPE_AT_ZERO``) a datum of exactly 0 takes its derivative from above, as
    prbvolpath's does: every voxel a ray crosses has a nonzero gradient, and skipping leaves no zero block out of
    a data gradient, so both agree to 1e-6 everywhere. With the switch off (the code before) the empty voxels'
    gradient is 0 (the clamped side), voxel 7 apart (it neighbours the full block: its samples there have
    extinction), again with skipping on and off alike."""
    from rcq.optics import clamp

    monkeypatch.setattr(clamp, "DENSITY_SLOPE_AT_ZERO", from_above)
    grads = []
    for skip in (True, False):
        scene = _scene({"empty_space_skipping": skip}, data=BLOCKS)
        params = mi.traverse(scene)
        key = _key(params, DATA)
        dr.enable_grad(params[key])
        params.update()
        dr.backward(dr.sum(mi.render(scene, params, seed=1), axis=None))
        grads.append(np.array(dr.grad(params[key]), dtype=np.float64)[..., 0])
    for g in grads:
        if from_above:
            assert np.count_nonzero(g[:, :, :7]) > 0.5 * g[:, :, :7].size  # (the rays cross most of the block)
        else:
            assert np.all(g[:, :, :7] == 0.0)
    full = grads[1][:, :, 8:]
    assert np.abs(full).max() > 0.0
    assert np.abs(grads[0] - grads[1]).max() <= 1e-6 * np.abs(grads[1]).max()


def test_two_views_in_one_loss_sum_their_gradients():
    """``loss = sum(img0) + 2 sum(img1)`` over two sensors rendered before one ``dr.backward``: the gradient is
    the sum of each view's (to 1e-6), whichever view rendered first, and the same with one sensor at two
    seeds. (This session first saw 17 to 72 % off: its harness had not reassigned the parameter between
    backward passes, so Dr.Jit accumulated the gradients, as it must; Mitsuba's ``direct`` gave the same.)"""
    scene = _scene(TFP, two_sensors=True)
    params = mi.traverse(scene)
    key = _key(params, "tf_points_alpha")
    x0 = np.array(params[key])

    def grad(views):
        params[key] = mi.Float(x0)  # a fresh variable: gradients do not accumulate from the last backward
        dr.enable_grad(params[key])
        params.update()
        imgs = [(w, mi.render(scene, params, sensor=s, seed=seed)) for s, seed, w in views]
        dr.backward(sum(w * dr.sum(img, axis=None) for w, img in imgs))
        return np.array(dr.grad(params[key]), dtype=np.float64)

    g0, g1 = grad([(0, 5, 1.0)]), grad([(1, 6, 2.0)])
    for both in (grad([(0, 5, 1.0), (1, 6, 2.0)]), grad([(1, 6, 2.0), (0, 5, 1.0)])):
        assert np.abs(both - (g0 + g1)).max() <= 1e-6 * np.abs(g0 + g1).max()
    g6 = grad([(0, 6, 2.0)])  # one sensor at seeds 5 and 6
    assert np.abs(g6 - g0 * 2).max() > 1e-3 * np.abs(g6).max()  # (another image: its own gradient)
    both = grad([(0, 5, 1.0), (0, 6, 2.0)])
    assert np.abs(both - (g0 + g6)).max() <= 1e-6 * np.abs(g0 + g6).max()


# slow tier (session 35): [*-phong-pre-data] (0.9 s cold, the heaviest) and [*-post-alpha]; the default run keeps two
# views in one forward pass for the grid's data in [param-physical-data] and [exp-of-variable-physical-data], and a
# TF-mode (shaded, pre-classified) parameter in [param-phong-pre-diffuse] and [exp-of-variable-phong-pre-diffuse]
@pytest.mark.parametrize("integ,suffix,light", [({}, DATA, False),
                                                pytest.param(TFP, "tf_points_alpha", False, id="post-alpha",
                                                             marks=pytest.mark.slow),
                                                pytest.param({**TFP, "order": "pre", "shading": "phong"}, DATA, True,
                                                             id="phong-pre-data", marks=pytest.mark.slow),
                                                ({**TFP, "order": "pre", "shading": "phong"}, "diffuse", True)],
                         ids=["physical-data", "post-alpha", "phong-pre-data", "phong-pre-diffuse"])
@pytest.mark.parametrize("upstream", [False, True], ids=["param", "exp-of-variable"])
def test_two_views_in_one_forward_pass(integ, suffix, light, upstream):
    """Forward mode over two views: ``dr.set_grad(x, u)``, ``img0 = mi.render(scene, params, sensor=0)``,
    ``img1 = mi.render(..., sensor=1)``, one ``dr.forward_to(img0, img1)``; x the parameter itself or a
    variable upstream of it (``params[key] = dr.exp(log_x)``). Before: ``dr.grad(img1)`` was 0 in every pixel
    (the physical view: sum -35.24 alone, 0.0 after img0; upstream: fwd -6.34 against rev -13.09 over both
    views, 52 % off), since render_forward's own ``dr.forward_to`` (ADFlag.Default) cleared the parameters'
    tangents that img1's derivative needs; Mitsuba's ``direct`` gave both. Now: each view's derivative equals
    the one it gets alone (to 1e-6), and sum(W0 d0 + W1 d1) equals the reverse gradient of
    sum(W0 img0 + W1 img1) along u (to 1e-5; measured 6e-8 to 4e-7)."""
    scene = _scene(integ, light=light, two_sensors=True)
    params = mi.traverse(scene)
    key = _key(params, suffix)
    tp = type(params[key])
    x0 = np.array(params[key], dtype=np.float64)
    rng = np.random.default_rng(4)
    u = rng.uniform(-1, 1, x0.shape) * (0.1 if suffix == "diffuse" else 1.0)
    Ws = [rng.uniform(0, 1, (16, 16, 3)) for _ in range(2)]

    def attach():
        if not upstream:
            params[key] = _as(tp, x0)
            dr.enable_grad(params[key])
            params.update()
            return params[key]
        log_x = _as(tp, np.log(x0))
        dr.enable_grad(log_x)
        params[key] = dr.exp(log_x)
        params.update()
        return log_x

    def forward(views):
        x = attach()
        dr.set_grad(x, _as(tp, u / (1.0 if not upstream else x0)))  # the same direction of the parameter
        imgs = [mi.render(scene, params, sensor=v, seed=1 + v) for v in views]
        dr.forward_to(*imgs)
        return [np.array(dr.grad(img), dtype=np.float64) for img in imgs]

    alone = [forward([v])[0] for v in (0, 1)]
    both = forward([0, 1])
    for a, b in zip(alone, both, strict=True):
        assert np.abs(a).max() > 0.0
        assert np.abs(a - b).max() <= 1e-6 * np.abs(a).max()
    fwd = sum(float(np.sum(W * d)) for W, d in zip(Ws, both, strict=True))
    x = attach()
    imgs = [mi.render(scene, params, sensor=v, seed=1 + v) for v in (0, 1)]
    dr.backward(sum(dr.sum(mi.TensorXf(W.astype(np.float32)) * img, axis=None)
                    for W, img in zip(Ws, imgs, strict=True)))
    rev = float(np.sum(np.array(dr.grad(x), dtype=np.float64) * u / (1.0 if not upstream else x0)))
    print(f"fwd {fwd:+.6e} rev {rev:+.6e} ({abs(fwd - rev) / abs(rev):.1e})")
    assert abs(fwd - rev) <= 1e-5 * abs(rev)


@pytest.mark.parametrize("integ,suffix", [({"jitter": True}, DATA), ({**TFP, "jitter": True}, "tf_points_alpha"),
                                          ({**TFP, "jitter": True, "order": "pre"}, "tf_points_color")],
                         ids=["physical-data", "post-alpha", "pre-color"])
def test_seed_grad_differentiates_the_image_of_that_seed(integ, suffix):
    """``mi.render(scene, params, seed=3, seed_grad=11)`` with jitter (Mitsuba's convention, README "Whose
    gradient"): forward and reverse both give the derivative of the image rendered at seed 11, central
    differences of ``mi.render(seed=11)`` agree with them to 1e-3 (measured 7e-6 to 3e-5), and those of seed 3
    do not (the physical view: -4.93 against -7.41)."""
    scene = _scene(integ)
    params = mi.traverse(scene)
    key = _key(params, suffix)
    tp = type(params[key])
    x0 = np.array(params[key], dtype=np.float64)
    rng = np.random.default_rng(7)
    u = rng.uniform(-1, 1, x0.shape)
    W = rng.uniform(0, 1, (16, 16, 3))

    def attach():
        params[key] = _as(tp, x0)
        dr.enable_grad(params[key])
        params.update()

    attach()
    img = mi.render(scene, params, seed=3, seed_grad=11)
    dr.backward(dr.sum(mi.TensorXf(W.astype(np.float32)) * img, axis=None))
    rev = float(np.sum(np.array(dr.grad(params[key]), dtype=np.float64) * u))
    attach()
    dr.set_grad(params[key], _as(tp, u))
    img = mi.render(scene, params, seed=3, seed_grad=11)
    dr.forward_to(img)
    fwd = float(np.sum(W * np.array(dr.grad(img), dtype=np.float64)))

    def fd(seed):
        out = []
        for x in (x0 + H * u, x0 - H * u):
            params[key] = _as(tp, x)
            params.update()
            out.append(float(np.sum(W * np.array(mi.render(scene, params, seed=seed), dtype=np.float64))))
        return (out[0] - out[1]) / (2 * H)

    fd11, fd3 = fd(11), fd(3)
    print(f"fwd {fwd:+.6e} rev {rev:+.6e} fd(11) {fd11:+.6e} fd(3) {fd3:+.6e}")
    assert abs(fwd - rev) <= TOL_FR * abs(rev)
    assert abs(rev - fd11) <= TOL_FD * abs(fd11)
    assert abs(rev - fd3) > 10 * TOL_FD * abs(fd3)


ALL_KINDS = [DATA, "tf_points_color", "tf_points_alpha", "diffuse", "specular"]


# slow tier (session 34): [phong-pre] and [phong-goss] (2.7 s cold); the default run keeps every kind at once under
# Phong in [phong-post] (diffuse and specular with the data and the TF), and pre-classification and Goss's in [pre]
# and [goss]
@pytest.mark.parametrize("integ,light", [
    (TFP, False), ({**TFP, "order": "pre"}, False), ({**TFP, "order": "pre", "interpolation": "goss"}, False),
    ({**TFP, "shading": "phong"}, True),
    pytest.param({**TFP, "order": "pre", "shading": "phong"}, True, marks=pytest.mark.slow),
    pytest.param({**TFP, "order": "pre", "interpolation": "goss", "shading": "phong"}, True, marks=pytest.mark.slow)],
    ids=["post", "pre", "goss", "phong-post", "phong-pre", "phong-goss"])
def test_every_parameter_kind_at_once(integ, light):
    """Gradients enabled on the grid's data, the TF's colours and opacities (and Phong's diffuse and specular)
    together, as a fit of all of them would: each parameter's reverse gradient equals the one it gets alone
    (to 1e-5; measured 0 to 5.5e-7: the explicit TF adjoint and the data's AD replay side by side), and one
    forward pass with a tangent on each equals the sum of the reverse gradients along them (to 1e-5)."""
    kinds = ALL_KINDS if light else ALL_KINDS[:3]
    scene = _scene(integ, data=SMOOTH, light=light)
    params = mi.traverse(scene)
    keys = [_key(params, k) for k in kinds]
    x0 = {k: np.array(params[k], dtype=np.float64) for k in keys}
    types = {k: type(params[k]) for k in keys}
    rng = np.random.default_rng(7)
    W = mi.TensorXf(rng.uniform(0, 1, (16, 16, 3)).astype(np.float32))
    u = {k: rng.uniform(-1, 1, x0[k].shape) for k in keys}

    def reverse(asked):
        for k in keys:
            params[k] = _as(types[k], x0[k])
        for k in asked:
            dr.enable_grad(params[k])
        params.update()
        dr.backward(dr.sum(W * mi.render(scene, params, seed=3), axis=None))
        return {k: np.array(dr.grad(params[k]), dtype=np.float64) for k in asked}

    together = reverse(keys)
    for k in keys:
        alone = reverse([k])[k]
        assert np.abs(together[k] - alone).max() <= 1e-5 * np.abs(alone).max(), k
    for k in keys:
        params[k] = _as(types[k], x0[k])
        dr.enable_grad(params[k])
    params.update()
    for k in keys:
        dr.set_grad(params[k], _as(types[k], u[k]))
    img = mi.render(scene, params, seed=3)
    dr.forward_to(img)
    fwd = float(np.sum(np.array(W, dtype=np.float64) * np.array(dr.grad(img), dtype=np.float64)))
    rev = sum(float(np.sum(together[k] * u[k])) for k in keys)
    print(f"fwd {fwd:+.6e} rev {rev:+.6e} ({abs(fwd - rev) / abs(rev):.1e})")
    assert abs(fwd - rev) <= 1e-5 * abs(rev)


REFUSED = [
    ("accumulation_bits", {"accumulation_bits": 12}, DATA),
    ("accumulation_bits", {**TFP, "accumulation_bits": 12}, "tf_points_color"),
    ("accumulation_bits", {**TFP, "accumulation_bits": 12, "shading": "phong"}, "diffuse"),
    ("compositing='front_to_back'", {"compositing": "back_to_front"}, DATA),
    ("compositing='front_to_back'", {**TFP, "compositing": "back_to_front"}, "tf_points_alpha"),
    ("data_format='float32'", {"data_format": "float16"}, DATA),
    ("data_format='float32'", {**TFP, "data_format": "uint8"}, DATA),
    ("storage_bits=0", {**TFP, "order": "pre", "storage_bits": 8}, "tf_points_color"),
    ("storage_bits=0", {**TFP, "order": "pre", "storage_bits": 8}, DATA),
    # (the TF arrays with order='preintegrated' were refused here until review159 made their gradients:
    # tests/test_review159.py checks them against the float64 twin)
    ("shading='phong'", TFP, "diffuse"),
    ("shading='phong'", {}, "shininess"),
    # review105's refusal: a window TF's colour and opacity are piecewise constant in the value
    ("tf='linear'", {**WINDOW}, DATA),
    ("tf='linear'", {**WINDOW, "order": "pre"}, DATA),
    ("tf='linear'", {**WINDOW, "order": "pre", "interpolation": "goss"}, DATA),
]


# slow tier (session 35): [13-sigma_t.data-tf='linear'-forward] and [...-forward_to] (the window TF through Goss, 0.4
# and 0.5 s cold); the default run keeps its refusal in reverse mode in [13-sigma_t.data-tf='linear'-backward], and
# the window's refusal in both forward calls in [12-sigma_t.data-tf='linear'-forward] and [...-forward_to]
@pytest.mark.parametrize("change,integ,suffix,mode", [
    pytest.param(*c, mode, id=f"{i:02d}-{c[2]}-{c[0]}-{mode}",
                 marks=[pytest.mark.slow] if i == 13 and mode != "backward" else [])
    for i, c in enumerate(REFUSED) for mode in ("backward", "forward", "forward_to")])
def test_refused_gradients_name_the_option_to_change(change, integ, suffix, mode):
    """Every refusal of the README's table, in reverse mode and in both forward calls: an OptionError (the
    ``__cause__`` of Dr.Jit's RuntimeError) that names the setting to change, never a zero gradient.
    Measured: the README's 39 raise as it says. The grid's data through an unshaded ``window`` TF (post, pre,
    Goss) did not: ``dr.backward`` gave a gradient of 0 in every voxel (max |g| 0.0) and ``dr.forward`` Dr.Jit's
    RuntimeError "the argument does not depend on the input variable(s) being differentiated" from inside
    rcq's render_forward; the window's colour and opacity are constant inside and outside it, so the image's
    derivative is 0 almost everywhere, as fixed point's is (refused). Now the OptionError names tf='linear'."""
    scene = _scene(integ, light=True)
    params = mi.traverse(scene)
    key = _key(params, suffix)
    dr.enable_grad(params[key])
    params.update()
    with pytest.raises(Exception) as info:
        img = mi.render(scene, params, seed=1)
        if mode == "backward":
            dr.backward(dr.sum(img, axis=None))
        elif mode == "forward":
            dr.forward(params[key])
        else:
            dr.set_grad(params[key], 1.0)
            dr.forward_to(img)
    err = info.value
    while err is not None and not isinstance(err, OptionError):
        err = err.__cause__
    assert err is not None, f"not an OptionError: {info.value!r}"
    assert change in str(err)
