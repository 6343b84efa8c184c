r"""review87 (issue 17, goal 3): the gradient of an image of a medium held by a shape that is not its grid's box
no longer walks the shape again.

A ``heterogeneous`` medium inside a ``sphere``, a stretched and rotated ``cube`` mesh or a torus mesh (not the
grid's box) is marched over the pieces of each ray inside the shape, found by walking the ray through the
scene with ``scene.ray_intersect`` (:func:`rcq.march.extent.medium_intervals`: one walk to count the pieces,
whose count is read back, then one to find them). Before, ``mi.render(scene, params)`` walked the shape for its
image and ``dr.backward`` walked it again for its replay (2 walks and a read-back more: on the 256^2 sphere
of ``benchmarks/grad_cost_shaped.py``, the count's kernel 1.4 ms and its wait, besides the walk in the
replay's kernel). Now the render keeps the rays' pieces (8 bytes a piece and ray) with its final state (or
alone, where no state is kept: the TF's colours and opacities in one pass), and the replay marches them.
The pieces are the walk's bits, so the gradient is the same bit for bit on one thread; a change of what
they depend on (the shape moved, the sensor, the data) between the render and the backward walks again
(the kept state's key, review71's); they count toward ``RaycastIntegrator.keep_final_bytes``.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import rcq.renderer

W, H, SPP, SEED = 12, 10, 2, 7
PTS = "0 0.1 0.2 0.9 0.05; 0.35 0.9 0.4 0.1 0.5; 0.7 0.3 0.8 0.5 0.25; 1 0.95 0.9 0.2 0.9"
TF = {"tf": "linear", "tf_points": PTS}
DATA = "medium_shape.interior_medium.sigma_t.data"
KEYS = {"data": DATA, "color": "integrator.tf_points_color", "alpha": "integrator.tf_points_alpha"}
SHAPES = ["sphere", "cube", "torus"]


def _data():
    rng = np.random.default_rng(11)
    data = rng.uniform(0, 1, (9, 10, 8)).astype(np.float32)
    data[:, :3, :] = 0.0  # empty blocks: skipping at work
    return data


def _shape(kind, tmp_path):
    T = mi.ScalarTransform4f
    if kind == "sphere":
        return {"type": "sphere"}
    if kind == "cube":  # a 12-triangle mesh, stretched and turned: not the grid's box
        return {"type": "cube", "to_world": T().rotate([0, 0, 1], 25).scale([1.1, 0.9, 1.0])}
    from rcq.scenes.generate import torus_obj  # non-convex: a ray through the hole has two pieces

    # its ring turned upright (about x): a ray from the camera through the hole's sides crosses the tube twice
    return {"type": "obj", "filename": torus_obj(str(tmp_path / "torus.obj"), R=0.55, r=0.3),
            "to_world": T().rotate([1, 0, 0], 80)}


def _scene(kind, tmp_path, integrator=None):
    T = mi.ScalarTransform4f
    shape = _shape(kind, tmp_path)
    shape.update(bsdf={"type": "null"}, interior={
        "type": "heterogeneous", "albedo": 0.0, "scale": 3.0,
        "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(_data()[..., None]),
                    "to_world": T().rotate([1, 0, 0], 20).rotate([0, 1, 0], 30).translate([-0.8, -0.8, -0.8])
                    .scale(1.6)}})
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": "raycast", **(integrator or {})},
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[0.4, 0.5, 3.4], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": W, "height": H, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": SPP}},
        "env": {"type": "constant", "radiance": {"type": "rgb", "value": [1.0, 0.8, 0.6]}},
        "medium_shape": shape,
    })


def _walks(monkeypatch):
    """The shape walks (``medium_intervals`` calls), counted."""
    n = [0]
    walk = rcq.renderer.medium_intervals

    def counted(*a, **k):
        n[0] += 1
        return walk(*a, **k)

    monkeypatch.setattr(rcq.renderer, "medium_intervals", counted)
    return n


def _params(scene, kinds):
    params = mi.traverse(scene)
    for k in kinds:
        dr.enable_grad(params[KEYS[k]])
    params.update()
    return params


def _weights(seed=1):
    return mi.TensorXf(np.random.default_rng(seed).uniform(0, 1, (H, W, 3)).astype(np.float32))


def _grads(params, kinds):
    out = [np.array(dr.grad(params[KEYS[k]]), dtype=np.float64) for k in kinds]
    for k in kinds:
        dr.set_grad(params[KEYS[k]], 0)
    return out


def _through_mi_render(scene, kinds, change=None):
    params = _params(scene, kinds)
    img = mi.render(scene, params, seed=SEED)
    if change is not None:
        change(params)
    dr.backward(dr.sum(img * _weights(), axis=None))
    return _grads(params, kinds)


def _direct(scene, kinds, change=None):
    """The gradient of the image's rays by the code that walks the shape itself (render_backward with the
    image's seed: its own primal march, its own walks)."""
    params = _params(scene, kinds)
    if change is not None:
        change(params)
    scene.integrator().render_backward(scene, params, _weights(), scene.sensors()[0], seed=SEED)
    return _grads(params, kinds)


def _equal(a, b):
    return all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))


def _rel(a, b):
    return max(float(np.abs(x - y).max() / np.abs(y).max()) for x, y in zip(a, b, strict=True))


CASES = [("physical absorption", {}, ["data"]), ("post data", TF, ["data"]),
         ("post TF colours and opacities (one pass: the pieces alone kept)", TF, ["color", "alpha"])]


# slow tier (session 34): the default run keeps each shape once and each case once here (the sphere's physical
# absorption, the cube's post data, the torus's TF colours and opacities); the other six pairings are slow
@pytest.mark.parametrize("name,integrator,kinds,kind", [
    pytest.param(*c, k, id=f"{c[0].split(' (')[0]}-{k}", marks=() if i == j else pytest.mark.slow)
    for i, c in enumerate(CASES) for j, k in enumerate(SHAPES)])
def test_the_backward_marches_the_render_s_pieces_without_walking_the_shape(one_thread, monkeypatch, tmp_path,
                                                                             kind, name, integrator, kinds):
    """``img = mi.render(scene, params, seed=7)``, ``dr.backward(sum(w * img))`` on a medium in a sphere, a
    turned and stretched cube mesh and a torus mesh (12x10, 2 spp, the grid turned inside them): before, the
    shape was walked twice (the render's, the backward's: 2 ``medium_intervals`` calls); now once, the
    backward marching the pieces the render kept. The gradient equals, bit for bit on one thread, the one of
    the code that walks the shape itself (``render_backward`` at the image's seed), so the kept pieces are
    the walk's bits; in every case it is not all zero."""
    scene = _scene(kind, tmp_path, integrator)
    n = _walks(monkeypatch)
    got = _through_mi_render(scene, kinds)
    assert n[0] == 1
    want = _direct(_scene(kind, tmp_path, integrator), kinds)
    assert min(float(np.abs(x).max()) for x in want) > 1e-3
    assert _equal(got, want), _rel(got, want)


def _rays_and_pieces(scene, kinds):
    """The render's kept state (the render op's) and the backward's rays, walked afresh."""
    import rcq.plugins.raycast as rc

    ops = []
    find = rc._render_op

    def noting(frame, method="eval"):
        op = find(frame, method)
        if op is not None and method == "eval":
            ops.append(op)
        return op

    rc._render_op = noting
    try:
        params = _params(scene, kinds)
        img = mi.render(scene, params, seed=SEED)
    finally:
        rc._render_op = find
    _, _, state = ops[-1]._rcq_final
    integ, R = scene.integrator(), scene.integrator().renderer
    with dr.suspend_grad():
        _, _, _, ray, _, _ = integ._rays(scene, scene.sensors()[0], SEED, 0)
        g = R.grids(scene)[0]
        fresh = rcq.renderer.medium_intervals(scene, g.shape, g.medium, ray.o, ray.d, ray.maxt, mi.Bool(True))
    return state, fresh, img, params


# slow tier (session 36): [sphere-1] (0.4 s cold); the default run keeps the kept pieces equal to a fresh walk's
# bits, one array pair a piece, in [torus-2] (two pieces a ray through its hole)
@pytest.mark.parametrize("kind,pieces", [pytest.param("sphere", 1, marks=pytest.mark.slow), ("torus", 2)])
def test_the_kept_pieces_are_the_walk_s_bits_8_bytes_a_piece(tmp_path, kind, pieces):
    """The render keeps, per ray (12x10 x 2 spp = 240), each piece's entry and exit (8 bytes a piece): one
    piece in the sphere, two through the torus (a ray through its hole crosses the tube twice: the walk's
    count), equal bit for bit to a fresh walk of the backward's rays; physical absorption keeps T besides (4
    bytes a ray)."""
    state, fresh, img, _ = _rays_and_pieces(_scene(kind, tmp_path), ["data"])
    kept = state["intervals"]
    assert len(kept) == len(fresh) == pieces
    for (a0, a1), (b0, b1) in zip(kept, fresh, strict=True):
        assert dr.width(a0) == dr.width(a1) == W * H * SPP
        assert np.array_equal(np.array(a0), np.array(b0)) and np.array_equal(np.array(a1), np.array(b1))
    # the last piece is not empty for every ray: a second piece is there to keep
    t0, t1 = (np.array(v) for v in kept[-1])
    assert (t1 > t0).sum() >= 4
    assert dr.width(state["T"]) == W * H * SPP and state["C"] is None  # (physical absorption: T alone)
    dr.backward(dr.sum(img, axis=None))  # (the state goes with the backward)


def _marches(scene):
    R = scene.integrator().renderer
    n = [0]
    trace = R.trace

    def counted(*a, **k):
        n[0] += 1
        return trace(*a, **k)

    R.trace = counted
    return n


def test_the_pieces_count_toward_the_kept_states_cap(one_thread, monkeypatch, tmp_path):
    """Physical absorption in the sphere keeps 12 bytes a ray (T 4, its piece 8): 2880 bytes for the 240 rays.
    Under a cap of 2880 the state is kept (1 walk, 2 marches: the render's, the replay); under 2879 none is
    (the backward marches its primal again: 3 marches; 2 walks since review97, whose replay marches the backward
    primal's pieces: 3 before, the replay walked again), with the same gradient bit for bit.
    (A list of pieces counted as one array, 4 bytes a ray, would have kept it under 2879.)"""
    import weakref

    import rcq.plugins.raycast as rc

    monkeypatch.setattr(rc, "_KEPT", weakref.WeakKeyDictionary())  # (no other test's images awaiting a backward)
    got = {}
    for cap in (2880, 2879):
        scene = _scene("sphere", tmp_path)
        scene.integrator().keep_final_bytes = cap
        n = _walks(monkeypatch)
        marches = _marches(scene)
        g = _through_mi_render(scene, ["data"])
        got[cap] = (n[0], marches[0], g)
    assert got[2880][:2] == (1, 2)
    assert got[2879][:2] == (2, 3)
    assert _equal(got[2880][2], got[2879][2]), _rel(got[2880][2], got[2879][2])


def _move_shape(params):
    params["medium_shape.to_world"] = mi.ScalarTransform4f().translate([0.15, -0.1, 0.0]).scale(0.9)
    params.update()


def _move_sensor(params):
    params["sensor.to_world"] = mi.ScalarTransform4f().look_at(origin=[0.9, 0.2, 3.2], target=[0, 0, 0],
                                                               up=[0, 1, 0])
    params.update()


def _new_data(params):
    new = mi.TensorXf(np.asarray(params[DATA]) * 0.7 + 0.1)
    dr.enable_grad(new)
    params[DATA] = new
    params.update()


def _shrink_mesh(params):
    key = "medium_shape.vertex_positions"
    params[key] = mi.Float(np.asarray(params[key]) * 0.85)  # the cube mesh's vertices moved in
    params.update()


CHANGES = [("the sphere moved and shrunk", "sphere", _move_shape), ("the sensor moved", "sphere", _move_sensor),
           ("new data", "sphere", _new_data), ("the cube mesh's vertices moved", "cube", _shrink_mesh)]


# slow tier (session 36): [the sensor moved], [new data]; the default run keeps a change re-walking the shape, bit
# for bit the gradient of the code that walks it, in [the sphere moved and shrunk] and [the cube mesh's vertices moved]
@pytest.mark.parametrize("name,kind,change", [
    pytest.param(*c, id=c[0], marks=pytest.mark.slow if c[0] in ("the sensor moved", "new data") else ())
    for c in CHANGES])
def test_a_change_between_the_render_and_the_backward_walks_the_shape_again(one_thread, monkeypatch, tmp_path,
                                                                             name, kind, change):
    """``img = mi.render(scene, params, seed=7)``, then the sphere's ``to_world`` (through params, the grid left
    where it was), the sensor, the data or the cube mesh's ``vertex_positions`` changed, then ``dr.backward``:
    the kept pieces (of the old shape, of the old rays) are not used, the backward walks the shape again for its
    primal, whose pieces its replay marches (2 walks in all since review97; 3 before, the replay walked again), and
    the gradient is that of the code that walks it at
    the new state (render_backward at seed 7 after the same change), bit for bit. With the key's shape
    transforms and boxes taken out, the stale pieces of the sphere moved were replayed (1 walk) and the
    gradient was 0.67 of its largest entry off (measured; the mesh's vertices moved: 0.90)."""
    scene = _scene(kind, tmp_path)
    n = _walks(monkeypatch)
    got = _through_mi_render(scene, ["data"], change)
    assert n[0] == 2
    want = _direct(_scene(kind, tmp_path), ["data"], change)
    assert max(float(np.abs(x).max()) for x in want) > 1e-3
    assert _equal(got, want), _rel(got, want)


# slow tier (session 36): 1.5 s cold; the default run keeps the kept pieces equal to a fresh walk's bits (so the same
# gradient) in ::test_the_kept_pieces_are_the_walk_s_bits_8_bytes_a_piece [torus-2], one walk with them in
# ::test_the_backward_marches_the_render_s_pieces_without_walking_the_shape and two after a change in
# ::test_a_change_between_the_render_and_the_backward_walks_the_shape_again
@pytest.mark.slow
def test_keep_intervals_off_walks_again_with_the_same_gradient(one_thread, monkeypatch, tmp_path):
    """``VolumeRenderer.keep_intervals = False`` (the code before, for A/B measurements): the backward walks the
    torus again (2 walks) and its gradient is the one from the kept pieces, bit for bit."""
    grads, walks = [], []
    for on in (True, False):
        scene = _scene("torus", tmp_path)
        scene.integrator().renderer.keep_intervals = on
        n = _walks(monkeypatch)
        grads.append(_through_mi_render(scene, ["data"]))
        walks.append(n[0])
    assert walks == [1, 2]
    assert _equal(grads[0], grads[1]), _rel(grads[0], grads[1])
