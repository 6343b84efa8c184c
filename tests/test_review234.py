"""review234: the cost of a sample in the throughput loop (issue 19, throughput).

A user renders the throughput scene (256^3, f = 2, post, unshaded): its march loop is 404 x86 instructions an
iteration of 16 lanes (LLVM 19 -O3, ``benchmarks/kernel_asm.py``) with 97 stack references, against the plain Dr.Jit
march's 199 (16 gathers) and the lookup-only loop's 84. The linear TF's select chain is 116 of the 404 (a probe that
replaces it by a line: 288), and 33 of those are the reloads of its 45 opaque control-point constants, which LLVM
keeps as loop-invariant vector registers and spills. ``rcq.volume.classify.LITERAL_TF`` (off: it costs a march
kernel per TF, where ``tests/march/test_kernel_reuse.py`` asks for one per number of points) gives the forward
march's read-ahead the points as kernel literals: 371 instructions, 50 stack references; the frame 0.85 to 0.94 of
the opaque one's time in three alternated runs (A/A 0.94 to 1.03, load 7 to 11; BENCHMARKS.md "review234"). The same
float32 values in the same operations: the same colours and opacities, images and sample counts bit for bit, checked
here.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from rcq.io.scene import render
from rcq.optics.transfer import SEARCH_FROM, LinearTF
from tests.conftest import grid_scene

#: TFs of 1, 2, 5 and 31 points (the select chain) and 33 (the search, which takes no literals): opacities 0 and 1,
#: colours 0 and 1, a point at 0.5 (a grid value below), equal opacities on a segment (slope 0)
_TFS = {
    1: "0.5 0.3 0.6 0.9 0.25",
    2: "0 0 0 0 0; 1 1 1 1 1",
    5: "0 0 0 0 0; 0.15 0.2 0.3 0.8 0.02; 0.5 0.9 0.6 0.3 0.1; 0.9 1 1 0.9 0.5; 1 1 1 1 0.7",
}


def _many(K: int, rng) -> str:
    x = np.sort(rng.choice(np.arange(1, 300), K - 2, replace=False)) / 100.0
    x = np.concatenate([[0.0], x, [3.0]])
    rows = [[x[i], *rng.choice([0.0, 1.0, rng.uniform()], 3), rng.choice([0.0, 1.0, 0.5, rng.uniform()])]
            for i in range(K)]
    rows[K // 2][0] = 0.5  # a grid value exactly at a control point
    x = sorted({float(r[0]) for r in rows})
    rows = [[x[i], *rows[i][1:]] for i in range(len(x))]
    return "; ".join(" ".join(f"{c:.9g}" for c in r) for r in rows)


def _grid(rng, shape=(18, 15, 13)):
    """Values in [0, 3) with exact zeros, exact control-point values (0.5, 0.15, 1) and ties."""
    data = rng.uniform(0.0, 3.0, shape).astype(np.float32)
    data[rng.uniform(size=shape) < 0.15] = 0.0
    data[rng.uniform(size=shape) < 0.1] = 0.5
    data[rng.uniform(size=shape) < 0.05] = np.float32(0.15)
    data[rng.uniform(size=shape) < 0.05] = 1.0
    data[:4] = 0.0
    return data


def _render(scene):
    renderer = scene.integrator().renderer
    renderer.count_samples, renderer.last_steps = True, None
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history()
        img = np.array(render(scene))
        hist = dr.kernel_history((dr.KernelType.JIT,))
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    irs = [h.get("ir") for h in hist]
    irs = [ir if isinstance(ir, str) else ir.getvalue() for ir in irs if ir is not None]
    march = [h["hash"] for h, ir in zip([h for h in hist if h.get("ir") is not None], irs, strict=True)
             if "rcq_march" in ir]
    return img, np.array(renderer.last_steps), march


# slow tier (session 35): K = 1, 5 and 31 with the march options; the default run keeps every K in [options0-1] to
# [options0-33], and each option with K = 2 and K = SEARCH_FROM + 1 (the search's), e.g. in [options2-33]
@pytest.mark.parametrize("options, K", [
    pytest.param(o, K, id=f"options{i}-{K}", marks=[] if i == 0 or K in (2, SEARCH_FROM + 1) else [pytest.mark.slow])
    for i, o in enumerate([{}, {"samples_per_voxel": 0.7, "termination": 0.2}, {"jitter": True}])
    for K in [1, 2, 5, 31, SEARCH_FROM + 1]])
def test_literal_points_change_no_pixel_and_no_sample(rng, monkeypatch, K, options):
    """A user renders post-classified, unshaded (the march reads ahead with the TF's finite-value form); with
    ``LITERAL_TF`` on, the image and every ray's sample count are those of the opaque points bit for bit."""
    import rcq.volume.classify as classify

    tf = _TFS.get(K) or _many(K, rng)
    integ = {"type": "raycast", "samples_per_voxel": 1.7, "tf": "linear", "tf_points": tf, **options}
    scene = mi.load_dict(grid_scene(_grid(rng), integrator=integ, res=(19, 16), env=[0.3, 0.4, 0.5]))
    monkeypatch.setattr(classify, "LITERAL_TF", False)
    before, before_steps, _ = _render(scene)
    monkeypatch.setattr(classify, "LITERAL_TF", True)
    now, now_steps, _ = _render(scene)
    assert np.array_equal(now, before)
    assert np.array_equal(now_steps, before_steps)
    assert before_steps.sum() > 0 and np.any(before > 0.0)


def test_literal_points_are_literals_in_the_march(rng, monkeypatch):
    """Two TFs of 5 points: opaque (as shipped), one march kernel for both (the kernel-reuse property); with
    ``LITERAL_TF`` on, the points are in the kernel, so each TF has its own (what the switch costs, and that it is
    taken: the kernel differs from the opaque one's)."""
    import rcq.volume.classify as classify

    data = _grid(rng)
    other = _TFS[5].replace("0.9 1 1 0.9 0.5", "0.9 1 0.8 0.9 0.45")

    def hashes(points):
        integ = {"type": "raycast", "samples_per_voxel": 1.7, "tf": "linear", "tf_points": points}
        return set(_render(mi.load_dict(grid_scene(data, integrator=integ, res=(9, 8))))[2])

    monkeypatch.setattr(classify, "LITERAL_TF", False)
    opaque = hashes(_TFS[5])
    assert len(opaque) == 1 and hashes(other) == opaque
    monkeypatch.setattr(classify, "LITERAL_TF", True)
    lit, lit_other = hashes(_TFS[5]), hashes(other)
    assert len(lit) == 1 and lit != opaque and lit_other != lit


def test_literal_eval_is_the_opaque_one_bit_for_bit(rng):
    """``LinearTF.eval`` with ``literal`` at random values and at the hard ones (each control point, its float32
    neighbours, 0, 1, below the first and beyond the last point): the same colours and opacities as opaque."""
    for K in (1, 2, 5, 31):
        tf = LinearTF([[float(c) for c in r.split()] for r in (_TFS.get(K) or _many(K, rng)).split(";")])
        x = tf.points[:, 0].astype(np.float32)
        hard = np.concatenate([x, np.nextafter(x, np.float32(-np.inf)), np.nextafter(x, np.float32(np.inf)),
                               np.float32([0.0, 1.0, -5.0, 7.0, -0.0])])
        v = mi.Float(np.concatenate([hard, rng.uniform(-0.5, 3.5, 4000).astype(np.float32)]))
        dr.eval(v)
        for finite in (False, True):
            c0, a0 = tf.eval(v, finite=finite)
            c1, a1 = tf.eval(v, finite=finite, literal=True)
            for p, q in ((a0, a1), *zip(c0, c1, strict=True)):
                assert np.array_equal(np.array(p).view(np.uint32), np.array(q).view(np.uint32))
