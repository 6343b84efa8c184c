"""review274: the throughput loop counted by kind in Dr.Jit's LLVM IR (issue 19, throughput).

The lead asked where the default's per-sample loop spends its work beside the plain Dr.Jit march
(``benchmarks/baseline.py``) and the lookup-only loop, by kind: gathers, loads and stores of loop state, selects,
divisions, transcendental calls, compares, branches (BENCHMARKS.md, "review274": 323 IR operations a packet
iteration against the plain march's 187 and the lookup-only loop's 80). ``benchmarks/review274_ir.py`` counts them
in the IR that ``dr.kernel_history()`` holds; these tests keep the counter honest (a hand-written loop whose counts
are read off by eye) and pin the two facts the table rests on: the march loop keeps its state in SSA registers
(``phi`` nodes, no load or store of state: Dr.Jit's symbolic loop), and it gathers eight values a sample (the
trilinear corners; the linear TF's points are registers, not a texture). The three bit-for-bit cuts review274 tried
(START_FROM_ZERO, HALF_DIRECTION, TF_SELECT_TREE: 323 -> 320 IR operations, frame 0.95 to 1.05 of before's, not
resolved) were reverted (commit bc385e8 holds them), so no switch of rcq is tested here.
"""

from __future__ import annotations

import os
import sys

import drjit as dr
import mitsuba as mi
import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BENCH_TF = "0 0 0 0 0; 0.15 0.2 0.3 0.8 0.02; 0.5 0.9 0.6 0.3 0.1; 0.9 1 1 0.9 0.5; 1 1 1 1 0.7"


def _counter():
    sys.path.insert(0, os.path.join(ROOT, "benchmarks"))
    try:
        import review274_ir
    finally:
        sys.path.pop(0)
    return review274_ir


# A loop as Dr.Jit writes one (its condition block's phis, the reduction of the active mask, the body's blocks).
# By eye: 3 state (two floats, one mask), a splat (insertelement + shufflevector: a broadcast, not work), 2
# gathers, 2 selects of which 1 by the loop's mask %p5, 1 fcmp, 1 fdiv, 1 fma call, 1 fadd, 1 store, 1 branch;
# the condition block's own operations: the and, the reduction and its branch (3).
HAND_IR = """
define void @k() {
l_4_cond:
    ; Symbolic loop: rcq_march
    %p1 = phi <16 x i1> [ %p0, %l_4_before ], [ %p9, %l_4_end ]
    %f2 = phi <16 x float> [ %f0, %l_4_before ], [ %f8, %l_4_end ]
    %f3 = phi <16 x float> [ %f0, %l_4_before ], [ %f7, %l_4_end ]
    %p5 = and <16 x i1> %p4, %p1
    %p5_red = call i1 @llvm.vector.reduce.or.v16i1(<16 x i1> %p5)
    br i1 %p5_red, label %l_4_body, label %l_4_done

l_4_body:
    %f6_1 = insertelement <16 x float> undef, float 0x3ff0000000000000, i32 0
    %f6 = shufflevector <16 x float> %f6_1, <16 x float> undef, <16 x i32> zeroinitializer
    %g1 = call <16 x float> @llvm.masked.gather.v16f32(<16 x ptr> %a, i32 4, <16 x i1> %p5, <16 x float> undef)
    %g2 = call <16 x float> @llvm.masked.gather.v16f32(<16 x ptr> %b, i32 4, <16 x i1> %p5, <16 x float> undef)
    %q = fcmp olt <16 x float> %g1, %g2
    %f10 = fdiv <16 x float> %g1, %g2
    %f11 = call <16 x float> @llvm.fma.v16f32(<16 x float> %f10, <16 x float> %f6, <16 x float> %f2)
    %f12 = fadd <16 x float> %f11, %f3
    %f7 = select <16 x i1> %q, <16 x float> %f12, <16 x float> %f3
    %f8 = select <16 x i1> %p5, <16 x float> %f11, <16 x float> %f2
    store <16 x float> %f8, ptr %out, align 64
    br label %l_4_end

l_4_end:
    br label %l_4_cond
}
"""


def test_counter_on_a_hand_written_loop():
    """The counts of ``HAND_IR``, read off by eye (see its comment)."""
    c = _counter().count(HAND_IR, "rcq_march")
    assert c["state"] == 3 and c["state_types"] == {"<16 x i1>": 1, "<16 x float>": 2}
    assert c["broadcasts"] == 1
    assert (c["gather"], c["select"], c["state_select"], c["fcmp"], c["fdiv"], c["store"], c["load"], c["br"]) == (
        2, 2, 1, 1, 1, 1, 0, 1)
    assert c["kinds"]["fma"] == 1 and c["kinds"]["fadd"] == 1
    # body: 2 gathers + fcmp + fdiv + fma + fadd + 2 selects + store + br (the splat not counted)
    assert c["body_ops"] == 10
    assert c["cond_ops"] == 3


def _density(n):
    """benchmarks/common.py's sphere_density, written again (the benchmark's volume at a small size)."""
    c = (np.arange(n, dtype=np.float32) + 0.5) / n - 0.5
    z, y, x = np.meshgrid(c, c, c, indexing="ij")
    r = np.sqrt(x * x + y * y + z * z)
    ripple = 0.08 * np.sin(40 * x) * np.sin(40 * y) * np.sin(40 * z)
    return np.clip(1.0 - (r / 0.42) ** 2 + ripple, 0.0, 1.0).astype(np.float32)


def _march_ir(kernel_tf):
    """The march kernel's IR of the throughput scene (benchmarks/common.py's volume_scene) at 40^3, 64^2."""
    T = mi.ScalarTransform4f()
    scene = mi.load_dict({
        "type": "scene",
        "integrator": {"type": "raycast", "samples_per_voxel": 2.0, "tf": "linear", "tf_points": BENCH_TF,
                       "order": "post", "shading": "none", "kernel_tf": kernel_tf},
        "sensor": {"type": "perspective", "fov": 32,
                   "to_world": T.look_at(origin=[2.2, 1.6, 3.4], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 64, "height": 64, "rfilter": {"type": "box"}}},
        "cube": {"type": "cube", "bsdf": {"type": "null"},
                 "interior": {"type": "heterogeneous", "albedo": 0.0,
                              "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(_density(40)[..., None]),
                                          "to_world": T.translate([-1, -1, -1]).scale(2)}}},
    })
    dr.kernel_history()
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
        dr.eval(mi.render(scene, spp=1))
        hist = dr.kernel_history((dr.KernelType.JIT,))
    irs = [h.get("ir") for h in hist]
    irs = [ir if isinstance(ir, str) else ir.getvalue() for ir in irs if ir is not None]
    irs = [ir for ir in irs if "Symbolic loop: rcq_march" in ir]
    assert irs, "no kernel holds the march's symbolic loop"
    return irs[0]


def test_march_loop_state_in_registers_eight_gathers():
    """The throughput scene's march loop (default and ``kernel_tf="literal"``): its state is the condition block's
    phis, 12 floats and the active mask (C and its compensation, 3 + 3; the depth and its compensation; T; the
    visit counter; the value and the segment length read ahead), none loaded or stored in the body; the body
    gathers 8 values (a trilinear lookup's corners: the TF's points are registers, no texture), divides nothing,
    and each state variable is kept by one select by the loop's mask (Dr.Jit's masking of inactive lanes)."""
    from tests.conftest import llvm_target

    counter = _counter()
    # (the lanes of this CPU's kernels: 16 on AVX-512, 8 on AVX2, where the session-32 fresh clone's AMD EPYC
    # found the 13 state variables as <8 x ...> and the test looked for <16 x ...>)
    target = llvm_target()
    w = target[2] if target is not None else 16
    for kernel_tf in ("parameter", "literal"):
        c = counter.count(_march_ir(kernel_tf), "rcq_march")
        assert c["state"] == 13 and c["state_types"] == {f"<{w} x i1>": 1, f"<{w} x float>": 12}, (kernel_tf, c)
        assert (c["load"], c["store"]) == (0, 0), (kernel_tf, c)
        assert c["gather"] == 8, (kernel_tf, c)
        assert c["fdiv"] == 0, (kernel_tf, c)
        assert c["state_select"] == c["state"], (kernel_tf, c)
