r"""review109: two gradient paths that did more than the cheap path does (issue 17).

1. ``order="pre"`` with ``interpolation="goss"`` and ``shading="phong"`` (and any pre-classified case whose gradient
   plan classifies the grid afresh with the TF attached): ``mi.render(scene, params)`` + ``dr.backward`` of the
   TF's colours and opacities marched the image's primal again in the backward pass (the forward render kept no
   state: its classification evaluates the TF from the options' points, the gradient plan's from the traversed
   float32 arrays, a few ulp apart). Now the forward render of such an image classifies with the gradient plan's
   formula (detached) and keeps its final state, and the backward pass replays from it.
2. The one-pass TF adjoint (post-classified linear TF, its colours and opacities) of a medium in a shape that is not
   its grid's box, where no pieces were kept (``primal_rays = False``, Mitsuba's way): its pieces were counted first
   (a walk, read back before the pass). Now guessed as the primal march guesses them and checked after the pass's
   kernel, the pass run again counted where the guess was low (its sums are its own until after the kernel).

The scenes are built here (not from the benchmarks or the other tests: the twins share no code).
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import rcq.march.extent
from rcq.renderer import VolumeRenderer

T = mi.ScalarTransform4f
W, H = 14, 10
TF = "0 0.1 0.2 0.9 0; 0.05 0.9 0.4 0.1 0.3; 0.3 0.3 0.8 0.5 0.6; 1 0.95 0.9 0.2 0.9"
KEYS = ["integrator.tf_points_color", "integrator.tf_points_alpha"]


def _held(kind, tmp_path):
    if kind == "box":  # the grid's own box: the box test, no walk
        return {"type": "cube"}
    if kind == "sphere":
        return {"type": "sphere"}
    if kind == "cube":  # a 12-triangle mesh, stretched and turned: not the grid's box
        return {"type": "cube", "to_world": T().rotate([0, 0, 1], 25).scale([1.1, 0.9, 1.0])}
    from rcq.scenes.generate import torus_obj

    # upright, seen from the side: rays through the hole's sides cross the tube twice (2 pieces)
    return {"type": "obj", "filename": torus_obj(str(tmp_path / "torus.obj"), R=0.55, r=0.3),
            "to_world": T().rotate([1, 0, 0], 80)}


def _scene(kind, tmp_path, **integrator):
    """A 9x10x8 random grid (values in [0, 1], two rows of zeros) in shape ``kind`` (``box``: on [-1, 1]^3, the grid's
    box; else the grid turned on [-0.8, 0.8]^3), a TF over its values, a 40-degree camera at (0.4, 0.5, 3.4), a sky
    and a directional light (for Phong)."""
    rng = np.random.default_rng(11)
    data = rng.uniform(0, 1, (9, 10, 8)).astype(np.float32)
    data[:, :2, :] = 0.0
    to_grid = (T().translate([-1, -1, -1]).scale(2) if kind == "box"
               else T().rotate([1, 0, 0], 20).rotate([0, 1, 0], 30).translate([-0.8, -0.8, -0.8]).scale(1.6))
    shape = _held(kind, tmp_path)
    shape["bsdf"] = {"type": "null"}
    shape["interior"] = {"type": "heterogeneous", "albedo": 0.0,
                         "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(data[..., None]), "to_world": to_grid}}
    return mi.load_dict({
        "type": "scene", "integrator": {"type": "raycast", "tf": "linear", "tf_points": TF, **integrator},
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[0.4, 0.5, 3.4], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": W, "height": H, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 1}},
        "env": {"type": "constant", "radiance": {"type": "rgb", "value": [1.0, 0.8, 0.6]}},
        "sun": {"type": "directional", "direction": [0.3, -1.0, -0.5], "irradiance": 2.0},
        "medium_shape": shape})


def _weights():
    return mi.TensorXf(np.random.default_rng(3).uniform(0, 1, (H, W, 3)).astype(np.float32))


def _traces(monkeypatch):
    """A counter of VolumeRenderer.trace's calls (a march each: the forward's, a primal's, a replay's)."""
    n = [0]
    trace = VolumeRenderer.trace

    def counted(self, *a, **k):
        n[0] += 1
        return trace(self, *a, **k)

    monkeypatch.setattr(VolumeRenderer, "trace", counted)
    return n


def _walks(monkeypatch):
    """A counter of the shape walks traced (``rcq.march.extent._walk``: a count's, or a march's own)."""
    n = [0]
    walk = rcq.march.extent._walk

    def counted(*a, **k):
        n[0] += 1
        return walk(*a, **k)

    monkeypatch.setattr(rcq.march.extent, "_walk", counted)
    return n


def _tf_gradient(scene, monkeypatch, counter, primal_rays=True, before_backward=None):
    """``(image, [colour gradient, opacity gradient], count in dr.backward)`` of ``mi.render(scene, params)`` and
    ``dr.backward`` of a fixed weighted sum of the image (its gradient in does not depend on the image's bits)."""
    scene.integrator().primal_rays = primal_rays
    params = mi.traverse(scene)
    params.keep(KEYS)
    for k in KEYS:
        dr.enable_grad(params[k])
    params.update()
    img = mi.render(scene, params, seed=4)
    dr.eval(img)
    if before_backward is not None:
        before_backward()
    n = counter(monkeypatch)
    dr.backward(dr.sum(img * _weights(), axis=None))
    count = n[0]
    monkeypatch.undo()
    grads = [np.array(dr.grad(params[k])) for k in KEYS]
    for k in KEYS:  # (a second gradient of the same scene starts from 0)
        dr.set_grad(params[k], 0)
    return np.array(img), grads, count


U = 2.0 ** -24  # float32's unit roundoff


# slow tier (session 35): [sphere]; the default run keeps the pre-classified Goss Phong gradient's replay from the
# render's state, bit for bit against the code before, in [box]
@pytest.mark.parametrize("kind", ["box", pytest.param("sphere", marks=pytest.mark.slow)])
def test_a_pre_classified_goss_phong_gradient_replays_from_the_renders_state(one_thread, monkeypatch, tmp_path,
                                                                               kind):
    """A user fits the TF of a pre-classified, Goss-interpolated, Phong-shaded volume: ``mi.render(scene, params)``
    with the TF's colours and opacities differentiable, then ``dr.backward``. Before, the backward pass marched the
    image's primal again, then replayed (2 marches; BENCHMARKS.md review82: "Not done"); now it replays from the
    state the render kept (1 march: ``VolumeRenderer.trace`` once in ``dr.backward``). The gradient equals the code
    before's (``tf_final_plan`` off: the primal marched again) bit for bit, since the forward now marches the very
    classified grid the backward's primal marched (the TF from the traversed float32 arrays).

    The image moves by the two TF formulas' rounding: the forward's fl(fma(fl(s), fl(v - x_k), c_k)) and the
    arrays' fl(fma(t, fl(c_{k+1} - c_k), c_k)), t = fl(fl(v - x_k) / (x_{k+1} - x_k)), each within 3u and 4u of
    the exact segment value (u = 2^-24, |c_{k+1} - c_k| <= 1, values in [0, 1]): a classified colour or opacity
    moves by 7u at most (a sample's, interpolated from the voxels' with weights summing to 1, too). Composited front
    to back (C = sum S_i c_i a_i T_i + T_n L, T the transmittance, S_i the Phong factor, at most 0.2 + (0.7 + 0.3) x 2
    = 2.2 < 3 with the default coefficients and the light's irradiance 2), to first order |dC| <= 7u (3 sum a_i T_i
    + 3 sum T_i) <= 21u (1 + n), n a ray's samples (|dC/da_i| <= T_i max(S_i c_i, L) <= 3 T_i). Measured: 4 ulp of
    1 on the box (1.8e-7), 2 on the sphere; the bound with n from the render's sample count is about 1e-4."""
    out = []
    for kept in (True, False):
        scene = _scene(kind, tmp_path, order="pre", interpolation="goss", shading="phong")
        R = scene.integrator().renderer
        R.tf_final_plan = kept
        out.append(_tf_gradient(scene, monkeypatch, _traces))
    (img_k, grad_k, marches_k), (img_b, grad_b, marches_b) = out
    assert marches_b == 2 and marches_k == 1, (marches_b, marches_k)
    assert all(float(np.abs(g).max()) > 1e-3 for g in grad_b)  # the TF is seen: gradients that are not all zeros
    for a, b in zip(grad_k, grad_b, strict=True):
        assert np.array_equal(a, b), float(np.abs(a - b).max())
    # the image's bound: n, the most samples a ray took (the render's own count)
    scene = _scene(kind, tmp_path, order="pre", interpolation="goss", shading="phong")
    R = scene.integrator().renderer
    R.count_samples = True
    mi.render(scene, seed=4)
    n = int(np.max(np.array(R.last_steps)))
    assert n > 4
    assert float(np.abs(img_k - img_b).max()) <= 21 * U * (1 + n), (float(np.abs(img_k - img_b).max()), n)
    assert float(np.abs(img_k).max()) > 0.1


def test_other_pre_classified_gradients_are_unchanged(one_thread, monkeypatch, tmp_path):
    """Pre-classified trilinear with Phong already marched the forward render's own classified grid (review82's
    reuse): its image and gradient are the same bits with this change's switch on or off, and its backward marches
    once either way."""
    out = []
    for kept in (True, False):
        scene = _scene("box", tmp_path, order="pre", interpolation="trilinear", shading="phong")
        scene.integrator().renderer.tf_final_plan = kept
        out.append(_tf_gradient(scene, monkeypatch, _traces))
    (img_k, grad_k, m_k), (img_b, grad_b, m_b) = out
    assert m_k == m_b == 1
    assert np.array_equal(img_k, img_b)
    assert all(np.array_equal(a, b) for a, b in zip(grad_k, grad_b, strict=True))


def _forget(scene):
    def clear():
        for seen in scene.integrator().renderer._piece_counts.values():
            seen.clear()
            seen.append(1)
    return clear


# (shape, a guess made low after the render, walks of the backward pass now)
ONE_PASS = [("sphere", False, 1), ("cube", False, 1), ("torus", False, 1), ("torus", True, 3)]


@pytest.mark.parametrize("kind,low,walks", ONE_PASS,
                         ids=["sphere", "cube mesh", "torus mesh", "a guess below the count"])
def test_the_one_pass_tf_adjoint_guesses_its_pieces(one_thread, monkeypatch, tmp_path, kind, low, walks):
    """``integrator.primal_rays = False``, ``mi.render(scene, params)`` of a post-classified linear TF's colours and
    opacities, then ``dr.backward``: the backward pass is the TF's one-pass adjoint (no primal march), over the
    pieces of the rays inside the medium's shape. Before, it walked the shape twice (a count, read back before
    the pass, then the pass's walk; as with ``guess_pieces`` off); now once (the guess: 1 piece for the convex
    sphere and cube mesh, 2 for the upright torus, remembered from its render), checked after the pass's kernel.
    With the remembered count made 1 after the render (a guess below the torus's 2) the pass is run again counted
    (3 walks: the guess's, the count's, the counted pass's). The gradient equals the counted one bit for bit."""
    out = []
    for guess in (True, False):
        scene = _scene(kind, tmp_path)
        R = scene.integrator().renderer
        R.guess_pieces = guess
        mi.render(scene, seed=0)  # a frame before: its pieces remembered
        out.append(_tf_gradient(scene, monkeypatch, _walks, primal_rays=False,
                                before_backward=_forget(scene) if (guess and low) else None))
    (img_g, grad_g, walks_g), (img_c, grad_c, walks_c) = out
    assert walks_c == 2
    assert walks_g == walks
    assert np.array_equal(img_g, img_c)
    assert all(float(np.abs(g).max()) > 1e-3 for g in grad_c)
    for a, b in zip(grad_g, grad_c, strict=True):
        assert np.array_equal(a, b), float(np.abs(a - b).max())


def test_a_low_guess_in_the_one_pass_would_drop_a_piece(one_thread, monkeypatch, tmp_path):
    """The check is what keeps the torus's one-pass gradient right: made to pass (the count read as the guess) with
    1 piece remembered, the pass keeps 1 piece a ray where rays through the hole's sides have 2, and the gradient
    differs from the counted one."""
    scene, other = _scene("torus", tmp_path), _scene("torus", tmp_path)
    other.integrator().renderer.guess_pieces = False
    for s in (scene, other):
        mi.render(s, seed=0)
    R = scene.integrator().renderer

    def wrong():
        _forget(scene)()
        monkeypatch.setattr(type(R), "pieces_as_guessed", lambda self: setattr(self, "_piece_checks", None) or True)

    _, grad_g, _ = _tf_gradient(scene, monkeypatch, lambda mp: [0], primal_rays=False, before_backward=wrong)
    _, grad_c, _ = _tf_gradient(other, monkeypatch, lambda mp: [0], primal_rays=False)
    assert max(float(np.abs(a - b).max()) for a, b in zip(grad_g, grad_c, strict=True)) > 1e-3


def test_the_forward_renders_classified_grid_follows_the_tf(one_thread, monkeypatch, tmp_path):
    """The pre-classified Goss/Phong forward render keeps the gradient plan's classified grid while the TF's arrays,
    the options, the lights and the view are the same (a second gradient at one TF classifies no more), and
    classifies afresh when a fit's step changes them: a TF fit's two steps (the colours scaled by 0.5 between them
    through ``params.update()``) give the images and gradients of a scene loaded afresh at each TF, bit for bit,
    and the second render at an unchanged TF is the first's bit for bit with no classification of its own
    (``classified_lookup`` not called). (The code before passes too: its forward used its own classified cache. This
    guards review109's cache: with it taken out the render classifies again, 1 call, as measured.)"""
    import rcq.renderer as renderer

    calls = [0]
    classify = renderer.classified_lookup

    def counted(*a, **k):
        calls[0] += 1
        return classify(*a, **k)

    opts = dict(order="pre", interpolation="goss", shading="phong")
    scene = _scene("box", tmp_path, **opts)
    first = _tf_gradient(scene, monkeypatch, _traces)
    monkeypatch.setattr(renderer, "classified_lookup", counted)
    in_render = []
    again = _tf_gradient(scene, monkeypatch, _traces, before_backward=lambda: in_render.append(calls[0]))
    assert in_render == [0]  # the render classified nothing (its backward classifies, attached, as before)
    assert np.array_equal(again[0], first[0])
    assert all(np.array_equal(a, b) for a, b in zip(again[1], first[1], strict=True))

    def halve(s):
        params = mi.traverse(s)
        params[KEYS[0]] = params[KEYS[0]] * 0.5  # (exact in float32)
        params.update()

    for k in KEYS:
        dr.disable_grad(mi.traverse(scene)[k])
    halve(scene)
    stepped = _tf_gradient(scene, monkeypatch, _traces)
    fresh = _scene("box", tmp_path, **opts)
    halve(fresh)
    expect = _tf_gradient(fresh, monkeypatch, _traces)
    assert not np.array_equal(stepped[0], first[0])
    assert np.array_equal(stepped[0], expect[0])
    assert all(np.array_equal(a, b) for a, b in zip(stepped[1], expect[1], strict=True))


def test_a_pre_classified_gradient_of_the_tf_and_the_data_replays_too(one_thread, monkeypatch, tmp_path):
    """The TF's colours and opacities and the grid's data asked together of a pre-classified trilinear render (the
    forward's classified grid cannot serve: its values change with the data): before, the backward pass marched its
    primal and replayed (2 marches); now the render marches the gradient plan and the backward replays from its
    state (1). The three gradients equal the code before's bit for bit."""
    data = "medium_shape.interior_medium.sigma_t.data"
    out = []
    for kept in (True, False):
        scene = _scene("box", tmp_path, order="pre")
        scene.integrator().renderer.tf_final_plan = kept
        params = mi.traverse(scene)
        params.keep([*KEYS, data])
        for k in (*KEYS, data):
            dr.enable_grad(params[k])
        params.update()
        img = mi.render(scene, params, seed=4)
        dr.eval(img)
        n = _traces(monkeypatch)
        dr.backward(dr.sum(img * _weights(), axis=None))
        marches = n[0]
        monkeypatch.undo()
        out.append((np.array(img), [np.array(dr.grad(params[k])) for k in (*KEYS, data)], marches))
    (img_k, grad_k, m_k), (img_b, grad_b, m_b) = out
    assert (m_k, m_b) == (1, 2)
    assert all(float(np.abs(g).max()) > 1e-4 for g in grad_b)
    for a, b in zip(grad_k, grad_b, strict=True):
        assert np.array_equal(a, b), float(np.abs(a - b).max())
    # the TF formulas' rounding as in the Goss/Phong test, unshaded: |dC| <= 7u (1 + n) (colours and sky <= 1),
    # n the most samples a ray took
    scene = _scene("box", tmp_path, order="pre")
    R = scene.integrator().renderer
    R.count_samples = True
    mi.render(scene, seed=4)
    n = int(np.max(np.array(R.last_steps)))
    assert n > 4
    assert float(np.abs(img_k - img_b).max()) <= 7 * U * (1 + n), (float(np.abs(img_k - img_b).max()), n)



def _outer_scene(kind, tmp_path, outer):
    """``(scene, raycast)``: the medium of :func:`_scene` in physical mode (absorbing, scale 3) in shape ``kind``,
    rendered by ``outer`` (``moment`` or ``aov`` with a depth channel) around a raycast integrator (returned)."""
    inner = mi.load_dict({"type": "raycast"})
    d = {"type": "moment"} if outer == "moment" else {"type": "aov", "aovs": "dd:depth"}
    d["inner"] = inner
    shape = _held(kind, tmp_path)
    shape["bsdf"] = {"type": "null"}
    data = np.random.default_rng(11).uniform(0, 1, (9, 10, 8)).astype(np.float32)
    shape["interior"] = {"type": "heterogeneous", "albedo": 0.0, "scale": 3.0,
                         "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(data[..., None]),
                                     "to_world": T().rotate([1, 0, 0], 20).rotate([0, 1, 0], 30)
                                     .translate([-0.8, -0.8, -0.8]).scale(1.6)}}
    scene = mi.load_dict({
        "type": "scene", "integrator": d,
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[0.4, 0.5, 3.4], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": W, "height": H, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 2}},
        "env": {"type": "constant", "radiance": {"type": "rgb", "value": [1.0, 0.8, 0.6]}},
        "medium_shape": shape})
    return scene, inner


# (outer integrator, shape, the remembered count made 1 (low) before the render, walks now, walks counted first)
OUTER = [("moment", "sphere", False, 1, 2), ("moment", "cube", False, 1, 2), ("moment", "torus", False, 1, 2),
         ("moment", "torus", True, 3, 2), ("aov", "cube", False, 2, 3), ("aov", "torus", False, 3, 4)]


#: review319: slow, [moment cube mesh] (12.7 s on a cold cache, load 18) and [moment torus mesh] (13.6 s): each
#: shape's walk is checked in the default run by [aov cube mesh] and [aov torus mesh], moment's by [moment sphere]
#: and [moment torus, 1 remembered] (the torus's walks under moment, its count made low)
OUTER_SLOW = ("moment cube mesh", "moment torus mesh")
OUTER_IDS = ["moment sphere", "moment cube mesh", "moment torus mesh", "moment torus, 1 remembered", "aov cube mesh",
             "aov torus mesh"]


@pytest.mark.parametrize("outer,kind,low,walks,counted", [
    pytest.param(*case, id=name, marks=[pytest.mark.slow] if name in OUTER_SLOW else [])
    for case, name in zip(OUTER, OUTER_IDS, strict=True)])
def test_an_outer_integrators_render_walks_a_shaped_medium_once(monkeypatch, tmp_path, outer, kind, low, walks,
                                                                  counted):
    """A user renders raycast inside Mitsuba's ``moment`` (or ``aov``, which renders raycast's own image, then its
    channels through raycast's ``sample``) with the medium in a sphere, a turned cube mesh or a torus mesh. Before,
    each ``sample`` call counted the rays' pieces first (a walk read back) and walked them again inside the march's
    kernel (moment: 2 walks; aov: 3, raycast's own render guessing its pieces, 4 on the torus, whose first render
    counts: nothing remembered, not convex). No raycast code runs after the outer
    integrator's kernel, so no guess can be checked; now the pieces are walked in a kernel of their own up to the
    most remembered (1 for a convex shape, 2 otherwise, where none is), read back with their count and marched as
    they are, trimmed to the count (moment: 1 walk; aov: 2, 3 on the torus). Where the count exceeds that (the
    torus's 2 pieces with 1 remembered after a first frame) it counts and walks again as before (3). The image
    equals the counted one bit for bit."""
    images = []
    for first in (True, False):
        scene, inner = _outer_scene(kind, tmp_path, outer)
        inner.renderer.walk_first = first
        if low:
            mi.render(scene, seed=0)  # a first frame: its count remembered, then made 1
            for seen in inner.renderer._piece_counts.values():
                seen.clear()
                seen.append(1)
        n = _walks(monkeypatch)
        images.append((np.array(mi.render(scene, seed=3)), n[0]))
        monkeypatch.undo()
    (img_w, walks_w), (img_c, walks_c) = images
    assert (walks_w, walks_c) == (walks, counted)
    assert float(np.abs(img_c[..., :3]).max()) > 0.1
    assert np.array_equal(img_w, img_c)
