"""review101: an adversarial second look at the last session's merges (review87 to review98).

Each test states what a user does, what happened before the fix and what happens now.
"""

from __future__ import annotations

import numpy as np
import pytest

from rcq.errors import OptionError

mi = pytest.importorskip("mitsuba")
T = mi.ScalarTransform4f


def _speck(scale: float):
    """A user's scene: an orthographic camera (128^2 film, no render: the estimate is numpy) on a box of side 2
    that fills the film, the medium inside a sphere of radius 0.012 at its centre (4 pixels, their centres at
    x, y = +-1/128); the grid (8 x 8 x 128 voxels, sigma_t 1e-4) is dense (1.0) in its layer z in [0, 0.25]
    where x > 0: two of the sphere's pixels' rays are stopped there at once, in the sphere's front half (about 1
    null collision), the two at x < 0 cross the sphere (about scale x its chord, 0.0094: the majorant scale x 1
    along the piece inside the shape, where volpath tracks the medium, review107)."""
    g = np.full((8, 8, 128), 1e-4, np.float32)  # [z, y, x]
    g[4, :, 64:] = 1.0
    return mi.load_dict({
        "type": "scene", "integrator": {"type": "raycast"},
        "sensor": {"type": "orthographic", "to_world": T().look_at(origin=[0, 0, 3], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 128, "height": 128, "rfilter": {"type": "box"}}},
        "emitter": {"type": "constant"},
        "speck": {"type": "sphere", "radius": 0.012, "bsdf": {"type": "null"}, "interior": {
            "type": "heterogeneous", "scale": scale, "albedo": 0.0,
            "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(g[..., None]), "accel": False,
                        "to_world": T().translate([-1, -1, -1]).scale(2)}}}})


def test_compare_decides_a_medium_of_four_pixels_as_every_pixels_estimate():
    """``rcq compare`` on a medium seen in 4 pixels of a 128x128 film whose grid's box fills the film (16,384
    pixels meet the box, more than the 4096 rays the estimate follows): volpath's null collisions along the 4
    pixels' rays are 1413.0, 0.93, 1413.0, 0.93 at scale 1.6e5 (every pixel's estimate: mean 707.0, between 100 and
    1000: a NOTE that volpath will be slow, no refusal; the numbers before review107 took the grid box's chord,
    scale 800 and a dense front layer: 1478.4, 2e-46).

    Before: the 4096 rays were shared in proportion to the medium's pixels and the box's others, so the 4
    pixels got 1 ray (round(4096 x 4 / 16384)); its count, 1478.4, was taken as their mean with a standard
    error of 0 (one sample: no pair to estimate it), clear of both thresholds, and compare refused the scene
    ("volpath is expected to make 1.48e+03 null collisions a path"; one ray here gives 1413 and a refusal, or
    0.93 and no NOTE). Now the medium's pixels get half the rays at least, all 4 here: the mean is every pixel's
    (707.0), and compare says the NOTE and goes on."""
    from rcq.analysis.collisions import expected_null_collisions, sampled_null_collisions
    from rcq.analysis.compare import NULL_COLLISIONS_REFUSED, NULL_COLLISIONS_SLOW, dense_medium_check, medium_pixels

    scene = _speck(1.6e5)
    grids = mi.load_dict({"type": "raycast"}).renderer.grids(scene)
    mask = medium_pixels(scene)
    assert int(mask.sum()) == 4
    full = expected_null_collisions(scene, grids)
    seen = np.sort(full[mask])
    assert seen[1] < 1.0 and seen[2] == seen[3] > 1400.0, seen  # two stopped (0.93), two across the sphere
    ref = float(seen.mean())
    assert NULL_COLLISIONS_SLOW < ref < NULL_COLLISIONS_REFUSED < seen[3]
    est = sampled_null_collisions(scene, grids, mask, thresholds=(NULL_COLLISIONS_SLOW, NULL_COLLISIONS_REFUSED))
    assert est["of"] == 128 * 128 and est["followed"] <= 4096
    assert est["mean"] == pytest.approx(ref, rel=1e-12), est
    notes = []
    out = dense_medium_check(scene, grids, mask, False, notes.append)  # before: OptionError (1.48e+03 a path)
    assert out["mean_per_path"] == pytest.approx(ref, rel=1e-12)
    assert len(notes) == 1 and "707 null collisions a path" in notes[0] and "will be slow" in notes[0], notes


def test_a_medium_of_four_pixels_over_a_threshold_is_still_refused():
    """The same scene at scale 2.9e5 (every pixel's mean 1206.8, over 1000): refused, as every pixel's estimate
    refuses it, the message naming that mean (the fix above does not let a dense one through); before, refused
    too (or not: one ray of the four), but saying the one ray's 2.41e+03 (twice every pixel's mean)."""
    from rcq.analysis.collisions import expected_null_collisions
    from rcq.analysis.compare import dense_medium_check, medium_pixels

    scene = _speck(2.9e5)
    grids = mi.load_dict({"type": "raycast"}).renderer.grids(scene)
    mask = medium_pixels(scene)
    ref = float(expected_null_collisions(scene, grids)[mask].mean())
    assert 1100.0 < ref < 1300.0, ref
    with pytest.raises(OptionError, match="1.21e[+]03 null collisions a path"):
        dense_medium_check(scene, grids, mask, False, lambda s: None)


KEY = "box.interior_medium.sigma_t.data"


def _cube(primal_rays: bool = True):
    """Absorption in a cube (its grid's box) under a constant sky, a 16x12 camera, 2 samples a pixel;
    ``primal_rays`` the plugin's attribute (False: Mitsuba's seed_grad rays for the derivative)."""
    g = np.random.default_rng(5).uniform(0.1, 1.0, (6, 6, 6)).astype(np.float32)
    scene = mi.load_dict({
        "type": "scene", "integrator": {"type": "raycast"},
        "box": {"type": "cube", "bsdf": {"type": "null"},
                "interior": {"type": "heterogeneous", "albedo": 0.0, "scale": 2.0,
                             "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(g[..., None])}}},
        "emitter": {"type": "constant"},
        "sensor": {"type": "perspective", "fov": 45,
                   "to_world": T().look_at(target=[0, 0, 0], origin=[0.3, 0.2, 4], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 16, "height": 12, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 2}}})
    scene.integrator().primal_rays = primal_rays
    return scene


def _resize(scene):
    q = mi.traverse(scene)
    q["sensor.film.size"] = mi.ScalarVector2u(8, 6)
    q.update()


def _raised(fn):
    """The RcqError that ``fn`` raised, through Dr.Jit's RuntimeError (its __cause__ chain) where it wraps it."""
    from rcq.errors import RcqError

    try:
        fn()
    except Exception as exc:  # noqa: BLE001
        e = exc
        while e is not None and not isinstance(e, RcqError):
            e = e.__cause__
        return e if e is not None else exc
    return None


@pytest.mark.parametrize("primal_rays", [True, False])
def test_a_forward_derivative_after_the_film_was_resized_is_refused_naming_the_change(primal_rays):
    """``img = mi.render(scene, params)`` (16x12), the film resized to 8x6 through ``params.update()``, then
    ``dr.forward_to(img)`` (the tutorial's forward mode). Before: review95's warning said the derivative "is
    taken at the sensor's current state", then Dr.Jit failed with "drjit.accum_grad(): ad_accum_grad():
    attempted to store a gradient of size 144 into AD variable ..., which has size 576" (the 8x6 derivative into
    the 16x12 image), naming nothing of the user's. Now an OptionError as the backward pass gives (review80):
    "the image's derivative is 12 x 16 x 3 ... but the film now renders 6 x 8 x 3 ... call dr.forward_to on
    that image", and no warning before it; the same with primal_rays=False (Mitsuba's own seed_grad rays)."""
    import warnings

    from rcq.errors import OptionError

    scene = _cube(primal_rays)
    params = mi.traverse(scene)
    import drjit as dr

    dr.enable_grad(params[KEY])
    params.update()
    dr.set_grad(params[KEY], 1.0)
    img = mi.render(scene, params, seed=1)
    assert tuple(img.shape) == (12, 16, 3)
    _resize(scene)
    with warnings.catch_warnings(record=True) as said:
        warnings.simplefilter("always")
        err = _raised(lambda: dr.forward_to(img))
    assert isinstance(err, OptionError), repr(err)
    msg = str(err)
    assert "the image's derivative is 12 x 16 x 3" in msg and "the film now renders 6 x 8 x 3" in msg, msg
    assert "dr.forward_to on that image" in msg, msg
    # (review288's once-per-integrator warning of early termination's effect on gradients is not the sensor's)
    assert not [w for w in said if "raycast" in str(w.message) and "termination=" not in str(w.message)], \
        [str(w.message) for w in said]


def test_a_backward_pass_after_the_film_was_resized_names_mi_render_with_primal_rays_off():
    """``primal_rays=False`` (Mitsuba's own seed_grad rays), ``img = mi.render(scene, params)``, the film resized,
    ``dr.backward(dr.sum(img))``. Before: "render_backward's grad_in is 12 x 16 x 3 but the film renders 6 x 8 x
    3 (height x width x channels): give an adjoint image of the film's shape", which speaks of an argument the
    user never gave (the render op's); now review80's words for a render: "the image's gradient is 12 x 16 x 3
    (... the image mi.render rendered) but the film now renders 6 x 8 x 3: the film changed ...", as with
    primal_rays on."""
    import drjit as dr

    from rcq.errors import OptionError

    scene = _cube(False)
    params = mi.traverse(scene)
    dr.enable_grad(params[KEY])
    params.update()
    img = mi.render(scene, params, seed=1)
    _resize(scene)
    err = _raised(lambda: dr.backward(dr.sum(img, axis=None)))
    assert isinstance(err, OptionError), repr(err)
    msg = str(err)
    assert "the image's gradient is 12 x 16 x 3" in msg and "the film now renders 6 x 8 x 3" in msg, msg
    assert "dr.backward on that image" in msg, msg


def _camera_in_fog(fog_first: bool):
    """The camera inside a sphere of fog that its sensor names as its medium (the medium declared once, at the
    scene's top level, before or after the sensor, and referenced by the sensor and the sphere's interior), a
    16x12 film."""
    g = np.random.default_rng(2).uniform(0.1, 1.0, (5, 6, 7)).astype(np.float32)
    fog = {"type": "heterogeneous", "albedo": 0.0, "scale": 1.0,
           "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(g[..., None]),
                       "to_world": T().translate([-1, -1, -1]).scale(2)}}
    sensor = {"type": "perspective", "fov": 60, "medium": {"type": "ref", "id": "fog"},
              "to_world": T().look_at(target=[0, 0, 0], origin=[0.1, 0.2, 0.5], up=[0, 1, 0]),
              "film": {"type": "hdrfilm", "width": 16, "height": 12, "rfilter": {"type": "box"}},
              "sampler": {"type": "independent", "sample_count": 1}}
    scene = {"type": "scene", "integrator": {"type": "raycast"}}
    scene.update({"fog": fog, "sensor": sensor} if fog_first else {"sensor": sensor, "fog": fog})
    scene["ball"] = {"type": "sphere", "bsdf": {"type": "null"}, "interior": {"type": "ref", "id": "fog"}}
    scene["emitter"] = {"type": "constant"}
    return mi.load_dict(scene)


@pytest.mark.parametrize("fog_first, key", [(True, "fog.sigma_t.data"), (False, "sensor.medium.sigma_t.data")])
@pytest.mark.parametrize("rendered_before", [False, True], ids=["first render", "after a render (rebound)"])
def test_a_nan_in_the_grid_names_the_key_mi_traverse_has(rendered_before, fog_first, key):
    """A fly-through fit: the camera inside the fog (its sensor's medium), ``params = mi.traverse(scene)``, whose
    only grid key is 'fog.sigma_t.data' (the medium declared before the sensor) or 'sensor.medium.sigma_t.data'
    (after it: Mitsuba reaches it through the sensor first), a NaN put there (an optimiser's step after a NaN
    loss) and ``params.update()``, then ``mi.render``. Before (review91's message): "... (where it came through
    mi.traverse's 'ball.interior_medium.sigma_t.data': ...)", a key that ``params`` does not have (KeyError if
    looked up). Now the key ``params`` has, on the first render and on the rebound one after a good render."""
    from rcq.errors import SceneError

    scene = _camera_in_fog(fog_first)
    params = mi.traverse(scene)
    keys = [k for k in params.keys() if k.endswith("sigma_t.data")]
    assert keys == [key], keys
    if rendered_before:
        mi.render(scene)
    d = np.array(params[keys[0]])
    d[1, 2, 3, 0] = np.nan
    params[keys[0]] = mi.TensorXf(d)
    params.update()
    err = _raised(lambda: mi.render(scene))
    assert isinstance(err, SceneError), repr(err)
    msg = str(err)
    assert "1 NaN/Inf values (first at voxel x,y,z=(3, 2, 1))" in msg, msg
    assert f"mi.traverse's '{key}'" in msg, msg
    assert "ball.interior_medium" not in msg, msg


def _stack_line(tmp_path, capsys, folder_name, names, vol):
    """The slices of ``vol`` written one a file under ``folder_name`` as ``names``, the folder given to ``rcq
    render``: (its refusal as one line, the np.save line it gives)."""
    from rcq import cli

    (tmp_path / folder_name).mkdir()
    for k in range(vol.shape[2]):
        np.save(tmp_path / folder_name / names.format(k=k), vol[:, :, k])
    assert cli.main(["render", str(tmp_path / folder_name), "-o", str(tmp_path / "x.png")]) == 2
    err = " ".join(capsys.readouterr().err.split())  # (the message as one line, whatever its wrapping)
    start = err.index("np.save(")
    return err, err[start:err.index("axis=-1))", start) + len("axis=-1))")]


def test_the_line_that_stacks_a_folder_of_slices_stacks_them_in_their_order(tmp_path, capsys, monkeypatch):
    """A pipeline wrote one 2D .npy per slice, numbered without leading zeros (``slice_0.npy`` ... ``slice_11.npy``),
    and the user gives the folder: ``rcq render slices -o x.png``; review89's refusal gives the np.save line to
    stack them, which the user runs as given. Before: the line sorted the names as strings (``sorted(glob.glob(
    '.../*.npy'))``: slice_0, slice_1, slice_10, slice_11, slice_2, ...) and said "(slice_0.npy ...
    slice_9.npy)": the volume it made had slices 10 and 11 at depths 2 and 3, every later slice two deeper
    (10 of 12 slices in the wrong place). Now, where the names' numbers are not in their string order, the line
    sorts by each name's last number, says so ("glob and re imported") and names slice_0 ... slice_11; the
    volume the line writes is the slices' bit for bit. Zero-padded names (slice_000 ...) keep review89's line,
    which stacks them right too."""
    import glob
    import re

    vol = np.random.default_rng(4).normal(size=(5, 4, 12)).astype(np.float32)
    monkeypatch.chdir(tmp_path)
    err, line = _stack_line(tmp_path, capsys, "slices", "slice_{k}.npy", vol)
    assert "it holds 12 .npy files (slice_0.npy ... slice_11.npy)" in err, err
    assert "key=lambda f: int(re.findall(" in line and "(glob and re imported;" in err, err
    exec(line, {"np": np, "glob": glob, "re": re})  # the line as the user runs it: it writes scan.npy
    np.testing.assert_array_equal(np.load(tmp_path / "scan.npy"), vol)
    err, line = _stack_line(tmp_path, capsys, "padded", "slice_{k:03d}.npy", vol)
    assert "it holds 12 .npy files (slice_000.npy ... slice_011.npy)" in err and "key=" not in line, err
    exec(line, {"np": np, "glob": glob})
    np.testing.assert_array_equal(np.load(tmp_path / "scan.npy"), vol)


def test_an_npz_given_as_the_scene_names_its_volume_not_the_first_array(tmp_path, capsys, monkeypatch):
    """``np.savez('ct.npz', spacing=np.array([0.5, 0.5, 1.0]), labels=<a 2D mask>, ct=<the 3D scan>)`` and
    ``rcq render ct.npz -o x.png``: review89's refusal says it is an .npz of 3 arrays and gives the np.save line
    that writes one as .npy. Before: the line took the first array, ``np.load('ct.npz')['spacing']``, whose
    scan.npy is the 3 spacings (``rcq render scan.npy`` then refuses a 1D array). Now it takes the first 3D one
    (each array's shape read from its .npy header in the zip, no data loaded): ``['ct']``; the line run as given
    writes the scan bit for bit. A file of one 2D array keeps the first (nothing 3D to name)."""
    from rcq import cli

    ct = np.random.default_rng(6).integers(-1000, 2000, (6, 5, 4)).astype(np.int16)
    monkeypatch.chdir(tmp_path)
    np.savez("ct.npz", spacing=np.array([0.5, 0.5, 1.0]), labels=np.zeros((6, 5), np.uint8), ct=ct)
    assert cli.main(["render", "ct.npz", "-o", "x.png"]) == 2
    err = " ".join(capsys.readouterr().err.split())
    assert "it is a NumPy .npz archive of 3 arrays ('spacing', 'labels', 'ct')" in err, err
    start = err.index("np.save(")
    line = err[start:err.index("]),", start) + 2]
    assert line == "np.save('scan.npy', np.load('ct.npz')['ct'])", line
    exec(line, {"np": np})
    np.testing.assert_array_equal(np.load("scan.npy"), ct)
    np.savez("flat.npz", image=np.zeros((6, 5), np.float32))
    assert cli.main(["render", "flat.npz", "-o", "x.png"]) == 2
    assert "np.load('flat.npz')['image']" in capsys.readouterr().err
