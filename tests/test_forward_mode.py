r"""Forward mode (``dr.forward_to`` through ``mi.render``) with the march as a symbolic loop.

``RaycastIntegrator.render_forward`` records the march as one symbolic loop, as the primal render
does; before, it ran an evaluated loop (a kernel per step, its AD graph kept for every step, 6 to 330
times slower: ``benchmarks/grad_forward_mode.py``). The evaluated loop is kept as
``forward_loop_mode = "evaluated"``: it is the independent computation these tests compare with (Dr.Jit
differentiates each of its steps as straight-line code, with no loop to record), beside the replay's
reverse mode, which shares no gradient code with either: :math:`\langle w, J v\rangle = \langle J^T w,
v\rangle`.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from rcq.march.skip import Skipper
from tests.conftest import grid_scene

PTS = "0 0.1 0.2 0.9 0.05; 0.35 0.9 0.4 0.1 0.5; 0.7 0.3 0.8 0.5 0.25; 1 0.95 0.9 0.2 0.9"
SUN = {"type": "directional", "direction": [0.3, -0.5, -1.0], "irradiance": {"type": "rgb", "value": [1.5, 1.4, 1.2]}}
DATA = "cube.interior_medium.sigma_t.data"

# review317: the cases marked slow (`-m slow`) are three whose forward mode through mi.render (in the data)
# test_gradients' test_reverse_through_mi_render_agrees_with_forward_mode checks against the replay in the default
# run (physical, jitter with termination, pre with goss), and single scattering (below); the symbolic loop against
# the evaluated one (the same loop recording for every case) stays in the default run on the other five: the lazy
# walk's loop inside the loop, the TF's points (linear TF) and the Phong coefficient among them.
# Each case took about 45 s of a 2-core machine at a load of about 25 (the evaluated loop launches its kernels
# step by step).
_SLOW = pytest.mark.slow
CASES = [
    # (integrator options, albedo, sun, keys)
    pytest.param(({}, 0.0, False, (DATA,)), marks=_SLOW),
    pytest.param(({"jitter": True, "termination": 0.2}, 0.0, False, (DATA,)), marks=_SLOW),
    # single scattering: the shadow march is a loop inside the loop (slow: the evaluated loop launches the shadow
    # march's kernels step by step inside each step, 815 s cold at a load of about 25; the default run keeps a
    # loop inside the loop in the every_gap case below (the lazy walk's, symbolic in either mode), and forward mode
    # through the shadow march against the replay in
    # tests/march/test_env_scatter.py::test_environment_scattering_gradient_reverse_agrees_with_forward; this
    # scene's forward mode, symbolic, is rendered by test_single_scattering_runs_forward_mode_as_the_symbolic_loop
    # below (its kernels counted); what only
    # this case checks, an evaluated shadow march inside an evaluated march, runs under -m slow)
    pytest.param(({}, 0.6, True, (DATA,)), marks=_SLOW),
    ({"tf": "linear", "tf_points": PTS}, 0.0, False,
     (DATA, "integrator.tf_points_color", "integrator.tf_points_alpha")),
    # slow tier (session 34): Phong under the sun (3.9 s cold); the default run keeps Phong's forward mode through
    # mi.render (the diffuse coefficient and the TF's colours, the sun's light) against reverse mode and central
    # differences in tests/test_review105.py::test_forward_reverse_and_central_differences_agree[phong-post-diffuse]
    # and [phong-post-color], the symbolic loop against the evaluated one here in the other cases
    pytest.param(({"tf": "linear", "tf_points": PTS, "shading": "phong"}, 0.0, True, (DATA, "integrator.diffuse")),
                 marks=_SLOW),
    pytest.param(({"tf": "linear", "tf_points": PTS, "order": "pre", "interpolation": "goss"}, 0.0, False,
                  (DATA, "integrator.tf_points_alpha")), marks=_SLOW),
    # slow tier (session 34): the default run keeps pre-integration's forward mode through mi.render (against the
    # replay's reverse mode and central differences) in tests/test_review105.py::test_preintegrated_data_gradient
    # (this case 4.7 s cold: the evaluated loop's table lookups step by step)
    pytest.param(({"tf": "linear", "tf_points": PTS, "order": "preintegrated"}, 0.0, False, (DATA,)), marks=_SLOW),
    ({"tf": "linear", "tf_points": PTS, "skip_gaps": 3}, 0.0, False, (DATA,)),
    # the lazy walk: a loop inside the loop, over block flags only (symbolic, unlike the shadow march)
    ({"tf": "linear", "tf_points": PTS, "every_gap": True}, 0.0, False, (DATA,)),
]


def _id(case):
    opts, albedo, sun, _ = case.values[0] if hasattr(case, "values") else case
    return "-".join([f"{k}={v}" for k, v in opts.items() if k != "tf_points"] + (["albedo"] if albedo else [])
                    + (["sun"] if sun else [])) or "physical"


def _scene(integrator, albedo=0.0, sun=False, f=1.0, seed=3):
    integrator = {k: v for k, v in integrator.items() if k != "every_gap"}
    data = np.random.default_rng(seed).uniform(0, 1, (6, 7, 8)).astype(np.float32)
    data[:, :, :2] = 0.0  # an empty slab: skipping has something to skip
    d = grid_scene(data, integrator={"type": "raycast", "samples_per_voxel": f, **integrator}, res=(10, 8),
                   env=[0.5, 0.7, 1.0], scale=2.0, albedo=albedo,
                   to_world=mi.ScalarTransform4f().rotate([0.3, 1.0, 0.2], 25.0).scale([1.0, 0.8, 1.2]))
    if sun:
        d["sun"] = SUN
    return mi.load_dict(d)


def _tangents(params, keys, seed=7):
    rng = np.random.default_rng(seed)
    out = {}
    for k in keys:
        shape = np.array(params[k]).shape
        out[k] = rng.normal(size=shape).astype(np.float32)
    return out


def _forward(scene, keys, v, mode):
    type(scene.integrator()).forward_loop_mode = mode
    try:
        params = mi.traverse(scene)
        for k in keys:
            dr.enable_grad(params[k])
        params.update()
        for k in keys:
            dr.set_grad(params[k], type(params[k])(v[k]))
        img = mi.render(scene, params=params, seed=4)
        dr.forward_to(img)
        return np.array(dr.grad(img), dtype=np.float64)
    finally:
        type(scene.integrator()).forward_loop_mode = None


@pytest.mark.parametrize("case", CASES, ids=[_id(c) for c in CASES])
def test_the_symbolic_loop_gives_the_evaluated_loops_tangent_and_the_replays_adjoint(case, monkeypatch):
    integrator, albedo, sun, keys = case
    if integrator.get("every_gap"):  # Skipper.every_gap: a class switch, off by default
        monkeypatch.setattr(Skipper, "every_gap", True)
    scene = _scene(integrator, albedo, sun)
    v = _tangents(mi.traverse(scene), keys)
    sym = _forward(scene, keys, v, None)
    ev = _forward(_scene(integrator, albedo, sun), keys, v, "evaluated")
    assert np.abs(ev).max() > 1e-3, "no tangent to compare"
    # the same AD operations in a loop recorded once or step by step: float32 rounding of the same sums
    assert np.abs(sym - ev).max() <= 1e-5 * np.abs(ev).max()
    # and reverse mode (the replay), <w, J v> = <J^T w, v>
    scene = _scene(integrator, albedo, sun)
    params = mi.traverse(scene)
    for k in keys:
        dr.enable_grad(params[k])
    params.update()
    img = mi.render(scene, params=params, seed=4)
    w = np.random.default_rng(11).uniform(0, 1, img.shape).astype(np.float32)
    dr.backward(dr.sum(img * mi.TensorXf(w), axis=None))
    rev = sum(float(np.sum(np.array(dr.grad(params[k]), np.float64) * v[k])) for k in keys)
    fwd = float(np.sum(sym * w))
    scale = sum(float(np.sum(np.abs(np.array(dr.grad(params[k]), np.float64) * v[k]))) for k in keys)
    assert abs(fwd - rev) <= 1e-4 * scale, (fwd, rev)


def test_the_tangent_set_after_the_render_as_mitsubas_tutorial_does():
    """Mitsuba's forward-mode recipe sets the tangent after ``mi.render`` (``dr.forward(params[key])``, which
    also propagates it): the render op's forward runs then, and the loop is recorded with the tangent in
    place. The same tangent image as setting it first."""
    scene = _scene({"tf": "linear", "tf_points": PTS})
    params = mi.traverse(scene)
    dr.enable_grad(params[DATA])
    params.update()
    img = mi.render(scene, params=params, seed=4)
    dr.forward(params[DATA])  # tangent 1 on every voxel
    after = np.array(dr.grad(img), np.float64)
    first = _forward(_scene({"tf": "linear", "tf_points": PTS}), (DATA,),
                     {DATA: np.ones(np.array(params[DATA]).shape, np.float32)}, None)
    assert np.abs(first).max() > 1e-3
    assert np.abs(after - first).max() <= 1e-6 * np.abs(first).max()


def _kernels(scene, mode, wide: bool = False):
    """The kernels Dr.Jit launches for one forward-mode render (``wide``: those over more than one lane alone,
    leaving out the load-time checks' size-1 reads, two more at f = 1 than at f = 4 with single scattering since
    review132's scattering-step check: no per-step state)."""
    params = mi.traverse(scene)
    v = {DATA: np.ones(np.array(params[DATA]).shape, np.float32)}
    dr.kernel_history()  # reading the history clears it
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        _forward(scene, (DATA,), v, mode)
        history = dr.kernel_history()
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    return sum(1 for k in history if k.get("type") == dr.KernelType.JIT and (not wide or k.get("size", 0) > 1))


# slow tier (session 34): 34 s cold in a process of its own (tests/conftest.py's LEVEL3_TESTS), most of it the evaluated
# shadow march's kernels; the default run keeps single scattering's forward mode at the same wide kernels at f = 1 and
# 2 in test_forward_modes_kernels_do_not_grow_with_the_steps below (the counter's can-fail check there too: the
# evaluated loop's kernels grow)
@pytest.mark.slow
def test_single_scattering_runs_forward_mode_as_the_symbolic_loop():
    """Dr.Jit 1.5.0 cannot differentiate forward a symbolic loop that holds another reading an attached value (the
    shadow march): forward mode ran that march as an evaluated loop (``MarchPlan.nested_loops``), its kernels
    growing with the steps. Since review143 the shadow marches read detached values and carry their derivative
    written out (``rcq.march.scatter.ShadowTangent``): the same wide kernels at f = 1 and 4 (measured 22 and 22;
    the evaluated loop's 45 and 117). The code before is kept as
    ``forward_nested_evaluated`` (the comparison of ``tests/test_review143.py``), and its kernels still grow."""
    sym = [_kernels(_scene({}, 0.6, True, f=f), None, wide=True) for f in (1.0, 4.0)]
    assert sym[0] == sym[1], sym
    integrator = type(_scene({}, 0.6, True).integrator())
    integrator.forward_nested_evaluated = True
    try:
        ev = [_kernels(_scene({}, 0.6, True, f=f), None, wide=True) for f in (1.0, 4.0)]
    finally:
        integrator.forward_nested_evaluated = False
    assert ev[1] > ev[0] + 10, ev


def test_forward_modes_kernels_do_not_grow_with_the_steps():
    """The symbolic loop is one kernel whatever the number of steps (its memory, the loop state, does not
    grow with them); the evaluated loop launches one or more kernels per step. From f = 1 to f = 8 (8 times
    the steps), the symbolic forward mode launches the same number of kernels; the evaluated one more from f = 1 to
    f = 3 (session 37: 3, not 8: its kernels, 25 + 24 f measured (49, 73, 97 at f = 1, 2, 3; 217 at 8), are each a
    build on a cold cache, 7 to 11 s of this test's cold run at f = 8); and under single scattering (the shadow
    march inside the march) the symbolic forward mode's wide kernels are the same at f = 1 and 2."""
    sym = [_kernels(_scene({"tf": "linear", "tf_points": PTS}, f=f), None) for f in (1.0, 8.0)]
    ev = [_kernels(_scene({"tf": "linear", "tf_points": PTS}, f=f), "evaluated") for f in (1.0, 3.0)]
    assert sym[0] == sym[1], sym
    assert ev[1] > ev[0] + 20, ev  # the can-fail check of the counter itself (measured 97 against 49)
    # single scattering (the shadow march a loop inside the march, its derivative written out since review143): the
    # same wide kernels at f = 1 and 2 (measured 24 and 24; the code before, forward_nested_evaluated, 47 and 71:
    # test_single_scattering_runs_forward_mode_as_the_symbolic_loop, slow, checks that it grows)
    ss = [_kernels(_scene({}, 0.6, True, f=f), None, wide=True) for f in (1.0, 2.0)]
    assert ss[0] == ss[1], ss
