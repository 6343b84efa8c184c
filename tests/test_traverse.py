"""mi.traverse exposes what can change between frames; params.update() applies it, validated, without a new kernel."""

import mitsuba as mi
import numpy as np
import pytest

from rcq.errors import OptionError
from rcq.io.scene import render
from rcq.options import OPTIONS
from tests.conftest import grid_scene
from tests.march.test_kernel_reuse import _launch

PTS = "0 0 0 0 0; 0.5 1 0.5 0.2 0.3; 1 1 1 1 0.8"


def _scene(**integrator):
    data = np.random.default_rng(5).uniform(0, 1, (8, 8, 8)).astype(np.float32)
    return mi.load_dict(grid_scene(data, integrator={"type": "raycast", **integrator}, res=(16, 16),
                                   env=[0.1, 0.1, 0.1]))


def test_keys_follow_the_declaration_and_the_tf_kind():
    params = mi.traverse(_scene(tf="linear", tf_points=PTS))
    keys = {k.split(".", 1)[1] for k in params.keys() if k.startswith("integrator.")}
    plain = {o.name for o in OPTIONS if o.traverse and not o.name.startswith("tf_")}
    assert keys == plain | {"tf_points_value", "tf_points_color", "tf_points_alpha"}
    params = mi.traverse(_scene(tf="window", tf_lo=0.2, tf_hi=0.6))
    keys = {k.split(".", 1)[1] for k in params.keys() if k.startswith("integrator.")}
    assert keys == plain | {"tf_lo", "tf_hi", "tf_color", "tf_alpha", "tf_outside_color"}


def test_update_equals_set_options_and_reuses_the_kernel():
    scene = _scene(tf="linear", tf_points=PTS)
    h0, _ = _launch(lambda: render(scene))
    params = mi.traverse(scene)
    params["integrator.samples_per_voxel"] = 5.0
    params["integrator.tf_points_alpha"] = mi.Float([0.0, 0.6, 0.4])
    params["integrator.ambient"] = 0.5
    params.update()
    opts = scene.integrator().options
    assert opts.samples_per_voxel == 5.0 and opts.ambient == 0.5
    np.testing.assert_allclose(opts.tf.points[:, 4], [0.0, 0.6, 0.4], atol=1e-7)
    h1, hit = _launch(lambda: render(scene))
    assert (h1, hit) == (h0, True)  # new values, same compiled kernel
    # The same image as the same options set from Python on a fresh scene.
    other = _scene(tf="linear", tf_points="0 0 0 0 0; 0.5 1 0.5 0.2 0.6; 1 1 1 1 0.4", samples_per_voxel=5.0,
                   ambient=0.5)
    np.testing.assert_allclose(render(scene), render(other), atol=1e-6)


def test_a_refused_value_changes_nothing():
    scene = _scene(tf="window", tf_lo=0.2, tf_hi=0.6)
    params = mi.traverse(scene)
    params["integrator.samples_per_voxel"] = 100.0
    with pytest.raises(OptionError, match="'samples_per_voxel' must lie in"):
        params.update()
    assert scene.integrator().options.samples_per_voxel == 2.0
    assert float(mi.traverse(scene)["integrator.samples_per_voxel"][0]) == 2.0
    params = mi.traverse(scene)
    params["integrator.tf_hi"] = 0.1  # below tf_lo
    with pytest.raises(OptionError, match="lo <= hi"):
        params.update()
    assert scene.integrator().options.tf.hi == 0.6
    params = mi.traverse(scene)
    params["integrator.tf_lo"] = 0.5
    params.update()
    assert scene.integrator().options.tf.lo == 0.5 and scene.integrator().options.tf.kind == "window"


def test_control_points_keep_their_count():
    scene = _scene(tf="linear", tf_points=PTS)
    params = mi.traverse(scene)
    params["integrator.tf_points_value"] = mi.Float([0.0, 1.0])
    with pytest.raises(OptionError, match="must keep the shape"):
        params.update()


def test_parameters_taken_before_a_render_stay_connected():
    scene = _scene(tf="linear", tf_points=PTS)
    params = mi.traverse(scene)
    render(scene)  # renders traverse the scene's media, and a later mi.traverse must not cut params off
    mi.traverse(scene)
    params["integrator.samples_per_voxel"] = 3.0
    params.update()
    assert scene.integrator().options.samples_per_voxel == 3.0
    scene.integrator().set_options(samples_per_voxel=6.0)  # set from Python: the next traversal shows it
    assert float(mi.traverse(scene)["integrator.samples_per_voxel"][0]) == 6.0


def test_the_tf_colours_opacities_and_phong_coefficients_are_differentiable_and_the_rest_not():
    import drjit as dr

    scene = _scene(tf="linear", tf_points=PTS)
    params = mi.traverse(scene)
    differentiable = {"tf_points_color", "tf_points_alpha", "ambient", "diffuse", "specular", "shininess"}
    for key in params.keys():
        if key.startswith("integrator."):
            flags = params.flags(key)
            is_diff = not (flags & int(mi.ParamFlags.NonDifferentiable))
            assert is_diff == (key.split(".", 1)[1] in differentiable), key
    # A gradient asked of the grid data reaches it (it used to be refused); without one the render is primal.
    key = next(k for k in params.keys() if k.endswith("sigma_t.data"))
    dr.enable_grad(params[key])
    params.update()
    img = mi.render(scene, params=params, spp=1)
    dr.backward(dr.sum(img))
    assert np.abs(np.array(dr.grad(params[key]))).max() > 0.0
    dr.disable_grad(params[key])
    params.update()
    assert np.isfinite(np.array(mi.render(scene, spp=1))).all()


@pytest.mark.parametrize("name", ["demo.xml", "mni.xml", "absorb.xml"])
def test_the_bundled_scenes_name_their_integrator_as_the_readme_keys_do(name):
    # The README's keys (integrator.samples_per_voxel, integrator.tf_points_color) are the Mitsuba-loaded
    # bundled scenes' own: before, their <integrator> had no id and Mitsuba named it object_<address>, so
    # params["integrator.samples_per_voxel"] was a KeyError
    import rcq.scenes

    scene = mi.load_file(rcq.scenes.path(name))
    keys = [k for k in mi.traverse(scene).keys() if k.endswith(".samples_per_voxel")]
    assert keys == ["integrator.samples_per_voxel"], keys


def test_a_scan_scene_names_its_integrator(tmp_path):
    # rcq scene writes an XML around a scan: its integrator has id="integrator" too
    from rcq.cli import main

    data = np.zeros((4, 5, 6), np.float32)
    data[1:3, 1:4, 2:5] = 1.0
    np.save(tmp_path / "s.npy", data)
    assert main(["scene", str(tmp_path / "s.npy"), "-o", str(tmp_path / "s.xml")]) == 0
    scene = mi.load_file(str(tmp_path / "s.xml"))
    assert "integrator.samples_per_voxel" in mi.traverse(scene).keys()


def test_a_traversed_value_is_shown_as_it_was_given():
    # Mitsuba hands traversed floats back as float32: an optimiser's or a script's 0.9 reached the messages
    # as 0.8999999761581421 ("window needs lo <= hi (got lo=0.8999999761581421, hi=0.30000001192092896)").
    # Now a float32 value is shown by the shortest digits that give it back in float32.
    import rcq.scenes

    scene = mi.load_file(rcq.scenes.path("iso.xml"))
    params = mi.traverse(scene)
    params["integrator.tf_lo"], params["integrator.tf_hi"] = 0.9, 0.3
    with pytest.raises(OptionError) as e:
        params.update()
    assert "got lo=0.9, hi=0.3)" in str(e.value), str(e.value)
    params = mi.traverse(scene)
    params["integrator.samples_per_voxel"] = 0.1
    with pytest.raises(OptionError) as e:
        params.update()
    assert "(got 0.1)" in str(e.value), str(e.value)
