"""Session 27's lead: small mends found by the session's helpers.

``order='preintegrated'`` with ``opacity_correction=false`` (review249's finding): the table integrates the TF
over each segment's own length, so the correction is in the table whatever the option says; a sweep of
``opacity_correction`` there rendered identical images and called them a comparison. Before: ``unused`` said
None. After: it names the order and what to set, and the images are bit-equal (the property the message claims:
measured 0.0 max difference at f = 1 and 4 on the demo)."""
import numpy as np
import pytest


def test_preintegrated_ignores_opacity_correction_and_says_so():
    import mitsuba as mi

    from rcq.io.scene import load_scene
    from rcq.options import RaycastOptions
    from rcq.scenes import path as scene_path

    def said(order):
        return RaycastOptions(order=order, tf="linear", tf_points="0 0 0 0 0; 1 1 1 1 1").unused("opacity_correction")

    assert "order='preintegrated'" in said("preintegrated")
    assert said("post") is None and said("pre") is None
    images = {}
    for oc in (True, False):
        scene = load_scene(scene_path("demo.xml"), res="12", f="4")
        scene.integrator().set_options(order="preintegrated", shading="none", opacity_correction=oc)
        images[oc] = np.array(mi.render(scene, spp=1, seed=0))
    assert images[True].max() > 0.0
    assert np.array_equal(images[True], images[False])


# slow tier (session 35): [pre]; the default run keeps the guard (the option changes the image where the rule says
# None) in [post], and the rule's None for pre in ::test_preintegrated_ignores_opacity_correction_and_says_so
@pytest.mark.parametrize("order", ["post", pytest.param("pre", marks=pytest.mark.slow)])
def test_other_orders_do_use_opacity_correction(order):
    """The guard: where the rule says None, the option must change the image (at f = 4 every sample's opacity
    is the TF's alpha with the correction off, 1 - (1 - alpha)^(1/4) with it on: larger off)."""
    import mitsuba as mi

    from rcq.io.scene import load_scene
    from rcq.scenes import path as scene_path

    images = {}
    for oc in (True, False):
        scene = load_scene(scene_path("demo.xml"), res="12", f="4")
        scene.integrator().set_options(order=order, shading="none", opacity_correction=oc)
        images[oc] = np.array(mi.render(scene, spp=1, seed=0))
    assert np.abs(images[True] - images[False]).max() > 1e-2
