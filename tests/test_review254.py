r"""review254: a linear TF's opaque numbers made once per TF, and a render's media read once (issue 17, goal 3).

A user differentiates the MNI scan's grid data (``benchmarks/grad_cost_scan.py``, 256^2): the gradient costs 2.85 to
3.16 forward renders idle (session 26), a few ms of host work deciding goal 3. Dr.Jit's kernel history of one
forward render showed 149 kernels of which 142 were Memsets, 109 of them of one element; a gradient 298 (285
Memsets). They were ``LinearTF.eval_with_slopes`` making every control point's value, colour, opacity and slope an
opaque Dr.Jit value again at each call (``dr.opaque``: a one-element buffer and its memset): 9 K numbers for a
K-point TF, twice a render (7 points: 126 a forward, 252 a gradient). ``rcq.optics.transfer.CACHE_OPAQUE`` (True;
False: the code before) makes them once per TF object and variant: the forward launches 23 kernels, the gradient
46 (BENCHMARKS.md review254 for the times). The same values in the same variables' places, so the same kernel and
the same bits.

Checked here on a small scene (8^2, a 7-point TF by its chain of selects, a 40-point one by its binary search):
the image and the grid data's gradient with the switch off and on equal bit for bit; a second render of an
unchanged TF makes no opaque TF number (the code before: 9 K of them an eval); a TF edit (``params.update()``),
new grid data and a new film resolution each render as a freshly loaded scene does, bit for bit (a stale cache
would render the TF before the edit); a collected TF leaves no entry. How the tests were checked to fail: with
the cache keyed on the variant alone (``_opaque_of``'s key without ``id(tf)`` and the points' check: a stale
entry after a TF edit), the edit test fails (the image differs from a fresh scene's); with ``CACHE_OPAQUE`` False
the count test fails (126 opaque numbers, not 0).

``rcq.renderer.HOLD_RENDER_GRIDS`` (True; False: the code before): the plugin's checks before ``mi.render`` and its
``sample`` calls take the grids that the render's first ``VolumeRenderer.grids`` read (``held_grids``, as a backward
pass has since review96): a gradient of the MNI scan's grid data called ``mi.traverse`` 25 times, now 17, a forward 8,
now 4. Checked here: a render's ``grids`` traverses the medium once (the code before: 4 here), the image and the
data gradient the same bits off and on, and new data between two renders is read (it renders as a fresh scene). How
checked to fail: the grids left held after the render (``held_grids`` not resetting) fails both render-as-fresh
tests (a stale grid); the switch off fails the count (4, not 1).
"""

from __future__ import annotations

import gc

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

ALPHA = "integrator.tf_points_alpha"


def _points(rng, k):
    x = np.linspace(0.0, 1.0, k)
    # hard values besides random ones: opacity 0 at the ends, exactly 1 inside, colours at 0 and 1
    alpha = rng.uniform(0.05, 0.9, k)
    alpha[0] = alpha[-1] = 0.0
    alpha[k // 2] = 1.0
    color = rng.uniform(0, 1, (k, 3))
    color[1] = (0.0, 1.0, 0.0)
    return np.column_stack([x, color, alpha])


def _text(pts):
    return "; ".join(" ".join(f"{v:.17g}" for v in r) for r in pts)  # (exact: a fresh scene has the same float64s)


def _data(rng):
    data = rng.uniform(0, 1, (4, 5, 6)).astype(np.float32)
    data[0, 0, 0], data[-1, -1, -1] = 0.0, 1.0
    return data


def _load(rng, pts, data):
    from tests.test_gradients import _scene

    return _scene(rng, {"tf": "linear", "tf_points": _text(pts)}, data=data, scale=1.0)[0]


def _image(scene):
    with dr.suspend_grad():
        return np.array(mi.render(scene, seed=3))


def _data_gradient(scene):
    from rcq.analysis import fit

    params = mi.traverse(scene)
    key = fit.find_key(params, "sigma_t.data")
    dr.enable_grad(params[key])
    params.update()
    img = mi.render(scene, params, seed=3)
    dr.backward(dr.mean(dr.square(img), axis=None))
    g = np.array(dr.grad(params[key]))
    dr.disable_grad(params[key])
    params.update()
    return g


@pytest.mark.parametrize("k", [7, 40])
def test_cache_off_and_on_bit_for_bit(rng, one_thread, monkeypatch, k):
    import rcq.optics.transfer as T

    pts, data = _points(rng, k), _data(rng)
    out = {}
    for on in (False, True):
        monkeypatch.setattr(T, "CACHE_OPAQUE", on)
        scene = _load(rng, pts, data)
        out[on] = (_image(scene), _image(scene), _data_gradient(scene), _data_gradient(scene))
    for a, b in zip(out[False], out[True], strict=True):
        assert np.any(a != 0.0)  # (a blank image or gradient would compare equal whatever the TF)
        assert np.array_equal(a, b)


def _opaque_calls(monkeypatch):
    """A list that gets one item per ``dr.opaque`` called from rcq/optics/transfer.py."""
    import sys

    calls, orig = [], dr.opaque

    def counted(*a, **kw):
        if sys._getframe(1).f_code.co_filename.endswith("transfer.py"):
            calls.append(a[1:])
        return orig(*a, **kw)

    monkeypatch.setattr(dr, "opaque", counted)
    return calls


def test_second_render_makes_no_opaque_numbers(rng, monkeypatch):
    import rcq.optics.transfer as T

    k = 7
    scene = _load(rng, _points(rng, k), _data(rng))
    calls = _opaque_calls(monkeypatch)
    _image(scene)
    first = len(calls)
    assert first == 0 or first % (9 * k) == 0  # (the first render: 9 K numbers per eval, none if cached)
    del calls[:]
    _image(scene)
    assert len(calls) == 0
    monkeypatch.setattr(T, "CACHE_OPAQUE", False)  # the code before: made again, 9 K numbers per eval
    _image(scene)
    assert len(calls) > 0 and len(calls) % (9 * k) == 0


def test_edit_new_data_new_resolution_render_as_fresh(rng, one_thread):
    """Each change renders as a scene loaded with it does, bit for bit; the cached numbers are the new TF's."""
    import rcq.optics.transfer as T

    assert T.CACHE_OPAQUE
    pts, data = _points(rng, 7), _data(rng)
    scene = _load(rng, pts, data)
    before = _image(scene)
    params = mi.traverse(scene)
    # a TF edit: every opacity strictly inside (0, 1) halved
    a = np.array(params[ALPHA], np.float32)
    inner = (a > 0.0) & (a < 1.0)
    a[inner] *= np.float32(0.5)
    params[ALPHA] = mi.Float(a)
    params.update()
    tf = scene.integrator().options.tf
    edited = np.array(tf.points)  # (the TF as the scene holds it: its points from the traversed float32 arrays)
    assert np.array_equal(edited[:, 4], a)
    after = _image(scene)
    assert not np.array_equal(after, before)  # (the edit changes the image, so a stale TF would be seen)
    assert np.array_equal(after, _image(_load(rng, edited, data)))
    hit = [v for (ident, _kind, _), v in T._OPAQUE.items() if ident == id(tf)]
    assert len(hit) == 1 and hit[0][0] is tf.points
    X, Cs, _S = hit[0][1]
    assert np.array_equal([float(x[0]) for x in X], edited[:, 0].astype(np.float32))
    assert np.array_equal([[float(c[0]) for c in row] for row in Cs], edited[:, 1:].astype(np.float32))
    # new grid data, the TF kept
    from rcq.analysis import fit

    data2 = np.flip(data, axis=2).copy()
    key = fit.find_key(params, "sigma_t.data")
    params[key] = mi.TensorXf(data2[..., None])
    params.update()
    assert np.array_equal(_image(scene), _image(_load(rng, edited, data2)))
    # a new film resolution
    params2 = mi.traverse(scene.sensors()[0].film())
    params2["size"] = mi.ScalarVector2u(12, 10)
    params2.update()
    fresh = _load(rng, edited, data2)
    p3 = mi.traverse(fresh.sensors()[0].film())
    p3["size"] = mi.ScalarVector2u(12, 10)
    p3.update()
    img = _image(scene)
    assert img.shape[:2] == (10, 12)
    assert np.array_equal(img, _image(fresh))


def test_collected_tf_leaves_no_entry(rng):
    import rcq.optics.transfer as T

    tf = T.LinearTF(_points(rng, 5))
    tf.eval(mi.Float(0.1, 0.5, 0.9))
    ident = id(tf)
    assert any(k[0] == ident for k in T._OPAQUE)
    del tf
    gc.collect()
    assert not any(k[0] == ident for k in T._OPAQUE)


def _medium_traversals(monkeypatch):
    """A list that gets one item per ``mi.traverse`` of a medium by ``VolumeRenderer.grids`` (``gradient_inputs``
    traverses it once a render too, for its parameters' AD state, which no key holds)."""
    import sys

    calls, orig = [], mi.traverse

    def counted(obj, *a, **kw):
        caller = sys._getframe(1)  # (grids' list comprehension, then grids)
        if isinstance(obj, mi.Medium) and "grids" in (caller.f_code.co_name, caller.f_back.f_code.co_name):
            calls.append(obj)
        return orig(obj, *a, **kw)

    monkeypatch.setattr(mi, "traverse", counted)
    return calls


def test_render_reads_media_once(rng, monkeypatch):
    """``HOLD_RENDER_GRIDS``: one forward render's ``grids`` traverses its medium once (the code before: once per
    ``grids`` call outside a backward pass, more with gradients enabled); a gradient's render and backward pass
    once each."""
    import rcq.renderer as R

    scene = _load(rng, _points(rng, 7), _data(rng))
    _image(scene)
    calls = _medium_traversals(monkeypatch)
    _image(scene)
    assert len(calls) == 1
    del calls[:]
    from rcq.analysis import fit

    params = mi.traverse(scene)
    key = fit.find_key(params, "sigma_t.data")
    dr.enable_grad(params[key])
    params.update()
    img = mi.render(scene, params, seed=3)
    rendered = len(calls)
    dr.backward(dr.mean(dr.square(img), axis=None))
    assert (rendered, len(calls) - rendered) == (1, 1)
    dr.disable_grad(params[key])
    params.update()
    monkeypatch.setattr(R, "HOLD_RENDER_GRIDS", False)  # the code before: read again at each call
    del calls[:]
    _image(scene)
    assert len(calls) > 1


def test_held_grids_off_and_on_bit_for_bit_and_released(rng, one_thread, monkeypatch):
    """With the switch off and on the image and the data gradient are the same bits; after a render the grids are
    no longer held, so new data (``params.update()``) between two renders is read: it renders as a fresh scene."""
    import rcq.renderer as R
    from rcq.analysis import fit

    pts, data = _points(rng, 7), _data(rng)
    out = {}
    for on in (False, True):
        monkeypatch.setattr(R, "HOLD_RENDER_GRIDS", on)
        scene = _load(rng, pts, data)
        out[on] = (_image(scene), _data_gradient(scene))
        assert scene.integrator().renderer._held is None
        data2 = np.ascontiguousarray(data[::-1])
        params = mi.traverse(scene)
        params[fit.find_key(params, "sigma_t.data")] = mi.TensorXf(data2[..., None])
        params.update()
        img = _image(scene)
        assert not np.array_equal(img, out[on][0])
        assert np.array_equal(img, _image(_load(rng, pts, data2)))
    for a, b in zip(out[False], out[True], strict=True):
        assert np.any(a != 0.0) and np.array_equal(a, b)
