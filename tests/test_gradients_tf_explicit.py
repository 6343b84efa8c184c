r"""The linear TF's explicit adjoint (rcq.march.adjoint_tf) against the replay through Dr.Jit's AD.

Post-classified (the TF's partials per TF segment) and pre-classified trilinear (the classified grid's
partials per cell, carried through the classification by AD in both).

Both sum the same per-sample terms: the AD path scatter-adds each sample's
eight gathers' adjoints, the explicit path sums them per TF segment in registers
and scatter-adds the sums. Tolerance, derived: each term agrees to a few float32
roundings (:math:`g(1-t)` against AD's :math:`g - g\,t`: 2 ulp; the opacity
chain's :math:`1/(1-\alpha)` against AD's Horner derivative of the series below
1/16: :math:`\alpha^7 < 2^{-28}` plus 8 roundings), i.e. within :math:`10\varepsilon`
of its size; a float32 sum of n terms in any order is within :math:`(n-1)\varepsilon
\sum|\text{terms}|` of the exact one, for each of the two sums. Hence
:math:`|g_{explicit} - g_{AD}| \le (10 + 2n)\,\varepsilon\,S` per entry, S the sum of
the terms' magnitudes (the explicit path's ``absolute`` run, tests only) and n the
samples of the wavefront (the replay's count). The measured errors are printed by
``-s``; dropping one of the eight partials is detected (the can-fail).
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from rcq.march import adjoint_tf
from rcq.optics.opacity import neg_log1m
from rcq.optics.transfer import LinearTF
from rcq.volume.lookup import PAD
from tests.conftest import grid_scene
from tests.test_gradients import SUN

EPS = 2.0 ** -24
ENV = [0.5, 0.7, 1.0]
KEYS = ("integrator.tf_points_color", "integrator.tf_points_alpha")
# hard points: opacity exactly 0 and 1 (a flat opaque stretch), values the data takes exactly (0.35, 0.7),
# the data below the first point (0.1) and above the last (0.9)
PTS_HARD = ("0.1 0.1 0.2 0.9 0; 0.35 0.9 0.4 0.1 0.5; 0.5 1 1 1 1; 0.6 0.3 0.8 0.5 1; 0.7 0 0.8 0.5 0.25; "
            "0.9 1 0.9 0.2 0.9")


def _points(K: int, rng) -> str:
    x = np.linspace(0.05, 0.95, K) if K > 2 else np.array([0.2, 0.8])
    rows = np.column_stack([x, rng.uniform(0, 1, (K, 3)), rng.uniform(0, 0.9, K)])
    return "; ".join(" ".join(f"{c:.6f}" for c in row) for row in rows)


def _data(rng, shape=(6, 7, 8)):
    """Random values with exact plateaus (a block of 0.35 and one of 0.7: samples there hit control points
    exactly) and a slab of zeros (below the first point: opacity 0)."""
    data = rng.uniform(0, 1, shape).astype(np.float32)
    data[:2, :3] = 0.35
    data[3:, 4:, :4] = 0.7
    data[:, :, 6:] = 0.0
    return data


def _blocky_data(rng):
    """24^3 (3^3 blocks of 8^3): 0 (below the first point: opacity 0) but for random values with the
    plateaus of :func:`_data` in [9, 15)^3, inside the middle block and clear of its faces: the other 26
    blocks are empty, with their trilinear margins, and empty-space skipping skips them."""
    data = np.zeros((24, 24, 24), np.float32)
    inner = _data(rng, (6, 6, 6))
    data[9:15, 9:15, 9:15] = inner
    return data


def _render_grad(integrator, data, explicit, keys=KEYS, light=False, jitter_seed=None, absolute=False,
                 drop=None, n_rays=(12, 10), one_pass=True, drop_q=False, count=None):
    d = grid_scene(data, integrator={"type": "raycast", **integrator}, res=n_rays, env=ENV, scale=2.0,
                   to_world=mi.ScalarTransform4f().translate([0.1, -0.2, 0.05]).scale([1.0, 0.8, 1.2]))
    if light:
        d["sun"] = SUN
    scene = mi.load_dict(d)
    R = scene.integrator().renderer
    R.tf_explicit = explicit
    R.tf_explicit_drop = drop
    R.tf_explicit_absolute = absolute
    R.tf_one_pass, R.tf_one_pass_drop_q = one_pass, drop_q
    params = mi.traverse(scene)
    for k in keys:
        dr.enable_grad(params[k])
    params.update()
    rng = np.random.default_rng(5)
    n = 60
    o = rng.normal(size=(n, 3))
    o = 3 * o / np.linalg.norm(o, axis=1, keepdims=True)
    dd = rng.uniform(-0.6, 0.6, (n, 3)) - o
    dd /= np.linalg.norm(dd, axis=1, keepdims=True)
    dL = rng.uniform(-1, 1, (n, 3))
    ray = mi.Ray3f(mi.Point3f(*o.T.astype(np.float32)), mi.Vector3f(*dd.T.astype(np.float32)))
    sampler = None
    if jitter_seed is not None:
        sampler = mi.load_dict({"type": "independent"})
        sampler.seed(jitter_seed, n)
    with dr.suspend_grad():  # the wavefront's samples (the same sampler state as the backward pass's)
        steps = R.trace(scene, ray, mi.Bool(True), None if sampler is None else sampler.clone())[3]
        n_samples = float(dr.sum(steps)[0])
    if count is not None:  # the marches the backward pass runs (R.trace calls)
        trace = R.trace

        def counted(*a, **k):
            count.append(1)
            return trace(*a, **k)

        R.trace = counted
    R.backward(scene, ray, sampler, mi.Color3f(*dL.T.astype(np.float32)))
    if integrator.get("empty_space_skipping", True) and data.shape == (24, 24, 24):  # the skipping case skips
        assert R.gradient_plan(scene).skipper.fraction > 0.5
    return [np.array(dr.grad(params[k]), dtype=np.float64) for k in keys], n_samples


CASES = {
    "post K=4": ({"tf": "linear", "tf_points": "0 0.1 0.2 0.9 0.05; 0.35 0.9 0.4 0.1 0.5; "
                  "0.7 0.3 0.8 0.5 0.25; 1 0.95 0.9 0.2 0.9"}, False, None),
    "post hard points": ({"tf": "linear", "tf_points": PTS_HARD}, False, None),
    "phong hard points": ({"tf": "linear", "tf_points": PTS_HARD, "shading": "phong"}, True, None),
    "termination, f=3": ({"tf": "linear", "tf_points": PTS_HARD, "termination": 0.3, "samples_per_voxel": 3.0},
                         False, None),
    "jitter": ({"tf": "linear", "tf_points": PTS_HARD, "jitter": True, "samples_per_voxel": 2.0}, False, 7),
    "jitter phong": ({"tf": "linear", "tf_points": PTS_HARD, "jitter": True, "shading": "phong"}, True, 3),
    "no skipping, no correction": ({"tf": "linear", "tf_points": PTS_HARD, "empty_space_skipping": False,
                                    "opacity_correction": False}, False, None),
    "skipping (empty blocks), termination": ({"tf": "linear", "tf_points": PTS_HARD, "termination": 0.1}, False,
                                              None),
    "skipping (empty blocks), phong": ({"tf": "linear", "tf_points": PTS_HARD, "shading": "phong"}, True, None),
    "error_target (the ray's own step)": ({"tf": "linear", "tf_points": PTS_HARD, "error_target": 0.02}, False,
                                           None),
    "pre": ({"tf": "linear", "tf_points": PTS_HARD, "order": "pre"}, False, None),
    "pre phong": ({"tf": "linear", "tf_points": PTS_HARD, "order": "pre", "shading": "phong"}, True, None),
    "pre termination, jitter, f=3": ({"tf": "linear", "tf_points": PTS_HARD, "order": "pre", "termination": 0.3,
                                      "jitter": True, "samples_per_voxel": 3.0}, False, 5),
    "pre K=64": ({"tf": "linear", "tf_points": "K64", "order": "pre"}, False, None),
    "pre goss": ({"tf": "linear", "tf_points": PTS_HARD, "order": "pre", "interpolation": "goss"}, False, None),
    "pre goss termination, jitter, f=3": ({"tf": "linear", "tf_points": PTS_HARD, "order": "pre",
                                           "interpolation": "goss", "termination": 0.3, "jitter": True,
                                           "samples_per_voxel": 3.0}, False, 5),
    "pre skipping (empty blocks)": ({"tf": "linear", "tf_points": PTS_HARD, "order": "pre"}, False, None),
    # rays that turn opaque and go on (T below float32's smallest normal: the one pass's P_i - Q is then the
    # float64 difference of nearly equal sums), and fog (opacities of 1e-4: T within 1e-2 of 1)
    "near-opaque, no termination": ({"tf": "linear", "tf_points": "0 0.2 0.3 0.4 0.999999; 0.5 0.9 0.1 0.5 0.9999; "
                                     "1 0.9 0.8 0.7 0.999999", "termination": 0.0}, False, None),
    "fog-thin": ({"tf": "linear", "tf_points": "0 0.2 0.3 0.4 1e-4; 0.5 0.9 0.1 0.5 3e-4; 1 0.9 0.8 0.7 1e-4"},
                 False, None),
    "K=2": ({"tf": "linear", "tf_points": "K2"}, False, None),
    "K=64": ({"tf": "linear", "tf_points": "K64"}, False, None),
    "K=64 phong": ({"tf": "linear", "tf_points": "K64", "shading": "phong"}, True, None),
}


def _case(name):
    integrator, light, seed = CASES[name]
    integrator = dict(integrator)
    if integrator["tf_points"] in ("K2", "K64"):
        integrator["tf_points"] = _points(int(integrator["tf_points"][1:]), np.random.default_rng(11))
    return integrator, light, seed


POST = [c for c in CASES if not c.startswith("pre")]
PRE = [c for c in CASES if c.startswith("pre") and "goss" not in c]  # Goss has no grid path (flush only)


#: (session 34) the default run's cases (14 of 43): each option once (hard points, phong, termination, jitter,
#: skipping of empty blocks, error_target, pre, Goss, many segments, near-opaque and fog-thin rays) and each
#: variant of the replay (no read-ahead, two passes, by the grid); the others are their combinations
DEFAULT_CASES = {"post hard points", "phong hard points", "termination, f=3", "jitter phong",
                 "error_target (the ray's own step)", "pre termination, jitter, f=3",
                 "pre goss termination, jitter, f=3", "near-opaque, no termination", "fog-thin", "K=64",
                 "skipping (empty blocks), termination", "post hard points, no read-ahead",
                 "skipping (empty blocks), termination, two passes", "pre skipping (empty blocks), by the grid"}


# slow tier (session 34): the default run keeps each option and each variant of the replay against AD in
# tests/test_gradients_tf_explicit.py::test_explicit_tf_adjoint_equals_the_replay_through_ad's DEFAULT_CASES
@pytest.mark.parametrize("name", [
    pytest.param(n, marks=() if n in DEFAULT_CASES else pytest.mark.slow)
    for n in [*CASES, "post hard points, no read-ahead", *(f"{c}, two passes" for c in POST),
              *(f"{c}, by the grid" for c in PRE)]])
def test_explicit_tf_adjoint_equals_the_replay_through_ad(name, monkeypatch):
    """Post-classified, in one pass (the default, rcq.march.adjoint_tf "One pass") and in two (a primal
    march, then the replay: ``, two passes``); pre-classified, unshaded, through each corner voxel's
    classification at the flush (the default, ``PreAdjoint.direct``) and by the classified grid's gradient
    (``, by the grid``); each held to the bound above."""
    if name.endswith(", no read-ahead"):  # the explicit replay reads ahead where the primal does; here neither
        monkeypatch.setattr("rcq.march.march.READ_AHEAD", False)
        name = name.removesuffix(", no read-ahead")
    if name.endswith(", by the grid"):
        monkeypatch.setattr("rcq.renderer.VolumeRenderer.pre_direct", False)
        name = name.removesuffix(", by the grid")
    one_pass = not name.endswith(", two passes")
    name = name.removesuffix(", two passes")
    integrator, light, seed = _case(name)
    data = (_blocky_data if "empty blocks" in name else _data)(np.random.default_rng(2))
    ad, n = _render_grad(integrator, data, False, light=light, jitter_seed=seed)
    ex, _ = _render_grad(integrator, data, True, light=light, jitter_seed=seed, one_pass=one_pass)
    mag, _ = _render_grad(integrator, data, True, light=light, jitter_seed=seed, absolute=True)
    assert n > 100
    for key, g_ad, g_ex, S in zip(KEYS, ad, ex, mag, strict=True):
        assert np.abs(g_ad).max() > 1e-3, f"{key}: no gradient to compare"
        bound = (10 + 2 * n) * EPS * S + 1e-30
        err = np.abs(g_ex - g_ad)
        print(f"{name} {key}: max|ex - ad| / max|ad| = {err.max() / np.abs(g_ad).max():.2e}, "
              f"max err/bound = {(err / bound).max():.2e}")
        assert np.all(err <= bound), (key, err.max(), bound.min())
        # every entry the AD path reaches, the explicit one reaches too (and no other)
        assert np.array_equal(g_ad != 0.0, g_ex != 0.0), key


# slow tier (session 34): the default run keeps every partial of post dropped, and of pre a colour and the opacity
# of each corner (the same _add drops each index), in
# tests/test_gradients_tf_explicit.py::test_a_dropped_partial_is_detected
@pytest.mark.parametrize("order, drop", [("post", d) for d in range(8)] + [
    ("pre", d) if d in (0, 3, 4, 7) else pytest.param("pre", d, marks=pytest.mark.slow) for d in range(8)])
def test_a_dropped_partial_is_detected(drop, order):
    """Each of the eight partials (post: c_k rgb, a_k, c_k1 rgb, a_k1; pre: the r, g, b, alpha of the first
    two corners of the 8) matters: leaving one out moves the gradient far beyond the tolerance above."""
    integrator, _, _ = _case("post hard points" if order == "post" else "pre")
    data = _data(np.random.default_rng(2))
    ad, _ = _render_grad(integrator, data, False)
    wrong, _ = _render_grad(integrator, data, True, drop=drop)
    which = 1 if drop % 4 == 3 else 0  # an opacity partial moves the opacities' gradient, a colour one the colours'
    assert np.abs(wrong[which] - ad[which]).max() > 1e-2 * np.abs(ad[which]).max()


def _ad_partials(tf, v, color, alpha, r):
    """Dr.Jit AD of eval_arrays then -ln(1 - alpha) r: d c / d colour entries, d tau / d alpha entries."""
    out = []
    for j in range(4):
        rows = []
        for i in range(dr.width(v)):  # one sample at a time: its own partials
            c, a = mi.Color3f(color), mi.Float(alpha)
            dr.enable_grad(c, a)
            col, al = tf.eval_arrays(v, c, a)
            y = neg_log1m(al) * r if j == 3 else col[j]
            w = dr.zeros(mi.Float, dr.width(v))
            w[i] = 1.0
            dr.backward_from(dr.sum(y * w))
            g = dr.grad(a) if j == 3 else dr.grad(c)[j]
            rows.append(np.array(g, dtype=np.float64))
        out.append(np.array(rows))  # (samples, K)
    return out


def test_explicit_lookup_partials_equal_ad_on_hard_values():
    """The classifier's (k, k1, t, dc, da) give each sample's partials as Dr.Jit's AD of the lookup does:
    v exactly at control points, below the first and above the last, colours and opacities exactly 0 and 1
    and beyond them (clipped: derivative 0 outside (0, 1], as Dr.Jit's clip), a flat opaque stretch."""
    pts = np.array([[0.1, 0.0, 0.5, 1.0, 0.0], [0.35, 1.0, 0.5, 0.0, 0.5], [0.5, 1.0, 1.0, 1.0, 1.0],
                    [0.6, 0.3, 0.8, 0.5, 1.0], [0.9, 0.0, 0.2, 0.7, 0.25]])
    tf = LinearTF(pts)
    # arrays beyond [0, 1] (an optimiser's step before it is clipped) exercise the clips
    color = mi.Color3f([0.0, 1.0, 1.3, 0.3, -0.2], [0.5, 0.5, 1.0, 0.8, 0.2], [1.0, 0.0, 1.0, 0.5, 0.7])
    alpha = mi.Float([0.0, 0.5, 1.0, 1.0, 1.2])
    v = mi.Float([0.0, 0.1, 0.2, 0.35, 0.4, 0.5, 0.55, 0.6, 0.75, 0.9, 1.0, 0.35 + 1e-7, 0.45])
    r = 0.5
    ad = _ad_partials(tf, v, color, alpha, r)

    class _Lookup:
        def eval(self, p):
            return [p.x]

    class _Grid:
        lookup, resolution, voxel_length = _Lookup(), (4, 4, 4), 1.0
        to_local = np.eye(4)

    class _Opts:
        needs_gradient, shading, phong = False, "none", None

    cls = adjoint_tf.explicit_classifier(_Grid(), _Opts(), (), tf, color, alpha)
    p = mi.Point3f(v, 0.0, 0.0)
    _, _, (k, k1, t, dc, da) = cls.explicit(p, p, mi.Vector3f(0, 0, 1))
    k, k1, t = np.array(k), np.array(k1), np.array(t, dtype=np.float64)
    dc = np.array(dc, dtype=np.float64).reshape(3, -1)
    da = np.array(da, dtype=np.float64) * r
    K = pts.shape[0]
    for j in range(4):
        mine = np.zeros((dr.width(v), K))
        d = da if j == 3 else dc[j]
        for i in range(dr.width(v)):
            mine[i, k[i]] += d[i] * (1.0 - t[i])
            mine[i, k1[i]] += d[i] * t[i]
        assert np.allclose(mine, ad[j], rtol=1e-6, atol=1e-7), (j, mine, ad[j])
    # the hard values are there: a sample exactly at a point (t = 0), below the first and above the last
    assert t[3] == 0.0 and k[3] == 1 and k[0] == 0 and k[10] == K - 1


PHONG_KEYS = tuple(f"integrator.{k}" for k in ("ambient", "diffuse", "specular", "shininess"))


# slow tier (session 36): [K=64 phong]; the default run keeps the TF's explicit adjoint with the Phong coefficients'
# AD share in [phong hard points] (the TF's hard points; K = 64 is the same code over more points)
@pytest.mark.parametrize("name", ["phong hard points", pytest.param("K=64 phong", marks=pytest.mark.slow)])
def test_with_the_phong_coefficients_asked_too(name):
    """The TF's colours and opacities and the Phong coefficients together: the TF's by the explicit adjoint,
    the coefficients' share through AD (rcq.march.adjoint_tf), against the AD replay of everything: the
    TF's to the bound above; the coefficients' are Dr.Jit's sums of the same per-sample terms in both runs
    (only the surrogate differs: w_c . c' alone against w_tau tau + w_c . c'), measured equal bit for bit
    here, asserted within 1e-5 of the largest."""
    integrator, light, seed = _case(name)
    data = _data(np.random.default_rng(2))
    keys = KEYS + PHONG_KEYS
    ad, n = _render_grad(integrator, data, False, keys=keys, light=light, jitter_seed=seed)
    ex, _ = _render_grad(integrator, data, True, keys=keys, light=light, jitter_seed=seed)
    mag, _ = _render_grad(integrator, data, True, keys=KEYS, light=light, jitter_seed=seed, absolute=True)
    for key, g_ad, g_ex, S in zip(KEYS, ad[:2], ex[:2], mag, strict=True):
        err = np.abs(g_ex - g_ad)
        assert np.all(err <= (10 + 2 * n) * EPS * S + 1e-30), key
    for key, g_ad, g_ex in zip(PHONG_KEYS, ad[2:], ex[2:], strict=True):
        err = float(np.abs(g_ex - g_ad).max())
        print(f"{name} {key}: |ex - ad| / |ad| = {err / max(float(np.abs(g_ad).max()), 1e-30):.2e}")
        assert float(np.abs(g_ad).max()) > 1e-4, key
        assert err <= 1e-5 * float(np.abs(g_ad).max()), key


def _classification_grads(scene, G, written_out, monkeypatch=None):
    """The TF's gradient of sum(G * classified grid): by adjoint_tf.classification_adjoint, or by Dr.Jit's AD
    of rcq.volume.classify.classify_voxels (the AD path's own pass)."""
    from rcq.renderer import _AttachedOptions
    from rcq.volume.classify import classify_voxels
    from rcq.volume.lookup import PAD

    R = scene.integrator().renderer
    params = mi.traverse(scene)
    for k in KEYS:
        dr.enable_grad(params[k])
    params.update()
    inputs = R.gradient_inputs(scene)
    grid = R.grid(scene)
    with dr.resume_grad():
        opts = _AttachedOptions(R.options, inputs)
        tf = opts.tf
        if written_out:
            gc, ga = adjoint_tf.classification_adjoint(grid, opts, (), (0.0, 0.0, 1.0), tf._tf, tf._color, tf._alpha,
                                                       G, tf.points.shape[0])
            return [np.array(gc, dtype=np.float64), np.array(ga, dtype=np.float64)]
        flat = classify_voxels(grid, opts, (), (0.0, 0.0, 1.0), pad=PAD)
        dr.backward_from(dr.sum(flat * G))
    return [np.array(dr.grad(params[k]), dtype=np.float64) for k in KEYS]


def test_the_classification_adjoint_equals_ad_of_the_classification(monkeypatch):
    """Pre-classified, unshaded: the classified grid's gradient carried to the TF's colours and opacities
    written out (per padded voxel: its segment, weight and clips) against Dr.Jit's AD of classify_voxels,
    on a grid holding control-point values exactly, values below the first and above the last point, and
    a flat opaque stretch (opacity 1 at two points). The same terms summed in another order: within
    (10 + 2n) eps of the magnitudes' sum, n the padded voxels. Can-fail: the lookup's weight t dropped
    from the adjoint (the second point's share lost) is detected."""
    data = _data(np.random.default_rng(4))
    data[0, 0, :4] = [0.1, 0.5, 0.6, 0.9]  # the points themselves
    data[1, 1, :2] = [0.95, 1.0]  # above the last
    d = grid_scene(data, integrator={"type": "raycast", "tf": "linear", "tf_points": PTS_HARD, "order": "pre"},
                   res=(4, 4), env=ENV)
    scene = mi.load_dict(d)
    from rcq.volume.lookup import PAD

    n = int(np.prod(np.array(data.shape) + 2 * PAD))
    G = mi.Float(np.random.default_rng(6).uniform(-1, 1, 4 * n).astype(np.float32))
    ad = _classification_grads(scene, G, False)
    ex = _classification_grads(mi.load_dict(d), G, True)
    S = _classification_grads(mi.load_dict(d), dr.abs(G), True)
    for key, a, e, s in zip(KEYS, ad, ex, S, strict=True):
        assert np.abs(a).max() > 1.0, key
        err = np.abs(e - a)
        print(f"classification {key}: max|ex - ad| / max|ad| = {err.max() / np.abs(a).max():.2e}")
        assert np.all(err <= (10 + 2 * n) * EPS * s + 1e-30), key
    orig = LinearTF.lookup_arrays

    def without_t(self, v, color, alpha):
        k, k1, t, raw_c, raw_a = orig(self, v, color, alpha)
        return k, k1, t * 0.0, raw_c, raw_a

    monkeypatch.setattr(LinearTF, "lookup_arrays", without_t)
    wrong = _classification_grads(mi.load_dict(d), G, True)
    assert max(np.abs(w - a).max() / np.abs(a).max() for w, a in zip(wrong, ad, strict=True)) > 0.05


@pytest.mark.parametrize("shading", ["none", "phong", "phong coefficients"])
def test_pre_direct_holds_no_grid_of_gradients(shading, monkeypatch):
    """The pre-classified adjoint's target is the TF's 4K entries (the classification's adjoint at the
    flush, unshaded or with Phong's factors), not the padded grid's 4 per voxel; with the Phong coefficients
    asked too (whose share goes through AD) it is the grid's."""
    sizes = []
    original = adjoint_tf.PreAdjoint.__init__

    def spy(self, *a, **k):
        original(self, *a, **k)
        sizes.append((dr.width(self.grad), self.direct is not None))

    monkeypatch.setattr(adjoint_tf.PreAdjoint, "__init__", spy)
    integrator, light, seed = _case("pre" if shading == "none" else "pre phong")
    keys = KEYS + (PHONG_KEYS if shading == "phong coefficients" else ())
    _render_grad(integrator, _data(np.random.default_rng(2)), True, light=light, jitter_seed=seed, keys=keys)
    K = 6  # PTS_HARD
    padded = 4 * np.prod([n + 2 * PAD for n in (6, 7, 8)])  # _data's shape, padded on every side
    assert sizes == ([(padded, False)] if shading == "phong coefficients" else [(4 * K, True)])


def test_goss_opacity_weighting_at_the_flush_is_seen(monkeypatch):
    """Goss's grid holds P = c alpha: at the flush the colours' partials are P's times the voxel's alpha
    and the opacities' take P's times the voxel's colour. Without them (the flush as trilinear's) both
    gradients move far beyond the bound above (by more than 1e-2 of their largest entries)."""
    integrator, light, seed = _case("pre goss")
    data = _data(np.random.default_rng(2))
    ad, _ = _render_grad(integrator, data, False)
    original = adjoint_tf.voxel_segments
    monkeypatch.setattr("rcq.renderer.voxel_segments", lambda *a, **k: (*original(*a, **k)[:4], None))
    wrong, _ = _render_grad(integrator, data, True)
    for which in (0, 1):
        assert np.abs(wrong[which] - ad[which]).max() > 1e-2 * np.abs(ad[which]).max()
