"""review207: a shorter march loop body for the throughput frame (issue 19, "Fewer gathers per sample").

Counted in the throughput render's march loop (LLVM 19 -O3 for sapphirerapids, ``benchmarks/kernel_asm.py``;
BENCHMARKS.md, "review207"): 419 instructions a sample before. Four cuts, each behind a switch, each the same
image and the same per-ray sample counts bit for bit:

* ``rcq.optics.composite.floating.GUARD_NONZERO``: the compensated sums' guard for a sample of depth 0 selected
  the old sum where the sample is empty, ``select(zero, s, t)``; Dr.Jit's loop then selects
  ``select(active, new, old)``. With the guard written the loop mask's way round, ``select(~zero, t, s)``, LLVM
  folds the two into one masked operation per sum: 419 -> 396.
* (``rcq.volume.packed.APRON``, bricks stored with their cells' far corners, 419 -> 404, shipped off and removed
  by review219: no win in five alternated A/B runs, at 1.42 times the grid's memory; BENCHMARKS.md "review219".)
* ``rcq.march.march.COUNT_FROM_VISITS``: the per-ray sample count, a float of loop state and an add a sample, is
  counted after the loop from where the visit counter stopped: 419 -> 412. (And a user's tiled render, which never
  reads the counts, no longer evaluates them: ``rcq.renderer.TILED_COUNT_ASKED``.)
* ``rcq.optics.composite.floating.EXP_NONPOSITIVE``: the transmittance's exponential without ``dr.exp``'s
  overflow case, which :math:`e^{-\\tau}`, :math:`\\tau \\ge 0`, never takes.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from rcq.io.scene import render
from tests.conftest import grid_scene

_TF = "0 0 0 0 0; 0.5 1 0.5 0 0.4; 3 0 0.5 1 0.9"

_SWITCHES = [("rcq.march.march", "COUNT_FROM_VISITS"),
             ("rcq.optics.composite.floating", "GUARD_NONZERO"), ("rcq.optics.composite.floating", "EXP_NONPOSITIVE")]


def _set_all(monkeypatch, value: bool):
    import importlib
    for mod, name in _SWITCHES:
        monkeypatch.setattr(importlib.import_module(mod), name, value)


def _march_ir():
    """The IR of the last traced kernel that holds the march's loop."""
    irs = [k.get("ir") for k in dr.kernel_history()]
    irs = [ir if isinstance(ir, str) else ir.getvalue() for ir in irs if ir is not None]
    return max([ir for ir in irs if "rcq_march" in ir], key=len)


def _render(scene, count=True):
    """(image, per-ray sample counts or None, the march kernel's IR) of one render, the grid stored anew (the
    bricks' layout is made when the grid is stored)."""
    renderer = scene.integrator().renderer
    renderer.count_samples = count
    renderer.last_steps = None
    grid = getattr(renderer, "_grid", None)
    if grid is not None and grid.lookup is not None:
        grid.store(grid.data_format or "float32")
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history()
        img = np.array(render(scene))
        ir = _march_ir()
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    steps = None if renderer.last_steps is None else np.array(renderer.last_steps)
    return img, steps, ir


def _loop_phis(ir: str) -> int:
    """The float loop-state variables of the march's symbolic loop (its phis)."""
    body = ir.split("Symbolic loop: rcq_march", 1)[1]
    body = body.split("_body:", 1)[0]
    return body.count("phi <16 x float>") + body.count("phi <8 x float>") + body.count("phi <4 x float>")


def _grid(rng, shape=(26, 21, 19)):
    """Random values in [0, 3) with exact zeros, exact TF control points (0.5) and ties, and two empty slabs across
    the camera's rays (z in [0, 9) and [15, 25): blocks 0 and 2 of 8 voxels empty with their neighbours), so that
    skipping jumps a gap between blocks 3 and 1 and drops the trailing block; 26 z voxels are 4 whole bricks padded,
    19 and 21 cut ones."""
    data = rng.uniform(0.0, 3.0, shape).astype(np.float32)
    data[rng.uniform(size=shape) < 0.15] = 0.0
    data[rng.uniform(size=shape) < 0.1] = 0.5
    data.reshape(-1)[1:4] = data.reshape(-1)[0]
    data[:9] = 0.0
    data[15:25] = 0.0
    return data


@pytest.mark.parametrize("options", [
    {},
    {"compositing": "back_to_front", "jitter": True},
    {"accumulation_bits": 12},
    {"opacity_correction": False},
    {"empty_space_skipping": False},
    {"per_sample_jumps": True},
    {"every_gap": True},
    {"skip_gaps": 2},
    {"error_target": 1.0 / 255.0, "samples_per_voxel": 0.5},
    {"data_format": "uint8", "jitter": True},
    {"data_format": "float16", "samples_per_voxel": 0.6},
    {"opacity_unit_distance": 0.3, "early_ray_termination": 0.05},
    {"wrap": "repeat"},
    {"tf": "none", "per_sample_jumps": True, "compositing": "back_to_front"},
    {"tf": "none", "jitter": True},
    {"tf": "none", "albedo": 0.7},
    {"shading": "phong"},
    {"order": "pre"},
])
def test_shorter_loop_changes_no_pixel_and_no_sample(rng, monkeypatch, options):
    """A user renders with any option set; with review207's switches on, the image and every ray's sample count
    are those of the loop before bit for bit (the guards select the same operands, the exponential is
    ``dr.exp``'s polynomial, the counts are integers). The throughput loop is 419 instructions before, 394 with the
    three that ship on (review219 removed the fourth, the apron). Here the unshaded post-classified
    loop carries one float fewer (the counter) where its visits step by one but for one gap (no lazy walk, no
    per-sample jumps, one gap), and the same number elsewhere."""
    from rcq.march.skip import Skipper

    options = dict(options)
    albedo = options.pop("albedo", 0.0)
    monkeypatch.setattr(Skipper, "per_sample", options.pop("per_sample_jumps", False))
    monkeypatch.setattr(Skipper, "every_gap", options.pop("every_gap", False))
    early = options.pop("early_ray_termination", None)
    wrap = options.pop("wrap", None)
    integ = {"type": "raycast", "samples_per_voxel": 1.7, "tf": "linear", **options}
    if early is not None:
        integ["termination"] = early
    if integ["tf"] != "none":
        integ["tf_points"] = _TF
    d = grid_scene(_grid(rng), integrator=integ, res=(20, 17), albedo=albedo, env=[0.3, 0.4, 0.5])
    if wrap is not None:
        d["cube"]["interior"]["sigma_t"]["wrap_mode"] = wrap
    d["sun"] = {"type": "directional", "direction": [-0.4, -1.0, -0.6]}
    scene = mi.load_dict(d)
    import rcq.march.march as march
    visits = []
    monkeypatch.setattr(march, "_visits", lambda *a, f=march._visits: visits.append(a[2] is not None) or f(*a))
    _set_all(monkeypatch, True)
    now, now_steps, now_ir = _render(scene)
    _set_all(monkeypatch, False)
    before, before_steps, before_ir = _render(scene)
    assert np.abs(before).max() > 0 and before_steps.sum() > 0
    np.testing.assert_array_equal(now, before)
    np.testing.assert_array_equal(now_steps, before_steps)
    # counted after the loop where the counter steps by one but for one gap: not with K = 2 gaps, the lazy walk or
    # per-sample jumps while skipping
    lazy = options.get("skip_gaps", 1) > 1 or Skipper.per_sample or Skipper.every_gap
    skips = options.get("empty_space_skipping", True)
    assert bool(visits) == (not (lazy and skips))
    assert any(visits) == (skips and bool(visits))  # (a gap jumped: the subtraction is traced)
    assert _loop_phis(now_ir) == _loop_phis(before_ir) - (1 if visits else 0)


def test_tiled_user_render_has_no_counter(rng, monkeypatch):
    """A user renders (``count_samples`` off) a film large enough for review194's tiled march: its march loop
    carried the per-ray sample counter anyway, because the tiled march evaluated every output of the march (one
    float of loop state and an add a sample that no one reads). Now (TILED_COUNT_ASKED) the counts are evaluated only
    where asked: one float phi fewer, the image the same bits; with ``count_samples`` on they are evaluated and equal
    the untiled ones. Fails with TILED_COUNT_ASKED off (the same phis)."""
    import rcq.march.march as march
    import rcq.renderer as R

    monkeypatch.setattr(march, "COUNT_FROM_VISITS", False)  # (the counter as loop state, as before review207)
    integ = {"type": "raycast", "samples_per_voxel": 1.7, "tf": "linear", "tf_points": _TF}
    scene = mi.load_dict(grid_scene(_grid(rng), integrator=integ, res=(24, 20)))
    renderer = scene.integrator().renderer
    monkeypatch.setattr(renderer, "tile_lanes_min", 1)
    img_user, steps_user, ir_user = _render(scene, count=False)
    img_count, steps_count, ir_count = _render(scene, count=True)
    assert steps_user is None and steps_count.sum() > 0
    np.testing.assert_array_equal(img_user, img_count)
    assert _loop_phis(ir_user) == _loop_phis(ir_count) - 1
    monkeypatch.setattr(renderer, "tile_lanes_min", 10**9)  # the rows' march: the same counts
    img_rows, steps_rows, _ = _render(scene, count=True)
    np.testing.assert_array_equal(steps_rows, steps_count)
    np.testing.assert_array_equal(img_rows, img_count)
    monkeypatch.setattr(renderer, "tile_lanes_min", 1)
    monkeypatch.setattr(R, "TILED_COUNT_ASKED", False)
    _, _, ir_before = _render(scene, count=False)
    assert _loop_phis(ir_before) == _loop_phis(ir_count)


def test_visits_count_the_jumped_gap_once():
    """``_visits`` by hand: a counter from 2 that jumps from 5 to 9 and stops at 12 visited 2, 3, 4, 9, 10, 11: 6
    (12 - 2 - (9 - 5)); stopped at 5 it never jumped (a jumping counter never equals gap_from): 3; a gap that starts
    at or before the start (gap_from 2, counter from 2: the counter steps to 3 first, never equals 2) is not
    subtracted: 10; no gap: 10; inactive (stopped where it started): 0; an empty gap (gap_from = gap_to): nothing
    subtracted."""
    from rcq.march.march import _visits

    F = mi.Float
    got = _visits(F(2, 2, 2, 2, 2, 2), F(12, 5, 12, 12, 2, 12), F(5, 5, 2, 1, 5, 7), F(9, 9, 6, 4, 9, 7))
    np.testing.assert_array_equal(np.array(got), [6, 3, 10, 10, 0, 10])
    np.testing.assert_array_equal(np.array(_visits(F(2.0), F(12.0), None, None)), [10])


def test_exp_nonpositive_is_dr_exp():
    """``exp_nonpositive`` (Dr.Jit 1.5's Cephes exponential without its overflow case) equals ``dr.exp`` bit for
    bit on every kind of float32 x <= 0: 0 and -0, the underflow edge -88.3762588501 and its float neighbours,
    -87.3365 (the last normal result), denormal results, -1e30, -inf, and 400000 random negative bit patterns across
    every exponent; also at 0 < x <= 88 (1, 88); NaN gives NaN. And its traced kernel has no overflow test (the
    constant 88.376 appears once, as the underflow's -88.376), where ``dr.exp``'s has both."""
    from rcq.optics.opacity import exp_nonpositive

    f32 = np.float32
    edge = f32(-88.3762588501)
    hard = [0.0, -0.0, edge, np.nextafter(edge, f32(0)), np.nextafter(edge, f32(-100)), -87.3365478515625, -87.5,
            -1e-45, -1e-30, -1e30, -np.inf, 1.0, 88.0, -103.9, -0.5, -0.6931471805599453]
    bits = np.random.default_rng(207).integers(0x80000000, 0xFF800000, 400000, dtype=np.uint32)
    x = mi.Float(np.concatenate([np.array(hard, dtype=np.float32), bits.view(np.float32)]))
    np.testing.assert_array_equal(np.array(dr.exp(x)).view(np.uint32), np.array(exp_nonpositive(x)).view(np.uint32))
    assert np.isnan(np.array(exp_nonpositive(mi.Float(np.nan)))[0])
    y = mi.Float(np.linspace(-100, 0, 64, dtype=np.float32))
    dr.eval(y)
    irs = []
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        for fn in (dr.exp, exp_nonpositive):
            dr.kernel_history()
            dr.eval(fn(y + 0.0))
            ir = [k["ir"] for k in dr.kernel_history() if k.get("ir") is not None][-1]
            irs.append(ir if isinstance(ir, str) else ir.getvalue())
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    assert "0x40561814a0000000" in irs[0] and "0xc0561814a0000000" in irs[0]
    assert "0x40561814a0000000" not in irs[1] and "0xc0561814a0000000" in irs[1]


def test_guard_polarity_is_the_same_bits():
    """``kahan_add`` with the guard either way round (GUARD_NONZERO): the same sums and compensations bit for bit at
    exact zeros (x = 0 and -0 leave both as they were), ties (x = s), tiny and huge x, and 20000 random triples. The
    switch changes only which operand the select names first (LLVM then folds it with the loop's mask: 23
    instructions fewer in the throughput loop, BENCHMARKS.md)."""
    import rcq.optics.composite.floating as fl

    rng = np.random.default_rng(2070)
    s = np.concatenate([[1.0, 1.0, 0.0, 3.0, 1e-30, 1e30], rng.uniform(0, 10, 20000)]).astype(np.float32)
    e = np.concatenate([[1e-8, -1e-8, 0.0, 0.0, 1e-38, 1e20], rng.uniform(-1e-6, 1e-6, 20000)]).astype(np.float32)
    x = np.concatenate([[0.0, -0.0, 0.0, 3.0, 1e-38, 1e30], rng.uniform(0, 1, 20000)]).astype(np.float32)
    x[6::7] = 0.0
    out = {}
    for flag in (False, True):
        fl.GUARD_NONZERO = flag
        try:
            a, b = fl.kahan_add(mi.Float(s), mi.Float(e), mi.Float(x))
            out[flag] = (np.array(a), np.array(b))
        finally:
            fl.GUARD_NONZERO = True
    for k in range(2):
        np.testing.assert_array_equal(out[False][k].view(np.uint32), out[True][k].view(np.uint32))
    zero = x == 0.0
    np.testing.assert_array_equal(out[True][0][zero], s[zero])
    np.testing.assert_array_equal(out[True][1][zero], e[zero])


def test_guard_polarity_folds_into_the_loops_mask(rng, monkeypatch, tmp_path):
    """The march loop's machine code (its IR compiled by the LLVM 19 library Dr.Jit runs, -O3 for sapphirerapids,
    ``benchmarks/kernel_asm.py``): with the guard in the loop mask's polarity (GUARD_NONZERO) LLVM folds each
    compensated sum's two selects into one masked operation, so the loop has at least 6 fewer masked moves and
    fewer instructions (the throughput loop: 51 -> 43 masked moves, 419 -> 396 instructions). Fails with the guard
    the other way round (the code before: the same loop). Skipped where the LLVM-C library is not found."""
    import importlib.util
    import os
    import sys

    lib = next((p for p in ("/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1", "/usr/lib/x86_64-linux-gnu/libLLVM-19.so")
                if os.path.exists(p)), None)
    if lib is None:
        pytest.skip("no LLVM 19 C library to compile the kernel with")
    from tests.conftest import llvm_target

    target = llvm_target()
    if target is not None and target[2] != 16:
        # (Dr.Jit writes the IR for this CPU's width: 8 lanes on AVX2, whose compares give vector masks, not
        # AVX-512's mask registers; compiled for sapphirerapids its march loop is no single-block loop and
        # kernel_asm finds none: "no loop found", the session-32 fresh clone's AMD EPYC. The property is the
        # folding into AVX-512's masked moves, so it is checked where Dr.Jit builds 16-lane kernels.)
        pytest.skip(f"AVX-512's masked moves: this CPU's kernels are {target[2]} lanes wide ({target[0]})")
    here = os.path.join(os.path.dirname(__file__), "..", "benchmarks")
    sys.path.insert(0, here)
    try:
        spec = importlib.util.spec_from_file_location("kernel_asm", os.path.join(here, "kernel_asm.py"))
        kasm = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(kasm)
    finally:
        sys.path.remove(here)
    import rcq.optics.composite.floating as fl

    integ = {"type": "raycast", "samples_per_voxel": 1.7, "tf": "linear", "tf_points": _TF}
    scene = mi.load_dict(grid_scene(_grid(rng), integrator=integ, res=(20, 17)))
    loops = {}
    for flag in (False, True):
        monkeypatch.setattr(fl, "GUARD_NONZERO", flag)
        img, _, ir = _render(scene)
        src, out = tmp_path / f"{flag}.ll", tmp_path / f"{flag}.s"
        src.write_text(ir)
        kasm.compile_ir(lib, str(src), str(out))
        loops[flag] = (kasm.counts(kasm.march_loop(out.read_text())), img)
    np.testing.assert_array_equal(loops[True][1], loops[False][1])
    before, now = loops[False][0], loops[True][0]
    assert now["masked_moves"] <= before["masked_moves"] - 6, (now, before)
    assert now["instructions"] < before["instructions"], (now, before)
