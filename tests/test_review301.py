r"""review301: a forward render holds only a forward render's work.

Two findings of BENCHMARKS.md, looked into.

1. ``benchmarks/review290_light_gradient.py --rounds 7 --res 64`` timed a user's plain ``mi.render(scene)`` at 332.6
   ms against 158.6 ms for the gradient's own render of the same image (``mi.render(scene, params)``, the sun's
   irradiance attached), in every round. Not rcq's: both launch the same kernels (the march 1049 ops plain against
   1053 attached, out=0 against out=7 in Dr.Jit's log at 64^2, and the film's 18-op kernel; the image the same bit
   for bit), and timed alone, each after a ``dr.sync_thread()``, they took 166.5 and 173.5 ms (load 5.6). On the
   LLVM backend ``dr.eval`` returns once its kernels are launched, so each timed call's last kernel was paid by the
   call timed after it: the forward render, timed first in a round, took the forward-mode derivative's tangent
   kernel (a sync after it waited 319 ms; after the forward render's own call, 150 ms). The script now waits for
   each call's kernels (``SYNC``; False: the code before). Tests: the plain render's kernels are the gradient's own
   render's or fewer, none larger; the script's clock waits.
2. review160's "Found, not fixed: the baseline forward pays the marks": after a grid's first gradient, a plain
   ``mi.render(scene)`` under ``dr.suspend_grad`` marked its bricks and kept its final state (1252 ops against 1212
   before any gradient). review184 mended that one (the render op holds no parameter: the plain kernel); checked
   here in three modes (TF grid data, a sun's irradiance and the grid data in single scattering, physical
   absorption): after three gradients the plain render launches the kernels it launched before them (the same
   hashes), a fresh scene's work (the same ops and outputs), the image the same bit for bit. What was left: ``rcq
   fit``'s final and best renders (:func:`rcq.analysis.fit.render_views`) called ``mi.render(scene, params)`` under
   ``dr.suspend_grad``, and the render op holding the parameters is all raycast sees (the op's own render runs with
   gradients suspended either way), so they kept the rays' final states for a replay no backward follows: the MNI
   scan's march kernel (ops, outputs) at 256^2 (1305, 11) against the plain render's (1244, 4), the TF grid here
   (1617, 12: its bricks marked too) against (1570, 2), the sun-lit ball here (1030, 8) against (1026, 1). Now
   (``fit.PLAIN_VIEWS``) they render without the parameters: the plain kernel, the same image, the same fit.
"""

from __future__ import annotations

import os
import sys

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from rcq.analysis import fit
from rcq.io.images import colour
from tests.test_review160 import DATA
from tests.test_review160 import _scene as _tf_scene
from tests.test_review290 import _scene as _sun_scene

SUN = "sun.irradiance.value"
SUN_DATA = "vol.interior_medium.sigma_t.data"
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _kernels(f):
    """``(result as NumPy, [(hash, ops, outputs), ...])``: the JIT kernels ``f()`` and its evaluation launch
    (what was pending before is run first, not counted)."""
    dr.eval()
    dr.sync_thread()
    dr.kernel_history()
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
        out = f()
        dr.eval(out)
        dr.sync_thread()
    ks = [(k["hash"], k["operation_count"], k["output_count"]) for k in dr.kernel_history()
          if k["type"] == dr.KernelType.JIT]
    return np.array(out), ks


def _plain(scene):
    with dr.suspend_grad():
        return _kernels(lambda: mi.render(scene, seed=1))


def _march(kernels):
    """The render's march kernel: the largest it launches."""
    return max(kernels, key=lambda k: k[1])


def _gradients(scene, key, times: int = 3):
    """``times`` reverse-mode gradients of a weighted sum of the image with respect to ``key`` (its gradient
    left enabled, as a fit leaves it between iterations)."""
    params = mi.traverse(scene)
    dr.enable_grad(params[key])
    params.update()
    w = None
    for _ in range(times):
        img = mi.render(scene, params, seed=1)
        if w is None:
            w = mi.TensorXf(np.random.default_rng(5).uniform(0.2, 1.0, img.shape).astype(np.float32))
        dr.backward(dr.sum(img * w, axis=None))
        dr.eval(dr.grad(params[key]))
        dr.set_grad(params[key], 0.0)
    return params


CASES = {  # (scene, key): TF mode's grid data (review160's compacted flush and its marks from the 2nd gradient),
    # single scattering's light colour (review290) and grid data (the shadow walks' replay), physical absorption
    "tf data": (lambda: _tf_scene(), DATA),
    "sun irradiance": (lambda: _sun_scene("directional"), SUN),
    "sun data": (lambda: _sun_scene("directional"), SUN_DATA),
    "absorb data": (lambda: _absorbing(), SUN_DATA),
}


def _absorbing():
    scene = _sun_scene("directional", sky=0.8)  # (its transmittance seen against the sky)
    params = mi.traverse(scene)
    params["vol.interior_medium.albedo.value.value"] = 0.0  # (albedo 0: absorption alone, no shadow rays)
    params.update()
    return scene


def _work(kernels):
    """The kernels' (ops, outputs): their hashes differ between two scenes by a literal (the medium's instance
    id that the march compares: 1 in one scene, 2 in the next), not by work."""
    return [k[1:] for k in kernels]


@pytest.mark.parametrize("case", sorted(CASES))
def test_a_plain_render_after_gradients_is_a_fresh_scenes_plain_render(one_thread, case):
    """The user takes three gradients (the parameter's gradient left enabled, as between a fit's iterations),
    then renders ``mi.render(scene)`` under ``dr.suspend_grad``: it launches the kernels the same scene's plain
    render launched before any gradient (the same hashes, ops, outputs: no marks, no state kept), the work of a
    fresh scene's plain render (the same ops and outputs), and the same image bit for bit as both. Can fail: the
    gradient's own render's kernel is another (test below: its march stores 8 outputs to the plain one's 1 under
    the sun; with review184's fix undone, ``_differentiable`` answering True, all four cases fail here: TF data
    1617 ops against 1570)."""
    make, key = CASES[case]
    first, scene = make(), make()
    _plain(first)  # (a scene's first render prepares its grid: kernels of their own, once)
    fresh_img, fresh = _plain(first)
    _plain(scene)
    before_img, before = _plain(scene)
    _gradients(scene, key)
    img, after = _plain(scene)
    assert after == before, f"{case}: after gradients {after} against before them {before}"
    assert _work(after) == _work(fresh), f"{case}: after gradients {after} against a fresh scene's {fresh}"
    assert np.array_equal(img, before_img) and np.array_equal(img, fresh_img)
    assert np.abs(fresh_img).max() > 0.05  # (an image, not black)


def test_a_plain_render_launches_no_more_than_the_gradients_own_render(one_thread):
    """Finding 1's structure: on review290's sun-lit ball the plain render launches as many kernels as the
    gradient's own render (the sun's irradiance attached, no backward), none with more ops or outputs, and its
    march kernel is the smaller (here 1026 ops and 1 output against 1030 and 8; the state kept for the replay),
    the image the same bit for bit. So a plain render that takes twice the gradient's render
    is the timing's, not the work's (the script timed without waiting for the kernels: next test)."""
    scene = _sun_scene("directional")
    params = mi.traverse(scene)
    dr.enable_grad(params[SUN])
    params.update()
    mi.render(scene, params, seed=1)  # (traced and compiled once each)
    _plain(scene)
    img_ad, with_ad = _kernels(lambda: mi.render(scene, params, seed=1))
    img, plain = _plain(scene)
    big = lambda ks: [k for k in ks if k[1] > 60]  # noqa: E731  (the march, the film's develop: not the camera's)
    assert len(big(plain)) == len(big(with_ad)) == 1, (plain, with_ad)  # the march (the develop: 18 ops)
    assert len(plain) <= len(with_ad)
    assert _march(plain)[1] <= _march(with_ad)[1]
    assert _march(plain)[2] < _march(with_ad)[2], (plain, with_ad)  # (the replay's state: stored by it alone)
    left = list(with_ad)
    for k in plain:  # every other kernel of the plain render is one of the gradient's render
        if k != _march(plain):
            assert k in left, f"the plain render's kernel {k} is not among the gradient render's {with_ad}"
            left.remove(k)
    assert np.array_equal(img, img_ad)


def test_the_benchmarks_clock_waits_for_each_calls_kernels(monkeypatch):
    """review290_light_gradient.py's ``timed``: ``dr.sync_thread()`` before the clock starts (an earlier call's
    kernels are not this one's) and before it stops (this call's last kernel is); with ``SYNC`` False the code
    before (no wait). Can fail: the order of the calls is recorded."""
    sys.path.insert(0, os.path.join(ROOT, "benchmarks"))
    try:
        import review290_light_gradient as bench
    finally:
        sys.path.pop(0)
    seen = []
    monkeypatch.setattr(bench.dr, "sync_thread", lambda: seen.append("sync"))
    assert bench.SYNC is True
    t = bench.timed(lambda: seen.append("call"))
    assert seen == ["sync", "call", "sync"] and t >= 0.0
    seen.clear()
    monkeypatch.setattr(bench, "SYNC", False)
    bench.timed(lambda: seen.append("call"))
    assert seen == ["call"]


def _views(scene, params):
    return _kernels(lambda: mi.TensorXf(fit.render_views(scene, [scene.sensors()[0]], seed=1, params=params)[0]))


@pytest.mark.parametrize("case", ["tf data", "sun irradiance"])
def test_the_fits_final_render_traces_the_plain_kernel(one_thread, monkeypatch, case):
    """``rcq fit``'s final render (``render_views(..., params=params)`` after the loop's gradients, the
    parameters still attached): the plain render's kernels (hashes, ops, outputs) and its image bit for bit.
    With ``PLAIN_VIEWS`` False (the code before) its march kernel is the gradient's own render's, another: this
    test fails there (TF data: 1617 ops and 12 outputs against 1570 and 2; the sun: 1030 and 8 against 1026 and
    1)."""
    make, key = CASES[case]
    scene = make()
    params = _gradients(scene, key, times=2)
    with dr.suspend_grad():  # (the twin: Mitsuba's plain render, not render_views)
        plain_img, plain = _kernels(lambda: mi.render(scene, sensor=scene.sensors()[0], spp=1, seed=1))
    plain_img = colour(plain_img)
    img, seen = _views(scene, params)
    assert seen == plain, f"{case}: the final render's kernels {seen} against the plain {plain}"
    assert np.array_equal(img, plain_img)
    monkeypatch.setattr(fit, "PLAIN_VIEWS", False)
    img_before, before = _views(scene, params)
    assert _march(before) != _march(plain)  # (the code before: the state kept)
    assert _march(before)[2] > _march(plain)[2]
    assert np.array_equal(img_before, plain_img)


def test_a_fit_is_the_same_with_the_plain_final_render(one_thread, monkeypatch):
    """``fit_parameters`` of the sun's irradiance (3 iterations, from (1, 1, 1) to a target rendered at (3, 2,
    1)) with ``PLAIN_VIEWS`` on and off: the losses, the fitted values and the initial and final images bit for bit
    the same (only the final render changed, and it renders the same samples)."""
    ref = _sun_scene("directional")
    target = fit.render_views(ref, list(ref.sensors()))[0]
    out = {}
    for plain in (True, False):
        monkeypatch.setattr(fit, "PLAIN_VIEWS", plain)
        scene = _sun_scene("directional")
        params = mi.traverse(scene)
        params[SUN] = mi.Color3f(1.0, 1.0, 1.0)
        params.update()
        out[plain] = fit.fit_parameters(scene, [target], [SUN], iterations=3, lr=0.2)
    a, b = out[True], out[False]
    assert a.loss == b.loss and a.loss[-1] < a.loss[0]
    assert np.array_equal(a.values[SUN], b.values[SUN])
    for x, y in zip(a.initial_images + a.final_images, b.initial_images + b.final_images, strict=True):
        assert np.array_equal(x, y)
