r"""review118 (issue 17, goal 3): a post-classified TF's data gradient reads the scene's tensor in place.

A user differentiates a TF-mode image with respect to the grid's data (``mi.traverse(scene)``'s
``...sigma_t.data``, ``mi.render(scene, params)`` and ``dr.backward``). Before, the gradient plan gathered a
padded copy of the tensor (an edge padding by 3 voxels, through an index map), the replay's lookups read that
copy, their adjoint scatter-added into the copy's gradient, and the copy's adjoint (the padding gather's)
scatter-added that into the tensor's: on the 197 x 233 x 189 MNI grid at 256^2 a 9.5 M-element gather (3.7 ms),
a 38 MB gradient cleared (3.6 ms) and a 9.5 M-element scatter (5.6 ms) per gradient, of a 71 ms backward
(Dr.Jit's kernel history, idle). Now (:class:`rcq.volume.packed.TensorLookup`) each corner's index is the
clipped coordinate times the tensor's stride, the voxel the padded copy holds there: the same values, and the
replay's gathers scatter into the tensor's gradient directly (BENCHMARKS.md, "review118": 4.75x to 4.20x of a
forward render under load in one process).

What is checked, on one thread (a scatter-add's order is then the kernel's): the image and the reverse-mode
gradient against the padded copy's (``VolumeRenderer.tensor_lookup = False``, the code before), for clamped,
repeated and mirrored borders, post-classified unshaded and Phong (its 32-voxel stencil of central differences
reads two voxels beyond the cell) and pre-integrated (its lookups at the segments' ends). An interior voxel has one
padded copy, so its sum is the same terms in the same order: equal bit for bit. A border voxel's copies were summed
one by one and then added together; now its terms go into one sum, in another order, so it moves by rounding only:
at most :math:`2(m - 1)u` of the sum of its terms' magnitudes for m terms (Higham, Thm. 4.4; u = 2^-24), bounded
here by 1e-5 of the gradient's largest entry (a voxel takes at most some hundreds of terms from 2 x 12 x 10 rays;
measured: 2e-7 to 1e-6 with clamped borders; repeated and mirrored ones read no padding, so there every voxel is
equal bit for bit). The forward-mode derivative (a tangent on the data, ``dr.forward_to``) gathers the same tangent
values: equal bit for bit everywhere. The grid's outermost voxels are non-zero and steep (the TF's slope is not
zero there), and the camera sees past the box's faces, so the padding's clamped reads carry gradient.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from rcq.renderer import VolumeRenderer
from rcq.volume.lookup import DataLookup
from rcq.volume.packed import TensorLookup
from tests.conftest import grid_scene

W, H = 12, 10
DATA = "cube.interior_medium.sigma_t.data"
PTS = "0 0.1 0.2 0.9 0.05; 0.35 0.9 0.4 0.1 0.5; 0.7 0.3 0.8 0.5 0.25; 1 0.95 0.9 0.2 0.9"
SHAPE = (7, 6, 5)  # (Z, Y, X): every voxel of a 5 x 6 x 7 grid is within 2 of a face; 3 x 4 x 5 interior ones


def _data():
    rng = np.random.default_rng(118)
    data = rng.uniform(0.05, 1.0, SHAPE).astype(np.float32)
    data[3, 2, 2] = 0.35  # exactly on a TF point (a kink of the TF: its slope jumps)
    return data


def _scene(shading, wrap, order="post"):
    d = grid_scene(_data(), integrator={"type": "raycast", "tf": "linear", "tf_points": PTS, "shading": shading,
                                        "samples_per_voxel": 3, "order": order},
                   res=(W, H), env=[0.5, 0.7, 1.0], scale=1.0,
                   to_world=mi.ScalarTransform4f().rotate([1, 1, 0], 25))
    d["sensor"] = {"type": "perspective", "fov": 50,
                   "to_world": mi.ScalarTransform4f().look_at(origin=[0.6, 0.9, 3.6], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": W, "height": H, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 2}}
    if shading == "phong":
        d["sun"] = {"type": "directional", "direction": [-0.3, -1.0, -0.5], "irradiance": 2.0}
    d["cube"]["interior"]["sigma_t"]["wrap_mode"] = wrap
    return mi.load_dict(d)


def _weights(seed=3):
    return mi.TensorXf(np.random.default_rng(seed).uniform(0, 1, (H, W, 3)).astype(np.float32))


def _reverse(scene, tensor: bool, monkeypatch):
    monkeypatch.setattr(VolumeRenderer, "tensor_lookup", tensor)
    # the replay through AD, whose gathers read the tensor in place or the padded copy (review160's compact flush,
    # which would take this scene's second gradient, reads neither through AD)
    monkeypatch.setattr(VolumeRenderer, "tf_compact_cells", False)
    params = mi.traverse(scene)
    dr.enable_grad(params[DATA])
    params.update()
    img = mi.render(scene, params, seed=5)
    dr.backward(dr.sum(img * _weights(), axis=None))
    g = np.array(dr.grad(params[DATA]), dtype=np.float64).reshape(SHAPE)
    dr.set_grad(params[DATA], 0)
    dr.disable_grad(params[DATA])
    params.update()
    return np.array(img), g


def _interior():
    m = np.zeros(SHAPE, bool)
    m[1:-1, 1:-1, 1:-1] = True
    return m


#: (session 34) the default run's diagonal: each wrap once, each order and shading once
_IN_PLACE_DEFAULT = {("post", "none", "clamp"), ("post", "phong", "repeat"), ("preintegrated", "none", "mirror")}


# slow tier (session 34): the default run keeps the in-place read's gradient against the padded copy's for every wrap
# and every order and shading in tests/test_review118.py::test_the_data_gradient_read_in_place_is_the_padded_copy_s
# [post-none-clamp], [post-phong-repeat], [preintegrated-none-mirror] (the same code per wrap and per order)
@pytest.mark.parametrize("order,shading,wrap", [
    pytest.param(o, sh, w, id=f"{o}-{sh}-{w}", marks=() if (o, sh, w) in _IN_PLACE_DEFAULT else pytest.mark.slow)
    for o, sh in (("post", "none"), ("post", "phong"), ("preintegrated", "none"))
    for w in ("clamp", "repeat", "mirror")])
def test_the_data_gradient_read_in_place_is_the_padded_copy_s(one_thread, monkeypatch, order, shading, wrap):
    scene = _scene(shading, wrap, order)
    seen = []
    make = TensorLookup.of.__func__

    def noting(cls, *a, **k):
        seen.append(1)
        return make(cls, *a, **k)

    monkeypatch.setattr(TensorLookup, "of", classmethod(noting))
    img_new, new = _reverse(scene, True, monkeypatch)
    assert seen, "the gradient plan did not read the tensor in place"
    n = len(seen)
    img_old, old = _reverse(scene, False, monkeypatch)
    assert len(seen) == n  # the code before: the padded copy
    assert np.array_equal(img_new, img_old)
    assert np.abs(old).max() > 0
    inner = _interior()
    # gradient on both kinds of voxel, so both comparisons below compare something
    assert np.count_nonzero(old[inner]) > 10 and np.count_nonzero(old[~inner]) > 10
    if order == "preintegrated":
        # the data's least and largest voxel also get the table range's share (review117), added into the
        # tensor's gradient apart from their lookups' terms: in another order against the padded copy's fold
        d = _data()
        inner &= (d != d.min()) & (d != d.max())
    assert np.array_equal(new[inner], old[inner])
    assert np.abs(new - old).max() <= 1e-5 * np.abs(old).max()


def test_the_forward_derivative_read_in_place_is_the_padded_copy_s(one_thread, monkeypatch):
    tangent = np.random.default_rng(7).normal(size=SHAPE).astype(np.float32).ravel()
    out = []
    for tensor in (True, False):
        monkeypatch.setattr(VolumeRenderer, "tensor_lookup", tensor)
        scene = _scene("phong", "clamp")
        params = mi.traverse(scene)
        dr.enable_grad(params[DATA])
        params.update()
        img = mi.render(scene, params, seed=5)
        dr.set_grad(params[DATA], mi.Float(tangent))
        out.append(np.array(dr.forward_to(img)))
    assert np.abs(out[0]).max() > 0
    assert np.array_equal(out[0], out[1])


def test_physical_mode_keeps_the_padded_copy(one_thread, monkeypatch):
    """Physical absorption's replay by cells scatters into a padded grid of its own and folds it through the
    padded copy (rcq.march.adjoint.Replay.by_cells): its plan keeps :meth:`DataLookup.attached`."""
    scene = mi.load_dict(grid_scene(_data(), res=(W, H), env=[0.5, 0.7, 1.0], scale=2.0))
    R = scene.integrator().renderer
    params = mi.traverse(scene)
    key = "cube.interior_medium.sigma_t.data"
    dr.enable_grad(params[key])
    params.update()
    plan = R.gradient_plan(scene)
    assert type(plan.grid.lookup) is DataLookup


def _expand_copies_made(threads):
    """The copies Dr.Jit's Expand mode makes of a 16-float target on ``threads`` threads: the bytes its clearing
    kernel clears (Dr.Jit's kernel history gives a zero memset's size in bytes) over 16 floats of 4 bytes."""
    n = dr.thread_count()
    dr.set_thread_count(threads)
    try:
        dr.kernel_history_clear()
        dr.set_flag(dr.JitFlag.KernelHistory, True)
        t = dr.zeros(mi.Float, 16)
        dr.scatter_reduce(dr.ReduceOp.Add, t, mi.Float(1.0), dr.arange(mi.UInt32, 16), mode=dr.ReduceMode.Expand)
        dr.eval(t)
        sizes = [k["size"] for k in dr.kernel_history() if k.get("type") == dr.KernelType.Memset]
        dr.set_flag(dr.JitFlag.KernelHistory, False)
        assert np.array_equal(np.array(t), np.ones(16))  # each element added once, whatever the copies
        return max(sizes) // (16 * 4), dr.thread_count()
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
        dr.set_thread_count(n)


@pytest.mark.skipif(not mi.variant().startswith("llvm"), reason="Expand copies are the LLVM backend's")
@pytest.mark.parametrize("threads", [1, 2, 3])
def test_expand_copies_counts_one_copy_per_thread(threads):
    """rcq.march.adjoint.expand_copies (the packed flush's memory estimate) read the clearing kernel's size,
    which is in bytes, as floats: 8 copies on 2 threads where Dr.Jit makes 2 (and the BENCHMARKS sections and
    docstrings that sized the MNI grid's packed array at 2.2 GB from it: 0.6 GB). Now dr.thread_count()."""
    from rcq.march.adjoint import expand_copies

    made, count = _expand_copies_made(threads)
    assert made == count == threads
    n = dr.thread_count()
    dr.set_thread_count(threads)
    try:
        assert expand_copies() == made
    finally:
        dr.set_thread_count(n)


@pytest.mark.skipif(not mi.variant().startswith("llvm"), reason="Expand copies are the LLVM backend's")
def test_packed_pays_decides_as_before_on_two_threads():
    """The packet flush's rule, its constants rescaled with the copies (64 MiB and 1/4 against 256 MiB and 1/16
    with 8 copies counted), decides as before on 2 threads: the array (8 floats per cell, 2 copies, 4 bytes)
    fits where 4 * 8 n * 2 <= 64 MiB, n <= 2^20 (before: 4 * 8 n * 8 <= 256 MiB, the same); the samples pay
    where s >= 8 n * 2 / 4 = 4 n (before: 8 n * 8 / 16 = 4 n)."""
    from rcq.march.adjoint import packed_pays

    n = dr.thread_count()
    dr.set_thread_count(2)
    try:
        big = 2**20
        assert packed_pays(big, 4 * big) and not packed_pays(big + 1, 4 * (big + 1))
        assert packed_pays(1000, 4000) and not packed_pays(1000, 3999)
        # the density tomography's 64^3 grid (70^3 padded) at 5 views of 64^2, f = 2: not packed (measured slower)
        assert not packed_pays(70**3, 64 * 64 * 2 * 64)
        # the absorb scene at 256^2 (48^3, 54^3 padded, f = 2): packed
        assert packed_pays(54**3, 256 * 256 * 2 * 48)
    finally:
        dr.set_thread_count(n)
