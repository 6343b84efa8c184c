r"""review97: the backward pass that marches its primal again (``primal_rays=False``, or no pieces kept) and the
``rcq_exact`` reference no longer count a shaped medium's pieces before they walk them.

A ``heterogeneous`` medium inside a ``sphere``, a turned 12-triangle ``cube`` mesh or a torus mesh is marched
over each ray's pieces inside the shape (:func:`rcq.march.extent.medium_intervals`). review93 made raycast's
forward render guess their number (the most found for the shape and sensor lately, else 1 for a convex shape)
and check it after its kernel. Before this change ``render_backward`` without kept pieces walked the shape four
times: a count (read back, a wait) and the primal march's walk, then again a count and the replay's walk. Now
the primal march guesses and is checked after its kernel (marched again counted where the guess was low:
nothing has reached a gradient yet) and the replay marches the primal's own pieces: one walk. ``rcq_exact``
counted, then walked (two kernels, two read-backs); now it guesses and reads the pieces with their count.
The scenes are those of tests/test_review93.py (built here anew: the twins share no code).
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import rcq.march.extent
import rcq.plugins.exact

W, H, SPP = 16, 12, 2
T = mi.ScalarTransform4f
DATA = "medium_shape.interior_medium.sigma_t.data"


def _shape(kind, tmp_path):
    if kind == "sphere":
        return {"type": "sphere"}
    if kind == "cube":  # a 12-triangle mesh, stretched and turned: not the grid's box, convex
        return {"type": "cube", "to_world": T().rotate([0, 0, 1], 25).scale([1.1, 0.9, 1.0])}
    from rcq.scenes.generate import torus_obj

    # "torus": the ring upright (80 degrees about x), seen from the side: rays through the hole's sides cross
    # the tube twice (2 pieces, 3 on a few by float rounding at the mesh's edges); "torus flat": facing the camera
    return {"type": "obj", "filename": torus_obj(str(tmp_path / "torus.obj"), R=0.55, r=0.3),
            "to_world": T().rotate([1, 0, 0], 80 if kind == "torus" else 0)}


def _scene(kind, tmp_path, integrator="raycast"):
    """The medium (a 9x10x8 random grid, turned, scale 3, absorbing) in shape ``kind``; a 40 degree camera at
    (0.4, 0.5, 3.4) looking at the centre; a constant sky."""
    rng = np.random.default_rng(7)
    data = rng.uniform(0, 1, (9, 10, 8)).astype(np.float32)
    data[:, :2, :] = 0.0
    shape = _shape(kind, tmp_path)
    shape["bsdf"] = {"type": "null"}
    shape["interior"] = {"type": "heterogeneous", "albedo": 0.0, "scale": 3.0,
                         "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(data[..., None]),
                                     "to_world": T().rotate([1, 0, 0], 20).rotate([0, 1, 0], 30)
                                     .translate([-0.8, -0.8, -0.8]).scale(1.6)}}
    return mi.load_dict({
        "type": "scene", "integrator": {"type": integrator},
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[0.4, 0.5, 3.4], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": W, "height": H, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": SPP}},
        "env": {"type": "constant", "radiance": {"type": "rgb", "value": [1.0, 0.8, 0.6]}},
        "medium_shape": shape})


def _walks(monkeypatch):
    """A counter of the shape walks traced (``rcq.march.extent._walk``: a count's, or a march's own)."""
    n = [0]
    walk = rcq.march.extent._walk

    def counted(*a, **k):
        n[0] += 1
        return walk(*a, **k)

    monkeypatch.setattr(rcq.march.extent, "_walk", counted)
    return n


def _move_camera(scene):  # from the flat ring's axis to its side: rays cross the tube twice
    params = mi.traverse(scene)
    params["sensor.to_world"] = T().look_at(origin=[0.4, 3.4, 0.5], target=[0, 0, 0], up=[0, 0, 1])
    params.update()


def _gradient(scene, monkeypatch, seed=5, forget=False):
    """``(image, data gradient, walks in dr.backward)`` of ``mi.render(scene, params)`` and ``dr.backward`` of a
    weighted sum, with ``primal_rays = False`` (Mitsuba's way: the backward pass marches its primal again).
    ``forget``: the pieces remembered after the render made 1 a ray (a guess below the count)."""
    scene.integrator().primal_rays = False
    params = mi.traverse(scene)
    params.keep([DATA])
    dr.enable_grad(params[DATA])
    params.update()
    img = mi.render(scene, params, seed=seed)
    if forget:
        for seen in scene.integrator().renderer._piece_counts.values():
            seen.clear()
            seen.append(1)
    w = mi.TensorXf(np.random.default_rng(1).uniform(0, 1, (H, W, 3)).astype(np.float32))
    loss = dr.sum(img * w, axis=None)
    n = _walks(monkeypatch)
    dr.backward(loss)
    walks = n[0]
    monkeypatch.undo()
    return np.array(img), np.array(dr.grad(params[DATA])), walks


# (kind, change before the gradient, walks of the backward pass now, the most pieces a ray has)
CASES = [("sphere", None, 1, 1), ("cube", None, 1, 1), ("torus", None, 1, 2),
         ("torus flat", _move_camera, 1, 2), ("torus flat", "low", 3, 2)]


# slow tier (session 35): [cube mesh] and [torus mesh]; the default run keeps one piece guessed in [sphere], a mesh's
# two pieces (the flat torus) in [camera moved to the torus's side] and [a guess below the count], and the cube
# mesh's guess (convex: one piece) in ::test_the_exact_reference_walks_once_and_gives_the_counted_image
@pytest.mark.parametrize("kind,change,walks,pieces", [
    c if c[0] not in ("cube", "torus") else pytest.param(*c, marks=pytest.mark.slow) for c in CASES],
                         ids=["sphere", "cube mesh", "torus mesh", "camera moved to the torus's side",
                              "a guess below the count"])
def test_a_backward_pass_that_marches_its_primal_again_guesses_its_pieces(one_thread, monkeypatch, tmp_path,
                                                                          kind, change, walks, pieces):
    """``integrator.primal_rays = False``, ``mi.render(scene, params)`` then ``dr.backward``: the backward
    pass marches the image's primal again. Before, it walked the shape 4 times (a count read back and the primal
    march's walk, then a count and the replay's walk); with ``guess_pieces`` off it now walks twice (a count and
    the primal's walk; the replay marches the primal's pieces). Guessed: once on the sphere, the cube mesh and
    the upright torus (2 pieces, remembered from a frame rendered before) and the flat torus's camera moved to its
    side after a frame (2 pieces: counted by the image's render, which found its 1-piece guess low). With the
    remembered count made 1 after that render (a guess below the count) the backward pass's primal is checked
    after its kernel and marched again counted (3 walks). The image and the data gradient equal the counted ones
    bit for bit (one thread: the gradient's scatter-add in one order)."""
    out = []
    for guess in (True, False):
        scene = _scene(kind, tmp_path)
        R = scene.integrator().renderer
        R.guess_pieces = guess
        mi.render(scene, seed=0)  # a frame before: the pieces it found are remembered
        if change is not None:
            _move_camera(scene)
        out.append(_gradient(scene, monkeypatch, forget=guess and change == "low"))
        if guess:
            assert max(max(v) for v in R._piece_counts.values()) >= pieces
    (img_g, grad_g, walks_g), (img_c, grad_c, walks_c) = out
    assert walks_c == 2
    assert walks_g == walks
    assert np.array_equal(img_g, img_c)
    assert float(np.abs(grad_c).max()) > 1e-3  # the medium is seen: a gradient that is not all zeros
    assert np.array_equal(grad_g, grad_c), float(np.abs(grad_g - grad_c).max())


def test_a_low_guess_in_the_backward_pass_would_drop_a_piece(one_thread, monkeypatch, tmp_path):
    """The check is what keeps the moved camera's gradient right: with it made to pass (the count read as the
    guess) and 1 piece remembered, the backward pass's primal keeps 1 piece a ray where the rays through the
    torus's hole have 2, and the gradient differs from the counted one."""
    scene, other = _scene("torus flat", tmp_path), _scene("torus flat", tmp_path)
    other.integrator().renderer.guess_pieces = False
    for s in (scene, other):
        mi.render(s, seed=0)
        _move_camera(s)
    R = scene.integrator().renderer
    monkeypatch.setattr(type(R), "pieces_as_guessed", lambda self: setattr(self, "_piece_checks", None) or True)
    _, grad_g, _ = _gradient(scene, monkeypatch, forget=True)
    _, grad_c, _ = _gradient(other, monkeypatch)
    assert float(np.abs(grad_g - grad_c).max()) > 1e-3


# slow tier (session 35): [sphere]; the default run keeps a convex shape's one walk in [cube] and the torus's in [torus]
@pytest.mark.parametrize("kind", [pytest.param("sphere", marks=pytest.mark.slow), "cube", "torus"])
def test_the_exact_reference_walks_once_and_gives_the_counted_image(monkeypatch, tmp_path, kind):
    """``rcq_exact`` on the medium in a sphere, the cube mesh and the upright torus, two frames (seeds 1, 2),
    then the flat torus's camera moved to its side (1 piece remembered, 2 found: walked again, counted). Before,
    every frame walked the shape twice (the count, read back, then the pieces, read back); now the sphere and the
    cube (convex) walk once, the torus counts its first frame and walks once from then on. The images equal
    those of the counting code (``convex_shape`` made False and nothing remembered: counted first) bit for bit."""
    monkeypatch.setattr(rcq.plugins.exact, "convex_shape", rcq.march.extent.convex_shape)
    scene = _scene(kind, tmp_path, "rcq_exact")
    got, want = [], []
    for seed in (1, 2):
        n = _walks(monkeypatch)
        got.append((np.array(mi.render(scene, seed=seed)), n[0]))
    monkeypatch.setattr(rcq.plugins.exact, "convex_shape", lambda shape: False)
    for seed in (1, 2):
        counted = _scene(kind, tmp_path, "rcq_exact")
        n = _walks(monkeypatch)
        want.append((np.array(mi.render(counted, seed=seed)), n[0]))
    assert [w for _, w in want] == [2, 2]
    assert [w for _, w in got] == ([2, 1] if kind == "torus" else [1, 1])
    for (a, _), (b, _) in zip(got, want, strict=True):
        assert np.array_equal(a, b), float(np.abs(a - b).max())
    assert float(np.abs(want[0][0] - np.array([1.0, 0.8, 0.6])).max()) > 0.05  # the medium shows


def test_the_exact_reference_walks_again_where_the_camera_adds_a_piece(monkeypatch, tmp_path):
    """The flat torus (1 piece a ray, remembered by ``rcq_exact`` from a frame), its camera moved to its side
    (2 pieces on the rays through its hole): the guess of 1 is found low and the pieces walked again, counted
    (3 walks: the guessed, the count, the pieces); the image equals a fresh integrator's (counted first), bit
    for bit, and has the second piece (it differs from the image of the first piece alone by > 0.05)."""
    scene, fresh = _scene("torus flat", tmp_path, "rcq_exact"), _scene("torus flat", tmp_path, "rcq_exact")
    mi.render(scene, seed=1)
    _move_camera(scene)
    _move_camera(fresh)
    n = _walks(monkeypatch)
    img = np.array(mi.render(scene, seed=2))
    assert n[0] == 3
    want = np.array(mi.render(fresh, seed=2))
    assert np.array_equal(img, want)
    # the first piece alone (the guess unchecked): what the check keeps out of the image
    monkeypatch.setattr(rcq.plugins.exact, "most_pieces", lambda count: 1)
    dropped = _scene("torus flat", tmp_path, "rcq_exact")
    mi.render(dropped, seed=1)
    _move_camera(dropped)
    assert float(np.abs(np.array(mi.render(dropped, seed=2)) - want).max()) > 0.05


def _forward(scene, monkeypatch, forget=False):
    """``(forward-mode derivative of the image along the data, walks in dr.forward_to)``: ``mi.render(scene,
    params)`` then a tangent set on the data (a fixed random field) and ``dr.forward_to(image)``. ``forget``: the
    pieces remembered after the render made 1 a ray (a guess below the count)."""
    params = mi.traverse(scene)
    params.keep([DATA])
    dr.enable_grad(params[DATA])
    params.update()
    img = mi.render(scene, params, seed=4)
    if forget:
        for seen in scene.integrator().renderer._piece_counts.values():
            seen.clear()
            seen.append(1)
    shape = params[DATA].shape
    dr.set_grad(params[DATA], mi.TensorXf(np.random.default_rng(2).uniform(-1, 1, shape).astype(np.float32)))
    n = _walks(monkeypatch)
    dr.forward_to(img)
    walks = n[0]
    monkeypatch.undo()
    return np.array(dr.grad(img)), walks


# slow tier (session 34): the default run keeps one piece guessed (the sphere) and a mesh's pieces (the torus) in
# tests/test_review97.py::test_a_forward_mode_derivative_guesses_its_pieces[sphere] and [torus mesh]
@pytest.mark.parametrize("kind,change,walks,pieces", [
    c if c[0] != "cube" else pytest.param(*c, marks=pytest.mark.slow) for c in CASES],
                         ids=["sphere", "cube mesh", "torus mesh", "camera moved to the torus's side",
                              "a guess below the count"])
def test_a_forward_mode_derivative_guesses_its_pieces(monkeypatch, tmp_path, kind, change, walks, pieces):
    """``mi.render(scene, params)``, a tangent on the grid's data, ``dr.forward_to(image)`` (raycast's
    ``render_forward``). Before, the derivative walked the shape twice (a count read back, then the march's walk:
    still so with ``guess_pieces`` off); now once on the sphere, the cube mesh, the upright torus (2 pieces,
    remembered) and the moved camera's torus side (2 pieces, counted by the image's render). With the remembered
    count made 1 after the render (a guess below the count) the derivative is checked after its kernel, the
    data's tangent set again (dr.forward_to cleared it) and the image derived again counted (3 walks). The
    derivative equals the counted one bit for bit (no scatter: any thread count)."""
    out = []
    for guess in (True, False):
        scene = _scene(kind, tmp_path)
        R = scene.integrator().renderer
        R.guess_pieces = guess
        mi.render(scene, seed=0)
        if change is not None:
            _move_camera(scene)
        out.append(_forward(scene, monkeypatch, forget=guess and change == "low"))
        if guess:
            assert max(max(v) for v in R._piece_counts.values()) >= pieces
    (d_g, walks_g), (d_c, walks_c) = out
    assert walks_c == 2
    assert walks_g == walks
    assert float(np.abs(d_c).max()) > 1e-3
    assert np.array_equal(d_g, d_c), float(np.abs(d_g - d_c).max())


def test_a_low_guess_in_forward_mode_would_drop_a_piece(monkeypatch, tmp_path):
    """The check is what keeps the moved camera's derivative right: made to pass, with 1 piece remembered, the
    forward-mode derivative marches 1 piece a ray where the rays through the torus's hole have 2 and differs
    from the counted one. (The data's tangent set again after the check is needed too: with that taken out,
    measured, the derivative after a low guess was all zeros, dr.forward_to having cleared the tangent, and the
    "a guess below the count" case above failed.)"""
    scene, other = _scene("torus flat", tmp_path), _scene("torus flat", tmp_path)
    other.integrator().renderer.guess_pieces = False
    for s in (scene, other):
        mi.render(s, seed=0)
        _move_camera(s)
    R = scene.integrator().renderer
    with monkeypatch.context() as m:
        m.setattr(type(R), "pieces_as_guessed", lambda self: setattr(self, "_piece_checks", None) or True)
        d_g, _ = _forward(scene, m, forget=True)
    d_c, _ = _forward(other, monkeypatch)
    assert float(np.abs(d_g - d_c).max()) > 1e-3
