r"""A user's review of the explicit TF adjoint, the replay by cells, the forward's primal and ``skip_gaps``,
through ``mi.render`` as a Mitsuba user calls it (scenes the other gradient tests do not build: an
orthographic camera, the medium in a sphere, an environment map behind it, a rotated and scaled grid, two
sensors, the opacity AOV as the loss, several blobs along a ray).

Every gradient is of :math:`L = \sum w \cdot I` for a random ``w``, taken by ``dr.backward`` through
``mi.render(scene, params, seed_grad=SG)``. Mitsuba renders the gradient pass with its own seed
(``seed_grad``: other pixel offsets, so other camera rays than the primal image's), so a finite difference
must render its images with ``seed=SG`` to be a difference of the same function.

Tolerances, derived:

* explicit against the AD replay: both sum the same per-sample terms in a different order (the explicit
  path per TF segment in registers, AD by scatter-adds), each term within :math:`10\varepsilon` of its
  size (tests/test_gradients_tf_explicit.py). A float32 sum of n terms in any order is within
  :math:`(n-1)\varepsilon\sum|t|` of the exact one; for random-signed terms the error grows as
  :math:`\sqrt n\,\varepsilon\sum|t|`. Here an entry sums at most :math:`n \approx 256` rays
  :math:`\times` 60 samples :math:`\approx 1.5\cdot 10^4` terms: :math:`\sqrt n\,\varepsilon \approx
  7\cdot 10^{-6}`; with :math:`\sum|t|` up to a few times the largest entry, 3e-5 of the largest
  gradient entry (measured: at most 2e-6). Dropping one of the adjoint's partials
  (``tf_explicit_drop``) moves it by more than 1e-2 (the can-fail).
* against central differences of the image, :math:`h = 10^{-3}` on entries at least 2h inside [0, 1]:
  the truncation :math:`h^2 f'''/6` is below 1e-6 relatively for these smooth images; the float32 image sum
  of about 768 pixels of size 1 rounds by :math:`\sqrt{768}\,\varepsilon \approx 2\cdot 10^{-6}` in
  absolute, divided by :math:`2h`: 1e-3 absolute, i.e. below 1e-3 of gradients of size 1 and more
  (measured: 2e-5 to 2e-4). Early termination is off there: a change of h moves rays across the
  termination threshold, a jump that the pathwise derivative does not see.
"""

from __future__ import annotations

import re

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from rcq.march.skip import Skipper
from tests.conftest import grid_scene

SG = 7  # the gradient pass's seed (mi.render's seed_grad); finite differences render with seed=SG
COLOR, ALPHA = "integrator.tf_points_color", "integrator.tf_points_alpha"
PTS = "0.1 0.1 0.2 0.9 0.05; 0.35 0.9 0.4 0.1 0.5; 0.5 0.8 0.7 0.6 0.6; 0.9 0.6 0.9 0.2 0.7"
# the hard points: opacity exactly 0 and 1, colour exactly 0 and 1
PTS_HARD = ("0.1 0.1 0.2 0.9 0; 0.35 0.9 0.4 0.1 0.5; 0.5 1 1 1 1; 0.6 0.3 0.8 0.5 1; 0.7 0 0.8 0.5 0.25; "
            "0.9 1 0.9 0.2 0.9")
SUN = {"type": "directional", "direction": [0.3, -0.5, -1.0], "irradiance": {"type": "rgb", "value": [1.5, 1.4, 1.2]}}
E_VS_AD = 3e-5
FD_TOL = 1e-3


def _film(res, rfilter, spp):
    return {"film": {"type": "hdrfilm", "width": res[0], "height": res[1], "rfilter": {"type": rfilter}},
            "sampler": {"type": "independent", "sample_count": spp}}


def _persp(res=(16, 16), rfilter="box", spp=1, origin=(0.5, 0.8, 4.5)):
    return {"type": "perspective", "fov": 40, **_film(res, rfilter, spp),
            "to_world": mi.ScalarTransform4f().look_at(origin=list(origin), target=[0, 0, 0], up=[0, 1, 0])}


def _ortho(res=(16, 16)):
    return {"type": "orthographic", **_film(res, "box", 1),
            "to_world": mi.ScalarTransform4f().look_at(origin=[0.3, 0.2, 5], target=[0, 0, 0], up=[0, 1, 0])
            @ mi.ScalarTransform4f().scale([1.2, 1.2, 1])}


def _blob(n=12, seed=1):
    """A smooth blob on a faint random floor (values in [0, 0.95])."""
    z, y, x = np.mgrid[0:n, 0:n, 0:n] / (n - 1)
    v = 0.9 * np.exp(-((x - .5) ** 2 + (y - .5) ** 2 + (z - .5) ** 2) / 0.08)
    return (v + 0.05 * np.random.default_rng(seed).uniform(size=x.shape)).astype(np.float32)


def _blobs(n=24):
    """Six small blobs on zeros (24^3): a ray along an axis crosses up to three, so several gaps."""
    z, y, x = np.mgrid[0:n, 0:n, 0:n] / (n - 1)
    m = np.zeros((n, n, n))
    for c in [(.15, .5, .5), (.5, .5, .5), (.85, .5, .5), (.15, .15, .85), (.85, .85, .15), (.5, .15, .85)]:
        m += 0.9 * np.exp(-((z - c[0]) ** 2 + (y - c[1]) ** 2 + (x - c[2]) ** 2) / 0.004)
    return np.where(m < 0.12, 0, m).astype(np.float32)


def _scene(data, integrator, sensor=None, *, env="constant", sun=False, to_world=None, shape="cube",
           sensor2=None, grid=None, sensor_medium=False):
    d = grid_scene(data, integrator={"type": "raycast", **integrator}, sensor=sensor or _persp(),
                   env=[0.5, 0.7, 1.0] if env == "constant" else None, to_world=to_world)
    if env == "envmap":
        img = np.random.default_rng(3).uniform(0.2, 1, (8, 16, 3)).astype(np.float32)
        d["env"] = {"type": "envmap", "bitmap": mi.Bitmap(img)}
    if sun:
        d["sun"] = SUN
    if shape != "cube":
        cube = d.pop("cube")
        cube["type"] = shape
        d[shape] = cube
    d["cube" if shape == "cube" else shape]["interior"]["sigma_t"].update(grid or {})
    if sensor2 is not None:
        d["sensor2"] = sensor2
    if sensor_medium:  # the camera is in the medium (volpath's rule: the sensor names it; test_review44)
        key = "cube" if shape == "cube" else shape
        d = {"med": d[key].pop("interior"), **d}
        d[key]["interior"] = {"type": "ref", "id": "med"}
        d["sensor"]["medium"] = {"type": "ref", "id": "med"}
    return d


def _image(scene, seed, spp=1, sensor=0):
    with dr.suspend_grad():
        return np.array(mi.render(scene, seed=seed, spp=spp, sensor=sensor), dtype=np.float64)


def _weights(d, spp=1, sensor=0, channel=None):
    img = _image(mi.load_dict(d), 0, spp, sensor)
    w = np.random.default_rng(11).uniform(-1, 1, img.shape)
    if channel is not None:
        w[..., [c for c in range(img.shape[-1]) if c != channel]] = 0.0
    return w


def _grad(d, keys, w, *, spp=1, sensor=0, scene=None, **renderer):
    scene = scene or mi.load_dict(d)
    R = scene.integrator().renderer
    for name, value in renderer.items():
        setattr(R, name, value)
    params = mi.traverse(scene)
    for k in keys:
        dr.enable_grad(params[k])
    params.update()
    img = mi.render(scene, params=params, seed=0, seed_grad=SG, spp=spp, spp_grad=spp, sensor=sensor)
    dr.backward(dr.sum(mi.TensorXf(w) * img))
    out = np.concatenate([np.array(dr.grad(params[k]), dtype=np.float64).ravel() for k in keys])
    for k in keys:
        dr.set_grad(params[k], 0.0)
    return out


def _fd(d, keys, w, entries, h=1e-3, spp=1, sensor=0):
    """Central differences of sum(w * image) in the flat entries of the concatenated keys (images at
    seed=SG: the gradient pass's camera rays)."""
    out = []
    for j in entries:
        sums = []
        for s in (1.0, -1.0):
            scene = mi.load_dict(d)
            params = mi.traverse(scene)
            off = 0
            for k in keys:
                arr = np.array(params[k], dtype=np.float64)
                if off <= j < off + arr.size:
                    flat = arr.ravel().copy()
                    flat[j - off] += s * h
                    params[k] = type(params[k])(flat.reshape(arr.shape).astype(np.float32))
                off += arr.size
            params.update()
            sums.append(float(np.sum(w * _image(scene, SG, spp, sensor))))
        out.append((sums[0] - sums[1]) / (2 * h))
    return np.array(out)


def _rel(a, b):
    return float(np.abs(a - b).max() / np.abs(b).max())


# name: (data, integrator options, scene keywords, render keywords (spp, sensor), loss channel)
CASES = {
    "orthographic (one ray direction)": (_blob, {}, {"sensor": _ortho()}, {}, None),
    "spp 4, gaussian filter": (_blob, {}, {"sensor": _persp(rfilter="gaussian", spp=4)}, {"spp": 4}, None),
    "opacity AOV alone as the loss": (_blob, {"opacity_aov": True}, {}, {}, 3),
    "envmap behind, sphere shape": (_blob, {}, {"env": "envmap", "shape": "sphere"}, {}, None),
    "rotated and scaled grid": (_blob, {}, {"to_world": mi.ScalarTransform4f().rotate([0.3, 1, 0.2], 35)
                                            .scale([1.2, 0.7, 0.9])}, {}, None),
    "second sensor": (_blob, {}, {"sensor2": _persp((12, 10), origin=(-3, 1, 3))}, {"sensor": 1}, None),
    "camera inside the medium": (_blob, {}, {"sensor": _persp(origin=(0.1, 0.05, 0.3)), "sensor_medium": True},
                                 {}, None),
    "skip_gaps 3, six blobs": (_blobs, {"skip_gaps": 3}, {"sensor": _persp((24, 24), origin=(4.5, 0.3, 0.2))},
                               {}, None),
    "pre, trilinear": (_blob, {"order": "pre"}, {}, {}, None),
}


# slow tier (session 34): [pre, trilinear]; the default run keeps pre-classification's TF and data gradients through
# mi.render (the explicit adjoint, its default) against the float64 twin's central differences in
# tests/test_review103.py::test_tf_and_data_gradients_match_central_differences_of_the_twin[near-opaque-pre-trilinear]
# and [terminated after one segment-pre-trilinear]
# slow tier (session 37): [rotated and scaled grid]; the default run keeps a TF's gradient through mi.render on a
# rotated grid against central differences (and forward mode) in
# tests/test_review105.py::test_forward_reverse_and_central_differences_agree[sphere-post-alpha] (its grid turned
# and scaled inside the sphere)
@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow)
                                  if n in ("pre, trilinear", "rotated and scaled grid") else n for n in CASES])
def test_tf_gradient_through_mi_render_explicit_against_ad_and_differences(name):
    make, opts, kw, render, channel = CASES[name]
    d = _scene(make(), {"tf": "linear", "tf_points": PTS, "termination": 0.0, **opts}, **kw)
    keys = [COLOR, ALPHA]
    w = _weights(d, channel=channel, **render)
    explicit = _grad(d, keys, w, **render)
    ad = _grad(d, keys, w, tf_explicit=False, **render)
    err = _rel(explicit, ad)
    # entries whose value stays inside [0, 1] under +-h and whose gradient is not negligible
    values = np.concatenate([np.array(mi.traverse(mi.load_dict(d))[k], dtype=np.float64).ravel() for k in keys])
    entries = np.flatnonzero((values > 2e-3) & (values < 1 - 2e-3) & (np.abs(ad) > 0.05 * np.abs(ad).max()))
    entries = entries[np.linspace(0, len(entries) - 1, min(4, len(entries))).astype(int)]
    fd = _fd(d, keys, w, entries, **render)
    fd_err = float(np.abs(explicit[entries] - fd).max() / np.abs(fd).max())
    print(f"{name}: explicit vs AD {err:.1e}, vs central differences {fd_err:.1e}")
    assert np.abs(ad).max() > 0.1  # the loss sees the TF
    assert err < E_VS_AD
    assert fd_err < FD_TOL
    # the can-fail: the explicit adjoint without the opacity's partial of the segment's left end
    wrong = _grad(d, keys, w, tf_explicit_drop=3, **render)
    assert _rel(wrong, ad) > 1e-2


# slow tier (session 34): [phong] and [aov]; the default run keeps the forward image the same bits at every skip_gaps,
# the lazy walk, without skipping and with tf_explicit off under each rule of empty blocks (rcq.march.skip.empty_blocks:
# the TF's on the data's range in [post], the pre-classified opacity in [pre], the extinction in [physical]); Phong
# shading and the opacity AOV change what a sample adds, not which blocks are empty
@pytest.mark.parametrize("opts", [{}, pytest.param({"shading": "phong"}, marks=pytest.mark.slow), {"order": "pre"},
                                  pytest.param({"opacity_aov": True}, marks=pytest.mark.slow), None],
                         ids=["post", "phong", "pre", "aov", "physical"])
def test_forward_images_do_not_depend_on_skip_gaps_the_lazy_walk_or_tf_explicit(opts):
    """The forward image is the same bits with skip_gaps 1, 3 and 8, with the lazy walk of every gap
    (Skipper.every_gap), without skipping, and with the gradient's switch tf_explicit off (the forward
    must not read it); along two axes of the six blobs (rays crossing up to three of them)."""
    data = _blobs()
    integrator = {} if opts is None else {"tf": "linear", "tf_points": PTS_HARD, **opts}
    for origin in ((0.3, 0.2, 4.5), (4.5, 0.3, 0.2)):
        images = {}
        for label, extra, every, explicit in (("1", {"skip_gaps": 1}, False, True),
                                              ("3", {"skip_gaps": 3}, False, True),
                                              ("8", {"skip_gaps": 8}, False, True), ("lazy", {}, True, True),
                                              ("lazy 3", {"skip_gaps": 3}, True, True),
                                              ("off", {"empty_space_skipping": False}, False, True),
                                              ("AD", {}, False, False)):
            scene = mi.load_dict(_scene(data, {**integrator, **extra}, _persp((24, 24), origin=origin), sun=True))
            scene.integrator().renderer.tf_explicit = explicit
            old, Skipper.every_gap = Skipper.every_gap, every
            try:
                images[label] = _image(scene, 0)
            finally:
                Skipper.every_gap = old
        assert np.abs(images["1"]).max() > 0.1
        for label, img in images.items():
            assert np.array_equal(img, images["1"]), label


def _changed(params, keys):
    """A new set of parameter values (what an optimiser step does)."""
    if COLOR in keys:
        params[ALPHA] = mi.Float(np.clip(np.array(params[ALPHA]) * 0.9 + 0.05, 0, 1).astype(np.float32))
        params[COLOR] = mi.Color3f(np.clip(np.array(params[COLOR])[::-1] * 0.8 + 0.1, 0, 1).astype(np.float32))
    else:
        key = keys[0]
        params[key] = mi.TensorXf((np.array(params[key]) * 0.7 + 0.1).astype(np.float32))
    params.update()


# slow tier (session 36): [pre], [phong] and [TF data]; the default run keeps the second iteration's gradient equal to a
# fresh scene's (kernels reused, nothing leaked) for the TF's arrays in [post] and the grid's data in [physical data]
@pytest.mark.parametrize("opts, keys", [
    ({"tf": "linear", "tf_points": PTS_HARD}, [COLOR, ALPHA]),
    pytest.param({"tf": "linear", "tf_points": PTS_HARD, "order": "pre"}, [COLOR, ALPHA], marks=pytest.mark.slow),
    pytest.param({"tf": "linear", "tf_points": PTS_HARD, "shading": "phong"}, [COLOR, ALPHA, "integrator.diffuse"],
                 marks=pytest.mark.slow),
    ({}, ["cube.interior_medium.sigma_t.data"]),
    pytest.param({"tf": "linear", "tf_points": PTS_HARD}, ["cube.interior_medium.sigma_t.data"],
                 marks=pytest.mark.slow),
], ids=["post", "pre", "phong", "physical data", "TF data"])
def test_iterations_reuse_kernels_without_leaking_gradients(opts, keys):
    """An optimisation loop: render + backward, params.update() with new values, again. The second
    iteration's gradient equals a fresh scene's with those values (the kernels and caches reused, nothing
    left over from the first); up to the run-to-run order of LLVM's threaded scatter-adds (measured 5e-7)."""
    data = _blob() * (3.0 if not opts else 1.0)
    d = _scene(data, opts, sun=True)
    w = _weights(d)
    scene = mi.load_dict(d)
    first = _grad(d, keys, w, scene=scene)
    _changed(mi.traverse(scene), keys)
    second = _grad(d, keys, w, scene=scene)
    fresh_scene = mi.load_dict(d)
    _changed(mi.traverse(fresh_scene), keys)
    fresh = _grad(d, keys, w, scene=fresh_scene)
    assert _rel(second, first) > 1e-2  # the update reached the gradient
    assert _rel(second, fresh) < 1e-5


# slow tier (session 36): [mirror] and [nearest]; the default run keeps the fall-back to the AD replay off the by-cells
# path (equal to by_cells off, and the image's derivative by central differences) in [repeat]
@pytest.mark.parametrize("grid", [{"wrap_mode": "repeat"},
                                  pytest.param({"wrap_mode": "mirror"}, marks=pytest.mark.slow),
                                  pytest.param({"filter_type": "nearest"}, marks=pytest.mark.slow)],
                         ids=["repeat", "mirror", "nearest"])
def test_physical_data_gradient_off_the_by_cells_path_falls_back_to_ad(grid):
    """The replay by cells reads clamped trilinear cells; another wrap mode or a nearest lookup must take
    the AD replay (by_cells off gives it, up to the run-to-run order of LLVM's threaded scatter-adds:
    measured 0 or 2e-7; the by-cells sums differ from AD's by 1e-7 to 5e-7 where they apply) and still be
    the image's derivative."""
    key = "cube.interior_medium.sigma_t.data"
    d = _scene(_blob() * 3.0, {}, grid=grid)
    w = _weights(d)
    g = _grad(d, [key], w)
    ad = _grad(d, [key], w, by_cells=False)
    assert _rel(g, ad) < 1e-5
    entries = np.argsort(-np.abs(g))[:3]
    fd = _fd(d, [key], w, entries, h=1e-2)
    assert np.abs(g[entries] - fd).max() < 1e-3 * np.abs(fd).max()


def test_tf_arrays_out_of_range_through_traverse_are_refused_and_reverted():
    """Colours and opacities set outside [0, 1] through mi.traverse: refused naming the control point and
    the channel, and the parameters show the values in force again."""
    from rcq.errors import OptionError

    scene = mi.load_dict(_scene(_blob(), {"tf": "linear", "tf_points": PTS}))
    params = mi.traverse(scene)
    before = np.array(params[ALPHA])
    params[ALPHA] = mi.Float(np.array([0.05, 1.2, 0.6, 0.7], np.float32))
    with pytest.raises(OptionError, match=r"control point 2 .*alpha must lie in \[0, 1\] \(got 1.2\)"):
        params.update()
    assert np.array_equal(np.array(params[ALPHA]), before)
    c = np.array(params[COLOR])
    c[1, 0] = -0.5
    params[COLOR] = mi.Color3f(c.astype(np.float32))
    with pytest.raises(OptionError, match=r"control point 1 .*g must lie in \[0, 1\]"):
        params.update()


def test_an_assignment_not_yet_updated_survives_a_second_traverse():
    """``params[k] = v``, then ``mi.traverse(scene)`` again before ``params.update()``: a native Mitsuba
    object keeps the assigned value (the environment's radiance here), and so must the integrator's
    traversed TF arrays; the update then applies it. Before the fix the second traversal wrote the options
    in force back into the shared objects and the assignment was lost silently. An option changed by
    set_options in between still shows in the traversed values."""
    scene = mi.load_dict(_scene(_blob(8), {"tf": "linear", "tf_points": PTS}))
    first = mi.traverse(scene)
    new_alpha = np.array([0.0, 0.4, 0.65, 0.75], np.float32)
    first[ALPHA] = mi.Float(new_alpha)
    first["env.radiance.value"] = mi.Color3f(0.1, 0.2, 0.3)
    second = mi.traverse(scene)
    assert np.allclose(np.array(second["env.radiance.value"]).ravel(), [0.1, 0.2, 0.3])  # Mitsuba's own
    assert np.array_equal(np.array(second[ALPHA]), new_alpha)
    first.update()
    assert np.array_equal(scene.integrator().options.tf.points[:, 4], new_alpha.astype(np.float64))
    scene.integrator().set_options(termination=0.25)
    assert np.isclose(float(mi.traverse(scene)["integrator.termination"][0]), 0.25)


def _floor_obj():
    """A square below the volume, as a mesh (its vertex positions are traversed)."""
    import os
    import tempfile

    path = os.path.join(tempfile.mkdtemp(), "floor.obj")
    with open(path, "w", encoding="utf-8") as f:
        f.write("v -4 -4 -3\nv 4 -4 -3\nv 4 4 -3\nv -4 4 -3\nf 1 2 3\nf 1 3 4\n")
    return path


# slow tier (session 36): three of the six; the default run keeps the refusal naming each key in
# [backward-cube.interior_medium.albedo.value.value], [backward-integrator.tf_points_value] and, in forward mode,
# [forward-env.radiance.value]
@pytest.mark.parametrize("mode, key", [
    pytest.param(m, k, id=f"{m}-{k}", marks=() if (m, k) in (
        ("backward", "integrator.tf_points_value"), ("backward", "cube.interior_medium.albedo.value.value"),
        ("forward", "env.radiance.value")) else pytest.mark.slow)
    for m in ("backward", "forward")
    for k in ("env.radiance.value", "cube.interior_medium.albedo.value.value", "integrator.tf_points_value")])
def test_a_gradient_raycast_does_not_take_is_refused_not_zero(monkeypatch, key, mode):
    """The environment's radiance is seen through the volume, the albedo scatters (single scattering)
    and the control points' positions move the TF: the image depends on each, but raycast does not
    differentiate them. Asked with the TF's opacities, their gradient was 0 silently (the opacities' one
    right); now an OptionError names the key and what is differentiable. A shape without a medium is not
    drawn: a gradient on it is allowed (it is 0 indeed)."""
    # (review272: raycast draws opaque surfaces now, surfaces="lit", and refuses a gradient where the camera sees
    # one; this test is of the floor it does not draw: the code before, DRAW_SURFACES off)
    monkeypatch.setattr("rcq.march.surfaces.DRAW_SURFACES", False)
    from rcq.errors import OptionError

    d = _scene(_blob(8), {"tf": "linear", "tf_points": PTS}, sun=True)
    d["floor"] = {"type": "obj", "filename": _floor_obj(), "bsdf": {"type": "diffuse"}}
    scene = mi.load_dict(d)
    params = mi.traverse(scene)
    dr.enable_grad(params[ALPHA])
    dr.enable_grad(params["floor.vertex_positions"])
    dr.enable_grad(params["floor.bsdf.reflectance.value"])
    params.update()
    img = mi.render(scene, params=params, seed=0, seed_grad=SG)
    dr.backward(dr.sum(img))  # the floor allowed
    assert np.abs(np.array(dr.grad(params[ALPHA]))).max() > 0.1
    dr.enable_grad(params[key])
    params.update()
    if mode == "forward":
        dr.set_grad(params[ALPHA], 1.0)
    # refused at mi.render(scene, params), before the forward render (tests/test_review35.py), in both modes
    with pytest.raises(RuntimeError) as info:
        mi.render(scene, params=params, seed=0, seed_grad=SG)
    cause = info.value
    while cause.__cause__ is not None or cause.__context__ is not None:
        cause = cause.__cause__ or cause.__context__
    assert isinstance(cause, OptionError), cause
    assert re.search(rf"gradients are enabled on '{key}'.*integrator.tf_points_alpha", str(cause)), cause
    # the parts of the API that take the parameters themselves refuse them as before
    with pytest.raises(OptionError, match=rf"gradients are enabled on '{key}'"):
        scene.integrator().render_forward(scene, params)
