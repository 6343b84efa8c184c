r"""review228: test_review190's zero-at-least case read the README's opacity-0 convention as a gradient error.

``RCQ_SEED=874913983 pytest tests/test_review190.py`` failed (as did RCQ_SEED=2, 27 and 29: 4 of 35 seeds tried,
1 .. 30 and 5 large ones; 27 and 29 in the zero-at-greatest case, the same cause at the table's last entry):
``test_hard_cases_against_the_twin_on_rays_clear_of_termination[zero-at-least]``, the TF ``0 0.1 0.2 0.9 0; ...``
(a point of opacity 0 on the data's least value, 0, the table's first row and column): the replay's gradient of
that opacity was -0.684846, the float64 twin's forward difference (h = 1e-6) -0.734155, over the tolerance 1e-3 of
the largest (4.4e-3); the other opacities agreed to 6 digits.

Neither the gradient nor the twin is wrong; the test compared two sides of a kink. The twin's loss is smooth on
[0, 1e-3] (its forward differences -0.7341478 at h = 1e-3, -0.7341546 at 1e-4, -0.7341553 at 1e-6 and 1e-7: no
jump or kink above 0), and ray 27 of the 48 holds the whole difference (replay -0.0364066, twin -0.0857154; the
others agree to 1e-6): it enters the box in the clamped corner of the voxel of value 0 (x, y, z of its entry
0.038, 0.020, 0 of the box, within half a voxel of the corner in each axis), so its first segment has value 0 at
both ends and reads the table's entry (0, 0) alone: a constant segment of opacity clip(alpha_0) = 0. Raising
alpha_0 to a > 0 gives it opacity 1 - (1 - a)^Lambda and colour c_0 times that (Lambda = 0.5, the segment's length
in the opacity unit), so from above the ray's loss moves by Lambda (dL.c_0 - L_rest) = 0.5 (0.5821950 - 0.6808128)
= -0.0493089 per unit of a, and that is the difference to 7 digits. From the clamped side (the TF's opacity is
clip(.) and a below 0 would leave that segment empty) its share is 0: the README's convention (Gradients: "Where
the opacity ... is 0, the gradient is the derivative from the clamped side, 0"; "A point of opacity 0 at the
data's least value takes the clamped side's derivative, 0, for the segments at exactly that value"), which the
table's build keeps (tf_tangents: entry (0, 0)'s tangent in alpha_0 is 0), the replay keeps (a lookup of opacity
0 scatters nothing), both replay paths alike (table_explicit on and off: -0.03640656 and -0.03640655 on ray 27),
and on which empty-space skipping's exactness rests. So the replay is the twin's forward difference with that
entry held at its value (below: to 1e-6), and the test's forward difference at a = 0 measured the other side.

The fix is the test's guard: :func:`tests.test_gradients._clear_preintegrated_rays` also draws again the rays a
segment of which reads (with a weight > 0, the float32 kernel's deviation of its ends kept as a margin) a table
entry of opacity 0 that some opacity within h raises (:func:`tests.test_gradients._clear_of_empty_entries`):
0.23 % of random rays for zero-at-least (11 of 4800) and 0.15 % for zero-at-greatest (7), none for the other
cases (no entry of opacity 0 there). The derivative at a = 0 is still checked against the forward difference on
every other ray, where the loss is smooth from above at 0 and the replay takes that side.
"""

from __future__ import annotations

import mitsuba as mi
import numpy as np
import pytest

import rcq.march.march_ref as march_ref_module
from rcq.march.march_ref import march_ref
from rcq.volume.preintegrate import tf_tangents
from tests import test_review190
from tests.test_gradients import (
    ENV,
    _clear_of_empty_entries,
    _clear_of_termination,
    _preintegrated_taken,
    _rays,
    _reverse,
    _scene,
)
from tests.test_review159 import _ends_exact
from tests.test_review190 import BASE, HARD_CASES, _alpha_loss

ZERO_AT_LEAST = {"tf": "linear", "tf_points": HARD_CASES["zero-at-least"][0], "order": "preintegrated"}
# ray 27 of the 48 that RCQ_SEED=874913983 drew for the zero-at-least case
O27 = np.array([[-1.224513865133279, -1.9597877051727648, -1.913059838256511]])
D27 = np.array([[0.3050423219308625, 0.7549740154890597, 0.5804855017718815]])
DL27 = np.array([[0.6413694635819712, 0.18131411381788076, 0.535328053751776]])


def _zero_scene():
    return _scene(np.random.default_rng(0), ZERO_AT_LEAST, data=_ends_exact(BASE))[0]


def _held_at_zero(monkeypatch):
    """The twin with the table's entry (0, 0) held at its value for alpha_0 = 0 (C = 0, tau = 0): the loss from the
    clamped side of that entry, every other entry as the twin computes it."""
    orig = march_ref_module.PreintegratedRef.entries

    def entries(self, i, j):
        C, tau = orig(self, i, j)
        z = (np.asarray(i) == 0) & (np.asarray(j) == 0)
        C, tau = np.array(C, copy=True), np.array(tau, copy=True)
        C[z], tau[z] = 0.0, 0.0
        return C, tau

    monkeypatch.setattr(march_ref_module.PreintegratedRef, "entries", entries)


# slow tier (session 34): the default run keeps a failing seed of each case in
# tests/test_review228.py::test_the_failing_seeds_pass[874913983-zero-at-least] and [29-zero-at-greatest] (and ray 27's
# input alone in ::test_the_ray_reads_the_empty_entry_and_the_replay_takes_its_clamped_side)
@pytest.mark.parametrize("seed, case", [(874913983, "zero-at-least"),
                                        pytest.param(2, "zero-at-least", marks=pytest.mark.slow),
                                        pytest.param(27, "zero-at-greatest", marks=pytest.mark.slow),
                                        (29, "zero-at-greatest")])
def test_the_failing_seeds_pass(seed, case):
    """The exact replays: test_review190's hard cases with the rng of the seeds that failed (4 of 35 tried, RCQ_SEED
    = 1 .. 30 and 5 large ones). Before: AssertionError, the gradient of the point of opacity 0 against the twin's
    forward difference: zero-at-least alpha_0 -0.684846 against -0.734155 (874913983), -0.498758 against -0.531813
    (2); zero-at-greatest alpha_3 (the point at the data's greatest value, entry (255, 255)) 0.556517 against
    0.794675 (27: ray 17 of 48 alone, 0.2535166 against 0.4916752) and 0.502924 against 0.610291 (29). Now the rays
    reading the entry of opacity 0 are drawn again: -0.315854 against -0.315854 (874913983), -0.521493 against
    -0.521493 (2), 0.228301 against 0.2283 (27), 0.453752 against 0.453752 (29)."""
    test_review190.test_hard_cases_against_the_twin_on_rays_clear_of_termination(np.random.default_rng(seed), case)


def test_the_ray_reads_the_empty_entry_and_the_replay_takes_its_clamped_side(monkeypatch):
    """Ray 27 alone (the failing input). Its first segment's ends both have value 0 (the clamped corner of voxel
    (0, 0, 0)); the twin's loss is smooth above alpha_0 = 0 (forward differences at h = 1e-3 .. 1e-7 within 1e-4 of
    each other relatively: no kink there); the replay differs from them by that segment's share from above,
    Lambda (dL.c_0 - L(0)) (derivation in the module docstring), to 1e-6 relatively; it equals the forward
    difference of the twin with entry (0, 0) held (the clamped side), to 1e-6; the build's tangent of entry (0, 0)
    in alpha_0 is 0 and of (0, 1) not. The guard before (termination alone) took the ray; the new one rejects it,
    and takes it where alpha_0 is 0.05 (no entry of opacity 0)."""
    scene = _zero_scene()
    R = scene.integrator().renderer
    opts = R.options
    first = []
    _preintegrated_taken(scene, O27, D27, opts.tf.points[:, 4].astype(np.float64), -np.log(opts.termination),
                         visit=lambda live, v_f, v_b, table: first.append((v_f[0], v_b[0], table)))
    (v_f, v_b, table), (v_f1, _, _) = first[0], first[1]
    assert v_f == 0.0 and v_b == 0.0 and v_f1 == 0.0  # the first segment on the value 0 only
    lam = table.length_over_u
    assert lam == 0.5

    loss, a0 = _alpha_loss(scene, O27, D27, DL27)
    assert a0[0] == 0.0
    L0 = loss(0.0)
    fwd = {h: (loss(h) - L0) / h for h in (1e-3, 1e-4, 1e-5, 1e-6, 1e-7)}
    print("twin forward differences:", {h: f"{v:.8g}" for h, v in fwd.items()})
    assert max(fwd.values()) - min(fwd.values()) < 1e-4 * abs(fwd[1e-6])  # smooth from above
    g = _reverse(scene, "integrator.tf_points_alpha", O27, D27, DL27).ravel()[0]
    share = lam * (float(DL27[0] @ opts.tf.points[0, 1:4]) - L0)
    print(f"replay {g:.8g}, twin {fwd[1e-6]:.8g}, the first segment's share from above {share:.8g}")
    assert abs(share + 0.0493089) < 1e-6
    assert abs(g - (fwd[1e-6] - share)) < 1e-6 * abs(fwd[1e-6])
    assert abs(g - fwd[1e-6]) > 0.04  # what test_review190 compared

    with monkeypatch.context() as m:
        _held_at_zero(m)
        held, _ = _alpha_loss(scene, O27, D27, DL27)
        base_held = held(0.0)
        fwd_held = (held(1e-6) - base_held) / 1e-6
    print(f"twin with entry (0, 0) held: {fwd_held:.8g}")
    assert base_held == L0  # (entry (0, 0) is C = 0, tau = 0 at alpha_0 = 0: holding it changes nothing there)
    assert abs(g - fwd_held) < 1e-6 * abs(fwd[1e-6])

    K = len(a0)
    da = np.zeros(K, np.float32)
    da[0] = 1.0
    dE, dT = tf_tangents(opts.tf, table.lo, table.hi, table.n, lam, mi.Color3f(*np.zeros((3, K), np.float32)),
                         mi.Float(da))
    dE = np.array(dE).reshape(-1, 4)
    assert np.all(dE[0] == 0.0) and float(np.array(dT)[0]) == 0.0  # entry (0, 0): the clamped side
    assert dE[1, 3] > 0.1  # entry (0, 1): a segment from 0 to 1/255, its opacity rises with alpha_0 (0.498)

    assert _clear_of_termination(scene, O27, D27, 1e-4)[0]  # the guard before took it
    assert not _clear_of_empty_entries(scene, O27, D27, 1e-4)[0]
    thin = dict(ZERO_AT_LEAST, tf_points=ZERO_AT_LEAST["tf_points"].replace("0.9 0;", "0.9 0.05;", 1))
    assert _clear_of_empty_entries(_scene(np.random.default_rng(0), thin, data=_ends_exact(BASE))[0],
                                   O27, D27, 1e-4)[0]


# slow tier (session 36): the default run keeps the replay equal to the held twin's forward difference (the clamped
# side of entry (0, 0)) on the failing ray alone in
# ::test_the_ray_reads_the_empty_entry_and_the_replay_takes_its_clamped_side
@pytest.mark.slow
def test_the_replay_is_the_held_twins_forward_difference_on_unguarded_rays(rng, monkeypatch):
    """On 48 random rays drawn without the new guard (the termination guard only) and 4 rays entering the box in
    the clamped corner of the voxel of value 0 (hard inputs: every one reads entry (0, 0)), alpha_0's replayed
    gradient is the forward difference (h = 1e-6) of the twin with entry (0, 0) held at its value, within 1e-3 of
    the largest opacity derivative (test_review190's tolerance): the convention, on every ray. The twin's own
    forward difference misses it by the corner rays' shares, Lambda dL.(c_0 - L) each (to 1e-6 of the scale; with
    dL = c_0 - L on those rays, all > 0: measured 0.35 to 0.39 a ray, the replay within 1e-6 of the held twin's
    2.58 to 2.78). The corner rays' first segments read entry (0, 0) alone, and the new guard rejects each."""
    scene = _zero_scene()
    R = scene.integrator().renderer
    grid = R.grid(scene)
    o, d = _rays(rng, 48)
    # rays entering the box through its face z = 0 within the corner's clamped region (local u < 1/(2N) in each
    # axis, the value 0 there) and running nearly along +z: their first segment (half a voxel, dt = 0.08 of the
    # local z's 1.2 world units: 0.067 < 1/8) has value 0 at both ends
    M = np.asarray(grid.to_local, dtype=np.float64)
    N = np.array(grid.data.shape[::-1], np.float64)  # X, Y, Z
    inv = np.linalg.inv(M[:3, :3])
    p_local = np.c_[rng.uniform(0.1, 0.6, (4, 2)) * (0.5 / N[:2]), np.zeros(4)]
    dc = np.c_[rng.uniform(0.0, 0.2, (4, 2)), np.ones(4)] @ inv.T
    dc /= np.linalg.norm(dc, axis=1, keepdims=True)
    start = (p_local - M[:3, 3]) @ inv.T - 3.0 * dc
    o, d = np.vstack([o, start]), np.vstack([d, dc])
    keep = _clear_of_termination(scene, o, d, 1e-4)
    o, d = o[keep], d[keep]
    assert keep[-4:].sum() >= 2  # (corner rays to check)
    corner = np.arange(len(o)) >= len(o) - int(keep[-4:].sum())
    ends = []
    _preintegrated_taken(scene, o[corner], d[corner], np.zeros(4), np.inf,
                         visit=lambda live, v_f, v_b, table: ends.append((v_f, v_b)))
    assert np.all(ends[0][0] == 0.0) and np.all(ends[0][1] == 0.0)  # the first segments read entry (0, 0) alone
    assert not np.any(_clear_of_empty_entries(scene, o[corner], d[corner], 1e-4))
    dL = rng.uniform(0, 1, (len(o), 3))
    # each corner ray's adjoint c_0 - L (L its colour and background at alpha_0 = 0, where its first segment is
    # empty): its share from above, Lambda dL.(c_0 - L) (module docstring), is then Lambda |c_0 - L|^2 > 0
    lights, view = R._lights_and_view(scene)
    C, T = march_ref(grid, R.options, o[corner], d[corner], lights=lights, view=view)
    c0 = R.options.tf.points[0, 1:4]
    dL[corner] = c0 - (C + T[:, None] * ENV)
    shares = 0.5 * np.sum(dL[corner] ** 2, axis=1)
    ga = _reverse(scene, "integrator.tf_points_alpha", o, d, dL).ravel()
    loss, a0 = _alpha_loss(scene, o, d, dL)
    fd_twin = (loss(1e-6) - loss(0.0)) / 1e-6
    with monkeypatch.context() as m:
        _held_at_zero(m)
        held, _ = _alpha_loss(scene, o, d, dL)
        fd_held = (held(1e-6) - held(0.0)) / 1e-6
    scale = max(abs(fd_held), max(abs((loss(1e-4, k) - loss(-1e-4, k)) / 2e-4) for k in (1, 2, 3)))
    print(f"alpha_0: replay {ga[0]:.7g}, held twin {fd_held:.7g}, twin {fd_twin:.7g} (scale {scale:.3g})")
    assert abs(ga[0] - fd_held) < 1e-3 * scale
    print(f"the corner rays' shares from above: {shares}")
    # the derivation, on the corner rays and the random rays that read no entry of opacity 0 alone: a random ray
    # that does (the data's value 0 fills the grid's corner, and some draws cross it: 4 of 30 seeds failed this
    # check at 0.0023 to 0.146 with every ray) has a share of its own, from a segment anywhere along it, which the
    # corner rays' formula does not give; the replay's check above keeps every ray
    sub = corner | _clear_of_empty_entries(scene, o, d, 1e-4)
    loss_s, _ = _alpha_loss(scene, o[sub], d[sub], dL[sub])
    with monkeypatch.context() as m:
        _held_at_zero(m)
        held_s, _ = _alpha_loss(scene, o[sub], d[sub], dL[sub])
        fd_held_s = (held_s(1e-6) - held_s(0.0)) / 1e-6
    fd_twin_s = (loss_s(1e-6) - loss_s(0.0)) / 1e-6
    assert abs((fd_twin_s - fd_held_s) - shares.sum()) < 1e-6 * scale  # the derivation
    assert shares.sum() > 1e-3 * scale  # (the twin's own forward difference would fail test_review190's check)
