r"""review159: gradients of a linear TF's control-point colours and opacities with ``order="preintegrated"``.

Before, ``mi.render(scene, params=params)`` with ``integrator.tf_points_color`` or ``tf_points_alpha`` enabled
and ``order="preintegrated"`` raised OptionError ("gradients of ... through the pre-integration table are not
supported: use order='post' or 'pre'"). Now the table's lookups carry the derivative by its entries (a
zero-valued AD array of the table's size, :meth:`rcq.volume.preintegrate.PreintegrationTable.tf_carried`): the
replay accumulates the loss's derivative by each entry, and :func:`rcq.volume.preintegrate.tf_adjoint` carries
it to the points by forward-mode AD of the table's own float32 build, one lane per (entry, point) pair whose
segment reaches the point's hat; forward mode sets the entries' tangent from the points' tangents
(:func:`~rcq.volume.preintegrate.tf_tangents`).

The reference: central differences of :func:`rcq.march.march_ref.march_ref` (float64; its pre-integration,
``preintegral_ref``, and bilinear lookup share no code with the kernel's table), as ``tests/test_gradients.py``.
Tolerance ``|g - fd| <= 2e-4 max|fd|`` (test_gradients' TOL): the twin's entries agree with the float32 table to
2e-5 of the colour (rcq.volume.preintegrate's docstring) and the derivative of the build is that of a quadrature
whose cuts are held, so its error is of that order per unit of a parameter; the gradient's float32 sums add a few
1e-6 (test_gradients). The loss is smooth in the TF's values here (each entry is a smooth function of them and
the lookup is linear in the entries), so central differences with h = 1e-4 err by :math:`h^2 f'''/6`, about
1e-8 of these losses' scale. Measured: 4e-8 to 3e-7 of max|fd| (``-s`` prints them).
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from tests.conftest import no_figures
from tests.test_gradients import PTS, _clear_preintegrated_rays, _fd, _reverse, _scene, _twin_loss

TOL = 2e-4
# opacity 1 at the second point and 0 at the third: the hard cases
HARD = "0 0.1 0.2 0.9 0.05; 0.35 0.9 0.4 0.1 1; 0.7 0.3 0.8 0.5 0; 1 0.95 0.9 0.2 0.9"

# a red of 1 at two neighbouring points, rising to it from 0.1: the build extrapolates a piece's end colour from
# its quarter points and clips it to [0, 1], and a 1 that rounded above it lost its derivative by AD (review159's
# first version: the MNI TF's red at x = 0.7 was 0.7 % low); built with the hat as the colour now
RED1 = "0 0.1 0.2 0.9 0.05; 0.35 1 0.4 0.1 0.5; 0.7 1 0.8 0.5 0.25; 1 0.95 0.9 0.2 0.9"

CASES = [
    {"tf": "linear", "tf_points": PTS, "order": "preintegrated"},
    {"tf": "linear", "tf_points": RED1, "order": "preintegrated"},
    {"tf": "linear", "tf_points": PTS, "order": "preintegrated", "samples_per_voxel": 0.5,
     "preintegration_table": 64},
    {"tf": "linear", "tf_points": PTS, "order": "preintegrated", "samples_per_voxel": 3.0,
     "preintegration_table": 32},
]


def _ends_exact(data):
    """The data with a voxel at exactly 0 and one at exactly 1: the table's range [0, 1] ends on the TF's first and
    last control points (x = 0 and 1), so its first and last rows and columns are entries at a control point."""
    data = data.copy()
    data[0, 0, 0], data[-1, -1, -1] = 0.0, 1.0
    return data


def _backward_colour(scene, o, d, dL, h=1e-3):
    """Backward differences of the twin's loss in each colour (a colour of 1 cannot be raised): the loss is linear in
    the colours where none is clipped (the pre-integral's colour is, and the lookup is linear in the entries), so
    they are exact to float64 rounding, about 1e-16 |L| / h."""
    R = scene.integrator().renderer
    grid, opts = R.grid(scene), R.options
    x0 = opts.tf.points[:, 1:4].T.astype(np.float64)  # (3, K), as the Color3f array reads
    base = _twin_loss(scene, o, d, dL, grid, opts.with_traversed({"tf_points_color": x0.T}))
    out = np.zeros_like(x0)
    for idx in np.ndindex(x0.shape):
        m = x0.copy()
        m[idx] -= h
        out[idx] = (base - _twin_loss(scene, o, d, dL, grid, opts.with_traversed({"tf_points_color": m.T}))) / h
    return out


# slow tier (session 34): the default run keeps the preintegrated TF gradients against the twin's central
# differences in this test's [f1] and [red1] (the clipped colour); other rates and tables are the same code
@pytest.mark.parametrize("integrator", [CASES[0], CASES[1], pytest.param(CASES[2], marks=pytest.mark.slow),
                                        pytest.param(CASES[3], marks=pytest.mark.slow)],
                         ids=["f1", "red1", "f0.5-n64", "f3-n32"])
def test_reverse_tf_gradients_match_central_differences_of_the_twin(rng, integrator):
    """A user asks the gradient of the TF's colours and opacities with order='preintegrated' (renderer.backward,
    as render_backward runs it). Before: OptionError. Now: within 2e-4 of max|fd| of the float64 twin's central
    differences (measured 4e-8 to 3e-7)."""
    data = _ends_exact(np.random.default_rng(3).uniform(0, 1, (4, 5, 6)).astype(np.float32))
    # (rays whose segments stay the same over the stencils: early termination's jump, review190)
    o, d = _clear_preintegrated_rays(rng, _scene(rng, integrator, data=data)[0], h=1e-4)
    dL = rng.uniform(0, 1, (48, 3))
    for kind in ("tf_points_color", "tf_points_alpha"):
        scene, _ = _scene(rng, integrator, data=data)
        g = _reverse(scene, f"integrator.{kind}", o, d, dL)
        if kind == "tf_points_color" and integrator["tf_points"] == RED1:
            fd = _backward_colour(scene, o, d, dL)
        else:
            fd = _fd(scene, kind, o, d, dL, h=1e-4)
        g = g.reshape(fd.shape)
        err = np.abs(g - fd).max() / np.abs(fd).max()
        print(f"{integrator.get('samples_per_voxel', 1)} {kind}: max|g - fd| / max|fd| = {err:.2e} "
              f"(max|fd| {np.abs(fd).max():.3g})")
        assert np.abs(fd).max() > 1e-2
        assert err < TOL, kind


def test_opacities_of_zero_and_one_take_the_one_sided_derivative(rng):
    """Hard cases: a control point of opacity 1 (x = 0.35) and one of opacity 0 (x = 0.7), the first and last
    points at the data's least and largest values. Each colour and the opacities strictly inside (0, 1) against
    central differences of the twin (2e-4 of max|fd|); the opacity 0 against the twin's forward difference from
    above (the side the TF's opacities can take; h = 1e-6, its truncation h f''/2 about 1e-5 of the scale),
    within 1e-3 of max|fd|; the opacity 1's gradient is finite (its one-sided derivative holds segments of
    infinite optical depth). (At the opacity-0 point's own value the TF's opacity is 0 and its derivative the
    clamped side's, 0, as the README's Gradients say; no table entry lies there: 0.7 * 255 is no integer. A
    point of opacity 0 at the data's least value, a table row, measured 0.123 against the twin's one-sided
    0.223 for rays that cross the voxel at exactly that value.)"""
    data = _ends_exact(np.random.default_rng(3).uniform(0, 1, (4, 5, 6)).astype(np.float32))
    integrator = {"tf": "linear", "tf_points": HARD, "order": "preintegrated"}
    scene, _ = _scene(rng, integrator, data=data)
    # rays whose segments stay the same over the stencils (review190: RCQ_SEED=1452110437 drew one whose depth
    # lay 3.2e-5 below early termination's, and the central difference of alpha[0] read the loss's jump, 1.0572
    # for the replay's -0.0685)
    o, d = _clear_preintegrated_rays(rng, scene, h=1e-4)
    dL = rng.uniform(0, 1, (48, 3))
    R = scene.integrator().renderer
    grid, opts = R.grid(scene), R.options
    a0 = opts.tf.points[:, 4].copy()

    def loss(a):
        return _twin_loss(scene, o, d, dL, grid, opts.with_traversed({"tf_points_alpha": a}))

    h2 = 1e-6
    p2 = a0.copy()
    p2[2] += h2
    for _ in range(10):
        # rays for which the point of opacity 0 matters (the twin's forward difference above 1e-3; CI seed 1084284872
        # drew 48 whose loss it moved by 2.5e-4 alone, the check below then empty), drawn again where it does not
        fd_2 = (loss(p2) - loss(a0)) / h2
        if abs(fd_2) > 1e-3:
            break
        o, d = _clear_preintegrated_rays(rng, scene, h=1e-4)
        dL = rng.uniform(0, 1, (48, 3))
    gc = _reverse(scene, "integrator.tf_points_color", o, d, dL)
    # (session 35) the colours' differences one-sided: the twin's loss is linear in the TF's colours (each
    # segment's pre-integrated colour is an integral of c(s) times a weight of the opacities alone, composited
    # with transmittances of the opacities alone), so (L(c + h e) - L(c)) / h is its derivative with no
    # truncation, as the central difference is, at 13 evaluations of the twin in place of 24 (each builds its
    # float64 tables: 4.3 s of this test's 6.8 s were the twin's 30 evaluations, profiled); its rounding E / h,
    # as the central one's
    grid_c, opts_c = scene.integrator().renderer.grid(scene), scene.integrator().renderer.options
    c0 = np.array(opts_c.tf.points[:, 1:4].T, np.float64)

    def loss_c(c):
        return _twin_loss(scene, o, d, dL, grid_c, opts_c.with_traversed({"tf_points_color": c.T}))

    base, fd = loss_c(c0), np.zeros_like(c0)
    for idx in np.ndindex(c0.shape):
        c = c0.copy()
        c[idx] += 1e-4
        fd[idx] = (loss_c(c) - base) / 1e-4
    gc = gc.reshape(fd.shape)
    assert np.abs(gc - fd).max() < TOL * np.abs(fd).max()
    scene, _ = _scene(rng, integrator, data=data)
    ga = _reverse(scene, "integrator.tf_points_alpha", o, d, dL).ravel()
    R = scene.integrator().renderer
    grid, opts = R.grid(scene), R.options

    scale = []
    for k in (0, 3):  # inside (0, 1): central
        h = 1e-4
        p, m = a0.copy(), a0.copy()
        p[k] += h
        m[k] -= h
        fd_k = (loss(p) - loss(m)) / (2 * h)
        scale.append(abs(fd_k))
        print(f"alpha[{k}] = {a0[k]}: g {ga[k]:.7g} fd {fd_k:.7g}")
        assert abs(ga[k] - fd_k) < TOL * max(scale)
    # (fd_2: the twin's forward difference on these rays, taken as they were drawn; the twin is deterministic)
    print(f"alpha[2] = 0: g {ga[2]:.7g} forward difference {fd_2:.7g}")
    assert abs(fd_2) > 1e-3  # the point's opacity matters
    assert abs(ga[2] - fd_2) < 1e-3 * max(scale + [abs(fd_2)])
    assert np.isfinite(ga[1])


# slow tier (session 34): the default run keeps forward = reverse through mi.render in this test's [jitter-aov];
# the hard TF's opacities 0 and 1 in
# tests/test_review159.py::test_opacities_of_zero_and_one_take_the_one_sided_derivative
# and the tangent tables against the adjoint in
# tests/test_review159.py::test_the_table_adjoint_equals_the_tangents_dotted_and_misses_no_point
@pytest.mark.parametrize("integrator", [
    {"tf": "linear", "tf_points": PTS, "order": "preintegrated", "jitter": True, "opacity_aov": True},
    pytest.param({"tf": "linear", "tf_points": PTS, "order": "preintegrated", "error_target": 0.01},
                 marks=pytest.mark.slow),
    pytest.param({"tf": "linear", "tf_points": HARD, "order": "preintegrated"}, marks=pytest.mark.slow),
], ids=["jitter-aov", "error_target", "hard"])
def test_forward_mode_through_mi_render_agrees_with_reverse_mode(rng, integrator, monkeypatch):
    """dr.forward_to through mi.render (the entries' tangent from a forward-mode build, tf_tangents, read through
    the same lookups) against dr.backward through it (the replay and tf_adjoint): <w, J v> = <J^T w, v> for the
    colours within 1e-5 of sum |g v| (measured 1e-9 to 8e-7; their share is linear, built without AD), for the
    opacities within the float32 rounding bound of the entries' tangents (review201:
    tests.test_review201.tangent_rounding_bound, u = 2^-24 times the entries' |adjoint| times their per-point
    tangents' magnitudes; 1e-5 of sum |g v| failed the HARD TF at RCQ_SEED=2467277160, 2.05e-5 against 1.43e-5:
    its depth tangents near the opacity-1 point reach 652); with error_target the tables of every level
    (LeveledTable). Before: OptionError in both."""
    from tests.test_review201 import capture_adjoints, tangent_rounding_bound

    for kind in ("tf_points_color", "tf_points_alpha"):
        key = f"integrator.{kind}"
        calls = capture_adjoints(monkeypatch)
        scene, _ = _scene(np.random.default_rng(3), integrator)
        params = mi.traverse(scene)
        dr.enable_grad(params[key])
        params.update()
        img = mi.render(scene, params=params, seed=4)
        w = rng.uniform(0, 1, img.shape).astype(np.float32)
        dr.backward(dr.sum(img * mi.TensorXf(w)))
        g = np.array(dr.grad(params[key]), dtype=np.float64)
        scene, _ = _scene(np.random.default_rng(3), integrator)
        params = mi.traverse(scene)
        v = rng.normal(size=g.shape).astype(np.float32)
        dr.enable_grad(params[key])
        params.update()
        dr.set_grad(params[key], mi.Color3f(*v) if kind == "tf_points_color" else mi.Float(v))
        img = mi.render(scene, params=params, seed=4)
        dr.forward_to(img)
        fwd = float(np.sum(np.array(dr.grad(img), dtype=np.float64) * w))
        rev = float(np.sum(g * v))
        tol = 1e-5 * np.sum(np.abs(g * v)) if kind == "tf_points_color" else tangent_rounding_bound(calls, v)
        print(f"{kind}: forward {fwd:.8g} reverse {rev:.8g} ({abs(fwd - rev) / tol:.3f} of the tolerance {tol:.3g})")
        assert abs(rev) > 1e-3
        assert calls  # (the replay carried the entries' adjoint through tf_adjoint: the bound's terms)
        assert abs(fwd - rev) < tol


def test_the_table_adjoint_equals_the_tangents_dotted_and_misses_no_point(rng):
    """tf_adjoint (lanes only where a segment reaches a point's hat) against the full tangent tables of
    tf_tangents, one per point, dotted with the same adjoint over every entry: equal to float32 rounding (1e-5 of
    the largest, every point's colours and opacity), on a 9-point TF, every entry's adjoint random: a lane left out
    would drop a share (a term is some 1e-2 of the largest). Measured 2e-8 to 2e-7 of the largest; before review190
    each point was held to 1e-5 of its own value, which a sum that cancels to 0.5 (its terms' magnitudes 584) missed
    by float32 rounding alone in 3 seeds of 60."""
    from rcq.optics.transfer import LinearTF
    from rcq.volume.preintegrate import tf_adjoint, tf_tangents

    K, n, length = 9, 24, 1.7
    x = np.r_[0.0, np.sort(rng.uniform(0.05, 0.95, K - 2)), 1.0]
    tf = LinearTF(np.c_[x, rng.uniform(0, 1, (K, 3)), rng.uniform(0, 0.8, K)])
    g = rng.normal(size=n * n * 4).astype(np.float32)
    gt = rng.normal(size=n * n).astype(np.float32)
    gc, ga = tf_adjoint(tf, 0.0, 1.0, n, length, mi.Float(g), mi.Float(gt))
    G = g.reshape(-1, 4).astype(np.float64)
    ref_c, ref_a = np.zeros((K, 3)), np.zeros(K)
    for p in range(K):
        dc, da = np.zeros((K, 3), np.float32), np.zeros(K, np.float32)
        dc[p] = 1.0
        dE, _ = tf_tangents(tf, 0.0, 1.0, n, length, mi.Color3f(*dc.T), mi.Float(da))
        ref_c[p] = (G[:, :3] * np.array(dE).reshape(-1, 4)[:, :3]).sum(axis=0)
        dc[p], da[p] = 0.0, 1.0
        dE, dT = tf_tangents(tf, 0.0, 1.0, n, length, mi.Color3f(*dc.T), mi.Float(da))
        ref_a[p] = (G * np.array(dE).reshape(-1, 4)).sum() + (gt * np.array(dT)).sum()
    # of the largest (review190): each point's sum has some hundred terms of either sign, each rounded in float32 to
    # some 1e-7 of itself, and may cancel to well below them; a point's own value as the scale failed 5 % of seeds
    # (RCQ_SEED=1671876395: 1.2e-5 off a sum of 0.52 whose terms' magnitudes add to 584, 2e-8 of them)
    scale = max(1.0, np.abs(ref_c).max(), np.abs(ref_a).max())
    print(f"max|gc - ref| {np.abs(gc - ref_c).max() / scale:.2e}, max|ga - ref| {np.abs(ga - ref_a).max() / scale:.2e} "
          f"of the largest {scale:.3g}")
    assert np.abs(gc - ref_c).max() <= 1e-5 * scale
    assert np.abs(ga - ref_a).max() <= 1e-5 * scale


def test_rcq_fit_takes_order_preintegrated(tmp_path, capsys, monkeypatch):
    """`rcq fit demo target.exr -D order=preintegrated` (TF reconstruction through the pre-integration table).
    Before: exit 2, "gradients of tf_points_color, tf_points_alpha through the pre-integration table are not
    supported". Now it fits: from the flat start, 6 steps take the image loss below a third of the first (20 before
    session 34; measured, relative to the first: 1, 0.029, 0.29, 0.17, 0.12, 0.056, then 0.025 to 0.010 by step
    20)."""
    no_figures(monkeypatch)  # (session 37) figures laid out, written empty: this test reads none
    import json

    from rcq import cli

    res = ["-D", "res=24", "-D", "order=preintegrated"]
    tgt = tmp_path / "target.exr"
    assert cli.main(["render", "demo", "-o", str(tgt), *res, "--spp", "4", "-q"]) == 0
    out = tmp_path / "out"
    rc = cli.main(["fit", "demo", str(tgt), "-o", str(out), *res, "--iterations", "6", "--lr", "0.05",
                   "--spp", "4", "-q"])
    assert rc == 0, capsys.readouterr().err
    loss = json.loads((out / "fit.json").read_text(encoding="utf-8"))["loss"]
    print(f"loss {loss[0]:.4g} -> {loss[-1]:.4g}")
    assert loss[-1] < loss[0] / 3
