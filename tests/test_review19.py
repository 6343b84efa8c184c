r"""A Python scripter's review of rcq (review 19): Mitsuba the way notebooks and scripts use it, variant
switches, ``mi.load_dict`` with Python values, several scenes and sensors, threads, films. Each test's
docstring says what the user did, what happened before and what happens now (measured)."""

from __future__ import annotations

import threading
import time

import mitsuba as mi
import numpy as np

from tests.conftest import grid_scene, no_figures


def _render_in_threads(jobs, renders=3):
    """Run each ``job`` (a function returning an image) ``renders`` times in its own thread; the images
    by (job, render) and the exceptions' messages (the innermost cause: mi.render wraps them)."""
    images, errors = {}, []

    def work(i):
        try:
            for j in range(renders):
                images[(i, j)] = np.array(jobs[i]())
        except Exception as exc:  # noqa: BLE001 (reported by the test)
            while exc.__cause__ is not None:
                exc = exc.__cause__
            errors.append(f"{type(exc).__name__}: {exc}")

    threads = [threading.Thread(target=work, args=(i,)) for i in range(len(jobs))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return images, errors


def test_two_threads_rendering_through_one_integrator_get_their_own_scenes_images():
    r"""A scripter makes one integrator, ``rc = mi.load_dict({"type": "raycast", ...})`` (a TF,
    ``order="pre"``), and renders two
    volpath scenes with it from two Python threads (``mi.render(scene_i, integrator=rc)``), as Mitsuba's
    own integrators allow. Before: the integrator keeps the grids and caches of the scene it last traced,
    and the threads swapped them under each other: in 6 trials of 2 x 4 renders (8^3 and 12^3 grids,
    16 x 16) 4 gave images off by up to 0.24 from the serial ones, silently, and 2 stopped with
    ``ValueError: zip() argument 2 is longer than argument 1``; one scene's two threads got
    ``SceneError: the gridvolume's y axis is not affine`` or a Dr.Jit ``forward_to`` error, the first
    render's grid being built twice at once. Now the integrator's threads take turns while they trace
    (the kernels run outside the lock): every image equals the serial one (max |diff| 5e-7, 0 errors
    in the same 6 trials). Here the grid's rebuild is slowed by a sleep, which made every run fail
    before."""
    rng = np.random.default_rng(19)
    scenes = [mi.load_dict(grid_scene(rng.random((n, n, n)) * 3, integrator={"type": "volpath"}, env=[1, 1, 1],
                                        res=(16, 16)))
              for n in (8, 12)]
    raycast = {"type": "raycast", "tf": "linear", "tf_points": "0 0 0 0 0; 1 1 0.5 0.2 0.3", "order": "pre"}
    rc = mi.load_dict(raycast)
    serial = [np.array(mi.render(s, integrator=mi.load_dict(raycast), seed=0)) for s in scenes]
    assert abs(serial[0].mean() - serial[1].mean()) > 1e-3  # the two scenes' images differ

    grids = rc.renderer.grids

    def slow_grids(scene):  # widens the window in which another thread can swap the renderer's scene
        out = grids(scene)
        time.sleep(0.02)
        return out

    rc.renderer.grids = slow_grids
    images, errors = _render_in_threads([lambda s=s: mi.render(s, integrator=rc, seed=0) for s in scenes])
    assert errors == []
    assert len(images) == 6
    for (i, _), img in images.items():
        assert np.abs(img - serial[i]).max() < 1e-5


def _no_sky_scene(integrator, pixel_format="rgba", env=None, spp=64):
    """A 16 x 16 orthographic view twice as wide as a grid cube (its corners miss the volume), no
    environment emitter unless ``env``."""
    rng = np.random.default_rng(7)
    sensor = {"type": "orthographic", "film": {"type": "hdrfilm", "width": 16, "height": 16,
                                               "pixel_format": pixel_format, "rfilter": {"type": "box"}},
              "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 5], target=[0, 0, 0], up=[0, 1, 0])
              @ mi.ScalarTransform4f().scale([1.6, 1.6, 1]),
              "sampler": {"type": "independent", "sample_count": spp}}
    return mi.load_dict(grid_scene(rng.random((8, 8, 8)), integrator=integrator, sensor=sensor, env=env))


def test_an_rgba_films_alpha_without_a_sky_is_the_volumes_coverage_as_volpaths():
    r"""A scripter renders a volume with no environment emitter on a film with ``pixel_format="rgba"``
    to lay the image over a background of their own (``mi.util.write_bitmap("x.png", img)``). Before:
    raycast's A was 1 in every pixel, also where the rays miss the volume (16 x 16, the corners outside
    the grid's cube, 64 spp: A's mean 1.0), where volpath's is 0 there and 0.2498 on average (the share
    of samples that met the medium): the PNG was opaque black around the volume. Now A follows volpath's
    rule: 1 with an environment emitter, else a sample counts with the volume's opacity 1 - T as
    probability: A is 0 where the rays miss the volume, its mean 0.2501 against volpath's 0.2498 and
    the opacity AOV's 0.2491 (at 1024 spp within 0.039 of the AOV in every pixel); R, G, B are the RGB
    film's, bit for bit (the draw comes after the march)."""
    rc = {"type": "raycast", "opacity_aov": True}
    img = np.array(mi.render(_no_sky_scene(rc), seed=0))
    alpha, opacity = img[..., 3], img[..., 4]
    assert alpha[0, 0] == 0.0 and alpha[-1, -1] == 0.0 and opacity[0, 0] == 0.0   # rays that miss the volume
    assert alpha.max() > 0.3                                                    # it is seen
    assert abs(alpha.mean() - opacity.mean()) < 0.01
    volpath = np.array(mi.render(_no_sky_scene({"type": "volpath"}), seed=0))[..., 3]
    assert volpath[0, 0] == 0.0 and abs(alpha.mean() - volpath.mean()) < 0.01
    # the colour: the RGB film's image, bit for bit
    rgb = np.array(mi.render(_no_sky_scene({"type": "raycast"}, pixel_format="rgb"), seed=0))
    assert np.array_equal(img[..., :3], rgb)
    # converges to the opacity (each pixel a mean of Bernoulli draws: 0.0156 standard deviation at most)
    hi = np.array(mi.render(_no_sky_scene(rc, spp=1024), seed=1))
    assert np.abs(hi[..., 3] - hi[..., 4]).max() < 0.06
    # with a sky, every sample counts, as volpath's
    assert np.all(np.array(mi.render(_no_sky_scene(rc, env=[1, 1, 1]), seed=0))[..., 3] == 1.0)


def test_one_integrator_rendering_two_scenes_in_turn_keeps_each_ones_grid():
    r"""A scripter compares two data sets with one integrator: ``rc = mi.load_dict({"type": "raycast",
    ...})``, then ``mi.render(scene_a, integrator=rc)``, ``mi.render(scene_b, integrator=rc)``, a, b, ...
    Before: the integrator kept only the scene it last traced, so every render rebuilt the grid (rcq's
    padded copy, its placement, the pre-classified grid, the skip blocks): two 160^3 scenes at 64 x 64
    took 248 ms a render alternated against 81 ms for one scene again (physical mode), 214 against 59 ms
    with a linear TF (two alternated runs, a loaded 2-core machine). Now the scene traced before the
    current one keeps its grids and caches aside and gets them back while its data are unchanged:
    alternated 47 ms against 47 ms, and 22 against 24 ms. The images are each scene's own, bit for bit;
    new data in the scene set aside (``params.update()``) is read again."""
    rng = np.random.default_rng(5)
    raycast = {"type": "raycast", "tf": "linear", "tf_points": "0 0 0 0 0; 1 1 0.5 0.2 0.4", "order": "pre"}

    def volpath_scene(n):
        return mi.load_dict(grid_scene(rng.random((n, n, n)), integrator={"type": "volpath"}, env=[1, 1, 1],
                                       res=(12, 12)))

    a, b = volpath_scene(8), volpath_scene(10)

    def own(scene):
        return np.array(mi.render(scene, integrator=mi.load_dict(raycast), seed=0))

    refs = {"a": own(a), "b": own(b)}
    assert np.abs(refs["a"] - refs["b"]).max() > 0.01
    rc = mi.load_dict(raycast)
    kept = {}
    for name in "abab":
        scene = a if name == "a" else b
        img = np.array(mi.render(scene, integrator=rc, seed=0))
        assert np.array_equal(img, refs[name])
        grid, classified = rc.renderer._grid, rc.renderer.caches["classified"].value
        assert classified is not None
        if name in kept:  # taken back, not rebuilt
            assert grid is kept[name][0] and classified is kept[name][1]
        kept[name] = (grid, classified)
    # new data in a while b is the current scene: a's kept grid is not taken back
    params = mi.traverse(a)
    key = next(k for k in params.keys() if k.endswith("sigma_t.data"))
    params[key] = mi.TensorXf(np.asarray(params[key]) * 0.5)
    params.update()
    new = np.array(mi.render(a, integrator=rc, seed=0))
    assert rc.renderer._grid is not kept["a"][0]
    assert np.array_equal(new, own(a)) and not np.array_equal(new, refs["a"])


def test_help_rcq_shows_a_scripter_how_to_start_and_its_example_runs():
    r"""A scripter's first ``help(rcq)`` in a notebook. Before: three lines on libLLVM and registration,
    no example, no word on where the options are listed or what errors to catch (``rcq.set_variant``'s
    help: one line, not saying it returns the variant or reads ``$RCQ_VARIANT``). Now the package's
    docstring holds a session that runs as written (8 doctest examples: set the variant, load a bundled
    scene, render, set options, another raycast over the same scene), points to
    ``help(scene.integrator())`` for the options and names the errors; ``set_variant`` says its default,
    return value and errors."""
    import doctest

    import rcq

    result = doctest.testmod(rcq, optionflags=doctest.ELLIPSIS, verbose=False)
    assert result.failed == 0 and result.attempted >= 6
    assert "help(scene.integrator())" in rcq.__doc__ and "OptionError" in rcq.__doc__
    assert "RCQ_VARIANT" in rcq.set_variant.__doc__ and "BackendError" in rcq.set_variant.__doc__


def test_print_of_a_scene_shows_raycast_as_mitsuba_shows_its_plugins():
    r"""A scripter prints the scene (``print(scene)``) or its integrator in a notebook. Before: one line of
    467 characters for the demo scene's raycast, ``RaycastIntegrator[RaycastOptions(..., tf_points='0.00
    0.0 0.0 0.0 0.0;                                        0.12 ...')]``, with 100 runs of spaces
    from the XML's line breaks; after a window TF's ``tf_lo`` was set through ``mi.traverse``,
    ``tf=WindowTF(lo=0.30000001192092896, ..., color=(np.float64(1.0), ...))``. Now Mitsuba's layout:
    one option a line (the ones given), the XML string on one line (282 characters, no run of spaces
    but the indentation), numbers as float32 holds them (``tf = window(lo=0.3, hi=0.5, color=(1, 0.5,
    0.2), ...)``)."""
    import rcq.scenes

    scene = mi.load_file(rcq.scenes.path("demo.xml"), res="8")
    text = str(scene.integrator())
    lines = text.splitlines()
    assert lines[0] == "RaycastIntegrator[" and lines[-1] == "]"
    assert any(line.startswith("  tf_points = '0.00 0.0 0.0 0.0 0.0; 0.12 0.1 0.2 0.6 0.0; ") for line in lines)
    assert all("  " not in line.strip() for line in lines)
    assert "RaycastIntegrator[" in str(scene)
    rc = mi.load_dict({"type": "raycast", "tf": "window", "tf_lo": 0.2, "tf_hi": 0.5, "tf_color": [1, 0.5, 0.2]})
    params = mi.traverse(rc)
    params["tf_lo"] = 0.3
    params.update()
    assert "  tf = window(lo=0.3, hi=0.5, color=(1, 0.5, 0.2), alpha=1, outside_color=(0, 0, 0))" in str(rc)
    assert str(mi.load_dict({"type": "raycast"})) == "RaycastIntegrator[]"



def test_two_threads_rendering_through_one_exact_reference_get_their_own_scenes_images(monkeypatch):
    r"""The same as raycast's (above) with the exact absorption reference ``{"type": "rcq_exact"}``: one
    integrator, two volpath scenes (8^3 and 12^3 grids, 8 x 8), two threads a scene, 6 renders each.
    Before: it keeps the grids of the scene it last rendered (its key set before the grids are read), and
    a thread took the other scene's grids, images off by 0.094 from the serial ones, or two threads read
    grids at once and Dr.Jit stopped one with ``drjit.forward_to(): the argument does not depend on the
    input variable(s)`` (5 runs of 5 failed, the grid search slowed by sleeps). Now the threads take
    turns in ``sample``: every image is the serial one (3 runs of 3). One thread a scene, as in raycast's
    test: two threads rendering the *same* scene at once share its film and its sensor's sampler, which
    Mitsuba's render does not guard for any integrator (the lock in ``sample`` cannot either: a fresh
    clone's run gave an image 0.031 off with two threads a scene)."""
    import rcq.plugins.exact

    rng = np.random.default_rng(23)
    scenes = [mi.load_dict(grid_scene(rng.random((n, n, n)) * 3, integrator={"type": "volpath"}, env=[1, 1, 1],
                                      res=(8, 8)))
              for n in (8, 12)]
    serial = [np.array(mi.render(s, integrator=mi.load_dict({"type": "rcq_exact"}), seed=0)) for s in scenes]
    assert abs(serial[0].mean() - serial[1].mean()) > 1e-3
    find = rcq.plugins.exact.find_grids

    def slow_find(*args, **kwargs):  # the other threads run while one reads its scene's grids
        time.sleep(0.02)
        out = find(*args, **kwargs)
        time.sleep(0.02)
        return out

    monkeypatch.setattr(rcq.plugins.exact, "find_grids", slow_find)
    exact = mi.load_dict({"type": "rcq_exact"})
    which = [0, 1]  # one thread a scene
    images, errors = _render_in_threads([lambda s=scenes[i]: mi.render(s, integrator=exact, seed=0) for i in which],
                                        renders=6)
    assert errors == [] and len(images) == 12
    for (t, _), img in images.items():
        assert np.abs(img - serial[which[t]]).max() < 1e-6


def test_the_options_listing_says_how_to_give_a_tf_and_volume_tfs_from_python():
    r"""A scripter gives raycast's options in ``mi.load_dict`` as Python values. ``"tf_points": [[0, 0, 0,
    0, 0], [1, 1, 1, 1, 1]]`` (or a NumPy array) stops in Mitsuba's parser with ``could not assign an object
    of type 'list' to key 'tf_points'``, and ``"volume_tf": {"cube": {...}}`` with ``[integrator.volume_tf]
    missing 'type' attribute`` (a dict is a nested plugin there), before raycast sees them; the options
    listing (``help(integrator)``, the README's table) said neither what to give instead. Now it does:
    the string form built from the rows, and ``json.dumps({...})``; both render as the listing says. The
    opacity AOV's entry says it comes after an ``rgba`` film's A too (R, G, B, A, opacity)."""
    import json

    import rcq.plugins.raycast
    from rcq.options import BY_NAME

    table = rcq.plugins.raycast.RaycastIntegrator.__doc__
    assert "json.dumps" in BY_NAME["volume_tf"].doc and "json.dumps" in table
    assert '"; ".join(" ".join(map(str, row)) for row in points)' in BY_NAME["tf_points"].doc
    points = np.array([[0, 0, 0, 0, 0], [0.5, 1, 0.5, 0.2, 0.3], [1, 1, 1, 1, 0.8]])
    data = np.random.default_rng(1).random((8, 8, 8))
    tf_points = "; ".join(" ".join(map(str, row)) for row in points)  # as the listing says
    a = np.array(mi.render(mi.load_dict(grid_scene(data, integrator={"type": "raycast", "tf": "linear",
                                                                     "tf_points": tf_points})), seed=0))
    volume_tf = json.dumps({"cube": {"tf": "linear", "tf_points": tf_points}})
    b = np.array(mi.render(mi.load_dict(grid_scene(data, integrator={"type": "raycast", "volume_tf": volume_tf})),
                           seed=0))
    assert a.max() > 0.05 and np.array_equal(a, b)
    assert "rgba" in BY_NAME["opacity_aov"].doc


def test_a_sweep_on_a_worker_with_several_threads_equals_the_serial_run(tmp_path, monkeypatch):
    r"""A scripter follows the README's cluster recipe, ``SLURMCluster(cores=8, processes=1)``: each worker
    process runs 8 Dask threads, and ``rcq sweep ... --scheduler ADDRESS`` sends it the sweep's tasks.
    Before: tasks of one kept scene ran at once in the worker's threads, each setting its options on the
    shared scene and rendering it, so a render took another task's settings: on one worker of 4 threads
    (loopback), 8 of the 12 images of a 6 x 2 sweep differed from the serial run's (max |diff| 0.85),
    silently, under the right names. (A turntable's frames set the camera the same way.) Now a worker
    process runs one task at a time (each render uses all of Dr.Jit's threads anyway): every image equals
    the serial one, bit for bit."""
    no_figures(monkeypatch)  # (session 37) figures laid out, written empty: this test reads none
    import logging
    import os
    import warnings

    from distributed import LocalCluster

    import rcq.scenes
    from rcq import io
    from rcq.analysis.sweep import run_sweep

    params = [("samples_per_voxel", ["0.5", "1", "2", "3", "4", "6"]), ("shading", ["none", "phong"])]
    kw = dict(defines={"res": "20"}, spp=1)
    scene = rcq.scenes.path("iso.xml")
    run_sweep(scene, params, str(tmp_path / "serial"), progress=lambda line: None, **kw)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        with LocalCluster(n_workers=1, threads_per_worker=4, processes=True, host="127.0.0.1",
                          dashboard_address=None, silence_logs=logging.CRITICAL) as c:
            run_sweep(scene, params, str(tmp_path / "threads"), progress=lambda line: None,
                      scheduler=c.scheduler_address, **kw)
    names = sorted(n for n in os.listdir(tmp_path / "serial") if n.endswith(".exr"))
    assert len(names) == 12
    images = {n: io.read_exr(str(tmp_path / "serial" / n)) for n in names}
    assert len({img.tobytes() for img in images.values()}) == 12  # every setting changes the pixels
    for n in names:
        np.testing.assert_array_equal(io.read_exr(str(tmp_path / "threads" / n)), images[n])
