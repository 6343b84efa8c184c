r"""review209: a Mitsuba user's own scenes and optimisation scripts (issue 17, the open world).

- **A gridvolume's filter and wrap mode when its data cannot tell them apart.** rcq finds a gridvolume's
  ``filter_type`` and ``wrap_mode`` by comparing Mitsuba's lookups of the grid's data with its float64 twins at
  probe points beyond the box and inside it. Constant data (Mitsuba's volume optimisation tutorial starts from
  ``np.full(..., 0.002)``) match every pair, and a grid symmetric along each axis reads the same voxels under
  ``repeat`` and ``mirror``: the first pair was taken, trilinear and clamp before the others. The image was right
  (the pairs read the same values), but the gradient with respect to the data was that pair's. A user's steps: a
  ``cube`` holding a 4x5x6 ``gridvolume`` of 0.5 everywhere with ``filter_type="nearest"`` (or
  ``wrap_mode="repeat"``), ``dr.enable_grad(params[key])``, ``mi.render(scene, params, seed=1)``,
  ``dr.backward``. Before: the gradient differed from that of the same scene whose data were first random
  (the pair then found uniquely, and kept) by 0.50 of 3.42 in a voxel (``repeat``: 0.58 of 2.92); along a
  random direction 1.1e-1 from the render's central differences. A symmetric 14x12x10 blob under ``mirror``,
  post-classified linear TF: the derivative along a direction -0.894 where central differences of the render
  give -0.670. Now: equal to 2.4e-7, and to central differences within 1e-3 (-0.6706 against -0.6696). The
  pairs still matching are told apart by Mitsuba's lookup of a random field, the lookup's forward derivative
  along that tangent on the data (``rcq.volume.grid.RESOLVE_BY_TANGENT``; False: the first pair, as before).
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import rcq.volume.grid as grid_mod

KEY = "cube.interior_medium.sigma_t.data"


def _scene(grid: np.ndarray, volume: dict, integrator: dict | None = None):
    T = mi.ScalarTransform4f
    return mi.load_dict({
        "type": "scene",
        "integrator": dict({"type": "raycast", "termination": 0.0}, **(integrator or {})),
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[1.5, 1, 3.5], target=[0, 0, 0], up=[0, 1, 0]),
                   "sampler": {"type": "independent", "sample_count": 4},
                   "film": {"type": "hdrfilm", "width": 16, "height": 16, "rfilter": {"type": "box"}}},
        "em": {"type": "constant"},
        "cube": {"type": "cube", "bsdf": {"type": "null"},
                 "interior": {"type": "heterogeneous", "albedo": 0.0, "scale": 1.0,
                              "sigma_t": dict({"type": "gridvolume", "grid": mi.VolumeGrid(grid),
                                               "to_world": T().translate(-1).scale(2)}, **volume)}}})


_W = np.random.default_rng(0).random((16, 16, 3)).astype(np.float32)


def _loss(img) -> float:
    return float(np.sum(np.array(img, dtype=np.float64) * _W))


def _gradient(scene) -> tuple[np.ndarray, np.ndarray]:
    """The image and the gradient of sum(W * image) with respect to the grid's data, the tutorial's way."""
    params = mi.traverse(scene)
    dr.enable_grad(params[KEY])
    params.update()
    img = mi.render(scene, params, seed=1)
    dr.backward(dr.sum(img * mi.TensorXf(_W), axis=None))
    g = np.array(dr.grad(params[KEY]), dtype=np.float64)
    dr.disable_grad(params[KEY])
    params.update()
    return np.array(img), g


def _central_difference(scene, base: np.ndarray, direction: np.ndarray, h: float) -> float:
    params = mi.traverse(scene)
    values = []
    for s in (1, -1):
        params[KEY] = mi.TensorXf((base + s * h * direction).astype(np.float32))
        params.update()
        values.append(_loss(mi.render(scene, params, seed=1)))
    params[KEY] = mi.TensorXf(base)
    params.update()
    return (values[0] - values[1]) / (2 * h)


CONST = np.full((4, 5, 6, 1), 0.5, np.float32)


# slow tier (session 36): [nearest] and [repeat] (0.4 s cold each); the default run keeps a constant grid's gradient
# following both its filter and its wrap mode, against the unique pair's and central differences, in [nearest-repeat]
@pytest.mark.parametrize("volume", [pytest.param({"filter_type": "nearest"}, marks=pytest.mark.slow),
                                    pytest.param({"wrap_mode": "repeat"}, marks=pytest.mark.slow),
                                    {"filter_type": "nearest", "wrap_mode": "repeat"}],
                         ids=["nearest", "repeat", "nearest-repeat"])
def test_constant_grid_gradient_follows_its_filter_and_wrap_mode(volume):
    """A constant grid's first gradient is the gridvolume's own filter's and wrap mode's: the same as that of the
    scene whose data were random at load (its pair found uniquely, kept when the data became constant), and
    within 1e-3 of central differences of the render along a random direction (physical absorption: the image
    exp(-sum sigma l) is smooth in the data, its central difference at h = 1e-2 off by O(h^2)). Before: 0.50 of
    3.42 (nearest), 0.58 of 2.92 (repeat) off the unique pair's."""
    img_a, a = _gradient(_scene(CONST, volume))
    scene = _scene(np.random.default_rng(1).random(CONST.shape).astype(np.float32), volume)
    params = mi.traverse(scene)
    mi.render(scene)  # raycast reads (and checks) the grid at its first render
    params[KEY] = mi.TensorXf(CONST)
    params.update()
    img_b, b = _gradient(scene)
    assert np.array_equal(img_a, img_b)
    assert np.abs(a - b).max() <= 1e-5 * np.abs(b).max()
    direction = np.random.default_rng(2).standard_normal(CONST.shape)
    fd = _central_difference(_scene(CONST, volume), CONST, direction, 1e-2)
    rev = float(np.sum(a * direction))
    assert abs(rev - fd) <= 1e-3 * abs(fd) + 1e-4, (rev, fd)


def test_constant_grid_without_the_fix_took_trilinear_clamp(monkeypatch):
    """With ``RESOLVE_BY_TANGENT = False`` (the code before) the constant grid under ``filter_type="nearest"``
    took trilinear's gradient: the test above's property fails there (this keeps it able to fail)."""
    monkeypatch.setattr(grid_mod, "RESOLVE_BY_TANGENT", False)
    volume = {"filter_type": "nearest"}
    _, a = _gradient(_scene(CONST, volume))
    scene = _scene(np.random.default_rng(1).random(CONST.shape).astype(np.float32), volume)
    params = mi.traverse(scene)
    mi.render(scene)  # raycast reads (and checks) the grid at its first render
    params[KEY] = mi.TensorXf(CONST)
    params.update()
    _, b = _gradient(scene)
    assert np.abs(a - b).max() > 0.05 * np.abs(b).max()


def test_symmetric_blob_under_mirror():
    """A blob symmetric along each axis (centre 6.5 of 14 voxels, 5.5 of 12, 4.5 of 10) reads the same voxels
    under ``repeat`` and ``mirror`` (d[i] = d[N-1-i]: repeat's N+k is k, mirror's N-1-k), so every gradient while
    the data stayed symmetric was repeat's. A linear TF, post-classified, the grid in a cube turned off the axes
    so that rays reach its wrapped border: the derivative along a random direction against central differences
    of the render (h = 1e-3, TF kinks far from the data's values: within 3e-3). Before: -0.894 against -0.670."""
    T = mi.ScalarTransform4f
    z, y, x = np.mgrid[0:10, 0:12, 0:14].astype(np.float32)
    blob = (0.05 + 0.9 * np.clip(1 - (((x - 6.5) / 7) ** 2 + ((y - 5.5) / 6) ** 2 + ((z - 4.5) / 5) ** 2), 0, 1))
    blob = blob.astype(np.float32)[..., None]
    assert np.array_equal(blob, blob[::-1, ::-1, ::-1])
    place = T().rotate([1, 1, 0], 20) @ T().scale([0.9, 0.7, 0.5])
    tf = {"tf": "linear", "tf_points": "0 0.1 0.2 0.3 0.05; 0.5 0.8 0.4 0.2 0.3; 1 0.3 0.7 0.9 0.7"}

    def scene():
        return mi.load_dict({
            "type": "scene", "integrator": dict({"type": "raycast", "termination": 0.0}, **tf),
            "sensor": {"type": "perspective", "fov": 40,
                       "to_world": T().look_at(origin=[1.5, 1, 3.5], target=[0, 0, 0], up=[0, 1, 0]),
                       "sampler": {"type": "independent", "sample_count": 8},
                       "film": {"type": "hdrfilm", "width": 16, "height": 16, "rfilter": {"type": "box"}}},
            "em": {"type": "constant", "radiance": {"type": "rgb", "value": 0.5}},
            "cube": {"type": "cube", "bsdf": {"type": "null"}, "to_world": place,
                     "interior": {"type": "heterogeneous", "albedo": 0.0, "scale": 3.0,
                                  "sigma_t": {"type": "gridvolume", "grid": mi.VolumeGrid(blob), "wrap_mode": "mirror",
                                              "to_world": place @ T().translate(-1).scale(2)}}}})

    _, g = _gradient(scene())
    direction = np.random.default_rng(3).standard_normal(blob.shape)
    rev = float(np.sum(g * direction))
    fd = _central_difference(scene(), blob, direction, 1e-3)
    assert abs(rev - fd) <= 3e-3 * abs(fd), (rev, fd)


def test_the_readme_twin_call_on_a_scene():
    """The README sends a user to the float64 twin ``rcq.march.march_ref`` to check a gradient and now says how
    to call it on a scene: ``R = scene.integrator().renderer; C, T = march_ref(R.grid(scene), R.options, o, d)``,
    the pixel ``C + T * background``. One ray of a 1x1 orthographic camera 1e-6 wide along ``d`` (a linear TF,
    jitter off, no early termination), rendered by the kernel, against the twin: float32 marching, 5.5e-7 apart,
    within 2e-6 (the README: 1e-7 to 1.1e-6 of the twin)."""
    T = mi.ScalarTransform4f
    z, y, x = np.mgrid[0:6, 7:14, 8:16].astype(np.float32)
    data = (x + y + z)[..., None] / 35.0
    o = np.array([[0.3, 0.5, 3.0]])
    d = np.array([[-0.3, -0.5, -3.0]])
    d /= np.linalg.norm(d)
    scene = mi.load_dict({
        "type": "scene",
        "integrator": {"type": "raycast", "termination": 0.0, "tf": "linear",
                       "tf_points": "0 0.1 0.1 0.1 0.05; 0.5 0.9 0.5 0.1 0.2; 1 0.2 0.6 0.9 0.8"},
        "sensor": {"type": "orthographic",  # parallel rays, of origins within 1e-6 of o: the twin's ray
                   "to_world": T().look_at(origin=o[0].tolist(), target=(o[0] + d[0]).tolist(), up=[0, 1, 0])
                   @ T().scale([1e-6, 1e-6, 1.0]),
                   "sampler": {"type": "independent", "sample_count": 1},
                   "film": {"type": "hdrfilm", "width": 1, "height": 1, "rfilter": {"type": "box"}}},
        "em": {"type": "constant", "radiance": {"type": "rgb", "value": 0.25}},
        "cube": {"type": "cube", "bsdf": {"type": "null"},
                 "interior": {"type": "heterogeneous", "sigma_t": {"type": "gridvolume", "grid": mi.VolumeGrid(data),
                                                                  "to_world": T().scale([1.0, 0.9, 0.8])}}}})
    pixel = np.array(mi.render(scene)).reshape(3)
    from rcq.march.march_ref import march_ref

    R = scene.integrator().renderer
    C, Tr = march_ref(R.grid(scene), R.options, o, d)
    twin = C[0] + Tr[0] * 0.25
    assert 0.0 < Tr[0] < 0.9 and np.all(C[0] > 0.05)  # the ray crosses the medium
    np.testing.assert_allclose(pixel, twin, atol=2e-6)
