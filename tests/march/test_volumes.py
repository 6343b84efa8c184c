"""Several volumes in one scene: each shape with its own medium and grid, composited in ray order.

The pieces of each ray where a medium is come from one walk through the
scene's surfaces (:func:`rcq.march.extent.media_pieces`, volpath's rule);
each piece is marched by its own volume's plan, all onto one compositing
state (:func:`rcq.march.march.march_volumes`).
"""

import json

import mitsuba as mi
import numpy as np
import pytest

from rcq.analysis.batches import render_batches
from rcq.analysis.stats import agreement
from rcq.errors import OptionError
from rcq.march.extent import media_pieces
from rcq.march.march_ref import march_ref
from rcq.optics.transfer import LinearTF

RES = 20
BATCHES, SPP = 8, 128
FLOOR = 1.0 / (BATCHES * SPP)  # volpath's samples are 0 or L_env = 1: one sample's weight in a pixel mean
T = mi.ScalarTransform4f


def _data(n, seed):
    rng = np.random.default_rng(seed)
    z, y, x = np.meshgrid(*(np.linspace(0, 1, n),) * 3, indexing="ij")
    v = 0.6 + 0.4 * np.sin(5 * x + 3 * y + seed) * np.cos(4 * z) + 0.1 * rng.uniform(size=(n, n, n))
    return np.clip(v, 0.05, None).astype(np.float32)


def _volume(centre, half, shape="cube", n=10, seed=1, scale=1.5):
    """A shape at ``centre`` holding its own grid over the box ``centre -+ half`` (a sphere: radius half)."""
    grid_to_world = T().translate(list(np.subtract(centre, half))).scale(2 * half)
    medium = {"type": "heterogeneous", "albedo": 0.0, "scale": scale,
              "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(_data(n, seed)[..., None]),
                          "to_world": grid_to_world}}
    body = ({"type": "cube", "to_world": T().translate(list(centre)).scale(half)} if shape == "cube"
            else {"type": "sphere", "center": list(centre), "radius": half})
    return {**body, "bsdf": {"type": "null"}, "interior": medium}


def _scene(integrator, volumes: dict, origin=(-3.0, -1.4, 0.9), target=(0, 0, 0)):
    sensor = {"type": "perspective", "fov": 45,
              "to_world": T().look_at(origin=list(origin), target=list(target), up=[0, 0, 1]),
              "film": {"type": "hdrfilm", "width": RES, "height": RES, "rfilter": {"type": "box"}},
              "sampler": {"type": "independent", "sample_count": 1}}
    return mi.load_dict({"type": "scene", "integrator": integrator, "sensor": sensor,
                         "env": {"type": "constant", "radiance": {"type": "rgb", "value": 1.0}}, **volumes})


# Two volumes side by side along x with a gap of 0.2: seen from -x, many rays cross the left one, then the
# right one (a sphere inside its larger grid).
TWO = {"left": dict(centre=(-0.6, 0.0, 0.0), half=0.5, seed=1),
       "right": dict(centre=(0.6, 0.0, 0.0), half=0.5, shape="sphere", n=12, seed=2, scale=2.0)}


# slow tier (session 35): the default run keeps two volumes' media against volpath, each variant of the scene told
# apart, in ::test_nested_media_follow_volpaths_rule, and a camera inside one of two side by side volumes against
# volpath in ::test_camera_inside_one_of_two_volumes_agrees_with_volpath
@pytest.mark.slow
def test_two_volumes_agree_with_volpath():
    volumes = {k: _volume(**v) for k, v in TWO.items()}
    vp_scene = _scene({"type": "volpath", "max_depth": 1}, volumes)
    vp = render_batches(vp_scene, vp_scene.integrator(), batches=BATCHES, spp=SPP, seed0=100)
    rc_scene = _scene({"type": "raycast", "samples_per_voxel": 8.0, "termination": 0.0},
                      {k: _volume(**v) for k, v in TWO.items()})
    assert len(rc_scene.integrator().renderer.grids(rc_scene)) == 2
    rc = render_batches(rc_scene, rc_scene.integrator(), batches=4, spp=32, seed0=0)
    verdict, _ = agreement(rc, vp, alpha=0.001, floor=FLOOR)
    assert verdict.passed, str(verdict)
    # either volume left out is told apart
    for kept in TWO:
        one = _scene({"type": "raycast", "samples_per_voxel": 8.0, "termination": 0.0}, {kept: _volume(**TWO[kept])})
        wrong = render_batches(one, one.integrator(), batches=4, spp=32, seed0=0)
        assert not agreement(wrong, vp, alpha=0.001, floor=FLOOR)[0].passed, f"only {kept!r} passed too"


def test_pieces_of_two_volumes_by_hand():
    # Along the x axis from (-3, 0, 0): the left cube [-1.1, -0.1] is crossed on t in [1.9, 2.9], the right
    # sphere (centre 0.6, radius 0.5) on [3.1, 4.1]; a ray along y at x = 0 (the gap) meets neither.
    scene = _scene({"type": "raycast"}, {k: _volume(**v) for k, v in TWO.items()})
    grids = scene.integrator().renderer.grids(scene)
    media = [g.medium for g in grids]
    o = mi.Point3f([-3.0, 0.0], [0.0, -3.0], [0.0, 0.0])
    d = mi.Vector3f([1.0, 0.0], [0.0, 1.0], [0.0, 0.0])
    pieces = media_pieces(scene, media, o, d, mi.Float(np.inf), mi.Bool(True))
    got = [(float(a[0]), float(b[0]), int(w[0])) for a, b, w in pieces]
    assert [grids[w].shape_id for *_, w in got] == ["left", "right"]  # grids in the scene's shape order
    # each crossing's new ray starts a little past the surface (spawn_ray's offset, as volpath's rays do):
    # the walk's t runs up to a few 1e-4 short of the exact distance at these sizes
    np.testing.assert_allclose([g[:2] for g in got], [(1.9, 2.9), (3.1, 4.1)], atol=1e-3)
    assert all(int(w[1]) == -1 for *_, w in pieces)  # the gap: no medium


def _tf(color):
    return LinearTF(np.array([[0.0, *color, 0.0], [0.5, *color, 0.3], [1.0, *color, 0.8]]))


# slow tier (session 35): [back_to_front-0-0.0001] and [front_to_back-16-0.002]; the default run keeps each
# compositing order and each of float and fixed point once, in [front_to_back-0-0.0001] and [back_to_front-16-0.002]
@pytest.mark.parametrize("compositing, bits, atol", [
    ("front_to_back", 0, 1e-4), pytest.param("back_to_front", 0, 1e-4, marks=pytest.mark.slow),
    pytest.param("front_to_back", 16, 2e-3, marks=pytest.mark.slow), ("back_to_front", 16, 2e-3)])
def test_two_volumes_composite_as_their_twins(rng, compositing, bits, atol):
    # TF mode, each volume its own TF (volume_tf), two cubes on their grids' boxes. Rays from the -x side
    # through both meet 'left' first: the float64 reference is C = C_l + T_l C_r, T = T_l T_r from the two
    # volumes' own twins (march_ref). The other order, C_r + T_r C_l, is told apart.
    volumes = {"left": _volume((-0.6, 0.0, 0.0), 0.5, seed=3), "right": _volume((0.6, 0.1, 0.0), 0.5, seed=4)}
    red, blue = (1.0, 0.2, 0.1), (0.1, 0.3, 1.0)
    integrator = {"type": "raycast", "samples_per_voxel": 2.0, "termination": 0.0, "tf": "linear",
                  "tf_points": "; ".join(" ".join(map(str, p)) for p in _tf(red).points),
                  "volume_tf": json.dumps({"right": {"tf": "linear", "tf_points": "; ".join(
                      " ".join(map(str, p)) for p in _tf(blue).points)}}),
                  "compositing": compositing, "accumulation_bits": bits,
                  "opacity_aov": compositing == "front_to_back"}
    scene = _scene(integrator, volumes)
    renderer = scene.integrator().renderer
    grids = renderer.grids(scene)
    n = 3000
    o = np.c_[np.full(n, -3.0), rng.uniform(-0.4, 0.4, n), rng.uniform(-0.4, 0.4, n)]
    target = np.c_[np.full(n, 1.0), rng.uniform(-0.4, 0.5, n), rng.uniform(-0.4, 0.4, n)]
    d = target - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    ray = mi.Ray3f(mi.Point3f(*o.T.astype(np.float32)), mi.Vector3f(*d.T.astype(np.float32)))
    L, aovs = renderer.sample(scene, ray, mi.Bool(True))
    C = np.array(L, dtype=np.float64).T
    o64 = np.array(ray.o, dtype=np.float64).T
    d64 = np.array(ray.d, dtype=np.float64).T
    by_id = {g.shape_id: g for g in grids}
    (C_l, T_l), (C_r, T_r) = (march_ref(by_id[k], renderer.options.for_volume(k), o64, d64)
                              for k in ("left", "right"))
    both = (T_l < 0.99) & (T_r < 0.99)
    assert both.mean() > 0.3  # many rays cross both volumes
    C_ref = C_l + T_l[:, None] * C_r
    np.testing.assert_allclose(C, C_ref, atol=atol)
    if aovs:
        np.testing.assert_allclose(1.0 - np.array(aovs[0], dtype=np.float64), T_l * T_r, atol=atol)
    swapped = C_r + T_r[:, None] * C_l
    assert np.abs(C - swapped)[both].max() > 50 * atol


def test_volume_tf_is_checked():
    volumes = {k: _volume(**v) for k, v in TWO.items()}
    with pytest.raises(OptionError, match="'volume_tf' names 'middle'"):
        s = _scene({"type": "raycast", "tf": "window", "tf_lo": 0.2, "tf_hi": 0.8,
                    "volume_tf": json.dumps({"middle": "x.json"})}, volumes)
        s.integrator().renderer.grids(s)
    # refused at load (Mitsuba's parser wraps the plugin's OptionError in a RuntimeError with its text)
    with pytest.raises((OptionError, RuntimeError), match="only 'tf' and"):
        s = _scene({"type": "raycast", "tf": "window", "tf_lo": 0.2, "tf_hi": 0.8,
                    "volume_tf": json.dumps({"right": {"shading": "phong"}})}, volumes)
        s.integrator().renderer.grids(s)
    with pytest.raises(OptionError, match="physical mode or every one with a TF"):
        s = _scene({"type": "raycast", "volume_tf": json.dumps({"right": {"tf": "window", "tf_lo": 0.2,
                                                                            "tf_hi": 0.8}})}, volumes)
        s.integrator().renderer.grids(s)
    with pytest.raises((OptionError, RuntimeError), match="volume_tf"):
        s = _scene({"type": "raycast", "volume_tf": "{not json"}, volumes)
        s.integrator().renderer.grids(s)


@pytest.mark.parametrize("inner_exterior", [False, True], ids=["exterior none", "exterior the outer medium"])
def test_nested_media_follow_volpaths_rule(inner_exterior):
    # A sphere with its own medium inside a cube with another: the media overlap. volpath's medium is the
    # last crossed surface's interior (entering) or exterior (leaving): inside the sphere the sphere's
    # medium alone, and after leaving the sphere the sphere's exterior (none unless set to the cube's
    # medium), until the cube's far face. raycast walks the same rule, in both variants of the scene;
    # each variant rendered by raycast is told apart from the other's volpath image.
    def volumes(ext):
        outer = _volume((0.0, 0.0, 0.0), 0.7, seed=5, scale=1.0)
        outer["interior"]["id"] = "outer_med"
        inner = _volume((0.0, 0.0, 0.0), 0.35, shape="sphere", n=8, seed=6, scale=3.0)
        if ext:
            inner["exterior"] = {"type": "ref", "id": "outer_med"}
        return {"outer_med": outer["interior"], "outer": {**outer, "interior": {"type": "ref", "id": "outer_med"}},
                "inner": inner}

    vp_scene = _scene({"type": "volpath", "max_depth": 1}, volumes(inner_exterior))
    vp = render_batches(vp_scene, vp_scene.integrator(), batches=BATCHES, spp=SPP, seed0=100)
    integ = {"type": "raycast", "samples_per_voxel": 8.0, "termination": 0.0}
    rc_scene = _scene(integ, volumes(inner_exterior))
    rc = render_batches(rc_scene, rc_scene.integrator(), batches=4, spp=32, seed0=0)
    verdict, _ = agreement(rc, vp, alpha=0.001, floor=FLOOR)
    assert verdict.passed, str(verdict)
    other = _scene(integ, volumes(not inner_exterior))
    wrong = render_batches(other, other.integrator(), batches=4, spp=32, seed0=0)
    assert not agreement(wrong, vp, alpha=0.001, floor=FLOOR)[0].passed


def test_volume_tf_applies_to_a_single_volume_too():
    # one volume, its TF given by volume_tf instead of the integrator's: the image of that TF given directly
    window = {"tf": "window", "tf_lo": 0.5, "tf_hi": 0.9, "tf_color": "1 0.5 0.2", "tf_alpha": 0.5}
    base = {"type": "raycast", "tf": "window", "tf_lo": 0.1, "tf_hi": 0.3}
    by_volume = _scene({**base, "volume_tf": json.dumps({"left": window})}, {"left": _volume(**TWO["left"])})
    direct = _scene({"type": "raycast", **window}, {"left": _volume(**TWO["left"])})
    other = _scene(base, {"left": _volume(**TWO["left"])})
    imgs = [np.array(mi.render(s, spp=1, seed=0)) for s in (by_volume, direct, other)]
    assert np.array_equal(imgs[0], imgs[1]) and not np.array_equal(imgs[0], imgs[2])


def test_camera_inside_one_of_two_volumes_agrees_with_volpath():
    # The sensor names the left volume's medium: rays start inside it (then cross the gap and the right
    # one, or leave), as volpath starts them; starting outside instead is told apart.
    def volumes():
        v = {k: _volume(**TWO[k]) for k in TWO}
        v["left_med"] = v["left"].pop("interior")
        v["left_med"]["scale"] = 4.0
        v["left"]["interior"] = {"type": "ref", "id": "left_med"}
        return v

    def scene(integrator, inside=True):
        origin, target = [-0.7, -0.1, 0.05], [1.0, 0.2, 0.0]
        sensor = {"type": "perspective", "fov": 60,
                  "to_world": T().look_at(origin=origin, target=target, up=[0, 0, 1]),
                  "film": {"type": "hdrfilm", "width": RES, "height": RES, "rfilter": {"type": "box"}},
                  "sampler": {"type": "independent", "sample_count": 1}}
        if inside:
            sensor["medium"] = {"type": "ref", "id": "left_med"}
        return mi.load_dict({"type": "scene", "integrator": integrator, "sensor": sensor,
                             "env": {"type": "constant", "radiance": {"type": "rgb", "value": 1.0}}, **volumes()})

    vp_scene = scene({"type": "volpath", "max_depth": 1})
    vp = render_batches(vp_scene, vp_scene.integrator(), batches=BATCHES, spp=SPP, seed0=100)
    integ = {"type": "raycast", "samples_per_voxel": 8.0, "termination": 0.0}
    rc_scene = scene(integ)
    rc = render_batches(rc_scene, rc_scene.integrator(), batches=4, spp=32, seed0=0)
    verdict, _ = agreement(rc, vp, alpha=0.001, floor=FLOOR)
    assert verdict.passed, str(verdict)
    outside = scene(integ, inside=False)
    wrong = render_batches(outside, outside.integrator(), batches=4, spp=32, seed0=0)
    assert not agreement(wrong, vp, alpha=0.001, floor=FLOOR)[0].passed


# slow tier (session 35): all but [options0]; the default run keeps two volumes' skipping in [options0] (and with
# skip_gaps in tests/march/test_every_gap.py::test_two_volumes_with_several_gaps_kept), and each of back to front,
# pre, preintegrated and fixed point's skipping on one volume in tests/march/test_skip.py::test_skipping_changes_no_bit
@pytest.mark.parametrize("options", [{}] + [pytest.param(o, marks=pytest.mark.slow) for o in (
    {"compositing": "back_to_front"}, {"order": "pre"}, {"order": "preintegrated"}, {"accumulation_bits": 12})])
def test_skipping_changes_no_bit_with_two_volumes(options):
    # Each volume its own block flags (its own caches); zero slabs in both grids.
    import drjit as dr

    from rcq.io.scene import render

    volumes = {k: _volume(**{**v, "n": 24}) for k, v in TWO.items()}
    for v in volumes.values():
        data = np.array(v["interior"]["sigma_t"]["data"])
        data[:, :, :12] = 0.0
        v["interior"]["sigma_t"]["data"] = mi.TensorXf(data)
    integ = {"type": "raycast", "tf": "linear", "tf_points": "0 0 0 0 0; 0.1 0 0 0 0; 1 1 0.6 0.3 0.6",
             "termination": 0.0, **options}
    scene = _scene(integ, volumes)
    renderer = scene.integrator().renderer
    out = []
    for skip in (False, True):
        renderer.set_options(empty_space_skipping=skip)
        renderer.count_samples = True
        out.append((render(scene, seed=2), float(dr.sum(renderer.last_steps)[0])))
    assert all(p.skipper is not None for p in renderer.plans(scene))
    assert np.array_equal(out[0][0], out[1][0]) and out[1][1] < 0.9 * out[0][1]


def test_volume_tf_set_later_is_checked_too():
    scene = _scene({"type": "raycast", "tf": "window", "tf_lo": 0.2, "tf_hi": 0.8},
                   {k: _volume(**v) for k, v in TWO.items()})
    renderer = scene.integrator().renderer
    renderer.plans(scene)
    renderer.set_options(volume_tf=json.dumps({"nowhere": "a.json"}))
    with pytest.raises(OptionError, match="'volume_tf' names 'nowhere'"):
        renderer.plans(scene)


def test_gradients_with_several_volumes_are_refused():
    """A medium's sigma_t.data of several: its reverse mode since review167 (tests/test_review167.py), named by the
    volume's index (``sigma_t.data@i``); forward mode (the gradient plan) since review181: one plan per volume, the
    asked one's lookup attached (tests/test_review181.py; refused before); no parameter asked refused."""
    import drjit as dr

    scene = _scene({"type": "raycast"}, {k: _volume(**v) for k, v in TWO.items()})
    params = mi.traverse(scene)
    key = next(k for k in params.keys() if k.startswith("right") and k.endswith("sigma_t.data"))
    dr.enable_grad(params[key])
    params.update()
    R = scene.integrator().renderer
    inputs = R.gradient_inputs(scene)
    assert len(inputs) == 1 and next(iter(inputs)).startswith("sigma_t.data@")
    plans = R.gradient_plan(scene, inputs=inputs)
    right = [i for i, g in enumerate(R.grids(scene)) if g.shape_id == "right"]
    assert len(plans) == 2 and right == [int(next(iter(inputs)).split("@")[1])]
    with dr.resume_grad():
        assert [dr.grad_enabled(p.grid.lookup.array) for p in plans] == [i in right for i in range(2)]
    with pytest.raises(OptionError, match="several volumes"):
        R.gradient_plan(scene, inputs={})
