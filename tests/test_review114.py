r"""A user's review: kernel reuse in scenes with nested media, where rcq probes each medium shape's
orientation (:func:`rcq.volume.grid.inside_out`: 14 rays traced from outside its box, read back).

Dr.Jit's LLVM backend maps a NumPy array's memory instead of copying it, and marks the array unaligned
unless it starts on a multiple of 64 bytes (16 float32 lanes): its loads are then ``align 1`` instead of
``align 64`` in the kernel's IR, another kernel (another hash) for the same computation (measured here:
``mi.Float(buf[off:off + 14])`` gives the ``align 64`` kernel for off = 0 and 16, ``align 1`` for the 14
offsets between). The probe built its rays from ``origin.T.astype(np.float32)``'s rows, each one 56-byte
NumPy buffer wherever the allocator put it, so which of its two 14-lane kernels (121 and 57 operations) a frame
launched depended on where NumPy allocated an array: tests/test_review7.py's kernel-reuse tests failed at
random (about 1 run in 5 of its Phong test then its preintegrated one in one process; the frames' kernel
lists differed only in these two kernels, whose IR differed only in two loads' and two stores' ``align``).
Now the probe's rays come from :func:`rcq.backend.device_array` (a 64-byte aligned copy)."""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from rcq.volume.grid import inside_out
from tests.test_review102 import NULL, UNIT_BOX, T, _medium, _ref, _scene


def _hashes(fn) -> list:
    dr.kernel_history()
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
        fn()
        dr.sync_thread()
        hist = dr.kernel_history((dr.KernelType.JIT,))
    return sorted(h["hash"] for h in hist)


def _nested():
    """A sphere of medium B inside a cube of medium A (the sphere's exterior A: Mitsuba's nested media)."""
    return _scene({"ma": _medium(vol_to_world=T().scale(2.0) @ UNIT_BOX),
                   "mb": _medium(vol_to_world=T().scale(0.9) @ UNIT_BOX),
                   "cube": {"type": "cube", "to_world": T().scale(2.0), "bsdf": NULL, "interior": _ref("ma")},
                   "ball": {"type": "sphere", "radius": 0.9, "bsdf": NULL, "interior": _ref("mb"),
                            "exterior": _ref("ma")}}, res=8, integrator={"type": "raycast"})


def _held(k):
    """``k`` live 56-byte NumPy buffers (14 float32: the size of one coordinate of the probe's 14 rays): a
    user's script holding arrays moves where NumPy puts the probe's next ones (measured: 0 to 11 such arrays
    held gave 7 distinct kernel sets of the probe before; 168-byte ones, 1)."""
    return [np.empty(14, np.float32) for _ in range(k)]


def test_the_orientation_probe_launches_the_same_kernels_wherever_numpy_allocates():
    """A user's script holds some NumPy arrays (0 to 23 here, of the size of the rays' coordinates) while rcq
    probes a medium shape's orientation. Before: the probe's two kernels were the ``align 64`` or the ``align 1``
    variant as its rays' NumPy buffers happened to fall, 5 or more distinct kernel sets over
    the 24 calls in each of 6 runs (a new
    compilation, and a kernel-reuse check failing, whenever the variant changed). Now one set of kernels
    for all 24, and the same answer (a sphere faces outwards; mirrored by a negative scale, inwards)."""
    scene = mi.load_dict(_nested())
    ball = [s for s in scene.shapes() if s.id() == "ball"][0]
    seen, answers = set(), set()
    for k in range(24):
        keep = _held(k)
        out = []
        seen.add(tuple(_hashes(lambda out=out: out.append(inside_out(scene, ball)))))
        answers.add(out[0])
        del keep
    assert answers == {False}
    assert len(seen) == 1, [len(h) for h in seen]
    turned = mi.load_dict({"type": "scene", "ball": {"type": "sphere", "to_world": T().scale([-1, 1, 1]),
                                                      "bsdf": NULL, "interior": _medium()}})
    assert inside_out(turned, turned.shapes()[0]) is True


def test_a_nested_media_scene_reuses_its_kernels_after_params_update():
    """A user fits (or animates) the inner medium's density of a nested-media scene (a sphere of B in a cube
    of A): new data through ``mi.traverse`` / ``params.update()`` every frame, with the script's own NumPy
    arrays coming and going between frames. Each frame runs the orientation probe (the grids are read again).
    Before: the frames' kernel lists differed in the probe's two 14-lane kernels whenever its NumPy buffers'
    64-byte alignment changed (here 6 or 7 of the 7 frames after the first, in each of 6 runs). Now all
    frames launch the same kernels, and each image is a fresh scene's with that data (so the data does reach
    the kernel). (review319: 4 frames, not 8: 38 s warm at load 32, two renders a frame; a frame after the first
    launched the first's kernels before with a chance of 1 or 0 in 7, all 3 of them about 1/343 or less.)"""
    d = _nested()
    scene = mi.load_dict(d)
    key = "mb.sigma_t.data"
    base = np.array(mi.traverse(scene)[key])
    with dr.suspend_grad():
        mi.render(scene, seed=0)
    hashes, images = [], []
    factors = (0.8, 0.9, 1.1, 1.2)
    for i, factor in enumerate(factors):
        keep = _held(3 * i % 11)
        params = mi.traverse(scene)
        params[key] = mi.TensorXf((base * factor).astype(np.float32))
        params.update()
        with dr.suspend_grad():
            hashes.append(_hashes(lambda: mi.render(scene, seed=0)))
            images.append(np.array(mi.render(scene, seed=0)))
        del keep
    # the fresh scenes after the frames: a live scene's shapes change the frames' shape calls (their table)
    for i in (0, len(factors) - 1):
        fresh = mi.load_dict(d)
        fp = mi.traverse(fresh)
        fp[key] = mi.TensorXf((base * factors[i]).astype(np.float32))
        fp.update()
        with dr.suspend_grad():
            ref = np.array(mi.render(fresh, seed=0))
        assert np.abs(ref - 1.0).max() > 0.05 and np.abs(images[i] - ref).max() <= 1e-6, factors[i]
        del fresh, fp
    assert len(hashes[0]) >= 2
    assert all(h == hashes[0] for h in hashes), [i for i, h in enumerate(hashes) if h != hashes[0]]
