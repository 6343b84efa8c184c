r"""review107: four behaviour items earlier sessions found and left.

1. The derivative of an image whose parameters changed after ``mi.render`` warns. A user renders, changes a TF
   opacity or the grid's data through ``params.update()``, then calls ``dr.backward`` of the first image::

       img = mi.render(scene, params)
       params["integrator.tf_points_alpha"] = new_alpha; params.update()
       dr.backward(loss(img))

   The kept state's key (review71) no longer matches and raycast marches the image again at the *new* values: the
   gradient of an image never rendered. Mitsuba's own integrators do the same, silently: its render op
   (``mitsuba/python/util.py``, ``_RenderOp.backward``) calls ``integrator.render_backward(scene, params, ...)`` at
   the backward, and ``prb``'s ``render_backward`` (``ad/integrators/common.py``, ``RBIntegrator``) runs its
   primal pass then, at the scene's state then; nothing is compared. The gradient stays as Mitsuba takes it
   (review71's tests of it pass unchanged), but it now warns, as review95's moved sensor does: the render notes
   what the image depends on (each volume's sigma_t, scale, albedo and phase g where they scatter, its shape's
   box; every raycast option and the TF as built; the environment's values, and the lights' where shading or
   single scattering takes them) and its derivative names what changed. review95 held that such a warning would
   fire for values the image does not depend on (a second sensor, shapes without a medium): it compares the
   render's SceneParameters no more, only those, so a value the image does not take changes silently.
2. ``rcq render`` with volpath follows volpath's own ``hide_emitters`` for its far_clip / near_clip warning.
3. ``rcq sweep`` over values that are the same settings by other names (two TF files of the same contents) says so
   (``same_settings``), not "no effect".
4. The null-collision estimate of ``rcq compare`` / ``rcq render`` follows the rays' pieces inside the medium's
   shape, as volpath's tracking does, measured against volpath's own count.
"""

from __future__ import annotations

import json
import warnings

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from rcq import cli
from tests.test_review71 import KEYS, SEED, TF, _scene, _weights

DATA = KEYS["data"]
ALPHA = KEYS["alpha"]
NEW_ALPHA = [0.1, 0.6, 0.3, 0.8]  # the TF's 4 opacities were 0.05, 0.5, 0.25, 0.9 (review71's PTS)


def _ours(records):
    return [r for r in records if "changed between mi.render and the" in str(r.message)
            and "raycast: '" in str(r.message) and "its own sensor object" not in str(r.message)]


def _attached(scene, keys=(DATA,)):
    params = mi.traverse(scene)
    for k in keys:
        dr.enable_grad(params[k])
    params.update()
    return params


def _grad(params, key=DATA):
    g = np.array(dr.grad(params[key]), dtype=np.float64)
    dr.set_grad(params[key], 0)
    return g


def _set_alpha(params):
    params[ALPHA] = mi.Float(NEW_ALPHA)
    params.update()


def _set_data(params):
    new = mi.TensorXf(np.asarray(params[DATA]) * 0.7 + 0.1)
    dr.enable_grad(new)  # as an optimiser's step leaves it
    params[DATA] = new
    params.update()


@pytest.mark.parametrize("change,key", [(_set_alpha, ALPHA), (_set_data, "cube.interior_medium.sigma_t")],
                         ids=["tf opacity", "grid data"])
def test_a_parameter_changed_before_the_backward_warns_and_keeps_mitsubas_gradient(one_thread, change, key):
    """The user's steps above on review71's pre-classified TF scene (data gradient, seed 5): the TF's opacities
    changed to 0.1, 0.6, 0.3, 0.8, or the data to 0.7 x data + 0.1, between the render and ``dr.backward``.
    Before: no word, and the gradient, render_backward's at the new values (to 1e-6), is 0.094 (opacity) or 0.62
    (data) of its largest entry off the gradient of the image rendered (measured). Now: the same gradient and one
    UserWarning naming the changed key and the fix, pointed at the dr.backward line."""
    scene = _scene({**TF, "order": "pre"})
    params = _attached(scene)
    w = _weights()
    img = mi.render(scene, params, seed=SEED)
    rendered_scene = _scene({**TF, "order": "pre"})  # the image's own gradient: the values it was rendered at
    rendered_params = _attached(rendered_scene)
    rendered_scene.integrator().render_backward(rendered_scene, rendered_params, w, rendered_scene.sensors()[0],
                                                seed=SEED)
    rendered = _grad(rendered_params)
    change(params)
    with pytest.warns(UserWarning) as records:
        dr.backward(dr.sum(img * w, axis=None))
    got = _grad(params)
    ours = _ours(records)
    assert len(ours) == 1, [str(r.message) for r in records]
    text = str(ours[0].message)
    assert f"'{key}' changed between mi.render and the backward pass (dr.backward)" in text
    assert "the gradient is taken at the current values" in text and "call dr.backward on each image" in text
    assert ours[0].filename == __file__
    scene.integrator().render_backward(scene, params, w, scene.sensors()[0], seed=SEED)
    at_new = _grad(params)
    assert np.abs(got - at_new).max() <= 1e-6 * np.abs(at_new).max()
    assert np.abs(got - rendered).max() > 0.02 * np.abs(rendered).max()  # not the rendered image's gradient


def test_forward_mode_of_a_changed_tf_warns(one_thread):
    """``img = mi.render(scene, params)``, the TF's opacities changed (params.update()), ``dr.forward(params[DATA])``:
    one warning naming the forward-mode derivative and 'integrator.tf_points_alpha'; without the change none
    (warnings as errors). (New data assigned is no case here: ``dr.forward`` of the new data array does not reach
    the image, rendered from the old one: its derivative is 0 and no derivative of raycast's runs.)"""
    for change in (False, True):
        scene = _scene({**TF, "order": "pre"})
        params = _attached(scene)
        img = mi.render(scene, params, seed=SEED)
        if change:
            _set_alpha(params)
            with pytest.warns(UserWarning, match=r"'integrator.tf_points_alpha' changed between mi.render and "
                                                 r"the forward-mode derivative"):
                dr.forward(params[DATA])
        else:
            with warnings.catch_warnings():
                warnings.simplefilter("error")
                # (review288: the termination warning is not this test's; its scenes keep termination=1e-3)
                warnings.filterwarnings("ignore", message="raycast: a gradient with termination")
                dr.forward(params[DATA])
        assert np.abs(np.array(dr.grad(img))).max() > 0


def _change_sun(scene):
    p = mi.traverse(scene)
    p["sun.irradiance.value"] = mi.Color3f(0.5, 2.0, 1.0)
    p.update()


def test_a_light_the_image_takes_warns_one_it_does_not_take_does_not(one_thread):
    """The sun's irradiance changed through another ``mi.traverse(scene)`` between the render and the backward:
    with Phong shading it lights the image (review83: the gradient 0.61 of its largest entry off): the warning
    names 'sun.irradiance.value'. Unshaded (shading 'none', a TF's emission and absorption only) the sun is not in
    the image: no warning (warnings as errors)."""
    scene = _scene({**TF, "shading": "phong"}, light=True)
    params = _attached(scene)
    img = mi.render(scene, params, seed=SEED)
    _change_sun(scene)
    with pytest.warns(UserWarning, match=r"'sun.irradiance.value' changed between mi.render"):
        dr.backward(dr.sum(img * _weights(), axis=None))

    scene = _scene(TF, light=True)
    params = _attached(scene)
    img = mi.render(scene, params, seed=SEED)
    _change_sun(scene)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # (review288: the termination warning is not this test's; its scenes keep termination=1e-3)
        warnings.filterwarnings("ignore", message="raycast: a gradient with termination")
        dr.backward(dr.sum(img * _weights(), axis=None))
    assert np.abs(_grad(params)).max() > 0


def test_what_the_image_does_not_depend_on_or_the_same_numbers_do_not_warn(one_thread):
    """No false warnings (none of ours recorded), each with a SceneParameters changed between the render and the
    backward: an unchanged ``params.update()``; the data set again to its very numbers (a new JIT variable); the
    second sensor's field of view (40 -> 50: another view than the one rendered); the medium's albedo in TF mode
    (0 -> 0.5: a TF classifies, the albedo scatters in physical mode alone). These passed before the fix too:
    they guard the warning's reach."""
    scene = _scene(TF, two_sensors=True)
    params = _attached(scene)
    assert "cube.interior_medium.albedo.value.value" in params and "cam2.x_fov" in params
    for change in ("update", "same numbers", "second sensor", "albedo"):
        img = mi.render(scene, params, seed=SEED)
        # (recorded, not errors: the scene's own warning that its scale, 2, has no effect under a TF comes again
        # where the data is read again)
        with warnings.catch_warnings(record=True) as records:
            warnings.simplefilter("always")
            if change == "same numbers":
                again = mi.TensorXf(np.asarray(params[DATA]))
                dr.enable_grad(again)
                params[DATA] = again
            elif change == "second sensor":
                params["cam2.x_fov"] = 50.0
            elif change == "albedo":
                params["cube.interior_medium.albedo.value.value"] = 0.5
            params.update()
            dr.backward(dr.sum(img * _weights(), axis=None))
        assert not [str(r.message) for r in records if "between mi.render" in str(r.message)], change
        assert np.abs(_grad(params)).max() > 0


def test_a_tf_option_changed_by_set_options_is_named(one_thread):
    """``set_options(samples_per_voxel=1.5)`` between the render and the backward (review71's 'set_options'
    change): the warning names 'integrator.samples_per_voxel' (and no other key)."""
    scene = _scene(TF)
    params = _attached(scene)
    img = mi.render(scene, params, seed=SEED)
    scene.integrator().set_options(samples_per_voxel=1.5)
    with pytest.warns(UserWarning) as records:
        dr.backward(dr.sum(img * _weights(), axis=None))
    ours = _ours(records)
    assert len(ours) == 1 and str(ours[0].message).startswith(
        "raycast: 'integrator.samples_per_voxel' changed between"), [str(r.message) for r in records]


# 2. rcq render with volpath follows volpath's own hide_emitters for the clip warning

FOG = """<scene version="3.0.0">
    <default name="integrator" value="raycast"/>
    <default name="hide" value="true"/>
    <default name="far" value="1"/>
    <integrator type="$integrator"><boolean name="hide_emitters" value="$hide"/></integrator>
    <medium type="homogeneous" id="fog"><float name="sigma_t" value="1"/><float name="albedo" value="0"/></medium>
    <sensor type="perspective">
        <float name="fov" value="30"/><float name="far_clip" value="$far"/><ref id="fog" name="medium"/>
        <transform name="to_world"><lookat origin="0, 0, 0.5" target="0, 0, 0" up="0, 1, 0"/></transform>
        <film type="hdrfilm"><integer name="width" value="4"/><integer name="height" value="4"/></film>
    </sensor>
    <emitter type="constant"/>
    <shape type="cube"><bsdf type="null"/><ref id="fog" name="interior"/></shape>
</scene>"""


def test_rcq_render_with_volpath_follows_its_hide_emitters_for_the_far_clip_warning(tmp_path, capsys):
    """review88's fog scene (the camera in a unit-extinction cube at z = 0.5, far_clip 1, the far face 1.5 away, a
    constant sky of 1), its integrator ``$integrator`` given ``hide_emitters`` ``$hide``. ``rcq render fog.xml -D
    integrator=volpath`` (hide_emitters true): before, 'volpath: ... its far_clip (1) ends camera rays inside it'
    was printed, from a check that did not look at volpath's hide_emitters, although volpath hides the sky those
    rays would show: its image is 0 in every pixel at far_clip 1 and at 3 (past the cube's far corner, 2.06) alike
    (asserted), so the clip loses nothing; raycast's own check (hide_emitters true) said nothing. Now neither says
    it; with hide_emitters false both do, as before (volpath's image at far_clip 3: exp(-1.5) x 1 = 0.22 in the
    centre, black at 1)."""
    xml = tmp_path / "fog.xml"
    xml.write_text(FOG, encoding="utf-8")
    said = {}
    for integrator in ("volpath", "raycast"):
        for hide in ("true", "false"):
            out = tmp_path / f"{integrator}_{hide}.exr"
            assert cli.main(["render", str(xml), "-D", f"integrator={integrator}", "-D", f"hide={hide}",
                             "--spp", "4", "-o", str(out)]) == 0
            said[integrator, hide] = "far_clip (1) ends camera rays inside it" in capsys.readouterr().err
    assert said == {("volpath", "true"): False, ("raycast", "true"): False,
                    ("volpath", "false"): True, ("raycast", "false"): True}, said
    # volpath hiding the emitters: black whether the clip ends the rays in the fog or not
    for far in ("1", "3"):
        scene = mi.load_file(str(xml), integrator="volpath", hide="true", far=far)
        assert np.abs(np.array(mi.render(scene, spp=16))).max() == 0.0
    shown = np.array(mi.render(mi.load_file(str(xml), integrator="volpath", hide="false", far="3"), spp=64))
    assert abs(float(shown[1:3, 1:3, 0].mean()) - np.exp(-1.5)) < 0.05


# 3. rcq sweep over TF files of the same contents says so, not "no effect"

TF_A = '{"type": "linear", "points": [[0, 0, 0, 0, 0], [0.3, 0.2, 0.5, 0.9, 0.05], [1, 1, 1, 1, 0.9]]}'
TF_C = '{"type": "linear", "points": [[0, 0, 0, 0, 0], [0.3, 0.9, 0.2, 0.1, 0.3], [1, 1, 1, 1, 0.9]]}'


def _sweep(args, capsys):
    rc = cli.main(args)
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def test_a_sweep_of_two_tf_files_of_the_same_contents_says_so(tmp_path, monkeypatch, capsys):
    """``rcq sweep demo -D res=8 -D spp=1 --param tf=a.json,b.json -o sw``, b.json a copy of a.json. Before:
    "note: --param tf: its 2 values gave the same image, bit for bit; it has no effect on this scene's renders"
    and ``no_effect`` in results.json: misleading, tf has every effect, the two values differ by name only. Now:
    the note says the 2 values (a.json, b.json) are files of the same transfer function, the images the same as
    they should be, under ``same_settings`` in results.json (no ``no_effect``); a resumed sweep (both images
    kept) says it again; a.json against c.json (another TF) gives no note (their images differ)."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "a.json").write_text(TF_A, encoding="utf-8")
    (tmp_path / "b.json").write_text(TF_A, encoding="utf-8")
    (tmp_path / "c.json").write_text(TF_C, encoding="utf-8")
    small = ["-D", "res=8", "-D", "spp=1", "-o", "sw"]
    for run in ("fresh", "resumed"):
        rc, said, err = _sweep(["sweep", "demo", "--param", "tf=a.json,b.json", *small], capsys)
        assert rc == 0, err
        table = json.loads((tmp_path / "sw" / "results.json").read_text(encoding="utf-8"))
        assert ("note: --param tf: its 2 values (a.json, b.json) are files of the same transfer function: they "
                "gave the same image, bit for bit, as they should") in said, (run, said)
        assert "has no effect" not in said and "no_effect" not in table, run
        assert list(table["same_settings"]) == ["tf"]
        assert table["records"][1]["mean_abs_diff"] == 0.0
        assert [r["kept"] for r in table["records"]] == ([False, False] if run == "fresh" else [True, True])
    rc, said, err = _sweep(["sweep", "demo", "--param", "tf=a.json,c.json", "--fresh", *small], capsys)
    assert rc == 0, err
    table = json.loads((tmp_path / "sw" / "results.json").read_text(encoding="utf-8"))
    assert "note:" not in said and "same_settings" not in table and "no_effect" not in table
    assert table["records"][1]["mean_abs_diff"] > 0


def _key(defines=None, files=None, integrator="I"):
    return {"scene": "s.xml", "scene_sha256": "S", "defines": dict(defines or {}), "files": dict(files or {}),
            "film": [8, 8], "spp": 1, "seed": 0, "variant": "llvm_ad_rgb", "integrator": integrator}


def test_same_settings_tells_other_names_from_no_effect():
    """:func:`rcq.analysis.sweep.same_settings` / ``no_effect`` on made-up keys and digests (every image the same,
    "P"): a scene default ``data=a.vol,b.vol`` whose two values load files of one content ("D") is the same
    settings ("files of the same contents"), not no effect; the default ``unused=1,2``, which changes no file
    the scene loads (nothing says the scene read it), stays no effect; ``samples_per_voxel=2,2.0`` (an option:
    the same resolved options) is the same setting written otherwise; two values whose resolved options differ
    (``ambient=0.1,0.2`` without shading) stay no effect; data's files of other contents ("D" and "E") stay no
    effect; a 2 x 2 sweep where the files agree in one row of the other parameter only stays no effect."""
    from rcq.analysis.sweep import no_effect, same_settings

    def both(params, keys):
        digests = {c: "P" for c in keys}
        return same_settings(params, digests, keys), no_effect(params, digests, keys)

    data = [("data", ["a.vol", "b.vol"])]
    same, none = both(data, {("a.vol",): _key({"data": "a.vol"}, {"a.vol": "D"}),
                             ("b.vol",): _key({"data": "b.vol"}, {"b.vol": "D"})})
    assert list(same) == ["data"] and "are files of the same contents" in same["data"] and none == {}
    same, none = both(data, {("a.vol",): _key({"data": "a.vol"}, {"a.vol": "D"}),
                             ("b.vol",): _key({"data": "b.vol"}, {"b.vol": "E"})})
    assert same == {} and list(none) == ["data"]
    same, none = both([("unused", ["1", "2"])], {("1",): _key({"unused": "1"}, {"v.vol": "D"}),
                                                 ("2",): _key({"unused": "2"}, {"v.vol": "D"})})
    assert same == {} and list(none) == ["unused"]
    same, none = both([("samples_per_voxel", ["2", "2.0"])], {("2",): _key(), ("2.0",): _key()})
    assert list(same) == ["samples_per_voxel"] and "the same setting written otherwise" in same["samples_per_voxel"]
    assert none == {}
    same, none = both([("ambient", ["0.1", "0.2"])], {("0.1",): _key(integrator="A1"),
                                                      ("0.2",): _key(integrator="A2")})
    assert same == {} and list(none) == ["ambient"]
    two = [("data", ["a.vol", "b.vol"]), ("f", ["1", "2"])]
    keys = {("a.vol", "1"): _key({"data": "a.vol", "f": "1"}, {"a.vol": "D"}),
            ("b.vol", "1"): _key({"data": "b.vol", "f": "1"}, {"b.vol": "D"}),
            ("a.vol", "2"): _key({"data": "a.vol", "f": "2"}, {"a.vol": "D"}),
            ("b.vol", "2"): _key({"data": "b.vol", "f": "2"}, {"b.vol": "E"})}
    same, none = both(two, keys)
    assert same == {} and "data" in none


# 4. the null-collision estimate follows the medium's shape, as volpath's tracking does

def _ball(res, shape):
    """review94's user scene (a 48^3 Gaussian blob on 10 % noise, scale 50, its gridvolume's box rotated 30 degrees
    about (1, 1, 0)) in a null-BSDF ``shape``: ``sphere`` (radius 1), or ``cube`` ([-1, 1]^3, not rotated)."""
    rng = np.random.default_rng(1)
    z, y, x = np.mgrid[0:48, 0:48, 0:48] / 47.0
    g = np.exp(-((x - .5) ** 2 + (y - .5) ** 2 + (z - .5) ** 2) / 0.05) + 0.1 * rng.random((48, 48, 48))
    T = mi.ScalarTransform4f
    return mi.load_dict({
        "type": "scene", "integrator": {"type": "raycast"},
        "sensor": {"type": "perspective", "fov": 35,
                   "to_world": T().look_at(origin=[0.5, 1.0, 3.5], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}}},
        "emitter": {"type": "constant"},
        "ball": {"type": shape, "bsdf": {"type": "null"}, "interior": {
            "type": "heterogeneous", "scale": 50.0, "albedo": 0.6,
            "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(g.astype(np.float32)[..., None]), "accel": False,
                        "to_world": T().rotate([1, 1, 0], 30).translate([-1, -1, -1]).scale(2)}}}})


def _volpath_nulls(scene, paths, seed=7):
    """volpath's camera-segment null collisions a path, counted (the film's mean and its standard error): ``paths``
    paths through each pixel centre taking volpath's loop (``src/integrators/volpath.cpp``, Mitsuba 3.9.1) with
    Mitsuba's own ``Medium::sample_interaction`` (a tentative collision at the majorant, dropped beyond the next
    surface), real with probability sigma_t / majorant (the segment ends), else null (counted; the ray goes on
    from it); a null-BSDF medium transition passed into its target medium, an escape or another surface ending
    it. No rcq code."""
    s = scene.sensors()[0]
    W, H = (int(v) for v in s.film().crop_size())
    n = W * H * paths
    y, x = np.divmod(np.repeat(np.arange(W * H), paths), W)
    ray, _ = s.sample_ray(0.0, 0.5, mi.Point2f(((x + 0.5) / W).astype(np.float32),
                                               ((y + 0.5) / H).astype(np.float32)), mi.Point2f(0.5, 0.5))
    ray = mi.Ray3f(ray)
    rng = mi.PCG32(n, mi.UInt64(np.arange(n, dtype=np.uint64) + seed))
    # the sensor's medium (none: a null pointer)
    medium = mi.MediumPtr(s.get_medium()) if s.get_medium() is not None else dr.zeros(mi.MediumPtr, n)
    medium = dr.select(dr.full(mi.Bool, True, n), medium, medium)
    count, active, needs = dr.zeros(mi.UInt32, n), dr.full(mi.Bool, True, n), dr.full(mi.Bool, True, n)
    si = dr.zeros(mi.SurfaceInteraction3f, n)
    while dr.any(active):
        in_medium = active & (medium != mi.MediumPtr(None))
        at_surface = active & ~in_medium
        mei = medium.sample_interaction(ray, rng.next_float32(), mi.UInt32(0), in_medium)
        si[needs & in_medium] = scene.ray_intersect(ray, needs & in_medium)
        needs &= ~in_medium
        mei.t[in_medium & (si.t < mei.t)] = dr.inf
        at_surface |= in_medium & ~mei.is_valid()
        in_medium &= mei.is_valid()
        real = in_medium & (rng.next_float32() < mei.sigma_t[0] / mei.combined_extinction[0])
        null = in_medium & ~real
        count[null] += 1
        active &= ~real
        ray.o[null] = mei.p
        si.t[null] = si.t - mei.t
        si[at_surface & needs] = scene.ray_intersect(ray, at_surface & needs)
        through = (at_surface & si.is_valid() & si.shape.is_medium_transition()
                   & mi.has_flag(si.bsdf().flags(), mi.BSDFFlags.Null))
        active &= ~(at_surface & ~through)
        medium[through] = si.target_medium(ray.d)
        ray[through] = si.spawn_ray(ray.d)
        needs |= through
        dr.eval(ray, medium, count, active, needs, si, rng)
    c = np.array(count, dtype=np.float64).reshape(W * H, paths)
    return float(c.mean()), float(np.sqrt((c.var(axis=1, ddof=1) / paths).sum()) / (W * H))


def _chord_estimate(scene, grids):
    """The estimate before review107, per pixel: each grid's box chord (``null_collisions_along``, kept for a walk
    that fails), 0 where the camera ray is stopped (no surface, an opaque one first)."""
    from rcq.analysis import collisions
    from rcq.analysis.offsets import pixel_rays

    o, d, (H, W) = pixel_rays(scene)
    o, d = (np.array(a) for a in np.broadcast_arrays(o, d))
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    n = sum(collisions.null_collisions_along(g, o, d) for g in grids)
    n[collisions._camera_ray_stopped(scene, 0, np.arange(H * W), W, H)] = 0.0
    return n


# slow tier (session 35): [sphere-0.11] (2.0 s cold); the default run keeps the estimate following the rays' pieces in
# the shape, clipped to the medium's box, against volpath's count in [cube--0.185] (the rotated grid's cube)
@pytest.mark.parametrize("shape,before", [pytest.param("sphere", 0.11, marks=pytest.mark.slow), ("cube", -0.185)])
def test_the_null_collision_estimate_follows_the_mediums_shape_as_volpath_does(shape, before):
    """``rcq compare`` / ``rcq render`` estimate volpath's null collisions along the camera rays before it runs
    (:func:`rcq.analysis.collisions.expected_null_collisions`, the mean over a 16x16 film's pixels here). Before,
    it integrated over each ray's chord through the grid's own (rotated) box; volpath tracks the medium only
    between the shape's surfaces, within the medium's axis-aligned box (``Medium::intersect_aabb``; vacuum at
    the majorant where the rotated grid leaves that box empty). Measured against volpath's own count (64 paths a
    pixel, :func:`_volpath_nulls`: sphere 9.67, se 0.08; cube 16.46, se 0.12) the box chord was 11 % high in the
    sphere (10.74: the box's corners outside it) and 18.5 % low in the cube on the rotated grid (13.41: the
    cube's corners outside the grid's box, inside its axis-aligned one); now the estimate follows the rays'
    pieces in the shape clipped to the medium's box (the walk raycast's march takes): within 4 standard errors
    and 1.5 % of the count in both (9.74, 16.48)."""
    from rcq.analysis import collisions

    scene = _ball(16, shape)
    grids = mi.load_dict({"type": "raycast"}).renderer.grids(scene)
    est = float(collisions.expected_null_collisions(scene, grids).mean())
    count, se = _volpath_nulls(scene, 64)
    assert abs(est - count) <= 4 * se + 0.015 * count, (est, count, se)
    chord = float(_chord_estimate(scene, grids).mean())  # the code before: that far off
    assert abs(chord / count - 1 - before) < 0.03, (chord, count)


def test_a_cube_on_its_grids_box_keeps_its_estimate():
    """absorb.xml (a cube on its grid's box, scale 6) at 16x16: the pieces are the box chords, the estimate as
    before (5.1640 against 5.1641 a pixel, to 1e-3) and volpath's count 5.17 (se 0.02)."""
    import rcq.scenes
    from rcq.analysis import collisions
    from rcq.io.scene import load_scene_with

    scene = load_scene_with(rcq.scenes.path("absorb.xml"), {"res": "16", "scale": "6"})
    grids = mi.load_dict({"type": "raycast"}).renderer.grids(scene)
    est = float(collisions.expected_null_collisions(scene, grids).mean())
    assert est == pytest.approx(float(_chord_estimate(scene, grids).mean()), rel=1e-3)
    count, se = _volpath_nulls(scene, 64)
    assert abs(est - count) <= 4 * se + 0.015 * count, (est, count, se)


# slow tier (session 35): volpath's 64 paths a pixel counted (4.0 s cold); the default run keeps the sensor naming no
# medium counting none, estimated none, in ::test_a_camera_inside_the_cube_whose_sensor_names_no_medium_estimates_none,
# and the inside camera's estimate against its closed form in
# tests/test_review84.py::test_the_estimate_on_other_cameras_and_media_warns_or_stays_quiet
@pytest.mark.slow
def test_a_camera_inside_the_cube_counts_only_where_its_sensor_names_the_medium():
    """review84's camera inside a cube holding an 8^3 grid of 0.5 (scale 4, majorant 400), looking down -z. Its
    sensor naming the medium: volpath starts in it, 170.5 null collisions a path counted (se 2.1, 64 paths a
    pixel); the estimate 173.7 a path (within 4 se and 1.5 %). Its sensor naming none: volpath's rays start in no
    medium and leave the cube into its exterior, none: 0 counted; before, the estimate counted from the camera
    through the box (173.7 a path, asserted below with the box chord); now it finds no piece in the medium and
    says none (``render_estimate`` None, the film's sum 0)."""
    from rcq.analysis import collisions
    from tests.test_review84 import SCENES

    sensor, shapes = SCENES["camera inside"]
    assert "medium" in sensor
    scene = mi.load_dict({"type": "scene", "sensor": sensor, **shapes})
    est = collisions.render_estimate(scene, 16)["per_path"]
    count, se = _volpath_nulls(scene, 64)
    assert abs(est - count) <= 4 * se + 0.015 * count, (est, count, se)
    _no_medium_sensor_estimates_none(sensor, shapes, est)


def _no_medium_sensor_estimates_none(sensor, shapes, est):
    """The camera inside the cube with its sensor naming no medium: volpath counts exactly 0 null collisions (16
    paths a pixel), the estimate says none, the grids' expected count is 0, and the box chord (the code before)
    gives ``est``, the estimate of the sensor that names the medium, within 1 %."""
    from rcq.analysis import collisions

    scene = mi.load_dict({"type": "scene", "sensor": {k: v for k, v in sensor.items() if k != "medium"}, **shapes})
    assert _volpath_nulls(scene, 16) == (0.0, 0.0)
    assert collisions.render_estimate(scene, 16) is None
    grids = mi.load_dict({"type": "raycast"}).renderer.grids(scene)
    assert float(collisions.expected_null_collisions(scene, grids).sum()) == 0.0
    assert _chord_estimate(scene, grids).mean() == pytest.approx(est, rel=0.01)  # the box chord, of volpath's 0


def test_a_camera_inside_the_cube_whose_sensor_names_no_medium_estimates_none():
    """The test above's second half without volpath's 64-path count (session 35): review84's camera inside the cube,
    its sensor naming no medium: volpath's rays start in none and leave the cube into its exterior, 0 null
    collisions counted (16 paths a pixel, exactly 0: not a statistical bound); the estimate finds no piece in the
    medium and says none (``render_estimate`` None, the film's sum 0), where the box chord before counted from the
    camera through the box as the sensor naming the medium's estimate (within 1 %). Can fail: an estimate along
    the box chord, the code before, gives that nonzero sum."""
    from rcq.analysis import collisions
    from tests.test_review84 import SCENES

    sensor, shapes = SCENES["camera inside"]
    est = collisions.render_estimate(mi.load_dict({"type": "scene", "sensor": sensor, **shapes}), 16)["per_path"]
    _no_medium_sensor_estimates_none(sensor, shapes, est)
