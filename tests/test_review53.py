"""review53: rcq in a long-lived Python session (a notebook, an optimisation loop, a service that renders on
request): frames in a loop, variant switches, errors and interrupts mid-render, threads, the CLI's ``main()``
called from Python. Each test's docstring says what the user did, what happened before and what happens now,
with the numbers measured."""

import subprocess
import sys


def test_the_cli_called_from_a_session_leaves_its_variant_and_log_as_they_were(tmp_path, monkeypatch):
    """A notebook in ``llvm_ad_mono`` loads a scene, calls ``rcq.cli.main(["render", "absorb", "-o", "out.exr"])``
    (exit 0) and renders its scene again. Before: the command had switched the session to llvm_ad_rgb (its
    ``--variant`` default) and left it so, and, stdout being no terminal (a notebook's, a pipe), had swapped
    Mitsuba's StreamAppender for its own for good; the notebook's ``mi.render(scene)`` then failed with
    Mitsuba's bare ``AssertionError`` (the scene is of another variant's classes). ``-t N`` was already put
    back (``_threads_kept``). Now the variant and the appenders are those of before the call, and the scene
    renders the same image bit for bit. (The ``rcq`` command starts with no variant: nothing to put back.)
    (session 36: this process is the session, its stdout pytest's capture (no terminal), in place of a child
    interpreter; its own variant set back after. Checked to fail so with cli._mitsuba_kept a no-op: the variant
    left llvm_ad_rgb.)"""
    import mitsuba as mi
    import numpy as np

    import rcq
    import rcq.scenes
    from rcq import cli

    monkeypatch.chdir(tmp_path)
    own = mi.variant()
    try:
        rcq.set_variant("llvm_ad_mono")
        scene = mi.load_file(rcq.scenes.path("absorb.xml"), res="8", spp="1")
        before = np.array(mi.render(scene))
        log = mi.logger()
        appenders = [type(log.appender(i)).__name__ for i in range(log.appender_count())]
        assert cli.main(["render", "absorb", "-D", "res=8", "-o", "out.exr"]) == 0
        assert mi.variant() == "llvm_ad_mono"
        assert appenders == [type(log.appender(i)).__name__ for i in range(log.appender_count())]
        assert np.array_equal(np.array(mi.render(scene)), before)
    finally:
        rcq.set_variant(own)
    assert (tmp_path / "out.exr").exists()


def test_a_scene_of_another_variant_is_named_as_such_by_rcqs_own_render_paths():
    """A notebook loads ``absorb.xml`` in llvm_ad_rgb, switches to llvm_ad_mono (``mi.set_variant``) for another
    scene, and renders the first one again through the calls the README gives: the integrator's own
    ``scene.integrator().render(scene, 0)`` (for finite differences) and ``rcq.io.scene.render(scene)``.
    Before: ``TypeError: eval(): incompatible function arguments ... Invoked with types: mitsuba.Emitter`` and
    a bare ``AssertionError`` (Mitsuba's ``mi.render``, which rcq cannot reach, still says that). Now an
    RcqError / SceneError names both variants and the call that renders it; back in llvm_ad_rgb the scene
    renders the same image as before the switch (0 difference)."""
    import mitsuba as mi
    import numpy as np
    import pytest

    import rcq
    from rcq.io.scene import render
    from tests.conftest import scene_path

    scene = mi.load_file(scene_path("absorb.xml"), res="8", spp="1")
    before = render(scene)
    rcq.set_variant("llvm_ad_mono")
    try:
        with pytest.raises(rcq.RcqError, match=r"'llvm_ad_rgb'.*now 'llvm_ad_mono'.*mi.set_variant\('llvm_ad_rgb'\)"):
            scene.integrator().render(scene, 0)
        with pytest.raises(rcq.SceneError, match=r"the scene was loaded in Mitsuba variant 'llvm_ad_rgb'"):
            render(scene)
        mono = mi.load_file(scene_path("absorb.xml"), res="8", spp="1")  # the current variant's scenes render
        assert render(mono).shape == (8, 8, 1)
    finally:
        rcq.set_variant("llvm_ad_rgb")
    assert np.array_equal(render(scene), before)


def test_a_camera_moved_into_the_volume_by_params_update_is_warned_about():
    """An interactive fly-through: ``demo.xml`` (16x16) rendered from its camera outside the cube (no warning,
    image mean 0.085), then ``params["to_world"] = look_at(origin=[0.1, 0.05, 0.2], ...)`` through
    ``mi.traverse(scene.sensors()[0])`` and ``params.update()``, and rendered again: the volume vanished (mean
    0.028: rays from a camera inside a shape its sensor does not name start outside every medium, volpath's
    rule). Before: no warning, since the check ran once per scene and sensor, at its first pose; the same pose
    in a freshly loaded scene warns. Now the pose is part of what was checked: the moved camera gets the
    warning that names the fix (the sensor's ``medium``)."""
    import warnings

    import mitsuba as mi
    import numpy as np

    from tests.conftest import scene_path

    scene = mi.load_file(scene_path("demo.xml"), res="16", spp="1")
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        outside = np.array(mi.render(scene))
    assert not [w for w in seen if "is inside shape" in str(w.message)]
    params = mi.traverse(scene.sensors()[0])
    params["to_world"] = mi.ScalarTransform4f().look_at(origin=[0.1, 0.05, 0.2], target=[0, 0, 0], up=[0, 1, 0])
    params.update()
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        inside = np.array(mi.render(scene))
    said = [str(w.message) for w in seen if "is inside shape" in str(w.message)]
    assert len(said) == 1 and "medium" in said[0], [str(w.message) for w in seen]
    assert inside.mean() < 0.5 * outside.mean()  # the case warned about: the volume is not seen from inside


def _envmap_scene(level: float):
    import mitsuba as mi
    import numpy as np

    T = mi.ScalarTransform4f
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": "raycast", "accumulation_bits": 12, "compositing": "back_to_front"},
        "s0": {"type": "perspective", "to_world": T().look_at(origin=[0, 0, 4], target=[0, 0, 0], up=[0, 1, 0]),
               "film": {"type": "hdrfilm", "width": 16, "height": 16, "rfilter": {"type": "box"}}},
        "env": {"type": "envmap", "bitmap": mi.Bitmap(np.full((8, 16, 3), level, np.float32))},
        "cube": {"type": "cube", "bsdf": {"type": "null"}, "interior": {
            "type": "heterogeneous", "albedo": 0.0, "sigma_t": {
                "type": "gridvolume", "grid": mi.VolumeGrid(np.full((8, 8, 8, 1), 0.5, np.float32)),
                "to_world": T().translate([-1, -1, -1]).scale(2)}}}})


def test_a_scene_loaded_after_another_gets_its_own_envmaps_brightness():
    """A service renders request after request in one process: each loads a scene with an ``envmap`` and
    ``accumulation_bits=12, compositing=back_to_front`` (the fixed-point buffer gets the integer bits the
    environment behind the volume needs), renders it and lets it go. A first scene's envmap of 0.5, then one
    of 8. Before: the envmap's largest texel was cached by its data array's JIT index, which Dr.Jit gave the
    second envmap again once the first was freed (index 203 both times): the second image was drawn with the
    first one's bound, its environment clipped (corner pixel 0.78 instead of 6.23). Now the cache holds the
    array it measured (its index cannot be reused while held): each image equals that of a fresh process."""
    import mitsuba as mi
    import numpy as np

    from rcq import renderer

    def request(level):
        scene = _envmap_scene(level)
        return np.array(mi.render(scene))

    for level in (0.5, 8.0, 0.5):
        img = request(level)
        renderer._ENV_MAX.clear()  # what a fresh process has
        fresh = request(level)
        assert np.array_equal(img, fresh), (level, img[0, 0], fresh[0, 0])
        if level == 8.0:
            assert img[0, 0, 0] > 6.0  # the environment of 8 seen through the volume's edge: not clipped


def test_rays_of_ones_own_after_a_gradient_or_an_interrupt_shade_for_the_first_sensor(monkeypatch):
    """An order='pre' Phong scene (a linear TF, a sun) with two cameras: the user takes a gradient of the second
    camera's image (``mi.render(scene, params, sensor=1)``, ``dr.backward``), then calls the integrator's
    ``sample(scene, sampler, ray)`` on rays of their own (Mitsuba's SamplingIntegrator API), which shades the
    pre-classified voxels for the scene's first sensor, as a fresh integrator does. Before: the gradient pass
    left its sensor noted on the renderer, and these rays were shaded for the second camera's view: 0.077 off
    the fresh integrator's radiance (a Ctrl-C while ``mi.render`` checked a large grid, before Mitsuba's
    render, left it noted too). Now both drop it, as ``render`` does: 6e-8 (float rounding)."""
    import drjit as dr
    import mitsuba as mi
    import numpy as np
    import pytest

    from tests.test_review3 import COLOR, PTS, _blob, _persp, _scene

    d = _scene(_blob(), {"tf": "linear", "tf_points": PTS, "order": "pre", "shading": "phong"}, sun=True,
               sensor=_persp((8, 8)), sensor2=_persp((8, 8), origin=(-3, 1, 3)))
    scene = mi.load_dict(d)
    rc = scene.integrator()
    o = mi.Point3f([0.5, 0.3, 0.6], [0.8, 0.6, 0.2], [4.5, 4.5, 4.5])
    ray = mi.Ray3f(o, dr.normalize(mi.Vector3f(0, 0, 0) - o))

    def own_rays(integrator):
        sampler = mi.load_dict({"type": "independent"})
        sampler.seed(0, 3)
        return np.array(integrator.sample(scene, sampler, ray)[0])

    fresh = own_rays(mi.load_dict(dict(d["integrator"])))
    params = mi.traverse(scene)
    dr.enable_grad(params[COLOR])
    params.update()
    dr.backward(dr.mean(mi.render(scene, params, sensor=1, seed=1)))
    assert np.abs(own_rays(rc) - fresh).max() < 1e-6

    def interrupted(scene):
        raise KeyboardInterrupt
    monkeypatch.setattr(rc.renderer, "check_gradients", interrupted)
    with pytest.raises((KeyboardInterrupt, RuntimeError)):
        mi.render(scene, sensor=1)
    monkeypatch.undo()
    assert rc.renderer.sensor is None
    assert np.abs(own_rays(rc) - fresh).max() < 1e-6


_SCRIPT_WITHOUT_MAIN_GUARD = r"""
import rcq
from rcq import cli

rc = cli.main(["sweep", "iso", "--param", "samples_per_voxel=1,2", "-D", "res=8", "-o", "sw", "-q", "--workers", "1"])
print("rc", rc, flush=True)
"""


def test_a_script_that_starts_workers_without_a_main_guard_is_told_to_add_one(tmp_path):
    """A batch script calls ``rcq.cli.main(["sweep", ..., "--workers", "N"])`` at its top level, without
    ``if __name__ == "__main__":``. Dask starts its workers by spawning Python, which imports the script
    again in each of them (as ``__mp_main__``): before, every worker ran the whole sweep itself, into the
    same folder (1 worker: its run refused by the folder's lock, "another rcq run is writing into 'sw'"; 2
    workers: the command failed, "rcq: error: Nanny failed to start."). Now rcq's main() in a worker that is
    still starting does nothing but say, in one line, to put the code under the guard (exit 2 there); the
    script's own command runs on and writes its 2 renders (exit 0)."""
    script = tmp_path / "batch.py"
    script.write_text(_SCRIPT_WITHOUT_MAIN_GUARD, encoding="utf-8")
    run = subprocess.run([sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    assert 'if __name__ == "__main__":' in run.stderr, run.stderr[-2000:]
    assert "another rcq run" not in run.stderr and "Nanny" not in run.stderr, run.stderr[-2000:]
    assert run.stdout.count("rc 2") == 1 and run.stdout.count("rc 0") == 1, run.stdout
    assert (tmp_path / "sw" / "results.json").exists()
