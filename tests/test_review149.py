"""review149: the film's splats on several Dr.Jit threads, and the suite's bit-for-bit comparisons of renders.

Mitsuba 3.9.1's ``ImageBlock::put`` adds each sample into the block with ``dr.scatter_reduce_packet_dynamic``
(the default mode); Dr.Jit 1.5.0 turns that, in LLVM, into ``ReduceMode.Expand`` for a target of at most 1M
entries (src/op.cpp, ``jitc_var_infer_reduce_mode``): one copy of the block per thread of the pool, written at
``thread_id * size + index``, and the copies added after the kernel (``reduce_expanded_impl``, copy 0 first).
``LLVMThreadState::launch`` (src/llvm_ts.cpp) splits a kernel of more packets than cores into ``2 * cores``
blocks (a 8x8 film at 4 spp: 256 lanes, 4 blocks of 64 lanes, 2 rows each) which nanothread gives to whichever
thread asks first: its worker (thread id 1) or the thread that waits on the kernel (id 0, helping in
``task_wait``). A pixel whose terms come from two blocks (the default gaussian filter spreads each sample over
5x5 pixels; a box filter's pixel straddles two blocks only where a block boundary splits its samples) is then
summed in an order that depends on that race. On one thread (``cores <= 1``: one block, no copies) the order
is the lanes'.
"""

from __future__ import annotations

import os

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest


def _sphere(rfilter: str | None, spp: int, res: int = 8):
    T = mi.ScalarTransform4f
    film = {"type": "hdrfilm", "width": res, "height": res}
    if rfilter is not None:
        film["rfilter"] = {"type": rfilter}
    return mi.load_dict({
        "type": "scene", "integrator": {"type": "raycast"},
        "sensor": {"type": "perspective", "fov": 40, "film": film,
                   "sampler": {"type": "independent", "sample_count": spp},
                   "to_world": T().look_at(origin=[1, 2, 4], target=[0, 0, 0], up=[0, 1, 0])},
        "env": {"type": "constant"},
        "ball": {"type": "sphere", "bsdf": {"type": "null"},
                 "interior": {"type": "homogeneous", "sigma_t": 0.5, "albedo": 0.0}}})


def _images(scene, threads: int, most: int, stop_at_two: bool):
    """The distinct images (their bytes) of up to ``most`` renders of ``scene`` on ``threads`` threads, with
    the calling thread made to help run each kernel (JitFlag.LaunchBlocking: ``task_wait`` right after the
    launch), which is what a busy or slow worker gives a render on its own."""
    seen = {}
    n = dr.thread_count()
    dr.set_thread_count(threads)
    blocking = dr.flag(dr.JitFlag.LaunchBlocking)  # (RCQ_TEST_LAUNCH_BLOCKING's, kept for the tests after)
    dr.set_flag(dr.JitFlag.LaunchBlocking, True)
    try:
        for _ in range(most):
            img = np.array(mi.render(scene, seed=1))
            seen.setdefault(img.tobytes(), img)
            if stop_at_two and len(seen) > 1:
                break
    finally:
        dr.set_flag(dr.JitFlag.LaunchBlocking, blocking)
        dr.set_thread_count(n)
    return list(seen.values())


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="the race needs two cores")
def test_a_gaussian_films_render_varies_in_its_last_bits_on_two_threads_and_not_on_one():
    """A user renders a film of Mitsuba's default (gaussian) filter at 4 spp twice, or two scenes that must render
    alike (test_review76: an 8x8 film in llvm_ad_spectral, a medium's sigma_t as <float> and as a grey <rgb>), and
    compares the images bit for bit. Before (stop 35's CI run): 1 ulp of both signs in row 0 (1.075103 against
    1.0751032), never here, where the worker thread takes all 4 blocks of so small a kernel before the main
    thread waits; with the main thread helping (LaunchBlocking) 40 renders of that 8x8 film gave 4 different
    images, 1 to 6 ulp apart in 134 of 192 values, and at 64x64 (llvm_ad_rgb, no LaunchBlocking) 10 renders gave
    3. Here, at 64x64 with LaunchBlocking: two threads give two images within a few ulp; one thread (the
    ``one_thread`` fixture) 1 image in 12 renders, and a box filter at 1 spp (each pixel one term) 1 image on two
    threads too: what the suite's bit-for-bit comparisons of renders rely on (review149's audit)."""
    gaussian = _sphere(None, 4, 64)
    one = _images(gaussian, 1, 12, stop_at_two=False)
    assert len(one) == 1
    box = _images(_sphere("box", 1), 2, 12, stop_at_two=False)
    assert len(box) == 1
    two = _images(gaussian, 2, 60, stop_at_two=True)
    if len(two) == 1:
        # how the OS schedules the two threads decides whether the race shows: 13 of 13 runs here showed it, but
        # a machine whose worker takes both blocks first would not; that is no failure of rcq's (the one-thread
        # and box-filter determinism above is what the suite relies on)
        pytest.skip("60 renders on two threads gave one image here: the race did not show on this machine")
    d = np.abs(two[0].view(np.int32).astype(np.int64) - two[1].view(np.int32))
    assert 1 <= d.max() <= 64, d.max()  # the last bits, not another image

