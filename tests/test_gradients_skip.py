r"""Empty-space skipping kept for gradients (rcq.march.skip.empty_blocks, "Gradients"): exact, and needed.

Scenes with empty blocks: a 32^3 grid (4^3 blocks of 8^3) of zeros with
random values in [0, 1] in the middle and one corner block of values just
below the control point where the opacity starts to rise (0.29999; one voxel
0.3 exactly, a one-sided slope, which the forward rule's float32 margin keeps),
or negative values (physical mode: clamped to 0; the data's gradient, taken from above at 0 since review289,
skips only blocks of negative data, the scale's also the blocks of zeros). With the TF below the
opacity is 0 on [0, 0.3] and rises after it. For each parameter kind the reverse-mode gradient with skipping on
(the gradient plan's skipper must skip something: checked) equals the one
with ``empty_space_skipping=false``.

A skipped sample's contributions are exact zeros (rcq.march.skip's
derivation), so one ray's gradient differs only by added zeros, which change
no bit: asserted bit for bit on single rays (pre-classified TF gradients:
to RTOL, their reduction over the classified grid's voxels runs on several
threads). Physical mode by cells flushes
a cell's shares when the ray leaves it; a cell of an empty block holds only
zeros and flushes skip zero shares, so the jump changes no nonzero addition
either. Over many rays the sums are the same terms in another order: Dr.Jit's
LLVM kernel runs the loop per SIMD packet, iteration by iteration, and a
lane that jumps adds its later terms at earlier iterations, interleaved
differently with its neighbours' in the float32 accumulator. Reordering a
float32 sum of n terms moves it by at most about n eps times the sum of
their magnitudes (worst case; eps = 6e-8); these gradients have no strong
cancellation between rays, so RTOL = 1e-5 of the largest entry (measured:
6e-7, colours, 256 rays).

Can-fail: a block the rule keeps, skipped all the same, changes the
gradient: the medium's scale set to 0 (every block empty for the image, none
for the scale's gradient), a block of nonzero opacity, and the rule's
physical-mode clause switched off.
"""

from __future__ import annotations

import dataclasses

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import rcq.march.skip as skip
from tests.conftest import grid_scene

pytestmark = pytest.mark.filterwarnings("ignore:the sigma_t grid holds negative values")

ENV = [0.5, 0.7, 1.0]
#: opacity 0 up to 0.3, rising after; colours nonzero everywhere
PTS = "0 0.1 0.2 0.9 0; 0.3 0.9 0.4 0.1 0; 0.7 0.3 0.8 0.5 0.6; 1 0.95 0.9 0.2 0.9"
SUN = {"type": "directional", "direction": [0.3, -0.5, -1.0], "irradiance": {"type": "rgb", "value": [1.5, 1.4, 1.2]}}
DATA = "cube.interior_medium.sigma_t.data"
SCALE = "cube.interior_medium.scale"
RTOL = 1e-5


def _data(rng, tf: bool):
    """32^3 (4^3 blocks): random values in [0, 1] in the middle, the rest 0 but for one corner block."""
    d = np.zeros((32, 32, 32), np.float32)
    d[8:20, 10:22, 6:24] = rng.uniform(0, 1, (12, 12, 18))
    if tf:
        d[24:, :8, :8] = 0.29999  # just below the control point where the opacity begins to rise
        d[26, 3, 3] = 0.3  # that point exactly (a one-sided slope): this block is kept (the margin)
    else:
        # physical: clamped to 0; block (3, 0, 0) with the voxel beyond it on every side (its flags' support), so
        # that a data gradient, which marches the blocks of zeros (review289), skips it
        d[22:, :10, :10] = -rng.uniform(0, 1, (10, 10, 10))
    return d


def _scene(integrator, scale=2.0, light=False, tf=True):
    d = grid_scene(_data(np.random.default_rng(5), tf), integrator={"type": "raycast", **integrator}, res=(8, 8),
                   env=ENV, scale=scale)
    if light:
        d["sun"] = SUN
    return mi.load_dict(d)


def _rays(rng, n=256):
    o = rng.normal(size=(n, 3))
    o = 3 * o / np.linalg.norm(o, axis=1, keepdims=True)
    d = rng.uniform(-0.7, 0.7, (n, 3)) - o
    return o, d / np.linalg.norm(d, axis=1, keepdims=True)


def _gradient(scene, key, skipping, wrong_skipper=None, n=256, seed=11):
    """The gradient of sum dL . L w.r.t. ``key`` over ``n`` rays; ``wrong_skipper(plan) -> Skipper`` replaces
    the plan's."""
    rng = np.random.default_rng(seed)
    o, d = _rays(rng, n)
    dL = rng.uniform(0, 1, (o.shape[0], 3))
    R = scene.integrator().renderer
    R.set_options(empty_space_skipping=skipping)
    params = mi.traverse(scene)
    inputs = None
    if key == SCALE:  # Mitsuba 3.9.1 traverses scale as a Python float: the plan's own input (scale_ad)
        inputs = {"scale": mi.Float(params[key])}
        dr.enable_grad(inputs["scale"])
    else:
        dr.enable_grad(params[key])
        params.update()
    plan = R.gradient_plan(scene, inputs)
    if wrong_skipper is not None:
        plan = dataclasses.replace(plan, skipper=wrong_skipper(plan))
    ray = mi.Ray3f(mi.Point3f(*o.T.astype(np.float32)), mi.Vector3f(*d.T.astype(np.float32)))
    R.backward(scene, ray, None, mi.Color3f(*dL.T.astype(np.float32)), plan=plan)
    value = inputs["scale"] if key == SCALE else params[key]
    return np.array(dr.grad(value), dtype=np.float64).ravel(), plan


TF = {"tf": "linear", "tf_points": PTS}
CASES = [
    # (integrator options, light, traversed key)
    (TF, False, "integrator.tf_points_color"),
    (TF, False, "integrator.tf_points_alpha"),
    (TF, False, DATA),
    (TF | {"shading": "phong"}, True, "integrator.diffuse"),
    (TF | {"shading": "phong"}, True, DATA),
    (TF | {"order": "pre"}, False, "integrator.tf_points_alpha"),
    (TF | {"order": "pre"}, False, DATA),
    (TF | {"order": "pre", "interpolation": "goss"}, False, DATA),
    (TF | {"order": "preintegrated"}, False, DATA),
    (TF | {"termination": 0.3, "samples_per_voxel": 3.0}, False, "integrator.tf_points_alpha"),
    ({}, False, DATA),
    ({}, False, SCALE),
]


def _id(case):
    opts, _, key = case
    return "-".join([f"{k}={v}" for k, v in opts.items() if k != "tf_points"] or ["physical"]) + "-" + \
        key.rsplit(".", 1)[-1]


# slow tier (session 34): four cases whose option and key the default run keeps here in another pairing: phong's
# data (phong's diffuse and the plain data kept), pre's opacities and goss's data (pre's data kept), termination's
# opacities (the plain opacities kept)
_SLOW_SKIP = (4, 5, 7, 9)


@pytest.mark.parametrize("case", [pytest.param(c, id=_id(c), marks=pytest.mark.slow if i in _SLOW_SKIP else ())
                                  for i, c in enumerate(CASES)])
def test_kept_skipping_gives_the_gradient_without_skipping(case):
    integrator, light, key = case
    tf = "tf" in integrator
    g_on, plan = _gradient(_scene(integrator, light=light, tf=tf), key, True)
    assert plan.skipper is not None and plan.skipper.skips and plan.skipper.fraction > 0.0
    g_off, plan_off = _gradient(_scene(integrator, light=light, tf=tf), key, False)
    assert plan_off.skipper is None
    assert np.abs(g_off).max() > 1e-4
    assert np.abs(g_on - g_off).max() <= RTOL * np.abs(g_off).max(), np.abs(g_on - g_off).max()
    for seed in (1, 2, 3):  # one ray: its contributions are added in the same order, bit for bit
        one = [_gradient(_scene(integrator, light=light, tf=tf), key, sk, n=1, seed=seed)[0] for sk in (True, False)]
        if integrator.get("order") == "pre" and key != DATA:
            # pre-classified: the TF's gradient comes back from every voxel of the classified grid, reduced
            # over the CPU's threads in the order they finish (seen once in five runs: a last-bit difference)
            assert np.abs(one[0] - one[1]).max() <= RTOL * np.abs(one[1]).max()
        else:
            assert np.array_equal(*one), np.abs(one[0] - one[1]).max()


def test_the_physical_replay_through_ad_skips_exactly_too():
    """Eight scatter-adds per sample through Dr.Jit's AD (by_cells off): the same terms (the module docstring)."""
    outs = {}
    for n in (256, 1):
        for skipping in (True, False):
            scene = _scene({}, tf=False)
            scene.integrator().renderer.by_cells = False
            outs[n, skipping] = _gradient(scene, DATA, skipping, n=n)[0]
    assert np.abs(outs[256, False]).max() > 1e-4
    assert np.abs(outs[256, True] - outs[256, False]).max() <= RTOL * np.abs(outs[256, False]).max()
    assert np.array_equal(outs[1, True], outs[1, False])


def test_a_zero_scale_empties_the_image_but_not_the_scale_gradient():
    """scale = 0: every block is empty for the image (max * 0 <= 0) and the forward plan skips them all,
    but d tau / d s = max(v, 0) l is not 0: the gradient plan keeps the blocks with positive data; with the
    physical clause switched off (the forward rule) the gradient is lost."""
    g, plan = _gradient(_scene({}, scale=0.0, tf=False), SCALE, True)
    g_off, _ = _gradient(_scene({}, scale=0.0, tf=False), SCALE, False)
    assert abs(g_off[0]) > 1e-3
    # one scalar summed over every ray's samples: the lanes' shares are reduced in the order the
    # threads finish, so the same terms agree to float rounding (RTOL, the module docstring), not bit
    # for bit (seen: -50.84768677 against -50.84770966, 4.5e-7 relative)
    assert np.abs(g - g_off).max() <= RTOL * np.abs(g_off).max()
    assert plan.skipper is not None and 0.0 < plan.skipper.fraction < 1.0  # the zero and negative octants

    def forward_rule(p):
        # the scene's own options (no gradient_of): the image's rule
        return skip.Skipper(skip.empty_blocks(p.grid, p.opts._opts), p.grid.resolution, wrap=p.grid.wrap)

    wrong, _ = _gradient(_scene({}, scale=0.0, tf=False), SCALE, True, wrong_skipper=forward_rule)
    assert wrong[0] == 0.0  # every block skipped: nothing left of the gradient


@pytest.mark.parametrize("key", ["integrator.tf_points_alpha", "integrator.tf_points_color", DATA])
def test_skipping_a_block_the_rule_keeps_changes_the_gradient(key):
    """A block of random values (opacity > 0 there) marked empty all the same: the gradient moves."""
    g, _ = _gradient(_scene(TF), key, True)

    def also_a_full_block(p):
        empty = skip.empty_blocks(p.grid, p.opts._opts)
        assert not empty[1, 1, 1]
        empty = empty.copy()
        empty[1, 1, 1] = True
        return skip.Skipper(empty, p.grid.resolution, wrap=p.grid.wrap)

    wrong, _ = _gradient(_scene(TF), key, True, wrong_skipper=also_a_full_block)
    assert np.abs(wrong - g).max() > 1e-3 * np.abs(g).max()


def test_the_clip_derivative_at_its_bound_is_zero():
    """What the TF rule rests on (rcq.march.skip.empty_blocks, "Gradients"): the gradient through
    ``dr.clip(x, 0, 1)`` at x = 0 (and below) is 0, Dr.Jit's ``maximum`` passing a tie's gradient to its
    second argument; so is ``dr.maximum(v, 0)``'s at v = 0 (physical mode's extinction took that side until review289;
    now ``rcq.optics.clamp.density``, the derivative from above: tests/test_review289.py)."""
    x = mi.Float(0.0, -0.5, 0.25, 1.0, 1.5)
    dr.enable_grad(x)
    dr.backward(dr.clip(x * 1.0, 0.0, 1.0))
    assert np.array(dr.grad(x)).tolist() == [0.0, 0.0, 1.0, 1.0, 0.0]
    v = mi.Float(0.0, -1.0, 2.0)
    dr.enable_grad(v)
    dr.backward(dr.maximum(v * 1.0, 0.0))
    assert np.array(dr.grad(v)).tolist() == [0.0, 0.0, 1.0]


def _fresh_gradient(scene, **kw):
    """:func:`_gradient` with the data's gradient zeroed first (it accumulates on the same tensor)."""
    params = mi.traverse(scene)
    if dr.grad_enabled(params[DATA]):
        dr.set_grad(params[DATA], 0)
    return _gradient(scene, DATA, True, **kw)


@pytest.mark.parametrize("integrator", [TF, {}], ids=["post TF", "physical"])
def test_the_gradients_skip_flags_are_built_once_and_follow_the_data(integrator, monkeypatch):
    """The gradient plan's skip flags come from a cache: in TF mode the forward's (the gradient's rule is the
    forward's), in physical mode the gradients' own (they keep the blocks of positive data), so that
    ``empty_blocks`` (a host pass over the block bounds; 3.6 ms of a 79 ms gradient with a 64-point TF on
    the MNI scan at 256^2) does not run per gradient. New data clears both: the gradient on the changed data
    equals a fresh scene's there, and the flags of the data before (which skip a block that is no longer
    empty) would not give it."""
    import rcq.renderer as renderer_module

    calls = []
    original = renderer_module.empty_blocks
    monkeypatch.setattr(renderer_module, "empty_blocks", lambda *a, **k: calls.append(1) or original(*a, **k))
    tf = "tf" in integrator
    scene = _scene(integrator, tf=tf)
    with dr.suspend_grad():
        mi.render(scene)
    assert len(calls) == 1
    g = [_fresh_gradient(scene) for _ in range(3)]
    assert len(calls) == (1 if tf else 2)
    old_plan = g[0][1]
    assert all(np.abs(g[0][0] - gi[0]).max() <= RTOL * np.abs(g[0][0]).max() for gi in g)
    new = _data(np.random.default_rng(5), tf)
    if tf:
        new[24:, 24:, 24:] = 0.6  # an empty corner block filled
    else:
        new[24:, :8, :8] = 0.6  # the negative block, the one a data gradient skips (review289), filled
    for sc in (scene, fresh_scene := _scene(integrator, tf=tf)):
        params = mi.traverse(sc)
        params[DATA] = mi.TensorXf(new[..., None])
        params.update()
    changed, _ = _fresh_gradient(scene)
    fresh, _ = _fresh_gradient(fresh_scene)
    assert np.abs(changed - fresh).max() <= RTOL * np.abs(fresh).max()
    stale, _ = _fresh_gradient(fresh_scene, wrong_skipper=lambda p: old_plan.skipper)
    assert np.abs(stale - fresh).max() > 1e-3 * np.abs(fresh).max()
