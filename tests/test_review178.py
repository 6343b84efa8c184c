r"""review178: a Mitsuba user optimising with Dr.Jit (issue 17's user), ``order="preintegrated"`` and the table's
range, and the other user steps of the review.

**The table's range derivatives where the TF has control points at the data's least and largest values** (the
common setup: data normalised to [0, 1], a TF from 0 to 1). The user's steps: ``params = mi.traverse(scene)``,
``dr.enable_grad(params['cube.interior_medium.sigma_t.data'])``, ``params.update()``, render, ``dr.backward``,
with ``order="preintegrated"``. The table spans the data's range [lo, hi] and each entry's derivative by lo and hi
(``range_derivatives``: forward-mode AD of the table's own float32 build) carries the least and largest voxels'
share. Two of those derivatives were wrong:

* an entry that starts at a control point at the range's end (falling from the TF's point at hi, s_f = hi >
  s_b, or rising from one at lo): its first piece is empty (the break at u = 0), and ``_piece_end`` gave that
  empty piece's end the break's derivative (-1/d, 63 to 70 at 64 entries), while its depth and colour (0 by
  ``width > 0``) kept none: over [0, 1] with the blob's TF (below), entry (63, 62)'s d alpha/d hi was -20.2
  against the pre-integral's 0.397 (both one-sided differences agree: the TF is continuous across its last
  point). Now an empty piece keeps u's derivative;
* an entry that ends at an opacity-0 point at lo, falling: its last piece's end opacity, extrapolated from the
  piece's quarter points, rounds to 0 or an ulp below, and Dr.Jit's clip to [0, 1] gave it the derivative 0
  (the leftover of review159's ``clip01``, which the TF's own derivatives took): entry (1, 0)'s d alpha/d lo
  0.592 against 1.190. Now the range build clips with ``clip01`` as the TF's derivatives do (the same bits).

On a 6^3 blob (160 background voxels at 0, its one largest voxel 1, TF "0 ... 0; 0.5 ... 0.6; 1 ... 0.8") the
largest voxel's gradient was 2.4729 against the float64 twin's 2.48035 (3.2e-4 of the largest, above
tests/test_gradients.py's 2e-4), now 2.48037 (1e-6); the background's (its 160 voxels moved together) was
-81.41, matching neither side of its kink (the twin: -89.45 from below, -160.6 from above: the TF's opacity
rises from 0 at the data's least value), now -89.453, the clamped side's as README says.

**Also:** ``mi.ad.Adam(params=params)`` over every parameter is refused naming what raycast does not
differentiate; the list of what it does now follows the options in force (it named the Phong coefficients with
``shading='none'``, whose keeping was refused next). ``order='pre'`` with Phong: the voxels' central differences
are the voxels' own, not lookups at the float32 centres (a flat background's normals had rounding's direction:
classified colours 0.58 off the float64 twin, a background voxel's data gradient 2.4e9). Gradients through
Mitsuba's ``aov`` (or ``moment``) integrator around raycast are refused (they were 0.89 of the derivative).

Checked and found right (no test here): the loss falls in each float mode (post, pre trilinear and Goss,
preintegrated, physical with and without single scattering, Phong on and off) over 25 Adam steps; forward mode
(``dr.forward_to``, ``dr.forward_from``) equals the reverse gradient's dot product for the data, the TF's arrays
and the Phong coefficients, alone and together; a change of samples_per_voxel, termination, jitter or the TF's
point positions between steps gives a fresh scene's gradient; a grid upsampled mid-fit (``dr.upsample``, 12^3 to
24^3) and back gives a fresh scene's image and gradient; fixed point, back-to-front, float16 data and stored
pre-classified grids refuse naming the option; a loss on the opacity AOV or a crop, and spp=4 with seeds, agree
with central differences away from the TF's kinks and the least value's ties.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from rcq.march.march_ref import march_ref, preintegral_ref
from tests.conftest import grid_scene

KEY = "cube.interior_medium.sigma_t.data"
ENV = np.array([0.5, 0.7, 1.0])
#: tests/test_gradients.py's tolerance (float32 kernel against the float64 twin, relative to the largest entry)
TOL = 2e-4


def _table_derivatives(points, lo, hi, n=64):
    """(got, ref, kink) per derivative (lo, hi): ``range_derivatives``' (C, alpha) against the float64
    pre-integral's central differences (h = 1e-6) through the entries' end values lo + i (hi - lo)/(n - 1)
    (``preintegral_ref`` shares no code with the build); ``kink`` marks the two constant entries at the range's
    ends, (0, 0) and (n-1, n-1), whose derivative is one-sided (the TF's slope jumps at its end points)."""
    from rcq.options import RaycastOptions
    from rcq.volume.preintegrate import range_derivatives

    opts = RaycastOptions(order="preintegrated", tf="linear", tf_points=points)
    D, _ = range_derivatives(opts.tf, lo, hi, n, 1.0)
    D = np.array(D, dtype=np.float64).reshape(n * n, 8)
    i, j = np.arange(n * n) // n, np.arange(n * n) % n
    out = []
    for k in range(2):
        h = 1e-6
        dlo, dhi = (h, 0.0) if k == 0 else (0.0, h)

        def entry(sign, dlo=dlo, dhi=dhi):
            a, b = lo + sign * dlo, hi + sign * dhi
            C, tau = preintegral_ref(opts.tf, a + i * (b - a) / (n - 1), b - (n - 1 - j) * (b - a) / (n - 1), 1.0,
                                     depth=True)
            return np.c_[C, -np.expm1(-tau)]

        ref = (entry(1) - entry(-1)) / (2 * h)
        out.append((D[:, 4 * k:4 * k + 4], ref))
    kink = ((i == 0) & (j == 0)) | ((i == n - 1) & (j == n - 1))
    return out, kink, i, j


@pytest.mark.parametrize("points", ["0.05 0.1 0.2 0.9 0.0; 0.37 0.9 0.4 0.1 0.6; 0.61 0.5 0.5 0.5 0.0; "
                                    "0.95 0.95 0.9 0.2 0.8",
                                    "0.05 0.1 0.2 0.9 0.3; 0.37 0.9 0.4 0.1 0.6; 0.61 0.5 0.5 0.5 0.0; "
                                    "0.95 0.95 0.9 0.2 0.0"], ids=["zero_at_lo", "zero_at_hi"])
def test_range_derivatives_with_control_points_at_the_ranges_ends(points):
    """A 64-entry table over [0.05, 0.95] with TF points at both ends (opacity 0 at one, 0.8 or 0.3 at the other,
    another opacity-0 point inside). Every entry's derivative by lo and by hi against the float64
    pre-integral's central differences, within 2e-3 of the channel's largest (test_review117's tolerance), but
    the two kinks. Before: zero_at_lo 25 entries (d/dlo) and 63 (d/dhi) off by more than 1e-3 of the largest,
    the worst 0.52 and 10.4 of it (entry (1, 0), falling onto the opacity-0 point at lo: d alpha/d lo 0.927
    against 1.860; entry (63, 62), falling from the point at hi: d alpha/d hi -22.06 against 2.337); zero_at_hi
    63 (d/dlo), the worst 17.5 of the largest (entry (0, 1), rising from the opacity-0.3 point at lo: d alpha/d
    lo 18.24 against 0.930). Measured after: within 1.3e-4 of the largest (the entries away from the ends as
    before)."""
    (lo_d, hi_d), kink, i, j = _table_derivatives(points, 0.05, 0.95)
    for name, (got, ref) in (("lo", lo_d), ("hi", hi_d)):
        big = np.abs(ref[~kink]).max(axis=0)
        err = np.abs(got - ref)[~kink].max(axis=0) / big
        print(f"d/d{name}: error / largest per channel {err}")
        assert big.max() > 1.0  # the range moves the entries
        assert np.all(err < 2e-3)
    n = 64
    # the entries named above, their opacity's derivative (the reference's magnitude checked: these compare)
    cases = ([(1 * n + 0, lo_d, 1.860), ((n - 1) * n + n - 2, hi_d, 2.337)] if "0.0; 0.37" in points
             else [(0 * n + 1, lo_d, 0.930)])
    for e, (got, ref), want in cases:
        assert abs(ref[e, 3] - want) < 1e-3
        assert abs(got[e, 3] - ref[e, 3]) < 2e-3 * abs(ref[e, 3])


def _blob(N=6):
    z, y, x = np.meshgrid(*[np.linspace(-1, 1, N)] * 3, indexing="ij")
    data = np.clip(1.2 - 1.3 * np.sqrt(x ** 2 + y ** 2 + z ** 2), 0, None)
    data = (data / data.max()).astype(np.float32)
    data[data >= 1.0] = 0.97
    data[2, 2, 2] = 1.0  # one largest voxel (a tie would share its derivative)
    return data


@pytest.mark.parametrize("extra, tol, smooth", [({}, TOL, 1e-4), ({"error_target": 0.02}, 4e-4, 1e-3)],
                         ids=["uniform", "error_target"])
def test_blob_normalised_to_0_1_least_and_largest_voxels_gradient(extra, tol, smooth):
    """The user's scene: a 6^3 blob normalised to [0, 1] (160 background voxels at exactly 0, one voxel at 1), a
    TF from 0 (opacity 0) to 1 (opacity 0.8), ``order="preintegrated"``, a 64-entry table; the gradient of
    sum dL . L over 256 random rays (the replay's ``renderer.backward``, which ``dr.backward`` of
    ``mi.render``'s image runs) against the float64 twin (``rcq.march.march_ref``: its own table from the
    perturbed data's range), h = 1e-6.

    * the largest voxel: the twin's one-sided differences agree (2.480311, 2.480386: the TF is continuous at its
      last point), so its central difference is the reference, within TOL of the largest entry. Before:
      2.472874 (3.2e-4 of it); now 2.480366 (1.1e-6);
    * the background (its 160 voxels along one direction, the least value with them): a kink, the TF's
      opacity rising from 0 at it: the twin's left difference -89.452 (the clamped side, below the TF's first
      point), its right -160.59. README: "a point of opacity 0 at the data's least value takes the clamped side's
      derivative". Before: -81.409, neither; now -89.453 (7e-6 relative of the left).

    With ``error_target=0.02`` (a table per level, each with its range derivatives): the largest voxel 2.5583
    before against the twin's 2.5989 (2.4e-3 of the largest entry), now 2.5966 (1.6e-4; the twin's one-sided
    differences are 4.8e-4 apart there, relative, so the tolerance is 4e-4); the background -72.381 before,
    now -74.710 (the twin's left -74.716).
    """
    data = _blob()
    TF = "0 0.1 0.2 0.9 0.0; 0.5 0.9 0.4 0.1 0.6; 1 0.95 0.9 0.2 0.8"
    sc = mi.load_dict(grid_scene(data, integrator={"type": "raycast", "tf": "linear", "tf_points": TF,
                                                   "order": "preintegrated", "preintegration_table": 64,
                                                   **extra},
                                 env=ENV.tolist()))
    rng = np.random.default_rng(11)
    n = 256
    o = rng.normal(size=(n, 3))
    o = 3 * o / np.linalg.norm(o, axis=1, keepdims=True)
    d = rng.uniform(-0.6, 0.6, (n, 3)) - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    dL = rng.uniform(0, 1, (n, 3))
    params = mi.traverse(sc)
    dr.enable_grad(params[KEY])
    params.update()
    ray = mi.Ray3f(mi.Point3f(*o.T.astype(np.float32)), mi.Vector3f(*d.T.astype(np.float32)))
    R = sc.integrator().renderer
    R.backward(sc, ray, None, mi.Color3f(*dL.T.astype(np.float32)))
    g = np.array(dr.grad(params[KEY]), np.float64).reshape(data.shape)
    grid = R.grid(sc)

    def twin(x):
        kept = grid.data
        grid.data = x
        try:
            C, T = march_ref(grid, R.options, o, d)
        finally:
            grid.data = kept
        return float(np.sum(dL * (C + T[:, None] * ENV)))

    h = 1e-6
    x = data.astype(np.float64)
    f0 = twin(x)
    scale = np.abs(g).max()
    top = (data == 1.0).astype(np.float64)
    assert top.sum() == 1
    right, left = (twin(x + h * top) - f0) / h, (f0 - twin(x - h * top)) / h
    got = float(np.sum(g * top))
    print(f"largest voxel: gradient {got:.6e}, twin right {right:.6e} left {left:.6e}")
    assert abs(right - left) < smooth * abs(left)  # smooth there: the central difference is the derivative
    assert abs(got - 0.5 * (right + left)) <= tol * scale

    zero = (data == 0.0).astype(np.float64)
    assert zero.sum() == 160
    right, left = (twin(x + h * zero) - f0) / h, (f0 - twin(x - h * zero)) / h
    got = float(np.sum(g * zero))
    print(f"background: gradient {got:.6e}, twin right {right:.6e} left {left:.6e}")
    assert abs(right - left) > 0.2 * abs(left)  # the kink
    assert abs(got - left) <= 1e-4 * abs(left)


def _listed(message):
    """The integrator keys the refusal names as differentiable (after "differentiable are", before any
    parenthesis of what another setting would add)."""
    import re

    part = message.split("differentiable are", 1)[1].split(";", 1)[0].split("(", 1)[0]
    return set(re.findall(r"integrator\.\w+", part))


@pytest.mark.parametrize("tf", [{"tf": "linear", "tf_points": "0 0 0 0 0; 1 1 0.5 0.2 0.8"}, {}],
                         ids=["linear_unshaded", "physical"])
def test_adam_over_every_parameter_then_keep_what_the_refusal_lists(tf):
    """The user registers every parameter, as Mitsuba's ``mi.ad.Adam(lr=..., params=params)`` does: the render's
    gradient is refused, naming the keys raycast does not differentiate (the environment, the cube's vertices,
    the constant albedo) and listing what it does. The user then keeps the listed keys (``params.keep``) and fits.
    Before: the list named every Phong coefficient with ``shading='none'`` (and in physical mode the TF's
    arrays), so keeping them, as told, was refused next: "a gradient of ambient, diffuse, specular, shininess
    needs shading='phong'". Now it lists what the options in force differentiate (the Phong coefficients
    said to need shading='phong' where a TF can be shaded), and the kept keys fit: one Adam step, no refusal, a
    nonzero gradient."""
    data = _blob()
    integ = {"type": "raycast", **tf}
    sc = mi.load_dict(grid_scene(data, integrator=integ, env=ENV.tolist()))
    target = mi.render(sc, spp=1, seed=5)
    params = mi.traverse(sc)
    opt = mi.ad.Adam(lr=0.01, params=params)
    params.update(opt)
    with pytest.raises(RuntimeError) as info:
        mi.render(sc, params, spp=1, seed=0)
    message = str(info.value.__cause__)
    print(message)
    assert "which raycast does not differentiate" in message and "env.radiance.value" in message
    listed = _listed(message)
    want = {"integrator.tf_points_alpha", "integrator.tf_points_color"} if tf else set()
    assert listed == want
    assert ("with shading='phong'" in message) == bool(tf)  # (physical mode takes no shading: no such hint)

    sc = mi.load_dict(grid_scene(data, integrator=integ, env=ENV.tolist()))
    params = mi.traverse(sc)
    params.keep([KEY, *sorted(listed)])
    opt = mi.ad.Adam(lr=0.01, params=params)
    params.update(opt)
    img = mi.render(sc, params, spp=1, seed=0)
    dr.backward(dr.mean(dr.square(img - 0.9 * target), axis=None))
    assert np.abs(np.array(dr.grad(opt[KEY]))).max() > 0
    opt.step()
    for k in listed:  # the TF's range, as README's loop clips
        opt[k] = dr.clip(opt[k], 0.0, 1.0)
    opt[KEY] = dr.maximum(opt[KEY], 0.0)
    params.update(opt)


def _background_blob(N=12):
    """A 12^3 cone-shaped blob on a background of exact zeros (732 voxels whose neighbours are zeros too)."""
    z, y, x = np.meshgrid(*[np.linspace(-1, 1, N)] * 3, indexing="ij")
    return np.clip(1.0 - np.sqrt((x - 0.2) ** 2 + y ** 2 + z ** 2), 0, None).astype(np.float32)


def _pre_phong_scene(data):
    d = grid_scene(data, integrator={"type": "raycast", "tf": "linear", "order": "pre", "shading": "phong",
                                     "tf_points": "0 0 0 0 0; 0.2 0.9 0.3 0.1 0.05; 0.6 0.2 0.8 0.3 0.4; "
                                                  "1 1 1 1 0.9"},
                   env=ENV.tolist(), res=(24, 24))
    d["sun"] = {"type": "directional", "direction": [0.3, -1, -0.4], "irradiance": 3.0}
    return mi.load_dict(d)


def test_pre_classified_phong_normals_of_a_flat_background():
    """``order='pre'`` with Phong shades every voxel by its normal, the central differences at its centre. They
    were read by trilinear lookups at the float32 centres plus and minus a voxel, which miss the cell's node by an
    ulp for N not a power of two and mix in the next voxel's difference with a weight of about 1e-7: on a blob
    whose background is exactly 0, 116 of its 732 flat voxels had a gradient of up to 1e-7 instead of 0, so a
    normal of rounding's direction. The classified grid (``classify_voxels``) against its float64 twin
    (``classify_voxels_ref``, whose lookups are float64): the colour of the voxels of value 0 was off by up to
    0.582 (a highlight of a random normal; the others' 2.7e-6), now 1.4e-6. The user's data gradient
    (``dr.backward`` of sum W . img at 24^2): its largest entry was 2.4e9, on a background voxel (the derivative
    1/|g| of those normals; they have opacity 0, but pre-classified trilinear interpolation takes their colour),
    the blob's largest 10.6: now 0.78 on the background, the blob's 10.6 as before (the image moved by at most
    3.0e-4 of its 1.45)."""
    from rcq.volume.classify import classify_voxels, classify_voxels_ref
    from rcq.volume.grid import find_grid

    data = _background_blob()
    sc = _pre_phong_scene(data)
    mi.render(sc, spp=1)
    R = sc.integrator().renderer
    grid = find_grid(sc)
    lights, view = R._lights_and_view(sc)
    got = np.array(classify_voxels(grid, R.options, lights, view), np.float64)
    ref = classify_voxels_ref(grid, R.options, lights, view)
    zero = data == 0
    print("kernel - twin: zero-valued voxels", np.abs(got - ref)[zero].max(), "others", np.abs(got - ref)[~zero].max())
    assert zero.sum() > 700 and ref[..., :3].max() > 1.0
    assert np.abs(got - ref).max() < 1e-5

    params = mi.traverse(sc)
    key = next(k for k in params.keys() if k.endswith("sigma_t.data"))
    dr.enable_grad(params[key])
    params.update()
    img = mi.render(sc, params, spp=2, seed=3)
    W = mi.TensorXf(np.random.default_rng(1).uniform(-1, 1, (24, 24, 3)).astype(np.float32))
    dr.backward(dr.sum(W * img, axis=None))
    g = np.array(dr.grad(params[key]))[..., 0]
    print("largest |gradient|: background", np.abs(g[zero]).max(), "blob", np.abs(g[~zero]).max())
    assert np.abs(g[~zero]).max() > 1.0
    assert np.abs(g).max() < 10 * np.abs(g[~zero]).max()


def test_gradients_through_an_aov_integrator_around_raycast_are_refused():
    """The user wraps raycast in Mitsuba's ``aov`` integrator (a depth channel beside the RGB), enables the grid
    data's gradient, renders (the primal pass: fine, gradients suspended) and calls ``dr.backward`` of a loss on the
    RGB (or ``dr.forward_to`` of the image). Mitsuba's C++ integrator has no derivative of its own: its default
    ``render_backward`` renders again with AD on and Dr.Jit differentiates raycast's primal march as it records
    it. Before: no error, and the derivative along a direction was -11.898 (reverse and forward alike) against
    raycast's own -13.374 and the image's central difference -13.374 (h = 1e-3 and 1e-2; a linear TF, data in
    [0.1, 0.9]). Now both are refused, an OptionError saying why and what to do (raycast as the scene's
    integrator, ``opacity_aov`` for the opacity); raycast itself still differentiates, and the aov image with
    gradients enabled still renders."""
    data = np.random.default_rng(0).uniform(0.1, 0.9, (6, 6, 6)).astype(np.float32)
    rc = {"type": "raycast", "tf": "linear", "tf_points": "0 0 0 0 0; 1 1 1 1 0.5"}

    def ready(integ):
        sc = mi.load_dict(grid_scene(data, integrator=integ, env=[0.5, 0.5, 0.5]))
        params = mi.traverse(sc)
        dr.enable_grad(params[KEY])
        params.update()
        return sc, params

    sc, params = ready({"type": "aov", "aovs": "dd.y:depth", "integrator": rc})
    img = mi.render(sc, params, spp=1, seed=0)
    assert img.shape == (8, 8, 4) and float(np.array(img)[..., :3].max()) > 0.1
    with pytest.raises(Exception) as info:
        dr.backward(dr.sum(img[..., :3], axis=None))
    chain, e = [], info.value
    while e is not None:
        chain.append(f"{type(e).__name__}: {e}")
        e = e.__cause__ or e.__context__
    text = "\n".join(chain)
    print(text[-600:])
    assert "OptionError" in text and "outer integrator" in text and "make raycast the scene's integrator" in text

    sc, params = ready({"type": "aov", "aovs": "dd.y:depth", "integrator": rc})
    img = mi.render(sc, params, spp=1, seed=0)
    dr.set_grad(params[KEY], 1.0)
    with pytest.raises(Exception) as info:
        dr.forward_to(img)
    e, seen = info.value, []
    while e is not None:
        seen.append(type(e).__name__ + str(e))
        e = e.__cause__ or e.__context__
    assert any("OptionError" in t and "outer integrator" in t for t in seen)

    sc, params = ready(rc)
    img = mi.render(sc, params, spp=1, seed=0)
    dr.backward(dr.sum(img, axis=None))
    assert np.abs(np.array(dr.grad(params[KEY]))).max() > 0.1
