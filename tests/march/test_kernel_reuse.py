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


def _ops(fn):
    """(hash, cache_hit, operation count) of the largest kernel ``fn`` launches."""
    dr.kernel_history()
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
        fn()
        dr.sync_thread()
        hist = dr.kernel_history((dr.KernelType.JIT,))
    big = max(hist, key=lambda h: h.get("operation_count", 0))
    return big["hash"], bool(big.get("cache_hit")), big["operation_count"]


def test_jitter_toggled_through_traverse_has_a_kernel_each_way_and_compiles_neither_again():
    """review200: jitter on, off, on again through mi.traverse + params.update(). A kernel with jitter holds the
    sampler's draw and the shortened first segment, one without does not: two kernels (measured 886 and 858
    operations on this scene), each compiled once and reused, by hash and Dr.Jit's cache, when it comes back."""
    scene = load_scene(scene_path("demo.xml"), res="32")
    scene.integrator().set_options(jitter=False)

    def toggle(on):
        params = mi.traverse(scene)
        params["integrator.jitter"] = on
        params.update()
        assert scene.integrator().options.jitter is on
        return _ops(lambda: render(scene))

    off, _, off_ops = _ops(lambda: render(scene))
    on, _, on_ops = toggle(True)
    assert on != off and on_ops > off_ops  # the jittered kernel holds more work, not the same one
    assert toggle(False) == (off, True, off_ops)  # back to the first kernel, from the cache
    assert toggle(True) == (on, True, on_ops)  # and the jittered one too: no compile at a toggle
    assert toggle(False) == (off, True, off_ops)
