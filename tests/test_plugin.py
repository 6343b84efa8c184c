"""Loading raycast from XML and Python, and registration across variants."""

import mitsuba as mi
import numpy as np
import pytest

import rcq
from rcq.io.scene import load_scene, render
from tests.conftest import grid_scene, scene_path


def test_loads_from_xml_and_renders():
    scene = load_scene(scene_path("demo.xml"), res=16, spp=1)
    integ = scene.integrator()
    assert integ.options.tf is not None and integ.options.samples_per_voxel == 2.0
    img = render(scene)
    assert img.shape == (16, 16, 3) and np.isfinite(img).all() and img.max() > 0.05


def test_xml_defaults_reach_the_options():
    scene = load_scene(scene_path("layers.xml"), f=4, lo=10, hi=20)
    opts = scene.integrator().options
    assert opts.samples_per_voxel == 4.0 and opts.tf.lo == 10.0 and opts.tf.hi == 20.0


def test_loads_from_load_dict_and_set_options():
    integ = mi.load_dict({"type": "raycast", "samples_per_voxel": 3.0, "termination": 0.0})
    assert integ.options.samples_per_voxel == 3.0
    integ.set_options(samples_per_voxel=5.0)
    assert integ.options.samples_per_voxel == 5.0
    assert "RaycastIntegrator" in str(integ)


def test_json_tf_file_relative_to_scene(tmp_path):
    import json
    import shutil

    shutil.copy(scene_path("data/selfocc.vol"), tmp_path / "grid.vol")
    (tmp_path / "tf.json").write_text(json.dumps({"type": "window", "lo": 0.5, "hi": 2, "alpha": 1}), encoding="utf-8")
    xml = open(scene_path("selfocc.xml"), encoding="utf-8").read()
    xml = xml.replace("data/selfocc.vol", "grid.vol")
    xml = xml.replace('<string name="tf" value="linear"/>', '<string name="tf" value="tf.json"/>')
    xml = xml.replace('<string name="tf_points" value="0 $empty 0; 0.001 1 1 1 0.001; 1 1 1 1 1"/>', "")
    (tmp_path / "s.xml").write_text(xml, encoding="utf-8")
    scene = load_scene(str(tmp_path / "s.xml"))
    assert scene.integrator().options.tf.kind == "window"


def test_reregistered_after_variant_switch():
    # Register for llvm_ad_rgb (done by import), switch to another variant:
    # the callback must register raycast there too, and it must render.
    try:
        rcq.set_variant("llvm_ad_mono")
        assert mi.variant() == "llvm_ad_mono"
        scene = mi.load_dict(grid_scene(np.full((4, 4, 4), 0.5), env=[1.0, 1.0, 1.0], res=(4, 4)))
        img = np.array(mi.render(scene, spp=1))
        # T = exp(-0.5 * 2): slab of data 0.5, scale 1, depth 2.
        assert np.allclose(img, np.exp(-1.0), atol=1e-5)
    finally:
        rcq.set_variant("llvm_ad_rgb")
    assert mi.load_dict({"type": "raycast"}) is not None


def test_scalar_variant_is_refused_clearly():
    with pytest.raises(rcq.BackendError, match="JIT variant"):
        rcq.set_variant("scalar_rgb")


def test_integrator_class_is_module_level_and_isinstance():
    from rcq.plugins import raycast

    integ = mi.load_dict({"type": "raycast"})
    assert isinstance(integ, raycast.RaycastIntegrator) and isinstance(integ, mi.SamplingIntegrator)

    class Counting(raycast.RaycastIntegrator):  # subclassable like any Mitsuba Python integrator
        calls = 0

        def sample(self, *args, **kw):
            Counting.calls += 1
            return super().sample(*args, **kw)

    mi.register_integrator("rcq_counting", Counting)
    scene = mi.load_dict(grid_scene(np.full((4, 4, 4), 0.5), integrator={"type": "rcq_counting"}, res=(4, 4)))
    mi.render(scene, spp=1)
    assert Counting.calls == 1
    try:
        rcq.set_variant("llvm_ad_mono")  # the module is re-imported: its class derives from mono's base
        assert raycast.RaycastIntegrator.__mro__[1] is mi.SamplingIntegrator
        assert isinstance(mi.load_dict({"type": "raycast"}), raycast.RaycastIntegrator)
    finally:
        rcq.set_variant("llvm_ad_rgb")
    assert isinstance(mi.load_dict({"type": "raycast"}), raycast.RaycastIntegrator)
