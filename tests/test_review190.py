r"""review190: the pre-integrated TF gradient test read early termination's jump as a derivative.

``RCQ_SEED=1452110437 pytest tests/test_review159.py -k zero_and_one`` failed: the replay's gradient of the
hard TF's first opacity (x = 0, alpha 0.05, on the data's least value) was -0.0685, the float64 twin's central
difference (h = 1e-4) 1.0572. Not the table, its adjoint or a clamp at its edge: one ray of the 48 (ray 4,
below) contributed 1.1243 of the difference and -1.4106e-3 of the replay's. Its accumulated depth in the twin
after its 16th segment is 6.9077237, 3.2e-5 below the early termination's tau_stop = -ln(1e-3) = 6.9077553,
so it takes a 17th (T from 1.00003e-3 to 6.89e-4); raising the
opacity by 3.4e-5 lifts that depth to tau_stop (d tau / d alpha_0 = 0.93 there), the ray ends a segment
earlier and the loss jumps by +2.2508e-4 (the colour and transmittance of the segment no longer taken). The
central difference at h = 1e-4 straddles the jump: (L(+h) - L(-h)) / 2h = -1.41e-3 + 2.25e-4 / 2e-4 = 1.124 for
this ray. The loss on either side of the jump is smooth, and its slope there is what the replay computes (it
differentiates the segments the ray took): the twin's one-sided differences at h = 1e-6 are -1.41062e-3 from
below and from above, the replay's -1.41062e-3. With early termination off the twin's loss is smooth (slope
-1.265e-3 over +-1e-4, one segment more taken by this ray).

The fix is the test's: :func:`tests.test_gradients._clear_preintegrated_rays` draws again the rays whose
segments change within h of the TF's values (the guard's derivation is in tests/test_gradients.py: each
accumulated depth is non-decreasing in every opacity, so two walks of the twin, every opacity lowered by h and
raised by h, bound every stencil), as :func:`~tests.test_gradients._kink_free` does for the post-classified
orders; test_review159's central differences take such rays.

Found besides, running test_review159 under 60 seeds: its check of tf_adjoint against tf_tangents held each
point to 1e-5 of its own gradient, which a sum of some hundred float32 terms that cancels misses by rounding
alone (3 seeds of 60); now 1e-5 of the largest component, as its docstring says (a dropped entry still fails it:
20 of 20 tried).
"""

from __future__ import annotations

import numpy as np
import pytest

from rcq.march.march_ref import march_ref
from tests import test_review159
from tests.test_gradients import (
    _clear_of_termination,
    _clear_preintegrated_rays,
    _fd,
    _preintegrated_taken,
    _rays,
    _reverse,
    _scene,
    _twin_loss,
)
from tests.test_review159 import HARD, _ends_exact

# ray 4 of the 48 that RCQ_SEED=1452110437 drew for test_review159's hard case (tests.test_gradients._rays)
O4 = np.array([[-1.371716874775056, -1.041907930720372, 2.4561800991294076]])
D4 = np.array([[0.4591635569816939, 0.21298319483351355, -0.8624424541141447]])
DL4 = np.array([[0.6280903442627627, 0.9501753645291336, 0.9671224705753662]])
INTEGRATOR = {"tf": "linear", "tf_points": HARD, "order": "preintegrated"}


def _data():
    return _ends_exact(np.random.default_rng(3).uniform(0, 1, (4, 5, 6)).astype(np.float32))


def _alpha_loss(scene, o, d, dL):
    R = scene.integrator().renderer
    grid, opts = R.grid(scene), R.options
    a0 = opts.tf.points[:, 4].astype(np.float64)

    def loss(e, k=0):
        a = a0.copy()
        a[k] += e
        return _twin_loss(scene, o, d, dL, grid, opts.with_traversed({"tf_points_alpha": a}))
    return loss, a0


# slow tier (session 35): the default run keeps the failing seed's ray (ray 4) rejected by the guard, the replay's
# gradient its slope, in ::test_the_failing_ray_crosses_early_termination_and_the_replay_is_right
@pytest.mark.slow
def test_the_replayed_seed_passes():
    """The exact replay: test_review159's hard case with the rng of RCQ_SEED=1452110437. Before: AssertionError,
    the first opacity's gradient -0.0685 against the twin's central difference 1.0572. Now the ray whose depth
    lay 3.2e-5 below tau_stop is drawn again, and the gradient agrees within 2e-4 of max|fd|."""
    test_review159.test_opacities_of_zero_and_one_take_the_one_sided_derivative(np.random.default_rng(1452110437))


def test_the_table_adjoint_check_of_a_cancelling_sum_passes():
    """test_review159's tf_adjoint against tf_tangents with the rng of RCQ_SEED=1671876395 (found running that file
    under 60 seeds: 3 failed). Before: AssertionError, point 4's opacity gradient 1.2e-5 off a sum of 0.523 held
    to 1e-5 of itself, where its terms' magnitudes add to 584 (float32 rounding, 2e-8 of them). Now held to 1e-5
    of the largest component (62.7) as its docstring says: 1.9e-7 of it."""
    test_review159.test_the_table_adjoint_equals_the_tangents_dotted_and_misses_no_point(np.random.default_rng(1671876395))


def test_the_failing_ray_crosses_early_termination_and_the_replay_is_right():
    """Ray 4 alone (the failing input): the twin's loss jumps by 2.25e-4 between alpha_0 + 3e-5 and + 5e-5 (the
    ray ends a segment earlier: 17 segments, then 16); away from the jump it is smooth, and the replay's
    gradient (-1.4106e-3) is its slope: within 1e-4 relatively of the one-sided differences at h = 1e-6 from
    below and from above. The central difference at h = 1e-4 is the jump over 2h, 1.124. Before, no guard
    (test_review159 drew the ray); now the guard rejects it, at h = 1e-4 and at any h (its depth lies 4.6e-6
    of tau_stop below it, within the float32 kernel's allowance, 1e-4 of tau_stop); with termination off the
    twin's loss is smooth (its central difference -1.2649e-3) and the guard takes the ray."""
    scene, _ = _scene(np.random.default_rng(0), INTEGRATOR, data=_data())
    loss, a0 = _alpha_loss(scene, O4, D4, DL4)
    base = loss(0.0)
    jump = loss(5e-5) - loss(3e-5)
    assert 2.2e-4 < jump < 2.3e-4  # measured 2.2508e-4
    taken = [_preintegrated_taken(scene, O4, D4, a0 + [e, 0, 0, 0], -np.log(1e-3))[0][0] for e in (0.0, 5e-5)]
    assert taken == [17, 16]
    g = _reverse(scene, "integrator.tf_points_alpha", O4, D4, DL4).ravel()[0]
    below, above = (base - loss(-1e-6)) / 1e-6, (loss(1e-6) - base) / 1e-6
    print(f"replay {g:.7g}, one-sided {below:.7g} {above:.7g}, central h=1e-4 {(loss(1e-4) - loss(-1e-4)) / 2e-4:.5g}")
    assert abs(g + 1.4106e-3) < 1e-7
    assert abs(g - below) < 1e-4 * abs(g) and abs(g - above) < 1e-4 * abs(g)
    assert (loss(1e-4) - loss(-1e-4)) / 2e-4 > 1.0  # what test_review159 compared with
    assert not _clear_of_termination(scene, O4, D4, 1e-4)[0]
    # at any h: its depth lies 4.6e-6 of tau_stop from it, within the float32 kernel's allowance (1e-4)
    assert not _clear_of_termination(scene, O4, D4, 1e-7)[0]
    off, _ = _scene(np.random.default_rng(0), INTEGRATOR | {"termination": 0.0}, data=_data())
    assert _clear_of_termination(off, O4, D4, 1e-4)[0]
    loss_off, _ = _alpha_loss(off, O4, D4, DL4)
    assert abs((loss_off(1e-4) - loss_off(-1e-4)) / 2e-4 + 1.2649e-3) < 1e-6  # smooth: no jump


def test_the_guard_walks_the_twins_segments(rng):
    """The guard's walk (_preintegrated_taken) is the twin's: its transmittance after the segments it counts is
    march_ref's T to float64 rounding (1e-12 relatively, measured 0 to 1e-15) on 48 random rays of the hard
    scene, at the TF's opacities and at every opacity raised by 1e-2, 0.1 and 0.3; each raise takes no ray more
    segments (the monotonicity the guard rests on), and some fewer."""
    scene, _ = _scene(rng, INTEGRATOR, data=_data())
    R = scene.integrator().renderer
    grid, opts = R.grid(scene), R.options
    lights, view = R._lights_and_view(scene)
    o, d = _rays(rng, 48)
    a0 = opts.tf.points[:, 4].astype(np.float64)
    counts = []
    for e in (0.0, 1e-2, 0.1, 0.3):
        a = np.clip(a0 + e, 0.0, 1.0)
        taken, T = _preintegrated_taken(scene, o, d, a, -np.log(opts.termination))
        _, T_ref = march_ref(grid, opts.with_traversed({"tf_points_alpha": a}), o, d, lights=lights, view=view)
        assert np.allclose(T, T_ref, rtol=1e-12, atol=0.0)
        counts.append(taken)
    pairs = list(zip(counts[:-1], counts[1:], strict=True))
    print("rays taking fewer segments at each raise:", [int(np.sum(b < a)) for a, b in pairs])
    assert all(np.all(b <= a) for a, b in pairs)
    assert np.sum(counts[-1] < counts[0]) >= 5  # (not vacuous)


BASE = np.random.default_rng(3).uniform(0, 1, (4, 5, 6)).astype(np.float32)


def _inner_voxels():
    data = _ends_exact(BASE)
    data[1, 2, 3], data[2, 3, 4] = 0.35, 0.7  # voxels exactly on the TF's inner points
    return data


def _inner_range():
    data = (0.2 + 0.7 * BASE).astype(np.float32)
    data[0, 0, 0], data[-1, -1, -1], data[1, 2, 3] = 0.2, 0.9, 0.55  # the range's ends and a voxel on TF points
    return data


HARD_CASES = {
    # the failing case's TF and data: opacity 1 at 0.35, 0 at 0.7, the first and last points on the data's ends
    "hard": (HARD, lambda: _ends_exact(BASE)),
    # voxels exactly at the inner points 0.35 (opacity 1) and 0.7 (opacity 0)
    "inner-voxels": (HARD, _inner_voxels),
    # a point of opacity 0 on the data's least value (the table's first row and column)
    "zero-at-least": ("0 0.1 0.2 0.9 0; 0.35 0.9 0.4 0.1 0.6; 0.7 0.3 0.8 0.5 0.2; 1 0.95 0.9 0.2 0.4",
                      lambda: _ends_exact(BASE)),
    # a point of opacity 0 on the data's greatest value (the table's last row and column)
    "zero-at-greatest": ("0 0.1 0.2 0.9 0.3; 0.35 0.9 0.4 0.1 0.6; 0.7 0.3 0.8 0.5 0.2; 1 0.95 0.9 0.2 0",
                         lambda: _ends_exact(BASE)),
    # the data's range [0.2, 0.9] ends on inner TF points (points outside it), a voxel on the point 0.55
    "inner-range": ("0 0.1 0.2 0.9 0.3; 0.2 0.9 0.4 0.1 0.5; 0.55 0.3 0.8 0.5 0.2; 0.9 0.95 0.9 0.2 0.7; "
                    "1 0.5 0.5 0.5 0.1", _inner_range),
}


# slow tier (session 34): the default run keeps the guarded rays' gradients against the twin in this test's [hard]
# (the failing case: opacities 1 and 0 on inner points, the data's ends on the first and last) and [zero-at-least]
# (review228's clamped corner); the other three put other points on the table's edges
@pytest.mark.parametrize("name", [n if n in ("hard", "zero-at-least") else pytest.param(n, marks=pytest.mark.slow)
                                  for n in HARD_CASES])
def test_hard_cases_against_the_twin_on_rays_clear_of_termination(rng, name):
    """A user takes the gradient of a pre-integrated TF's colours and opacities where control points sit on the
    data's least and greatest values (the table's edge rows) and voxels sit exactly on inner points. Each
    colour against the twin's central differences (h = 1e-4, 2e-4 of max|fd|); each opacity in (0, 1) against
    central differences, each of 0 against the forward difference (h = 1e-6, the side the opacities can take),
    within 1e-3 of the largest; an opacity of 1 finite. Measured 2e-8 to 3.5e-6 of max|fd| (3 seeds each);
    before, on rays drawn without the guard, a seed in some hundreds (one ray of 48 within 1e-4 of the
    termination's jump; RCQ_SEED=1452110437) failed by 1.06 of max|fd|. The guard also draws again the rays that
    read a table entry of opacity 0 which an opacity within h raises (review228: zero-at-least, RCQ_SEED=874913983,
    a ray entering in the clamped corner of the voxel of value 0 read entry (0, 0) alone, whose derivative is the
    clamped side's, 0, by the README's convention, where the forward difference reads the side above: 0.049 of
    the replay's -0.685 against 4.4e-3 allowed; tests/test_review228.py)."""
    tf, make = HARD_CASES[name]
    integrator = {"tf": "linear", "tf_points": tf, "order": "preintegrated"}
    data = make()
    scene, _ = _scene(rng, integrator, data=data)
    o, d = _clear_preintegrated_rays(rng, scene, h=1e-4)
    dL = rng.uniform(0, 1, (48, 3))
    gc = _reverse(scene, "integrator.tf_points_color", o, d, dL)
    fd = _fd(scene, "tf_points_color", o, d, dL, h=1e-4)
    gc = gc.reshape(fd.shape)
    print(f"{name} colour: {np.abs(gc - fd).max() / np.abs(fd).max():.2e} of max|fd| {np.abs(fd).max():.3g}")
    assert np.abs(fd).max() > 1e-2
    assert np.abs(gc - fd).max() < 2e-4 * np.abs(fd).max()
    scene, _ = _scene(rng, integrator, data=data)
    ga = _reverse(scene, "integrator.tf_points_alpha", o, d, dL).ravel()
    loss, a0 = _alpha_loss(scene, o, d, dL)
    fda, tol = {}, {}
    for k, a in enumerate(a0):
        if 0.0 < a < 1.0:
            fda[k], tol[k] = (loss(1e-4, k) - loss(-1e-4, k)) / 2e-4, 2e-4
        elif a == 0.0:  # forward: its truncation h f''/2 about 1e-5 of the scale (test_review159)
            fda[k], tol[k] = (loss(1e-6, k) - loss(0.0)) / 1e-6, 1e-3
        else:
            assert np.isfinite(ga[k])
    scale = max(abs(v) for v in fda.values())
    print(f"{name} alpha: " + ", ".join(f"{k}: {ga[k]:.6g} vs {v:.6g}" for k, v in fda.items()))
    assert scale > 1e-2
    for k, v in fda.items():
        assert abs(ga[k] - v) < tol[k] * scale, k
