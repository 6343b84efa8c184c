r"""review93: the forward render of a medium in a shape that is not its grid's box no longer counts the rays'
pieces before its march.

A ``heterogeneous`` medium inside a ``sphere``, a turned 12-triangle ``cube`` mesh or a torus mesh is marched
over each ray's pieces inside the shape (:func:`rcq.march.extent.medium_intervals`, unrolled: one piece after
another). Before, every frame first walked the rays through the scene to count the pieces (a kernel of its
own) and read the count back (Python waiting for that kernel) before it built the march, whose kernel walks
them again: on the 256^2 scenes of ``benchmarks/grad_cost_shaped.py`` the count's kernel took 0.7 to 1.5 ms
on the sphere and 8 to 20 ms on the cube mesh and the torus, against frames of 30 to 90 ms (loaded machine;
BENCHMARKS.md, review93). Now the number is guessed (the most found for the shape and sensor in the last 16
renders, else 1 for a convex shape), the march's own walk counts the pieces in its kernel, and the render reads
that count after the kernel has run: a guess at or above it is the same image bit for bit (the pieces beyond a
ray's own are empty: none of its lanes marches them), one below it (a camera or a mesh moved so that rays cross
a torus's tube twice) renders the frame again, counted as before.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import rcq.march.extent

W, H, SPP = 16, 12, 2
T = mi.ScalarTransform4f
DATA = "medium_shape.interior_medium.sigma_t.data"


def _shape(kind, tmp_path):
    if kind.startswith("sphere"):
        return {"type": "sphere"}
    if kind == "cube":  # a 12-triangle mesh, stretched and turned: not the grid's box, convex
        return {"type": "cube", "to_world": T().rotate([0, 0, 1], 25).scale([1.1, 0.9, 1.0])}
    from rcq.scenes.generate import torus_obj

    # "torus": its ring turned upright (80 degrees about x), seen from the side: rays through the hole's sides
    # cross the tube twice (2 pieces); "torus flat": the ring facing the camera, one piece a ray
    return {"type": "obj", "filename": torus_obj(str(tmp_path / "torus.obj"), R=0.55, r=0.3),
            "to_world": T().rotate([1, 0, 0], 80 if kind == "torus" else 0)}


def _scene(kind, tmp_path, origin=(0.4, 0.5, 3.4), integrator=None):
    """The medium (a 9x10x8 random grid, turned 20 and 30 degrees, scale 3, absorbing) in shape ``kind``, a
    40 degree camera at ``origin`` looking at the centre, a constant sky; ``sphere inside``: the camera at
    (0.2, 0.1, 0.5) inside the unit sphere, its sensor in the medium (volpath's rule: it sees it from inside)."""
    rng = np.random.default_rng(3)
    data = rng.uniform(0, 1, (9, 10, 8)).astype(np.float32)
    data[:, :3, :] = 0.0
    medium = {"type": "heterogeneous", "id": "fog", "albedo": 0.0, "scale": 3.0,
              "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(data[..., None]),
                          "to_world": T().rotate([1, 0, 0], 20).rotate([0, 1, 0], 30).translate([-0.8, -0.8, -0.8])
                          .scale(1.6)}}
    inside = kind == "sphere inside"
    sensor = {"type": "perspective", "fov": 70 if inside else 40,
              "to_world": T().look_at(origin=[0.2, 0.1, 0.5] if inside else list(origin), target=[0, 0, 0],
                                      up=[0, 1, 0]),
              "film": {"type": "hdrfilm", "width": W, "height": H, "rfilter": {"type": "box"}},
              "sampler": {"type": "independent", "sample_count": SPP}}
    shape = _shape(kind, tmp_path)
    shape["bsdf"] = {"type": "null"}
    scene = {"type": "scene", "integrator": {"type": "raycast", **(integrator or {})}, "sensor": sensor,
             "env": {"type": "constant", "radiance": {"type": "rgb", "value": [1.0, 0.8, 0.6]}}}
    if inside:
        scene["fog"] = medium
        shape["interior"] = sensor["medium"] = {"type": "ref", "id": "fog"}
    else:
        shape["interior"] = medium
    scene["medium_shape"] = shape
    return mi.load_dict(scene)


def _counted(scene):
    """The code before (the pieces counted first, every render)."""
    scene.integrator().renderer.guess_pieces = False
    return scene


def _walks(monkeypatch):
    """The shape walks (``rcq.march.extent._walk``, traced: the count's, and the one inside the march)."""
    n = [0]
    walk = rcq.march.extent._walk

    def counted(*a, **k):
        n[0] += 1
        return walk(*a, **k)

    monkeypatch.setattr(rcq.march.extent, "_walk", counted)
    return n


def _render(scene, seed):
    """``(image, walks, ray-wide kernels)`` of ``mi.render(scene, seed=seed)``; ``walks`` a counter."""
    dr.kernel_history_clear()
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        img = np.array(mi.render(scene, seed=seed))
        hist = dr.kernel_history()
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    wide = sum(1 for k in hist if str(k["type"]).endswith("JIT") and int(k.get("size", 0)) == W * H * SPP)
    return img, wide


def _most_pieces(scene):
    R = scene.integrator().renderer
    return max(max(v) for v in R._piece_counts.values())


# slow tier (session 35): [sphere-1-walks0] and [cube-1-walks1]; the default run keeps a convex shape's one walk a
# frame in [sphere inside-1-walks3] (the sphere, the camera in its medium), a mesh found convex in
# ::test_convex_shape_by_the_vertices, and the turned cube mesh's one walk (rcq_exact's guess, the same
# convex_shape) in tests/test_review97.py::test_the_exact_reference_walks_once_and_gives_the_counted_image [cube]
@pytest.mark.parametrize("kind,pieces,walks", [pytest.param("sphere", 1, [1, 1, 1], marks=pytest.mark.slow),
                                               pytest.param("cube", 1, [1, 1, 1], marks=pytest.mark.slow),
                                               ("torus", 2, [2, 1, 1]), ("sphere inside", 1, [1, 1, 1])])
def test_a_still_camera_renders_its_frames_with_one_walk_and_the_same_bits(monkeypatch, tmp_path, kind, pieces,
                                                                           walks):
    """Three frames (seeds 1, 2, 3) of a still camera on the medium in a sphere, in the turned cube mesh, in the
    upright torus mesh (2 pieces on the rays through its hole's sides) and in the sphere with the camera inside
    it (its sensor in the medium): before, each frame walked the shape twice (the count, read back, then the
    march's walk: two kernels as wide as the rays, 2 x 3 walks). Now the sphere and the cube (convex: 1 piece
    guessed) walk once a frame, in the march's one kernel; the torus (not convex) counts its first frame as
    before (2 pieces found) and guesses them from then on. Every image equals the counted one bit for bit."""
    guessed, counted = _scene(kind, tmp_path), _counted(_scene(kind, tmp_path))
    got = []
    for seed in (1, 2, 3):
        n = _walks(monkeypatch)
        img, wide = _render(guessed, seed)
        got.append((n[0], wide))
        n = _walks(monkeypatch)
        want, wide_before = _render(counted, seed)
        assert n[0] == 2 and wide_before == 2  # the code before: the count's walk and kernel, then the march's
        assert np.array_equal(img, want), float(np.abs(img - want).max())
        assert float(np.abs(want - np.array([1.0, 0.8, 0.6])).max()) > 0.05  # the medium shows (not the sky alone)
    assert [w for w, _ in got] == walks
    assert [k for _, k in got] == walks  # a kernel a walk
    assert _most_pieces(guessed) == pieces


def _move_sphere(scene, params):
    params["medium_shape.to_world"] = T().translate([0.15, -0.1, 0.0]).scale(0.9)
    params.update()


def _move_camera(scene, params):  # from above the ring's axis to its side: rays cross the tube twice
    params["sensor.to_world"] = T().look_at(origin=[0.4, 3.4, 0.5], target=[0, 0, 0], up=[0, 0, 1])
    params.update()


def _rotate_mesh(params, degrees):
    """The mesh's vertices turned about x in place, as ``to_world`` would turn them (Mitsuba's own rotation)."""
    key = "medium_shape.vertex_positions"
    v = np.array(params[key], dtype=np.float64).reshape(-1, 3)
    m = np.array(T().rotate([1, 0, 0], degrees).matrix, dtype=np.float64)[:3, :3]
    params[key] = mi.Float((v @ m.T).astype(np.float32).ravel())
    params.update()


def _turn_vertices(scene, params):  # the flat ring turned upright (its mesh's vertices): 2 pieces
    _rotate_mesh(params, 80)


def _shrink_cube(scene, params):
    key = "medium_shape.vertex_positions"
    params[key] = mi.Float(np.asarray(params[key]) * 0.7)
    params.update()


def _flatten_torus(scene, params):  # the upright ring laid flat again (2 pieces seen before, 1 now)
    _rotate_mesh(params, -80)


CHANGES = [("the sphere moved", "sphere", _move_sphere, 1, 1),
           ("the camera moved to the torus's side", "torus flat", _move_camera, 2, 3),
           ("the torus mesh's vertices turned upright", "torus flat", _turn_vertices, 2, 3),
           ("the cube mesh's vertices shrunk", "cube", _shrink_cube, 1, 1),
           ("the upright torus's vertices laid flat", "torus", _flatten_torus, 1, 1)]


# slow tier (session 36): [the camera moved to the torus's side] and [the cube mesh's vertices shrunk]; the default run
# keeps the second frame equal to the counted render after a changed to_world in [the sphere moved] and after changed
# vertex positions both ways in [the torus mesh's vertices turned upright] and [the upright torus's vertices laid flat]
@pytest.mark.parametrize("name,kind,change,pieces,walks", [
    pytest.param(*c, id=c[0], marks=pytest.mark.slow if c[0] in ("the camera moved to the torus's side",
                                                                  "the cube mesh's vertices shrunk") else ())
    for c in CHANGES])
def test_a_change_between_frames_renders_the_new_scene(monkeypatch, tmp_path, name, kind, change, pieces, walks):
    """Two frames (seeds 1 and 2) with the sphere moved (``to_world``), the camera moved from the flat torus's
    axis to its side, the flat torus's ``vertex_positions`` turned upright, the cube mesh's shrunk or the upright
    torus's laid flat between them: the second image equals the counted render (the code before) of a scene
    changed the same way, bit for bit, and differs from the first. Where the change brings rays more pieces
    than the frames before had (the torus seen from its side: 1 piece guessed, 2 found), the frame is rendered
    again, counted (3 walks: the guessed march's, then the count's and the march's); where it brings fewer (the
    torus laid flat: 2 guessed, 1 found) the guess stands (1 walk: the empty piece is marched by no lane).
    Unchecked (the check made to pass, measured), the guess of 1 piece dropped the second piece of the rays
    through the torus's hole: 0.11 off (5 % of the pixels) with the camera moved, 0.32 (7 %) with the vertices
    turned."""
    scene = _scene(kind, tmp_path)
    if kind == "torus":  # the upright torus's first frame counts (not convex)
        _render(scene, 0)
    first, _ = _render(scene, 1)
    change(scene, mi.traverse(scene))
    n = _walks(monkeypatch)
    img, _ = _render(scene, 2)
    assert n[0] == walks
    other = _counted(_scene(kind, tmp_path))
    change(other, mi.traverse(other))
    want, _ = _render(other, 2)
    assert np.array_equal(img, want), float(np.abs(img - want).max())
    assert float(np.abs(want - first).max()) > 0.05
    assert _most_pieces(scene) >= pieces  # (the torus laid flat: the 2 of its first frames remembered)
    assert _most_pieces(other) == pieces


def test_the_gradient_of_a_frame_with_a_guess_above_the_count_is_the_counted_one(one_thread, tmp_path):
    """``mi.render(scene, params)`` + ``dr.backward`` after the upright torus (2 pieces) was laid flat (1 piece
    a ray, 2 guessed, the second empty on every ray): the image and the data gradient (the backward marches the
    render's kept pieces, 2 a ray) equal those of the counted render (1 piece kept), bit for bit."""
    out = []
    for guess in (True, False):
        scene = _scene("torus", tmp_path)
        scene.integrator().renderer.guess_pieces = guess
        _render(scene, 0)
        params = mi.traverse(scene)
        _flatten_torus(scene, params)
        dr.enable_grad(params[DATA])
        params.update()
        img = mi.render(scene, params, seed=5)
        w = mi.TensorXf(np.random.default_rng(1).uniform(0, 1, (H, W, 3)).astype(np.float32))
        dr.backward(dr.sum(img * w, axis=None))
        out.append((np.array(img), np.array(dr.grad(params[DATA]))))
        if guess:
            assert max(next(iter(scene.integrator().renderer._piece_counts.values()))) == 2
    (img_g, grad_g), (img_c, grad_c) = out
    assert np.array_equal(img_g, img_c)
    assert float(np.abs(grad_c).max()) > 1e-3
    assert np.array_equal(grad_g, grad_c), float(np.abs(grad_g - grad_c).max())


def test_samples_in_passes_check_every_pass(monkeypatch, tmp_path):
    """``samples_per_pass=1`` with 2 samples a pixel (two passes, two marches, each with its guess), the flat
    torus turned upright between frames: the second frame's passes guessed 1 piece and found 2, and the frame
    is rendered again counted (2 guessed walks, then 2 x 2): the image equals the counted one, bit for bit."""
    scene = _scene("torus flat", tmp_path, integrator={"samples_per_pass": 1})
    _render(scene, 1)
    _turn_vertices(scene, mi.traverse(scene))
    n = _walks(monkeypatch)
    img = np.array(mi.render(scene, seed=2))
    assert n[0] == 6
    other = _counted(_scene("torus flat", tmp_path, integrator={"samples_per_pass": 1}))
    _turn_vertices(other, mi.traverse(other))
    assert np.array_equal(img, np.array(mi.render(other, seed=2)))


def test_convex_shape_by_the_vertices(tmp_path):
    """:func:`rcq.march.extent.convex_shape`: a sphere and a cube mesh (turned, stretched) are convex; a cube
    mesh with one corner pushed into it (its 3 vertices there: the faces fold inwards) is not, nor is a
    rectangle (not closed; Mitsuba's is analytic) or the torus mesh."""
    assert rcq.march.extent.convex_shape(mi.load_dict({"type": "sphere"}))
    cube = mi.load_dict({"type": "cube", "to_world": T().rotate([0, 0, 1], 25).scale([1.1, 0.9, 1.0])})
    assert rcq.march.extent.convex_shape(cube)
    params = mi.traverse(cube)
    v = np.array(params["vertex_positions"]).reshape(-1, 3)
    corner = np.argmax(v.sum(axis=1))
    at = np.all(np.abs(v - v[corner]) < 1e-6, axis=1)
    assert at.sum() == 3
    v[at] *= 0.2  # the corner pushed towards the centre
    params["vertex_positions"] = mi.Float(v.ravel())
    params.update()
    assert not rcq.march.extent.convex_shape(cube)
    assert not rcq.march.extent.convex_shape(mi.load_dict({"type": "rectangle"}))
    assert not rcq.march.extent.convex_shape(mi.load_dict(_shape("torus", tmp_path)))
