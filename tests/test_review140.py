"""Review 140: the march's minima, maxima and clips as one compare and one select (issue 19).

Dr.Jit 1.5 emits ``dr.minimum`` / ``dr.maximum`` on the LLVM backend as ``llvm.minimum`` /
``llvm.maximum`` (NaN-propagating, -0 < +0), which x86 lowers to ``vminps`` / ``vmaxps`` and a NaN test
and a masked move, with a sign test and two blends before where neither operand is a constant. The march's
loop held 22 of them per sample and the block walk 11 per block. :mod:`rcq.optics.clamp` writes them as
``select(x > b, x, b)`` / ``select(x < b, x, b)`` (one ``vmaxps`` / ``vminps``), Dr.Jit's bits for every
non-NaN operand but one pair of zeros; the march's operands are finite. Checked here: the helpers against
Dr.Jit's own operations on hard values (the twin), the kernel holding none of Dr.Jit's min/max in its
loops, and images, sample counts and gradients bit for bit those of Dr.Jit's operations
(``rcq.optics.clamp.SELECT = False``) over the options.
"""

from __future__ import annotations

import re

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import rcq.optics.clamp as clamp
from rcq.optics.clamp import clip_of, max_of, min_of
from tests.conftest import grid_scene

_MINMAX = re.compile(r"@llvm\.(minimum|maximum)\.v\d+f32\(")


def _bits(x):
    return np.asarray(x, dtype=np.float32).view(np.uint32)


def _hard_values():
    """Zeros of both signs, infinities, the smallest denormal and normal, values next to 0, 1 and the bounds
    used below, and random ones over many magnitudes (float32)."""
    f = np.float32
    special = [0.0, -0.0, np.inf, -np.inf, 1.0, -1.0, 1e-38, -1e-38, 1e6, -1e6, 2.0**-149, -(2.0**-149),
               np.finfo(f).tiny, np.finfo(f).max, -np.finfo(f).max, 0.5, 255.0, 256.0]
    near = []
    for b in (0.0, 1.0, 1e-38, 1e6, 256.0):
        for to in (np.inf, -np.inf):
            near.append(np.nextafter(f(b), f(to)))
    rnd = np.random.default_rng(140)
    many = rnd.standard_normal(2000) * 10.0 ** rnd.uniform(-40, 38, 2000)
    return np.r_[special, near, many].astype(f)


#: the march's constant bounds: maxima with +0 (the clips, physical mode's density) and 1e-38 (the optical
#: depth's guard, of x = 1 - a >= +0: the bound is a denormal, which the kernels read as +0, so a
#: negative x would be the zero pair of the module docstring), minima with 1 (the clips), TAU_MAX = 1e6,
#: N (the lookup's clamp) and a negative one
MARCH_BOUNDS = [("max", 0.0), ("max", 1e-38), ("max", -1.0), ("min", 1.0), ("min", 1e6), ("min", 256.0),
                ("min", -1.0)]


@pytest.mark.parametrize("op, bound", MARCH_BOUNDS)
def test_the_selects_are_dr_jits_minimum_and_maximum_at_the_marchs_bounds(op, bound):
    """The twin: on 2 000 random values of every magnitude and the hard ones (both zeros, infinities,
    denormals, the neighbours of the bounds), ``max_of``/``min_of`` against ``dr.maximum``/``dr.minimum``
    with each constant bound the march uses, and ``clip_of`` against ``dr.clip`` on [0, 1], compared as bits
    in the LLVM kernels: equal for every value but NaN (which gives the bound here, NaN in Dr.Jit's; the clip
    keeps NaN as dr.clip does: ``tf.eval`` of NaN stays NaN, tests/test_review17.py)."""
    x = _hard_values()
    if bound == 1e-38:
        x = x[~np.signbit(x)]
    X = mi.Float(x)
    ours, theirs = (max_of, dr.maximum) if op == "max" else (min_of, dr.minimum)
    np.testing.assert_array_equal(_bits(ours(X, bound)), _bits(theirs(X, bound)))
    np.testing.assert_array_equal(_bits(clip_of(X, 0.0, 1.0)), _bits(dr.clip(X, 0.0, 1.0)))
    nan = mi.Float([np.nan] * 4)
    np.testing.assert_array_equal(np.array(ours(nan, bound)), np.float32(bound))
    assert np.all(np.isnan(np.array(theirs(nan, bound))))
    assert np.all(np.isnan(np.array(clip_of(nan, 0.0, 1.0))))  # the clip keeps NaN, as dr.clip


@pytest.mark.parametrize("op, bound", [("min", 0.0), ("max", -0.0), ("min", np.inf), ("max", -np.inf)])
def test_where_the_selects_differ_from_dr_jits(op, bound):
    """The documented exceptions, exactly (the march uses none of these bounds): a minimum with +0 gives
    +0 where x is -0 or a negative denormal (Dr.Jit: -0; the kernels read denormals as zeros of their sign),
    a maximum with -0 gives -0 where x is +0 or a positive denormal (Dr.Jit: +0), and against an infinite
    bound a denormal x comes back flushed to its zero (``vminps``/``vmaxps`` flush denormal results; LLVM
    folds Dr.Jit's minimum with +inf to x itself). Every other value is equal."""
    x = _hard_values()
    X = mi.Float(x)
    ours, theirs = (max_of, dr.maximum) if op == "max" else (min_of, dr.minimum)
    got, want = _bits(ours(X, bound)), _bits(theirs(X, bound))
    zeroish = np.abs(x) < np.finfo(np.float32).tiny
    if np.isinf(bound):
        expected = zeroish & (x != 0)
        np.testing.assert_array_equal(got[expected], _bits(np.copysign(np.float32(0.0), x[expected])))
    else:
        expected = zeroish & (np.signbit(x) != np.signbit(np.float32(bound)))
        np.testing.assert_array_equal(got[expected], _bits(np.float32(bound)))
    assert expected.sum() >= 10
    np.testing.assert_array_equal(got != want, expected)


def test_variable_pairs_and_the_gradient_fallback():
    """Two variable operands (the segment bounds', the block walk's exit times): every ordered pair of
    the hard values (both zeros, 1, -1, both infinities, 3.5, the smallest denormal) equal to Dr.Jit's but
    the zero pair, denormals counted as zeros of their sign: max(x, b) with x in {+0, +denormal} and b =
    -0 is -0 here (Dr.Jit +0), min(x, b) with x = -0 and b in {+0, +denormal} is +0 here (Dr.Jit -0). And
    an operand attached to the AD graph takes Dr.Jit's own operation: the same derivative, also at a tie
    (x = b = 0.5), as ``dr.maximum`` / ``dr.minimum``."""
    v = np.r_[0.0, -0.0, 1.0, -1.0, np.inf, -np.inf, 3.5, 2.0**-149].astype(np.float32)
    a, b = np.meshgrid(v, v)
    a, b = a.ravel(), b.ravel()
    A, B = mi.Float(a), mi.Float(b)
    zeroish_a = np.abs(a) < np.finfo(np.float32).tiny
    zeroish_b = np.abs(b) < np.finfo(np.float32).tiny
    for ours, theirs, odd in ((max_of, dr.maximum, ~np.signbit(a) & np.signbit(b)),
                              (min_of, dr.minimum, np.signbit(a) & ~np.signbit(b))):
        got, want = _bits(ours(A, B)), _bits(theirs(A, B))
        odd = odd & zeroish_a & zeroish_b
        assert odd.sum() == 2
        np.testing.assert_array_equal(got != want, odd)
    for fn, ref in ((max_of, dr.maximum), (min_of, dr.minimum)):
        x = mi.Float(0.5, 0.25, 0.75)
        dr.enable_grad(x)
        dr.backward(dr.sum(fn(x, 0.5)))
        x2 = mi.Float(0.5, 0.25, 0.75)
        dr.enable_grad(x2)
        dr.backward(dr.sum(ref(x2, 0.5)))
        np.testing.assert_array_equal(np.array(dr.grad(x)), np.array(dr.grad(x2)))


def _oblique_sensor(res=24):
    return {
        "type": "perspective",
        "fov": 40,
        "to_world": mi.ScalarTransform4f().look_at(origin=[2.2, 1.6, 3.4], target=[0, 0, 0], up=[0, 1, 0]),
        "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}},
        "sampler": {"type": "independent", "sample_count": 1},
    }


def _blob(n=40):
    """A ball with a hole and a thin shell around it: empty blocks at the corners, a gap inside, values
    exactly 0 and exactly the TF's points."""
    z, y, x = np.meshgrid(*(np.linspace(-1, 1, n),) * 3, indexing="ij")
    r = np.sqrt(x * x + y * y + z * z)
    d = np.clip(1.0 - r / 0.7, 0.0, 1.0) * (r > 0.25) + 0.5 * ((r > 0.85) & (r < 0.9))
    d[n // 2, n // 2, :] = 0.5  # a line of one TF point's value exactly
    return d.astype(np.float32)


def _kernel_ir(fn):
    dr.kernel_history()
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
        fn()
        dr.sync_thread()
        hist = dr.kernel_history((dr.KernelType.JIT,))
    irs = [h["ir"] if isinstance(h["ir"], str) else h["ir"].getvalue() for h in hist if h.get("ir") is not None]
    return max((ir for ir in irs if "rcq_march" in ir), key=len)


def _loop_bodies(ir):
    """The IR of each symbolic loop's body (``l_N_body:`` up to ``l_N_end:``)."""
    return re.findall(r"\n(l_\d+)_body:\n(.*?)\n\1_end:", ir, flags=re.S)


def test_the_march_and_the_block_walk_hold_no_dr_minimum_or_maximum(monkeypatch):
    """A user renders the throughput benchmark's kind of scene (post-classified, unshaded, empty-space
    skipping on): the march kernel's sample loop held 22 ``llvm.minimum``/``llvm.maximum`` calls and the
    block walk's 11 (each 3 to 6 x86 instructions); now neither loop holds one (their loops: 481 -> 448
    and 121 -> 97 instructions, BENCHMARKS.md "review140"). With ``SELECT = False`` (the code before) the
    count is back: the check can fail."""
    integ = {"type": "raycast", "samples_per_voxel": 2.0, "tf": "linear",
             "tf_points": "0 0 0 0 0; 0.3 1 0.5 0 0.1; 0.6 0 1 0.5 0.4; 1 1 1 1 1"}
    scene = mi.load_dict(grid_scene(_blob(), integrator=integ, sensor=_oblique_sensor(16)))

    def frame():
        dr.eval(mi.render(scene, spp=1))

    counts = {}
    for select in (False, True):
        monkeypatch.setattr(clamp, "SELECT", select)
        bodies = _loop_bodies(_kernel_ir(frame))
        assert len(bodies) >= 2, "expected the block walk's and the march's loops"
        counts[select] = [len(_MINMAX.findall(body)) for _, body in bodies]
    assert all(c == 0 for c in counts[True]), counts
    assert sum(counts[False]) >= 20, counts


CASES = {
    "post": {"tf": "linear"},
    "post, jitter": {"tf": "linear", "jitter": True},
    "post, skip_gaps 4": {"tf": "linear", "skip_gaps": 4},
    "post, no skipping": {"tf": "linear", "empty_space_skipping": False},
    "post, back to front": {"tf": "linear", "compositing": "back_to_front"},
    "post, 8-bit buffer": {"tf": "linear", "accumulation_bits": 8},
    "post, float16": {"tf": "linear", "data_format": "float16"},
    "post, uint8": {"tf": "linear", "data_format": "uint8"},
    "post, phong": {"tf": "linear", "shading": "phong"},
    "post, f = 1, no correction": {"tf": "linear", "samples_per_voxel": 1.0, "opacity_correction": False},
    "pre": {"tf": "linear", "order": "pre"},
    "preintegrated": {"tf": "linear", "order": "preintegrated"},
    "error target": {"tf": "linear", "error_target": 1e-3},
    "physical": {"tf": "none"},
    "physical, jitter": {"tf": "none", "jitter": True},
}


# slow tier (session 35): the options that change the march's bounds least (the storage and buffer formats, a skip
# gap, skipping off, back to front, f = 1 uncorrected, the error target, physical jitter); the default run keeps
# images and samples bit for bit in [post], [post, jitter], [post, phong], [pre], [preintegrated] and [physical],
# and the selects' values against Dr.Jit's in ::test_the_selects_are_dr_jits_minimum_and_maximum_at_the_marchs_bounds
SLOW_CASES = {"post, skip_gaps 4", "post, no skipping", "post, back to front", "post, 8-bit buffer", "post, float16",
              "post, uint8", "post, f = 1, no correction", "error target", "physical, jitter"}


@pytest.mark.parametrize("case", [pytest.param(c, marks=pytest.mark.slow) if c in SLOW_CASES else c for c in CASES])
def test_images_and_samples_bit_for_bit_as_with_dr_jits_operations(case, monkeypatch):
    """Every option a user sets (the orders, skipping on and off, jitter, both compositing orders, a fixed-point
    buffer, the data formats, shading, the error target, physical mode) renders the same image bit for bit,
    and takes the same samples per pixel, as with Dr.Jit's minimum and maximum (``SELECT = False``, the code
    before review140), on an oblique view of a ball with a hole and a shell (empty corners, a gap, values
    0 and exactly a TF point)."""
    points = "0 0 0 0 0; 0.3 1 0.5 0 0.1; 0.5 0.2 1 0.5 0.4; 1 1 1 1 0.9"
    integ = {"type": "raycast", "samples_per_voxel": 2.0, **CASES[case]}
    if integ["tf"] == "linear":
        integ["tf_points"] = points
    scale = 4.0 if integ["tf"] == "none" else 1.0
    d = grid_scene(_blob(), integrator=integ, sensor=_oblique_sensor(), scale=scale, env=[0.1, 0.1, 0.12])
    d["sun"] = {"type": "directional", "direction": [-0.4, -1.0, -0.6],
                "irradiance": {"type": "rgb", "value": [1.0, 1.0, 1.0]}}
    scene = mi.load_dict(d)
    renderer = scene.integrator().renderer
    renderer.count_samples = True
    out = {}
    for select in (False, True):
        monkeypatch.setattr(clamp, "SELECT", select)
        img = np.array(mi.render(scene, spp=1, seed=3))
        out[select] = (img, np.array(renderer.last_steps))
    assert np.all(np.isfinite(out[True][0]))
    assert out[False][0].std() > 0.0  # the view sees the medium
    np.testing.assert_array_equal(out[True][0].view(np.uint32), out[False][0].view(np.uint32))
    np.testing.assert_array_equal(out[True][1], out[False][1])


# slow tier (session 36): [case1-...tf_points_color] and [case2-...sigma_t.data]; the default run keeps the TF's
# gradient in [case0-integrator.tf_points_alpha], the data's in TF mode (shaded) in
# [case3-cube.interior_medium.sigma_t.data] and in physical mode in [case4-cube.interior_medium.sigma_t.data]
@pytest.mark.parametrize("case, key", [
    ({"tf": "linear"}, "integrator.tf_points_alpha"),
    pytest.param({"tf": "linear"}, "integrator.tf_points_color", marks=pytest.mark.slow),
    pytest.param({"tf": "linear"}, "cube.interior_medium.sigma_t.data", marks=pytest.mark.slow),
    ({"tf": "linear", "shading": "phong"}, "cube.interior_medium.sigma_t.data"),
    ({"tf": "none"}, "cube.interior_medium.sigma_t.data"),
])
def test_gradients_bit_for_bit_as_with_dr_jits_operations(case, key, monkeypatch, one_thread):
    """A user differentiates a render (the renderer's replay, reverse mode) with respect to the TF's
    opacities or colours, or the grid's data, in TF mode unshaded and shaded and in physical mode: the
    gradient is the same bit for bit as with Dr.Jit's minimum and maximum (``SELECT = False``): the replay's
    attached operands take Dr.Jit's operations, the rest the selects' equal values. (On one thread, conftest's
    ``one_thread``: with two, a data gradient's scatter-add sums in the order the threads reach a voxel; the
    shaded data gradient failed this comparison once in a parallel run on the loaded machine and passed
    alone.)"""
    integ = {"type": "raycast", "samples_per_voxel": 2.0, **case}
    if integ["tf"] == "linear":
        integ["tf_points"] = "0 0 0 0 0; 0.3 1 0.5 0 0.1; 0.5 0.2 1 0.5 0.4; 1 1 1 1 0.9"
    rng = np.random.default_rng(140)
    n = 64
    o = rng.normal(size=(n, 3))
    o = 3 * o / np.linalg.norm(o, axis=1, keepdims=True)
    d = rng.uniform(-0.5, 0.5, (n, 3)) - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    dL = rng.uniform(0, 1, (n, 3))
    grads = {}
    for select in (False, True):
        monkeypatch.setattr(clamp, "SELECT", select)
        dd = grid_scene(_blob(16), integrator=integ, scale=4.0 if integ["tf"] == "none" else 1.0, env=[0.1, 0.1, 0.12])
        dd["sun"] = {"type": "directional", "direction": [-0.4, -1.0, -0.6],
                     "irradiance": {"type": "rgb", "value": [1.0, 1.0, 1.0]}}
        scene = mi.load_dict(dd)
        params = mi.traverse(scene)
        dr.enable_grad(params[key])
        params.update()
        ray = mi.Ray3f(mi.Point3f(*o.T.astype(np.float32)), mi.Vector3f(*d.T.astype(np.float32)))
        scene.integrator().renderer.backward(scene, ray, None, mi.Color3f(*dL.T.astype(np.float32)))
        grads[select] = np.array(dr.grad(params[key]), dtype=np.float32)
    assert np.abs(grads[False]).max() > 0.0
    np.testing.assert_array_equal(grads[True].view(np.uint32), grads[False].view(np.uint32))
