r"""review285 (issue 17, goal 3): reverse mode reads each ray's adjoint radiance straight from the image's adjoint.

A user differentiates the MNI scan's grid data (TF mode, ``benchmarks/grad_cost_scan.py``'s "mni post none: grid
data", 256^2 at one sample a pixel on a box filter) through ``mi.render(scene, params)`` and ``dr.backward``: 2.87 to
3.11 forward renders idle (BENCHMARKS.md "Session 29"), at goal 3's limit. Before its replay, ``render_backward``
rebuilt the film's splat of the rays under AD and traversed it backwards to get each ray's ``dL``: Dr.Jit's adjoint
of ``develop``'s gathers (two ``Expand`` scatter-adds into the 262,144-entry block, two 2 MiB memsets, two block
reductions) and of the block's put (a gather), 7 kernels and an AD traversal a gradient. Where the film is
:data:`rcq.renderer.FILM_DIRECT`'s kind with R, G, B and the weight alone, ray i's pixel is pixel i and the box's
weight is 1, so ``dL_i = grad_in[i] * weight_i`` (:func:`rcq.renderer.splat_adjoint_direct`,
:data:`rcq.renderer.SPLAT_ADJOINT_DIRECT`): one gather kernel fused into the replay's inputs. The figures before and
after: BENCHMARKS.md "review285".

The arithmetic is unchanged: the same ``dL`` bit for bit as AD's (the twin here is Dr.Jit's AD of Mitsuba's own
splat, the switch off: no code shared with the gather), and so the same gradients; every other film still goes
through AD.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import rcq.renderer as R
from tests.test_review160 import DATA, _scene


def _adjoint(G, monkeypatch, direct: bool, scene=None, n: int = 3, film=None):
    """``(dLs, grads, directs)``: the ``dL`` handed to the renderer's backward (NumPy, one per gradient), the data's
    gradient of ``sum(G * image)`` (G: the image's adjoint, exact: the product's adjoint is G itself) and whether the
    direct path gave each ``dL``, for ``n`` successive gradients of one scene with the switch ``direct``."""
    monkeypatch.setattr(R, "SPLAT_ADJOINT_DIRECT", direct)
    scene = scene if scene is not None else _scene()
    seen, used = [], []
    real_backward, real_direct = R.VolumeRenderer.backward, R.splat_adjoint_direct

    def backward(self, scene, ray, sampler, dL, *a, **k):
        seen.append(np.ascontiguousarray(np.array(dL).T))  # (rays x channels)
        return real_backward(self, scene, ray, sampler, dL, *a, **k)

    def counted(*a, **k):
        out = real_direct(*a, **k)
        used.append(out is not None)
        return out

    monkeypatch.setattr(R.VolumeRenderer, "backward", backward)
    monkeypatch.setattr(R, "splat_adjoint_direct", counted)
    params = mi.traverse(scene)
    dr.enable_grad(params[DATA])
    params.update()
    grads = []
    for _ in range(n):
        img = mi.render(scene, params, seed=1)
        dr.backward(dr.sum(img * mi.TensorXf(G), axis=None))
        grads.append(np.array(dr.grad(params[DATA]), np.float64).ravel())
        dr.set_grad(params[DATA], 0.0)
    monkeypatch.setattr(R.VolumeRenderer, "backward", real_backward)
    monkeypatch.setattr(R, "splat_adjoint_direct", real_direct)
    return seen, grads, used


def _hard_adjoint(shape=(32, 32, 3)):
    """An image adjoint of hard values: exact zeros and -0, ones, negatives, a tiny and a huge value, else random."""
    rng = np.random.default_rng(285)
    G = rng.uniform(-2.0, 2.0, shape).astype(np.float32)
    G[0, :, :] = 0.0
    G[1, :, :] = -0.0
    G[2, :, 0] = 1.0
    G[3, :, 1] = -1.0
    G[4, 0, 2] = 2e-38  # (near the smallest normal float: a denormal, 1e-38, read 0 after an earlier test set FTZ)
    G[4, 1, 2] = 3e38
    G[5:9, 5:9, :] = 0.0  # (a block of zeros inside the medium's image)
    return G


def test_dl_and_the_gradient_are_ads_bit_for_bit(one_thread, monkeypatch):
    """The rays' ``dL`` from the image's adjoint directly equals AD's of Mitsuba's splat (the switch off) bit for bit
    (-0 included: the adjoint's scatter-add into the cleared block makes it +0, as the direct path does), and so do the
    data gradients of three successive gradients on one thread (the compacted replay's device slots from the third
    on). Can fail: a transposed pixel order, a channel offset, the weight left out, a -0 kept (the bits differ)."""
    G = _hard_adjoint()
    dl_on, g_on, used_on = _adjoint(G, monkeypatch, True)
    dl_off, g_off, used_off = _adjoint(G, monkeypatch, False)
    assert used_on == [True] * 3 and used_off == [False] * 3
    for a, b in zip(dl_on, dl_off, strict=True):
        assert a.shape == b.shape == (32 * 32, 3)
        assert np.array_equal(a.view(np.uint32), b.view(np.uint32))
    # the hard entries, by hand: dL of ray i (pixel i, row-major) is G's pixel, the perspective camera's weight 1
    dl = dl_on[0].reshape(32, 32, 3)
    assert np.array_equal(dl[:2].view(np.uint32), np.zeros((2, 32, 3), np.uint32))  # (+0 for -0)
    assert np.all(dl[2, :, 0] == 1.0) and np.all(dl[3, :, 1] == -1.0)
    assert dl[4, 0, 2] == np.float32(2e-38) and dl[4, 1, 2] == np.float32(3e38)
    assert np.array_equal(dl[9:], G[9:])
    assert np.abs(g_on[0]).max() > 0.0  # (a gradient that can differ)
    for a, b in zip(g_on, g_off, strict=True):
        assert np.array_equal(a, b)


def test_a_cropped_film(one_thread, monkeypatch):
    """A film with a crop (a 24 x 20 window at (5, 7) of a 32^2 film: ray i's pixel is the window's pixel i, not the
    film's) gives AD's ``dL`` bit for bit. Can fail: the film's size taken for the crop's (a shape mismatch, or rows
    offset by 8 pixels)."""
    scene = _scene()
    params = mi.traverse(scene)
    keys = [k for k in params.keys() if k.endswith("film.crop_size")] + [
        k for k in params.keys() if k.endswith("film.crop_offset")]
    if len(keys) != 2:
        pytest.skip("this Mitsuba does not traverse the film's crop")
    params[keys[0]] = mi.ScalarPoint2u(24, 20)
    params[keys[1]] = mi.ScalarPoint2u(5, 7)
    params.update()
    G = _hard_adjoint((20, 24, 3))
    dl_on, g_on, used = _adjoint(G, monkeypatch, True, scene=scene, n=2)
    scene_off = _scene()
    p2 = mi.traverse(scene_off)
    p2[keys[0]] = mi.ScalarPoint2u(24, 20)
    p2[keys[1]] = mi.ScalarPoint2u(5, 7)
    p2.update()
    dl_off, g_off, _ = _adjoint(G, monkeypatch, False, scene=scene_off, n=2)
    assert used == [True, True]
    for a, b in zip(dl_on, dl_off, strict=True):
        assert a.shape == (24 * 20, 3) and np.array_equal(a.view(np.uint32), b.view(np.uint32))
    for a, b in zip(g_on, g_off, strict=True):
        assert np.array_equal(a, b)


@pytest.mark.parametrize("film", [{"pixel_format": "xyz"}, {"pixel_format": "rgba"}, {"rfilter": {"type": "gaussian"}},
                                  {"pixel_format": "luminance"}])
def test_other_films_go_through_ad(film, monkeypatch):
    """An xyz film (develop mixes R, G, B), an rgba one (a fifth channel), a gaussian filter (a sample spreads over
    its neighbours) and a luminance film are not read directly: the splat goes through AD as before. Can fail: any
    of them taken by the direct path (its dL would be another film's)."""
    d = {"type": "hdrfilm", "width": 32, "height": 32, "rfilter": {"type": "box"}, **film}
    new = mi.load_dict(d)
    spp, weight = 1, mi.Color3f(1.0)
    channels = {"xyz": 3, "rgba": 4, "luminance": 1}.get(film.get("pixel_format"), 3)
    grad_in = mi.TensorXf(np.ones((32, 32, channels), np.float32))
    assert R.splat_adjoint_direct(new, spp, weight, grad_in, 0) is None
    # ... and the box rgb film of the same size is
    box = mi.load_dict({"type": "hdrfilm", "width": 32, "height": 32, "rfilter": {"type": "box"}})
    assert R.splat_adjoint_direct(box, spp, weight, mi.TensorXf(np.ones((32, 32, 3), np.float32)), 0) is not None


def test_refusals_stay(monkeypatch):
    """Two samples a pixel, an AOV, the switch off and a ``grad_in`` of another shape are not read directly (AD's
    path, which refuses a wrong shape by name: tests/test_review80's). Can fail: any of them read directly."""
    film = _scene().sensors()[0].film()
    ones = mi.TensorXf(np.ones((32, 32, 3), np.float32))
    w = mi.Color3f(1.0)
    assert R.splat_adjoint_direct(film, 1, w, ones, 0) is not None
    assert R.splat_adjoint_direct(film, 2, w, ones, 0) is None
    assert R.splat_adjoint_direct(film, 1, w, ones, 1) is None
    assert R.splat_adjoint_direct(film, 1, w, mi.TensorXf(np.ones((32, 31, 3), np.float32)), 0) is None
    monkeypatch.setattr(R, "SPLAT_ADJOINT_DIRECT", False)
    assert R.splat_adjoint_direct(film, 1, w, ones, 0) is None


def test_render_backward_called_directly_with_a_numpy_adjoint(one_thread, monkeypatch):
    """``render_backward`` called by a user with a NumPy image adjoint (not through ``mi.render``'s op): the direct path
    takes it as AD's does, the same data gradient bit for bit as a ``TensorXf`` of it and as the switch off. Can fail:
    the NumPy array read as a flat ``mi.Float`` (a raw conversion error) or in another order."""
    G = _hard_adjoint()
    out = []
    for direct, adjoint in ((True, G), (True, mi.TensorXf(G)), (False, mi.TensorXf(G))):
        monkeypatch.setattr(R, "SPLAT_ADJOINT_DIRECT", direct)
        scene = _scene()
        params = mi.traverse(scene)
        dr.enable_grad(params[DATA])
        params.update()
        scene.integrator().render_backward(scene, params, adjoint, seed=3)
        out.append(np.array(dr.grad(params[DATA]), np.float64).ravel())
    assert np.abs(out[0]).max() > 0.0
    assert np.array_equal(out[0], out[1]) and np.array_equal(out[0], out[2])
