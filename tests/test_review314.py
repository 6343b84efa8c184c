"""review314: a replay's rays built from NumPy rows hash the replay kernel differently from call to call.

A user ran ``VolumeRenderer.backward`` on rays made as ``mi.Ray3f(mi.Point3f(*o.T.astype(np.float32)), ...)``
(what test_gradients' ``_reverse`` and test_review117/131/289 did): Dr.Jit's LLVM backend maps those NumPy rows and
traces each load ``align 1`` or ``align 64`` by where NumPy put the row, so the one replay kernel got another hash
whenever the placement changed and LLVM built it again (review308: 6 to 13 s a build, loaded; a two-media gradient
16.4 s mapped, 2.7 s aligned). Before: the rays at NumPy byte offsets 0, 4, 8, 12 gave different kernel sets (checked
here with ``BACKWARD_RAYS_ALIGNED = False``); after: :func:`rcq.backend.owned_copy` copies the evaluated leaves to
64-byte aligned memory in ``backward``, one kernel set for all four, and the same gradient.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import rcq.renderer as renderer_module
from rcq.backend import aligned_copy, owned_copy
from tests.conftest import grid_scene

KEY = "cube.interior_medium.sigma_t.data"
N = 40  # rays: row 1 of the transposed copy 160 bytes past row 0 (never on 64 bytes)


def _hash(p):
    """The hash of the one kernel that evaluates ``p.x * p.y + p.z`` (a fresh expression: no earlier result)."""
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
        dr.kernel_history()
        dr.eval(p.x * p.y + p.z)
        (launch,) = [k for k in dr.kernel_history() if k["type"] == dr.KernelType.JIT]
    return launch["hash"]


def _mapped(cls, a, off):
    """``cls`` (a Dr.Jit 3-vector type) of the (N, 3) array ``a``'s columns, each mapped by Dr.Jit from a NumPy
    view that starts ``4 off`` bytes past a 64-byte boundary (columns 48 floats = 192 bytes apart): offset 0 is
    aligned, 4, 8 and 12 bytes are not, whatever NumPy's allocator did."""
    base = aligned_copy(np.zeros(3 * 48 + 16, np.float32))
    cols = []
    for j in range(3):
        v = base[48 * j + off:48 * j + off + N]
        v[...] = a[:, j]
        cols.append(v)
    assert all(c.ctypes.data % 64 == 4 * off for c in cols)
    return cls(*cols)


def test_owned_copy_gives_dr_jits_own_kernel_wherever_numpy_put_the_rows():
    own = mi.Point3f(*(dr.arange(mi.Float, N) + float(k) for k in range(3)))
    dr.eval(own)
    ref = _hash(own)
    a = np.arange(3 * N, dtype=np.float32).reshape(N, 3)
    for off in range(4):
        mapped = _mapped(mi.Point3f, a, off)
        if off:
            assert _hash(mapped) != ref, off  # the mapped columns' kernel differs: the reference sees the alignment
        copied = owned_copy(mapped)
        assert _hash(copied) == ref, off
        assert np.array_equal(np.array(copied), a.T), off  # the same values, in the same order


def test_owned_copy_leaves_unevaluated_gradient_carrying_and_plain_values_alone():
    lazy = dr.arange(mi.Float, N) * 2.0  # unevaluated: a sensor's rays, fused into the kernel that reads them
    assert owned_copy(lazy).index == lazy.index
    g = mi.Float(np.arange(N, dtype=np.float32))
    dr.enable_grad(g)
    assert owned_copy(g).index == g.index  # a copy through NumPy would cut the gradient's graph
    assert owned_copy(1.5) == 1.5
    assert owned_copy(None) is None


def _backward_kernels(o, d, dL, off):
    """The JIT kernel hashes of one ``backward`` on 40 NumPy-mapped rays (:func:`_mapped` at ``off``), and the
    gradient."""
    rng = np.random.default_rng(3)
    data = rng.uniform(0, 1, (4, 5, 6)).astype(np.float32)
    scene = mi.load_dict(grid_scene(data, integrator={"type": "raycast"}, res=(8, 8), env=[0.5, 0.7, 1.0],
                                    scale=2.0))
    params = mi.traverse(scene)
    dr.enable_grad(params[KEY])
    params.update()
    ray = mi.Ray3f(_mapped(mi.Point3f, o, off), _mapped(mi.Vector3f, d, off))
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
        dr.kernel_history()
        scene.integrator().renderer.backward(scene, ray, None, _mapped(mi.Color3f, dL, off))
        g = np.array(dr.grad(params[KEY]))
        hashes = sorted(k["hash"] for k in dr.kernel_history() if k["type"] == dr.KernelType.JIT)
    return hashes, g


@pytest.mark.parametrize("aligned", [True, False])
def test_backward_traces_one_kernel_set_for_numpy_rays_at_any_offset(monkeypatch, aligned):
    """Rays towards the unit box from a sphere of radius 3, at offsets 0, 4, 8, 12 bytes: with the switch one set of
    kernel hashes and the same gradient; without it (the code before) more than one set (the mapped columns'
    ``align`` words), the same gradient (alignment changes no value)."""
    monkeypatch.setattr(renderer_module, "BACKWARD_RAYS_ALIGNED", aligned)
    rng = np.random.default_rng(11)
    o = rng.normal(size=(N, 3))
    o = 3 * o / np.linalg.norm(o, axis=1, keepdims=True)
    d = rng.uniform(-0.4, 0.4, (N, 3)) - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    dL = rng.uniform(0, 1, (N, 3))
    runs = [_backward_kernels(o, d, dL, off) for off in range(4)]
    assert np.abs(runs[0][1]).max() > 0  # a gradient to compare
    # the same values: a voxel's gradient is a scatter-add of at most 40 rays' float32 terms, in an order Dr.Jit's
    # threads choose (seen 1 ulp apart run to run): |reordering| <= 40 * 2^-24 * sum|terms| ~ 2.4e-6 sum|terms|,
    # taken as 1e-5 of the largest gradient
    for _, g in runs[1:]:
        assert np.abs(g - runs[0][1]).max() <= 1e-5 * np.abs(runs[0][1]).max()
    sets = {tuple(h) for h, _ in runs}
    assert (len(sets) == 1) if aligned else (len(sets) > 1), sets


def test_owned_copy_returns_a_vector_with_nothing_to_copy_as_it_is():
    """A sensor's lazy rays: the very object back (``backward`` then keeps the caller's ray, of its own type)."""
    lazy = mi.Point3f(dr.arange(mi.Float, N), 1.0, dr.arange(mi.Float, N) * 0.5)
    assert owned_copy(lazy) is lazy
