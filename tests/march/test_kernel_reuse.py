"""No recompilation between frames: new TF values, a new f, a new camera reuse the kernel."""

import drjit as dr
import mitsuba as mi
import numpy as np

from rcq.io.scene import load_scene, render
from rcq.optics.transfer import LinearTF
from tests.conftest import scene_path


def _launch(fn):
    """(hash, cache_hit) of the largest kernel ``fn`` launches."""
    dr.kernel_history()
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
        fn()
        dr.sync_thread()
        hist = dr.kernel_history((dr.KernelType.JIT,))
    big = max(hist, key=lambda h: h.get("operation_count", 0))
    return big["hash"], bool(big.get("cache_hit"))


def _move(scene, origin):
    params = mi.traverse(scene.sensors()[0])
    params["to_world"] = mi.ScalarTransform4f().look_at(origin=origin, target=[0, 0, 0], up=[0, 1, 0])
    params.update()


def test_kernel_is_reused_across_frames():
    scene = load_scene(scene_path("demo.xml"), res="32")
    h0, _ = _launch(lambda: render(scene))
    assert _launch(lambda: render(scene)) == (h0, True)  # the same frame again
    # New TF values (same kind and number of points) and a new rate: TF
    # numbers and the step are opaque kernel inputs, not literals.
    pts = scene.integrator().options.tf.points.copy()
    pts[:, 4] = np.clip(pts[:, 4] * 0.5, 0, 1)
    scene.integrator().set_options(tf=LinearTF(pts), samples_per_voxel=5.0)
    assert _launch(lambda: render(scene)) == (h0, True)
    # A camera loaded from XML is a literal in Mitsuba's kernel until it is
    # first updated through mi.traverse (then opaque): one new kernel on the
    # first move, none after.
    _move(scene, [3.0, 1.0, 2.5])
    h1, _ = _launch(lambda: render(scene))
    for origin in ([2.0, 2.0, 2.5], [-3.0, 0.5, 1.0]):
        _move(scene, origin)
        assert _launch(lambda: render(scene)) == (h1, True)
