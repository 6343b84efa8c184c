r"""Gradients of raycast (rcq.march.adjoint) against central differences of the float64 twin.

The loss is :math:`\mathcal{L} = \sum_{rays} \delta L \cdot L`, L = C + T
L_env, with random adjoints :math:`\delta L` on random rays through a small
random grid; the reverse-mode gradient (``VolumeRenderer.backward``: the
primal march and its replay, as ``render_backward`` runs them) is compared
with central differences of :func:`rcq.march.march_ref.march_ref` (float64,
shares no kernel code) for every parameter kind and mode.

Tolerance: ``|g - fd| <= TOL * max|fd|`` with TOL = 2e-4. The twin's primal
agrees with the float32 kernel to about 1e-6 relatively (tests/march); each
gradient entry is a sum over the segments of products of float32 factors
(T, a, c, the trilinear weights), each rounded to 6e-8 relatively, plus the
compensated tail (2 eps relative, rcq.march.adjoint): a few 1e-6 of the
largest entry. Central differences with step h err by
:math:`h^2 f'''/6` (1e-10 for h = 1e-5 on these smooth losses) plus the
float64 rounding of the loss over 2h (1e-16 * |L| / 1e-5 = 1e-11 * |L|); the
loss is piecewise smooth (TF control points, max(0, n.L), the normal's turn
to the viewer, early termination, max(v, 0)), and a stencil that straddles a
kink measures neither side's slope (0.036 of max|fd| was seen, seed
1495856069): the rays are drawn clear of every kink by a stated margin
(:func:`_kink_free`), so the bound holds for every seed. The measured errors are printed by ``-s``; the
worst seen was 4e-6 of max|fd|, 50 times below TOL, and a replay without the
colour still to come (``drop_rest``) errs by more than 0.1 (detected).
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from rcq.errors import OptionError
from rcq.march import segments
from rcq.march.intervals import unit_box_interval_ref
from rcq.march.march_ref import PreintegratedRef, goss_or_trilinear_ref, march_ref
from rcq.volume.classify import classify_voxels_ref
from rcq.volume.gradient import gradient_ref
from rcq.volume.grid import lookup_ref
from tests.conftest import columns, grid_scene

ENV = np.array([0.5, 0.7, 1.0])
PTS = "0 0.1 0.2 0.9 0.05; 0.35 0.9 0.4 0.1 0.5; 0.7 0.3 0.8 0.5 0.25; 1 0.95 0.9 0.2 0.9"
SUN = {"type": "directional", "direction": [0.3, -0.5, -1.0], "irradiance": {"type": "rgb", "value": [1.5, 1.4, 1.2]}}
TOL = 2e-4


def _scene(rng, integrator, data=None, scale=2.0, light=False, shape=(4, 5, 6), env=True):
    data = rng.uniform(0, 1, shape).astype(np.float32) if data is None else data
    d = grid_scene(data, integrator={"type": "raycast", **integrator}, res=(8, 8), env=ENV.tolist() if env else None,
                   scale=scale,
                   to_world=mi.ScalarTransform4f().translate([0.1, -0.2, 0.05]).scale([1.0, 0.8, 1.2]))
    if light:
        d["sun"] = SUN
    return mi.load_dict(d), data


def _rays(rng, n=48):
    o = rng.normal(size=(n, 3))
    o = 3 * o / np.linalg.norm(o, axis=1, keepdims=True)
    d = rng.uniform(-0.6, 0.6, (n, 3)) - o
    return o, d / np.linalg.norm(d, axis=1, keepdims=True)


def _reverse(scene, key, o, d, dL, drop_rest=False):
    """The gradient of sum dL . L with respect to the traversed ``key``, by the replay."""
    params = mi.traverse(scene)
    dr.enable_grad(params[key])
    params.update()
    ray = mi.Ray3f(columns(mi.Point3f, o), columns(mi.Vector3f, d))
    scene.integrator().renderer.backward(scene, ray, None, columns(mi.Color3f, dL),
                                         drop_rest=drop_rest)
    return np.array(dr.grad(params[key]), dtype=np.float64)


def _twin_loss(scene, o, d, dL, grid=None, opts=None):
    R = scene.integrator().renderer
    grid = R.grid(scene) if grid is None else grid
    lights, view = R._lights_and_view(scene)
    C, T = march_ref(grid, opts or R.options, o, d, lights=lights, view=view)
    env = ENV if scene.environment() is not None else 0.0
    L = T[:, None] * env if C is None else C + T[:, None] * env
    return float(np.sum(dL * L))


def _central(f, x, h):
    """Central differences of f at x (an array), entry by entry."""
    x = np.array(x, dtype=np.float64)
    out = np.zeros_like(x)
    for idx in np.ndindex(x.shape):
        p, m = x.copy(), x.copy()
        p[idx] += h
        m[idx] -= h
        out[idx] = (f(p) - f(m)) / (2 * h)
    return out


def _fd(scene, kind, o, d, dL, h=1e-5):
    R = scene.integrator().renderer
    grid = R.grid(scene)
    opts = R.options
    if kind == "data":
        data = grid.data.copy()

        def f(x):
            grid.data = x
            try:
                return _twin_loss(scene, o, d, dL, grid)
            finally:
                grid.data = data
        return _central(f, data.astype(np.float64), h)
    if kind == "scale":
        s0 = grid.scale

        def f(x):
            grid.scale = float(x[0])
            try:
                return _twin_loss(scene, o, d, dL, grid)
            finally:
                grid.scale = s0
        return _central(f, np.array([s0]), h)
    if kind in ("tf_points_color", "tf_points_alpha"):
        pts = opts.tf.points
        x0 = pts[:, 1:4].T if kind == "tf_points_color" else pts[:, 4]  # (3, K) as the Color3f array reads
        return _central(lambda x: _twin_loss(scene, o, d, dL, grid, opts.with_traversed(
            {kind: x.T if kind == "tf_points_color" else x})), x0, h)
    # a Phong coefficient
    return _central(lambda x: _twin_loss(scene, o, d, dL, grid, opts.with_(**{kind: float(x[0])})),
                    np.array([getattr(opts, kind)]), h)


# -- rays clear of the loss's kinks ---------------------------------------------------------------------------
# The twin's loss is piecewise smooth in the parameters: it has a kink where a sample's value crosses a TF
# control point (np.interp), where a shaded sample's n.L crosses 0 (max(0, n.L)), a jump where its n.V
# crosses 0 (the normal turned towards the viewer) and where a ray's accumulated depth crosses the early
# termination's -log(termination) (one segment more or fewer). A central difference whose stencil (x +- h
# in one entry) straddles one of these measures a mix of the two sides' slopes (seed 1495856069, phong, data
# (2, 4, 1): a sample at v = 0.7000014, 1.4e-6 from the control point 0.7, errs by 0.12 at h = 1e-5 and by
# 4e-5 at h = 1e-6). So the rays are drawn until every sample is clear of every kink by MARGIN = 10 times
# the most its quantity moves over the stencil (a bound over all entries, below), plus the float32 kernel's
# own deviation from the twin (so both sit on the same side): the loss is then smooth over every stencil.
#   value v = sum_k w_k d_k (trilinear weights, sum 1): moves by <= h; float32 deviation <= 1e-6.
#   normal n = g / |g|, g = A^T du, du_k = (v(u + e_k) - v(u - e_k)) N_k / 2: |dg/dd_j| <= |A|_2 |N| / 2, so
#     n.L and n.V move by <= h |A|_2 |N| / (2 |g|); float32 deviation of n <= 1e-5 / |g| (differences of
#     lookups of data <= 1 at 6e-8 each, times N_k <= 6, times |A| <= 1, with room).
#   accumulated depth tau_acc = sum_j tau_j, tau_j = -log(1 - alpha_j) len_j / voxel_length: d tau_j /
#     d alpha_j = len_j / (voxel_length (1 - alpha_j)) and d alpha_j / d(entry) <= max(1, steepest opacity
#     slope of the TF) (an opacity control point's hat weight <= 1; a data entry through the TF's slope);
#     physical mode: d tau_j / d d_k <= scale len_j. float32 deviation: 1e-4 of tau_stop (compensated sum).
#   under filter_type="nearest", the voxel a sample reads, floor(N_i u_i) per axis: a jump where a sample
#     crosses a cell face (u_i N_i an integer). The data do not move the samples, so no stencil moves it; but
#     the float32 kernel places each sample otherwise than the float64 twin, and the two read different
#     voxels where a sample lies between their positions and a face (seed 3642467911: up to 9 % of the
#     largest entry on a few voxels). The kernel's position deviates by the rays' float32 rounding (|o| = 3,
#     6e-8 relative: 2e-7), the box entry's and the sample's own rounding (t <= 6: 1e-6 each), <= 3e-6 in
#     world units, times <= 8 voxels per world unit (the grids here: 6 voxels over 0.8): <= 2.4e-5 voxels.
#     So the samples keep NEAREST_FACE (10 times that) from every inner face.
MARGIN = 10.0
NEAREST_FACE = 2.4e-4


def _kink_free(scene, o, d, h):
    """Whether each ray's samples are clear of the twin loss's kinks for steps up to h (see above)."""
    R = scene.integrator().renderer
    grid, opts = R.grid(scene), R.options
    assert opts.error_target == 0.0, "the guard walks uniform steps (march_ref without error_target)"
    lights, view = R._lights_and_view(scene)
    data = grid.stored_data().astype(np.float64)
    M = np.asarray(grid.to_local, dtype=np.float64)
    a, b = o @ M[:3, :3].T + M[:3, 3], d @ M[:3, :3].T
    hit, t_near, t_far = unit_box_interval_ref(a, b)
    t0, t1 = np.maximum(t_near, 0.0), t_far
    active = hit & (t1 > t0)
    dt = grid.voxel_length / opts.samples_per_voxel
    n = np.where(active, segments.count(np.where(active, t0, 0.0), np.where(active, t1, 0.0), dt,
                                        xp=segments.NUMPY), 0).astype(np.int64)
    Z, Y, X = data.shape
    dg = np.linalg.norm(M[:3, :3], 2) * np.linalg.norm([X, Y, Z]) / 2  # bound on |dg / d(entry)|
    tau_stop = -np.log(opts.termination) if opts.termination > 0 else np.inf
    rgba = classify_voxels_ref(grid, opts, lights, view) if opts.tf is not None and opts.order == "pre" else None
    if opts.tf is not None:
        pts = opts.tf.points
        slope = max(1.0, np.max(np.abs(np.diff(pts[:, 4]) / np.diff(pts[:, 0]))))
    ok = np.ones(len(o), bool)
    tau_acc, s_acc = np.zeros(len(o)), np.zeros(len(o))
    live = n > 0
    for i in range(int(n.max(initial=0))):
        s, e = segments.bounds(float(i), t0, t1, dt, n, xp=segments.NUMPY)
        length = e - s
        p = a + b * (0.5 * (s + e))[:, None]
        v = lookup_ref(data, p, grid.wrap, grid.filter)
        if grid.filter == "nearest":
            g = p * np.array([X, Y, Z], np.float64)
            inner = (g > 0.5) & (g < np.array([X, Y, Z]) - 0.5)  # the faces 1 .. N - 1 (0 and N: the box)
            face = np.abs(g - np.round(g)) <= NEAREST_FACE
            ok &= ~live | ~np.any(inner & face, axis=1)
        if opts.tf is None:
            ok &= ~live | (np.abs(v) > MARGIN * h + 1e-6)
            tau = np.maximum(v, 0.0) * grid.scale * length
            sens = max(grid.scale, 1.0) * length  # in a data entry (<= scale) or in scale (v <= 1)
        else:
            if rgba is None:
                ok &= ~live | (np.min(np.abs(v[:, None] - pts[None, :, 0]), axis=1) > MARGIN * h + 1e-6)
                alpha = opts.tf.eval_ref(v)[1]
                if opts.shading == "phong":
                    g = gradient_ref(data, p, M[:3, :3], grid.wrap, grid.filter)
                    gn = np.linalg.norm(g, axis=-1)
                    nrm = g / np.maximum(gn, 1e-30)[:, None]
                    x = o + d * (0.5 * (s + e))[:, None]
                    dots = [np.sum(nrm * -d, axis=-1)] + [np.sum(nrm * light.at_ref(x)[0], axis=-1)
                                                          for light in lights]
                    far = (MARGIN * h * dg + 1e-5) / np.maximum(gn, 1e-30)
                    ok &= ~live | np.all(np.abs(np.stack(dots)) > far, axis=0)
            else:
                alpha = goss_or_trilinear_ref(rgba, p, opts.interpolation, grid.wrap, grid.filter)[1]
            with np.errstate(divide="ignore"):
                tau = -np.log1p(-alpha) * length / grid.voxel_length
            sens = slope * length / (grid.voxel_length * (1.0 - alpha))
        tau_acc = tau_acc + np.where(live, tau, 0.0)
        s_acc = s_acc + np.where(live, sens, 0.0)
        if np.isfinite(tau_stop):
            ok &= ~live | (np.abs(tau_acc - tau_stop) > MARGIN * h * s_acc + 1e-4 * tau_stop)
        live = live & (i + 1 < n) & (tau_acc < tau_stop)
    return ok


def _clear_rays(rng, scene, h, n=48):
    """Random rays (as :func:`_rays`), those whose samples come near a kink of the loss drawn again."""
    o, d = _rays(rng, n)
    for _ in range(50):
        bad = ~_kink_free(scene, o, d, h)
        if not bad.any():
            return o, d
        o[bad], d[bad] = _rays(rng, int(bad.sum()))
    raise AssertionError("no rays clear of the loss's kinks in 50 draws")


# -- pre-integrated rays clear of the early termination's jump (review190) ------------------------------------
# _kink_free walks post-classified samples; with order="preintegrated" a segment's depth is the table's, and the
# loss jumps (not a kink: one segment more or fewer) where a ray's accumulated depth after some segment crosses
# tau_stop = -ln(termination). RCQ_SEED=1452110437 (test_review159's hard TF, ray 4 of 48): the twin's depth
# after a segment was 6.9077237, 3.2e-5 below tau_stop = 6.9077553; raising the first point's opacity by 3.4e-5
# ends the ray there, the loss jumps by 2.25e-4, and the central difference at h = 1e-4 read 1.0572 for the
# replay's -0.0685 (the one-sided differences at h = 1e-6: -1.4106e-3 for that ray on either side; the replay
# -1.4106e-3). The guard is exact for the TF's values: the twin's segment depth is the lookup's
# -ln sum_k W_k e^{-tau_k} (bilinear W >= 0, independent of the TF) of entries tau_k = Lambda int_0^1
# -ln(1 - alpha(s(u))) du, alpha(s) = clip(sum_p hat_p(s) alpha_p, 0, 1) with hats >= 0: every accumulated depth
# is non-decreasing in each opacity, and the colours do not enter it. So the number of segments a ray takes is
# non-increasing in each opacity, and where it is the same with every opacity lowered by h and tau_stop raised
# as with every opacity raised by h and tau_stop lowered, it is the same over the whole box [alpha - h,
# alpha + h]^K, which holds every stencil of step h (central or one-sided) of any point's colour or opacity.
# tau_stop is moved by 1e-4 of itself (_kink_free's allowance for the float32 kernel's deviation of the
# accumulated depth; measured at most 4.4e-6 of tau_stop against this walk, 24000 rays of depth below 8 through
# test_review159's grid, the hard TF and PTS, f = 0.5, 1, 3), so that the kernel at the TF's own values takes the
# twin's segments (the failing ray's depth lay 4.6e-6 of tau_stop from it: either side).
def _preintegrated_taken(scene, o, d, alpha, tau_stop, visit=None):
    """``(taken, T)``: the number of segments each ray composites in the twin (march_ref's pre-integrated loop:
    uniform steps, maxt infinite) with the TF's opacities ``alpha`` and early termination at depth ``tau_stop``,
    and its transmittance after them (march_ref's T where tau_stop is the scene's). ``visit(live, v_f, v_b,
    table)``, where given, sees each segment's end values (``live``: the rays that composite it) and the twin's
    table."""
    R = scene.integrator().renderer
    grid, opts = R.grid(scene), R.options.with_traversed({"tf_points_alpha": alpha})
    assert opts.order == "preintegrated" and opts.error_target == 0.0
    data = grid.stored_data()
    M = np.asarray(grid.to_local, dtype=np.float64)
    a, b = o @ M[:3, :3].T + M[:3, 3], d @ M[:3, :3].T
    hit, t_near, t_far = unit_box_interval_ref(a, b)
    t0, t1 = np.maximum(t_near, 0.0), t_far
    active = hit & (t1 > t0)
    dt = grid.voxel_length / opts.samples_per_voxel
    n = np.where(active, segments.count(np.where(active, t0, 0.0), np.where(active, t1, 0.0), dt,
                                        xp=segments.NUMPY), 0).astype(np.int64)
    table = PreintegratedRef(grid, opts)
    tau_acc, taken = np.zeros(len(o)), np.zeros(len(o), np.int64)
    live = n > 0
    for i in range(int(n.max(initial=0))):
        s, e = segments.bounds(float(i), t0, t1, dt, n, xp=segments.NUMPY)
        v_f = lookup_ref(data, a + b * s[:, None], grid.wrap, grid.filter)
        v_b = lookup_ref(data, a + b * e[:, None], grid.wrap, grid.filter)
        _, depth = table.lookup(v_f, v_b, depth=True)
        if visit is not None:
            visit(live, v_f, v_b, table)
        with np.errstate(divide="ignore", invalid="ignore"):
            tau = np.where(live & (e - s > 0.0), depth * ((e - s) / dt), 0.0)
        taken += live
        tau_acc = tau_acc + tau
        live = live & (i + 1 < n) & (tau_acc < tau_stop)
    return taken, np.exp(-tau_acc)


def _clear_of_termination(scene, o, d, h):
    """Whether each ray of a pre-integrated scene takes the same segments for every TF colour and opacity within
    h of the scene's (see above)."""
    opts = scene.integrator().renderer.options
    if opts.termination <= 0.0:
        return np.ones(len(o), bool)
    tau_stop = -np.log(opts.termination)
    a0 = opts.tf.points[:, 4].astype(np.float64)
    most, _ = _preintegrated_taken(scene, o, d, np.clip(a0 - h, 0.0, 1.0), tau_stop * (1.0 + 1e-4))
    least, _ = _preintegrated_taken(scene, o, d, np.clip(a0 + h, 0.0, 1.0), tau_stop * (1.0 - 1e-4))
    return most == least


# -- pre-integrated rays clear of the table's entries of opacity 0 (review228) ---------------------------------
# A table entry whose opacity is 0 at the TF's values and rises within h of them (entry (0, 0) where a point of
# opacity 0 sits on the data's least value: its segment is the constant s_f = s_b = 0, alpha = clip(alpha_0) = 0)
# is a kink of the loss: the README's Gradients convention gives an opacity of 0 the derivative of the clamped
# side, 0 (the build's tangent of that entry is 0, tf_tangents; the replay's lookup of opacity 0 scatters
# nothing), where the twin's forward difference reads the side above. RCQ_SEED=874913983 (test_review190's
# zero-at-least case, ray 27 of 48): the ray enters the box in the clamped corner of the voxel of value 0, its
# first segment reads entry (0, 0) alone; the twin's loss is smooth on [0, 1e-3] (forward differences -0.7341478
# at h = 1e-3 to -0.7341553 at 1e-6 and 1e-7), the replay -0.6848462: the difference, -0.0493089, is that segment's
# share from above, Lambda (dL.c_0 - L_rest) = 0.5 (0.5821950 - 0.6808128) (review228). So the rays whose
# segments read such an entry are drawn again, as those near a kink are. A segment reads the entry (i, j) with a
# weight > 0 where its ends' texel coordinates X = (v - lo) / step lie within 1 of i and j (bilinear, clamped to
# the table); the kernel's ends deviate from the twin's by its sample position's (<= NEAREST_FACE / MARGIN
# voxels: _kink_free's derivation) times the data's largest step between neighbours (<= hi - lo), plus the
# lookup's float32 rounding (1e-6), so the guard keeps MARGIN times that, in texels, besides the 1.
def _clear_of_empty_entries(scene, o, d, h):
    """Whether no segment of each ray of a pre-integrated scene reads (with a weight > 0, in the twin or the
    float32 kernel) a table entry whose opacity is 0 at every TF opacity lowered by h and above 0 at every one
    raised by h (see above)."""
    opts = scene.integrator().renderer.options
    a0 = opts.tf.points[:, 4].astype(np.float64)
    lo_a, hi_a = np.clip(a0 - h, 0.0, 1.0), np.clip(a0 + h, 0.0, 1.0)
    tau_stop = -np.log(opts.termination) if opts.termination > 0.0 else np.inf
    R = scene.integrator().renderer
    high = PreintegratedRef(R.grid(scene), opts.with_traversed({"tf_points_alpha": hi_a}))
    ok = np.ones(len(o), bool)

    def visit(live, v_f, v_b, table):  # table: the twin's at the opacities lowered
        near = (NEAREST_FACE * (table.hi - table.lo) + MARGIN * 1e-6) / table.step  # texels
        X = [np.clip((np.asarray(v, np.float64) - table.lo) / table.step, 0.0, table.n - 1.0) for v in (v_f, v_b)]
        for di in (-1, 0, 1, 2):
            i = np.clip(np.floor(X[0]).astype(np.int64) + di, 0, table.n - 1)
            for dj in (-1, 0, 1, 2):
                j = np.clip(np.floor(X[1]).astype(np.int64) + dj, 0, table.n - 1)
                reads = live & (np.abs(X[0] - i) < 1.0 + near) & (np.abs(X[1] - j) < 1.0 + near)
                if reads.any():
                    empty = table.entries(i[reads], j[reads])[1] == 0.0
                    rises = high.entries(i[reads], j[reads])[1] > 0.0
                    ok[np.flatnonzero(reads)[empty & rises]] = False

    # the most segments any stencil takes (_clear_of_termination's lowered walk)
    _preintegrated_taken(scene, o, d, lo_a, tau_stop * (1.0 + 1e-4), visit=visit)
    return ok


def _clear_preintegrated_rays(rng, scene, h, n=48):
    """Random rays (as :func:`_rays`) of a pre-integrated scene, those whose segments change within h of the
    TF's values (:func:`_clear_of_termination`) or read a table entry of opacity 0 that rises within h
    (:func:`_clear_of_empty_entries`, review228) drawn again."""
    o, d = _rays(rng, n)
    for _ in range(50):
        bad = ~(_clear_of_termination(scene, o, d, h) & _clear_of_empty_entries(scene, o, d, h))
        if not bad.any():
            return o, d
        o[bad], d[bad] = _rays(rng, int(bad.sum()))
    raise AssertionError("no rays clear of the early termination's jump and of entries of opacity 0 in 50 draws")


KEYS = {"data": "cube.interior_medium.sigma_t.data"}

CASES = [
    # (integrator options, light, parameter kinds)
    ({}, False, ("data",)),
    ({"tf": "linear", "tf_points": PTS}, False, ("data", "tf_points_color", "tf_points_alpha")),
    ({"tf": "linear", "tf_points": PTS, "shading": "phong"}, True,
     ("data", "tf_points_color", "tf_points_alpha", "ambient", "diffuse", "specular", "shininess")),
    ({"tf": "linear", "tf_points": PTS, "order": "pre"}, False, ("data", "tf_points_color", "tf_points_alpha")),
    ({"tf": "linear", "tf_points": PTS, "order": "pre", "interpolation": "goss"}, False,
     ("data", "tf_points_color", "tf_points_alpha")),
    ({"tf": "linear", "tf_points": PTS, "order": "pre", "shading": "phong"}, True, ("data", "diffuse")),
    ({"tf": "linear", "tf_points": PTS, "termination": 0.3, "samples_per_voxel": 3.0}, False,
     ("data", "tf_points_alpha")),
]


def _id(case):
    opts, _, kinds = case
    return "-".join([f"{k}={v}" for k, v in opts.items() if k != "tf_points"] or ["physical"])


#: The grid of the comparisons by central differences: each of its entries costs two evaluations of the twin
#: (review317: 3 x 4 x 5, 60 entries with 6 inside the border, in place of _scene's 4 x 5 x 6, 120 entries: the
#: data's differences were 86 % of the phong case's time; the seven cases took 265 s before, 138 s after, on a
#: 2-core machine at a load of about 20). Every kind and mode is still compared entry by entry; the planted
#: fault of test_the_colour_to_come_is_needed (drop_rest) errs by 1.8 of max|fd| on this grid (> 0.1 asked).
FD_SHAPE = (3, 4, 5)


def _fd_cases():
    """(session 34) CASES for test_reverse_matches_central_differences_of_the_twin: post-classified Phong's case split
    in two, its TF colours and four coefficients (3K and 4 inputs, two twin losses each) in the default run, its grid
    data and TF opacities (the 60 entries' differences: 5.45 s warm with the colours, against the coefficients'
    0.61 alone) in the slow tier;
    pre-classified Phong (its data and diffuse: the default run's only case of a coefficient and the data under
    order='pre' with Phong) stays."""
    out = []
    for c in CASES:
        opts, light, kinds = c
        if opts.get("shading") == "phong" and "order" not in opts:
            out.append(pytest.param((opts, light, ("tf_points_color", "ambient", "diffuse", "specular", "shininess")),
                                    id=_id(c) + "-colour-coefficients"))
            out.append(pytest.param((opts, light, ("data", "tf_points_alpha")), id=_id(c), marks=pytest.mark.slow))
        else:
            out.append(pytest.param(c, id=_id(c)))
    return out


# slow tier (session 34): the default run keeps every float mode's gradients against central differences of the
# twin in tests/test_gradients.py::test_reverse_matches_central_differences_of_the_twin[physical], [tf=linear],
# [tf=linear-order=pre], [...-interpolation=goss], [...-termination=0.3-samples_per_voxel=3.0] (preintegrated:
# tests/test_review159.py), pre-classified Phong in [tf=linear-order=pre-shading=phong], post-classified Phong's
# TF colours and coefficients in [tf=linear-shading=phong-colour-coefficients], a Phong-shaded medium's data and
# TF opacities against the twin in
# tests/test_review181.py::test_phong_shaded_media_have_their_gradients[s1.interior_medium.sigma_t.data] and
# [integrator.tf_points_alpha]
@pytest.mark.parametrize("case", _fd_cases())
def test_reverse_matches_central_differences_of_the_twin(rng, case):
    integrator, light, kinds = case
    o, d = _clear_rays(rng, _scene(np.random.default_rng(3), integrator, light=light, shape=FD_SHAPE)[0], h=1e-5)
    dL = rng.uniform(0, 1, (o.shape[0], 3))
    for kind in kinds:
        scene, _ = _scene(np.random.default_rng(3), integrator, light=light, shape=FD_SHAPE)
        key = KEYS.get(kind, f"integrator.{kind}")
        g = _reverse(scene, key, o, d, dL)
        fd = _fd(scene, kind, o, d, dL)
        g = g.reshape(fd.shape)
        err = np.abs(g - fd).max() / np.abs(fd).max()
        print(f"{_id(case)} {kind}: max|g - fd| / max|fd| = {err:.2e} (max|fd| {np.abs(fd).max():.3g})")
        assert np.abs(fd).max() > 1e-3, f"{kind}: no gradient to compare"
        assert err < TOL, kind


def test_the_kink_guard_rejects_a_sample_at_a_tf_control_point():
    """The case that made the comparison above fail before the guard (RCQ_SEED=1495856069, shading=phong,
    data (2, 4, 1): 3.6e-2 of max|fd| at h = 1e-5, 1.4e-5 at h = 1e-6, the adjoint's entry the same):
    ray 6's first sample has v = 0.7000014, 1.4e-6 from PTS's control point 0.7, inside the stencil of
    h = 1e-5. The guard rejects that ray and keeps most others; with a step 1e5 times smaller the sample
    is clear by more than the margin again."""
    integrator, light, _ = CASES[2]
    scene, _ = _scene(np.random.default_rng(3), integrator, light=light)
    o, d = _rays(np.random.default_rng(1495856069))
    ok = _kink_free(scene, o, d, 1e-5)
    assert not ok[6]
    assert ok.sum() >= 40, ok.sum()
    assert _kink_free(scene, o[6:7], d[6:7], 1e-11)[0]


def test_the_colour_to_come_is_needed(rng):
    """Dropping R_i (the radiance still to come) from dL/dtau is detected by the same comparison."""
    scene, _ = _scene(np.random.default_rng(3), {"tf": "linear", "tf_points": PTS}, shape=FD_SHAPE)
    o, d = _rays(rng)
    dL = rng.uniform(0, 1, (o.shape[0], 3))
    wrong = _reverse(scene, KEYS["data"], o, d, dL, drop_rest=True)
    scene, _ = _scene(np.random.default_rng(3), {"tf": "linear", "tf_points": PTS}, shape=FD_SHAPE)
    fd = _fd(scene, "data", o, d, dL)
    assert np.abs(wrong.reshape(fd.shape) - fd).max() / np.abs(fd).max() > 0.1


@pytest.mark.parametrize("change, match", [
    ({"accumulation_bits": 12}, "accumulation_bits=0"),
    ({"compositing": "back_to_front"}, "compositing='front_to_back'"),
    ({"data_format": "uint8"}, "data_format='float32'"),
])
def test_settings_without_a_derivative_say_what_to_change(rng, change, match):
    scene, _ = _scene(rng, {"tf": "linear", "tf_points": PTS, **change})
    params = mi.traverse(scene)
    dr.enable_grad(params[KEYS["data"]])
    params.update()
    # refused at mi.render, before the forward render (not at dr.backward after it: tests/test_review25.py)
    with pytest.raises(RuntimeError) as info:
        mi.render(scene, params=params)
    cause = info.value
    while cause.__cause__ is not None or cause.__context__ is not None:
        cause = cause.__cause__ or cause.__context__
    assert isinstance(cause, OptionError) and match in str(cause), cause


def test_the_scale_derivative_is_the_data_derivative_weighed_by_the_data(rng):
    """Mitsuba 3.9.1's heterogeneous medium traverses ``scale`` as a Python float (no gradient can be
    enabled on it, for prbvolpath either). tau = scale * sigma_t(x) * length is bilinear in (scale, data), so
    dL/dscale = sum_v data_v dL/ddata_v / scale: checked against central differences of the twin in scale."""
    scene, _ = _scene(np.random.default_rng(3), {})
    assert isinstance(mi.traverse(scene)["cube.interior_medium.scale"], float)
    o, d = _clear_rays(rng, _scene(np.random.default_rng(3), {})[0], h=1e-5)  # early termination's jump
    dL = rng.uniform(0, 1, (o.shape[0], 3))
    g = _reverse(scene, KEYS["data"], o, d, dL)
    data = scene.integrator().renderer.grid(scene).data
    fd = _fd(scene, "scale", o, d, dL)[0]
    assert abs(np.sum(data * g.reshape(data.shape)) / 2.0 - fd) < TOL * abs(fd)


# Near-opaque: every control point's opacity 1 - 2^-23 (float32's largest below 1, so that the kernel and
# the twin see the same number), one sample per voxel: each segment has alpha = 1 - 1.2e-7 and rays that
# cross 5 voxels end with T = 2^-115 = 2.4e-35. Fog: opacities 1e-9 per voxel length.
OPAQUE = 1.0 - 2.0**-23


@pytest.mark.parametrize("alpha, f", [(OPAQUE, 1.0), (1e-9, 2.0)], ids=["near-opaque", "fog"])
def test_every_entry_is_accurate_on_near_opaque_and_fog_thin_rays(rng, alpha, f):
    """Each gradient entry, not only the largest, within 1e-3 of its own finite difference, up to that
    difference's own error bound (the adjoint divides by nothing; see rcq.march.adjoint); the data's
    entries within TOL of the largest.

    A derivative in alpha passes through 1/(1 - alpha) = 8.4e6, exact in float32 where 1 - alpha is (AD of
    neg_log1m's log(1 - a)). An opacity entry is a sum over segments of (T_{i+1} c_i - R_i) ... whose
    terms cancel where neighbouring colours are alike (R_i is about T_{i+1} c_{i+1} behind a near-opaque
    segment): the float32 inputs' rounding (6e-8) grows by that cancellation, not by the opacity.

    The reference's error. Each evaluation of the twin's loss L (a sum of non-negative terms: dL, C, T,
    L_env >= 0) is rounded by at most E = 8 eps |L| (eps = 2^-53; measured: 1.1 eps |L| rms, 3.3 eps |L|
    at most over 41 evaluations, seed 3286920659), so a central difference with step h errs by E / h
    from rounding, whatever the entry's size. With an environment the near-opaque loss is |L| = 29 while
    the opacity entry of the control point at 0 (few samples near 0) can be 5.6e-4: at h = 1e-10 the
    rounding alone is 2.6e-4, half the entry (seed 3286920659 measured a 1.6e-2 relative error that moves
    with h: 5.58e-4, 5.68e-4, 5.33e-4 at h = 1e-9, 1e-10, 1e-11, the adjoint's 5.595e-4 fixed), so a
    bound of 1e-3 relative per entry is not what that difference can check. A larger step is limited by
    truncation at the scale 1 - alpha = 1.2e-7 (the loss goes as log(1 - alpha)). So near-opaque
    opacities take Richardson's extrapolation (4 D(h/2) - D(h)) / 3 of central differences D at
    h = 8e-9: truncation -h^4 f^(5) / 480, with f^(5) / f' about 4! / (1 - alpha)^4, i.e.
    0.05 (h / (1 - alpha))^4 = 1e-6 relatively; rounding (4 * 2E / h + E / h) / 3 = 3 E / h = 1e-5
    absolutely. The fog's opacities (alpha = 1e-9, no environment: |L| is its emission, 1e-8) keep the
    central difference at h = 1e-10 (truncation (h / (1 - alpha))^2, nothing; rounding E / h = 2e-13,
    the smallest entries are 1e-11). The colours: h = 0.05 (the loss is linear in them: no truncation),
    rounding E / h. Each entry must be within 1e-3 |fd| + (that rounding bound).

    (session 35) On :data:`FD_SHAPE`'s 3 x 4 x 5 grid, as the comparisons by central differences above (review317):
    the data's 60 entries' differences in place of 120, 5.1 -> 2.0 s warm for the two cases (load 9); measured
    near-opaque: opacities 1.3e-3 of their bound, colours 2.6e-4, data 9.5e-2 (of TOL's); fog 3.3e-5, 4.5e-4,
    5.2e-3; the near-opaque rays still reach T below 1e-30 (asserted)."""
    pts = f"0 0.2 0.5 0.9 {alpha!r}; 0.5 0.6 0.3 0.1 {alpha!r}; 1 0.9 0.6 0.3 {alpha!r}"
    integrator = {"tf": "linear", "tf_points": pts, "samples_per_voxel": f, "termination": 0.0}
    # The loss is linear in the colours (no truncation error: a large step), smooth in alpha and data.
    # Without an environment the fog's loss is its emission alone, 1e-9 of the one with it: differences of
    # the twin's loss then keep their digits.
    env = alpha == OPAQUE
    o, d = _clear_rays(rng, _scene(np.random.default_rng(3), integrator, env=env, shape=FD_SHAPE)[0], h=1e-5)
    dL = rng.uniform(0, 1, (o.shape[0], 3))
    if alpha == OPAQUE:
        R = _scene(np.random.default_rng(3), integrator, shape=FD_SHAPE)[0].integrator().renderer
        scene = _scene(np.random.default_rng(3), integrator, shape=FD_SHAPE)[0]
        _, T = march_ref(scene.integrator().renderer.grid(scene), R.options, o, d)
        assert T.min() < 1e-30  # the hard case is there: float64 T down to 1e-60, below float32's range
    for kind, h in (("tf_points_alpha", 8e-9 if alpha == OPAQUE else 1e-10), ("tf_points_color", 0.05),
                    ("data", 1e-5)):
        scene, _ = _scene(np.random.default_rng(3), integrator, env=env, shape=FD_SHAPE)
        g = _reverse(scene, KEYS.get(kind, f"integrator.{kind}"), o, d, dL)
        E = 8 * 2.0**-53 * abs(_twin_loss(scene, o, d, dL))
        if kind == "tf_points_alpha" and alpha == OPAQUE:
            fd = (4 * _fd(scene, kind, o, d, dL, h=h / 2) - _fd(scene, kind, o, d, dL, h=h)) / 3
            rounding = 3 * E / h
        else:
            fd = _fd(scene, kind, o, d, dL, h=h)
            rounding = E / h
        g = g.reshape(fd.shape)
        err = np.abs(g - fd)
        resolved = np.abs(fd) > 1e3 * rounding  # entries the difference resolves to 1e-3
        print(f"alpha={alpha:.3g} {kind}: max relative error per resolved entry "
              f"{np.max(err[resolved] / np.abs(fd[resolved]), initial=0.0):.2e}, "
              f"max error / bound {np.max(err / (1e-3 * np.abs(fd) + rounding)):.2e}")
        if kind == "data":
            assert err.max() < TOL * np.abs(fd).max(), kind
        else:
            assert np.all(err <= 1e-3 * np.abs(fd) + rounding), (kind, err, fd, rounding)


MODES = [
    {},
    {"jitter": True, "opacity_aov": True, "termination": 0.2},
    {"tf": "linear", "tf_points": PTS},
    {"tf": "linear", "tf_points": PTS, "order": "pre", "interpolation": "goss"},
    {"tf": "linear", "tf_points": PTS, "order": "preintegrated"},
    {"tf": "linear", "tf_points": PTS, "jitter": True, "opacity_aov": True},
]


# slow tier (session 35): the default run keeps reverse against forward mode through mi.render in [physical],
# [jitter=True-opacity_aov=True-termination=0.2] and [tf=linear]; pre-integration's data gradient through mi.render
# (forward, reverse and central differences) in tests/test_review105.py::test_preintegrated_data_gradient, pre +
# Goss and the jittered TF against central differences of the twin in
# tests/test_gradients.py::test_reverse_matches_central_differences_of_the_twin
_SLOW_MODES = (3, 4, 5)


@pytest.mark.parametrize("integrator", [pytest.param(m, marks=pytest.mark.slow if i in _SLOW_MODES else ())
                                        for i, m in enumerate(MODES)], ids=[_id((m, 0, 0)) for m in MODES])
def test_reverse_through_mi_render_agrees_with_forward_mode(rng, integrator):
    """dr.backward through mi.render (the replay) against dr.forward through it (Dr.Jit's forward-mode AD
    of the march's loop: no shared gradient code), along a random direction: <w, J v> = <J^T w, v>. This is the
    check of the pre-integrated mode, which the float64 twin does not model."""
    key = KEYS["data"]
    scene, data = _scene(np.random.default_rng(3), integrator)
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
    dr.set_grad(params[key], mi.TensorXf(v))
    img = mi.render(scene, params=params, seed=4)
    dr.forward_to(img)
    fwd = float(np.sum(np.array(dr.grad(img), dtype=np.float64) * w))
    rev = float(np.sum(g * v))
    print(f"{_id((integrator, 0, 0))}: forward {fwd:.7g} reverse {rev:.7g}")
    assert abs(fwd - rev) < 1e-4 * np.sum(np.abs(g * v))


def test_single_scattering_against_central_differences_of_the_kernel(rng, monkeypatch):
    """Physical mode with albedo 0.6 and a sun: the colour of each segment is the scattered light, whose
    shadow march the replay walks again (rcq.march.scatter). The float64 twin has no scattering, so the
    reference is central differences of the float32 kernel itself along a random direction v:
    (L(x + h v) - L(x - h v)) / 2h with h = 1e-2, whose truncation (h^2 L'''/6, the loss being smooth in
    positive data) and rounding (6e-8 |L| / h) are both below 1e-4 of <g, v> here; bound 1e-3. Without
    the shadow marches' adjoint (scattering treated as emission) the same comparison fails."""
    key = KEYS["data"]
    o, d = _rays(rng)
    dL = rng.uniform(0, 1, (o.shape[0], 3))
    ray = mi.Ray3f(columns(mi.Point3f, o), columns(mi.Vector3f, d))

    def make():
        data = np.random.default_rng(3).uniform(0.2, 1, (4, 5, 6)).astype(np.float32)
        dct = grid_scene(data, integrator={"type": "raycast"}, res=(8, 8), env=ENV.tolist(), scale=2.0, albedo=0.6)
        dct["sun"] = SUN
        return mi.load_dict(dct), data

    scene, data = make()
    g = _reverse(scene, key, o, d, dL).reshape(data.shape)
    v = rng.normal(size=data.shape)
    scene, _ = make()
    R, params = scene.integrator().renderer, mi.traverse(scene)
    R.grid(scene)
    assert R.scattering(scene) is not None

    def loss(x):
        params[key] = mi.TensorXf(x.astype(np.float32)[..., None])
        params.update()
        C, T, L_env, _ = R.trace(scene, ray, mi.Bool(True))
        return float(np.sum(dL * (np.array(C, dtype=np.float64).T + np.array(T)[:, None] * ENV)))

    h = 1e-2
    fd = (loss(data + h * v) - loss(data - h * v)) / (2 * h)
    rev = float(np.sum(g * v))
    print(f"scattering: <g, v> {rev:.7g}, central difference {fd:.7g}")
    # The truncation and rounding above do not shrink with <g, v>; a random v can make <g, v> small,
    # so the bound keeps a floor at a tenth of its typical size (|g|, v being standard normal).
    assert abs(rev - fd) < 1e-3 * max(abs(fd), 0.1 * np.linalg.norm(g))

    import rcq.renderer

    def without_shadow_adjoint(*args, **kwargs):
        plan = make_plan(*args, **kwargs)
        if plan.source is not None:
            plan.source.backward = lambda *a: None
            if hasattr(plan.source, "replay"):  # (SHARE_REPLAY_T's replay: its adjoint left out too)
                del plan.source.replay
        return plan

    make_plan = rcq.renderer.make_plan
    monkeypatch.setattr(rcq.renderer, "make_plan", without_shadow_adjoint)
    scene, _ = make()
    wrong = _reverse(scene, key, o, d, dL).reshape(data.shape)
    # The whole gradient, not its projection on v, which a random v can make nearly equal.
    missing = np.linalg.norm(wrong - g) / np.linalg.norm(g)
    print(f"scattering: the shadow marches' share of the gradient {missing:.3g}")
    assert missing > 1e-2, missing


@pytest.mark.parametrize("integrator", [{}, {"samples_per_voxel": 5.0, "termination": 0.5}])
def test_physical_replay_by_cells_equals_the_replay_through_ad(rng, integrator):
    """Physical absorption's explicit adjoint (corner shares summed per cell, rcq.march.adjoint.Replay.by_cells)
    against the replay through Dr.Jit's AD (eight scatter-adds per sample): the same sums in another order,
    to float32 rounding (1e-6 of the largest entry); the FD comparison above runs by cells."""
    o, d = _rays(rng)
    dL = rng.uniform(0, 1, (o.shape[0], 3))
    out = {}
    for cells in (True, False):
        scene, _ = _scene(np.random.default_rng(3), integrator)
        scene.integrator().renderer.by_cells = cells
        out[cells] = _reverse(scene, KEYS["data"], o, d, dL)
    assert np.abs(out[True]).max() > 1e-3
    assert np.abs(out[True] - out[False]).max() < 1e-6 * np.abs(out[False]).max()


def _data_gradient_by_mode(integrator, data, o, d, dL, modes, configure):
    """The data gradient of the same scene for each of ``modes``: "ad" through Dr.Jit's AD, the others by
    cells (``configure(renderer, mode)`` sets the rest), "carry" with the shared corners carried."""
    import rcq.march.adjoint as A

    out = {}
    for mode in modes:
        scene, _ = _scene(np.random.default_rng(3), integrator, data=None if data is None else data.copy())
        R = scene.integrator().renderer
        R.by_cells = mode != "ad"
        configure(R, mode)
        A.Replay.share_corners = mode == "carry"
        try:
            out[mode] = _reverse(scene, KEYS["data"], o, d, dL)
        finally:
            A.Replay.share_corners = False
    return out


# slow tier (session 35): the default run keeps the packed flush against the scalar flush and AD in each
# option on the hard data in [exact-integrator0], [exact-integrator1], [exact-integrator2]
@pytest.mark.parametrize("integrator", [{}, {"samples_per_voxel": 5.0, "termination": 0.5},
                                        {"samples_per_voxel": 0.7, "empty_space_skipping": False}])
@pytest.mark.parametrize("data_kind", [pytest.param("random", marks=pytest.mark.slow), "exact"])
@pytest.mark.filterwarnings("ignore:the sigma_t grid holds negative values")
def test_the_packed_flush_equals_the_scalar_flush_and_ad(rng, integrator, data_kind):
    """The replay by cells' packet flush (eight shares in one cell-major packet, summed per voxel afterwards:
    rcq.march.adjoint.corner_sums) against its scalar flush and against the replay through Dr.Jit's AD, on
    hard data: exact grid values (0, 1, halves), zeros and negative values (d tau / d v = 0 where v <= 0),
    a grid of 4x5x6 whose every voxel is a border voxel or next to one (the padding maps back to the
    border), with termination and skipping on and off. The same terms per corner in another order: float32
    rounding of sums of at most a few hundred products each, 1e-6 of the largest entry (as the by-cells
    test above). Can fail: a packet that drops corner 7 (the last of the eight) is detected."""
    o, d = _rays(rng)
    dL = rng.uniform(0, 1, (o.shape[0], 3))
    data = None
    if data_kind == "exact":
        data = np.random.default_rng(5).choice(np.array([-0.5, 0.0, 0.0, 0.5, 1.0], np.float32), (4, 5, 6))
    out = _data_gradient_by_mode(integrator, data, o, d, dL, ("packed", "scalar", "carry", "ad"),
                                 lambda R, mode: setattr(R, "packed_cells", mode == "packed"))
    ref = np.abs(out["ad"]).max()
    assert ref > 1e-3
    assert np.abs(out["packed"] - out["ad"]).max() < 1e-6 * ref
    assert np.abs(out["packed"] - out["scalar"]).max() < 1e-6 * ref
    assert np.abs(out["carry"] - out["ad"]).max() < 1e-6 * ref  # the scalar flush carrying shared corners


def test_a_packet_that_drops_a_corner_is_detected(rng, monkeypatch):
    """The can-fail of the test above: the packed flush with its last corner's share zeroed."""
    import rcq.march.adjoint as A

    o, d = _rays(rng)
    dL = rng.uniform(0, 1, (o.shape[0], 3))
    out = {}
    for mode in ("ad", "broken"):
        scene, _ = _scene(np.random.default_rng(3), {})
        R = scene.integrator().renderer
        R.by_cells = mode != "ad"
        R.packed_cells = True
        if mode == "broken":
            real = A._array_x
            monkeypatch.setattr(A, "_array_x", lambda g, real=real: real(tuple(g[:7]) + (g[7] * 0.0,)))
        out[mode] = _reverse(scene, KEYS["data"], o, d, dL)
    assert np.abs(out["broken"] - out["ad"]).max() > 1e-2 * np.abs(out["ad"]).max()


# slow tier (session 35): the default run keeps the explicit fold against the padding gather's adjoint in each
# case without Phong (the fold takes the padded grid's gradient whatever its shading: [tf=linear], [tf=linear-
# order=pre], ...); Phong's data gradient against central differences of the twin in
# tests/test_gradients.py::test_reverse_matches_central_differences_of_the_twin
@pytest.mark.parametrize("case", [pytest.param(c, marks=pytest.mark.slow if c[0].get("shading") == "phong" else ())
                                  for c in CASES], ids=[_id(c) for c in CASES])
def test_the_explicit_fold_equals_the_padding_gathers_adjoint(rng, case):
    """Reverse mode takes the padded grid's gradient to the scene's tensor by rcq.volume.lookup.fold_padding
    (VolumeRenderer.explicit_fold) or through Dr.Jit's adjoint of the attached lookup's padding gather: on a
    4x5x6 grid (every voxel a border voxel or next to one, so the padding carries much of the gradient) the
    same terms per voxel in another order, at most 343 per voxel: 1e-6 of the largest entry (float32
    rounding of such sums, tests/test_fold_padding.py)."""
    integrator, light, kinds = case
    if "data" not in kinds:
        pytest.skip("no data gradient")
    o, d = _rays(rng)
    dL = rng.uniform(0, 1, (o.shape[0], 3))
    out = {}
    for explicit in (True, False):
        scene, _ = _scene(np.random.default_rng(3), integrator, light=light)
        scene.integrator().renderer.explicit_fold = explicit
        out[explicit] = _reverse(scene, KEYS["data"], o, d, dL)
    assert np.abs(out[False]).max() > 1e-3
    assert np.abs(out[True] - out[False]).max() <= 1e-6 * np.abs(out[False]).max()


@pytest.mark.parametrize("integrator", [
    {"tf": "linear", "tf_points": PTS},
    {"tf": "linear", "tf_points": PTS, "termination": 0.3, "samples_per_voxel": 3.0},
    {"tf": "linear", "tf_points": PTS, "samples_per_voxel": 0.7, "jitter": True},
])
def test_the_forward_plans_primal_gives_the_same_gradient(rng, integrator, one_thread):
    """The data gradient in TF mode with the primal marched by the forward's own plan (bricked lookup, read
    ahead: VolumeRenderer.forward_primal) or by the gradient plan: the primal's compensated state is the
    same bits (equal values, same arithmetic), so the gradients are equal bit for bit; the forward plan is
    asserted to have been used (the can-fail: a primal whose final state differs shows in the colour
    still to come, tests above)."""
    o, d = _rays(rng)
    dL = rng.uniform(0, 1, (o.shape[0], 3))
    out, used = {}, {}
    for fwd in (True, False):
        scene, _ = _scene(np.random.default_rng(3), integrator)
        R = scene.integrator().renderer
        R.forward_primal = fwd
        out[fwd] = _reverse(scene, KEYS["data"], o, d, dL)
        used[fwd] = R._forward_primal(scene, R.gradient_inputs(scene)) is not None
        if fwd:
            assert type(R._forward_primal(scene, R.gradient_inputs(scene)).grid.lookup).__name__ == "PackedLookup"
    assert used == {True: True, False: False}
    assert np.abs(out[False]).max() > 1e-3
    assert np.array_equal(out[True], out[False]), np.abs(out[True] - out[False]).max()


TF_CELL_CASES = [
    {"tf": "linear", "tf_points": PTS},
    {"tf": "linear", "tf_points": PTS, "termination": 0.3, "samples_per_voxel": 3.0},
    {"tf": "linear", "tf_points": PTS, "samples_per_voxel": 0.6, "empty_space_skipping": False},
    {"tf": "linear", "tf_points": PTS, "opacity_correction": False},
]


# slow tier (session 35): the default run keeps TF mode by cells against AD in each option on the hard data
# (the TF's own points, the ends, past the last point) in [exact-integrator0] to [exact-integrator3]
@pytest.mark.parametrize("integrator", TF_CELL_CASES)
@pytest.mark.parametrize("data_kind", [pytest.param("random", marks=pytest.mark.slow), "exact"])
def test_tf_replay_by_cells_equals_the_replay_through_ad(rng, integrator, data_kind):
    """TF mode by cells (post-classified, unshaded: dL/dv = w_tau dtau/dv + w_c . dc/dv with the TF's slopes,
    rcq.optics.transfer.LinearTF.eval_with_slopes, and the corners shared with the next cell carried over,
    Replay._carry) against the replay through Dr.Jit's AD, with and without the carry. Hard data: the TF's
    own control points (0.35, 0.7: the slope changes there, both take the right-hand segment), 0 and 1
    (the ends) and a value past the last point (slope 0); a 4x5x6 grid (the padding carries much of the
    gradient); termination, f below 1 (cells jumped), skipping off, no opacity correction. The same terms
    per corner in another order, and 1/(1 - alpha) for neg_log1m's series' derivative (relative
    difference below 1e-8): 1e-6 of the largest entry, as the physical case."""
    o, d = _rays(rng)
    dL = rng.uniform(0, 1, (o.shape[0], 3))
    data = None
    if data_kind == "exact":
        data = np.random.default_rng(5).choice(np.array([0.0, 0.35, 0.7, 1.0, 1.25], np.float32), (4, 5, 6))
    out = _data_gradient_by_mode(integrator, data, o, d, dL, ("carry", "nocarry", "ad"),
                                 lambda R, mode: setattr(R, "tf_by_cells", mode != "ad"))
    ref = np.abs(out["ad"]).max()
    assert ref > 1e-3
    for mode in ("carry", "nocarry"):
        assert np.abs(out[mode] - out["ad"]).max() < 1e-6 * ref, (mode, np.abs(out[mode] - out["ad"]).max() / ref)


def test_tf_by_cells_is_used_and_a_wrong_slope_or_carry_is_detected(rng, monkeypatch):
    """The can-fail of the test above: the TF's opacity slope halved, and a carry that keeps the old
    corner 0 in every slot, are both far from the AD replay; and the TF case does take the cells path."""
    import rcq.march.adjoint as A
    from rcq.optics.transfer import LinearTF

    integrator = {"tf": "linear", "tf_points": PTS}
    o, d = _rays(rng)
    dL = rng.uniform(0, 1, (o.shape[0], 3))

    def grad(by_cells):
        scene, _ = _scene(np.random.default_rng(3), integrator)
        R = scene.integrator().renderer
        R.by_cells = R.tf_by_cells = by_cells
        return _reverse(scene, KEYS["data"], o, d, dL)

    ad = grad(False)
    seen = []
    real_by_cells = A.Replay.by_cells
    monkeypatch.setattr(A.Replay, "by_cells", lambda self, *a, **k: seen.append(1) or real_by_cells(self, *a, **k))
    grad(True)
    assert seen, "the TF case did not take the replay by cells"
    real = LinearTF.eval_with_slopes
    monkeypatch.setattr(LinearTF, "eval_with_slopes",  # (finite: the primal march's read-ahead form, review177)
                        lambda self, v, finite=False, literal=False: (*real(self, v, finite, literal)[:3],
                                                                      0.5 * real(self, v, finite, literal)[3]))
    assert np.abs(grad(True) - ad).max() > 1e-2 * np.abs(ad).max()
    monkeypatch.setattr(LinearTF, "eval_with_slopes", real)
    real_carry = A.Replay._carry

    def bad_carry(self, old, new, g):
        out = real_carry(self, old, new, g)
        return tuple(dr.select(new == old, g[0], gk) for gk in out)

    monkeypatch.setattr(A.Replay, "_carry", bad_carry)
    monkeypatch.setattr(A.Replay, "share_corners", True)
    assert np.abs(grad(True) - ad).max() > 1e-2 * np.abs(ad).max()
