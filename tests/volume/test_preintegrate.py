"""Pre-integrated classification and jittered sampling."""

import mitsuba as mi
import numpy as np
import pytest

from rcq.errors import OptionError
from rcq.io.scene import load_scene, render
from rcq.optics.transfer import LinearTF, WindowTF
from rcq.options import RaycastOptions
from rcq.volume.preintegrate import PreintegrationTable, build_table, segment_ref
from tests.conftest import scene_path

M = 64  # the construction's sub-segments


def _entries(table_tensor, n, lo, hi, rng, count):
    arr = np.array(table_tensor)
    i = rng.integers(0, n, count)
    j = rng.integers(0, n, count)
    j[: count // 4] = i[: count // 4]  # equal front and back values: the 0/0 case
    step = (hi - lo) / (n - 1)
    return arr[i, j], lo + i * step, lo + j * step


#: slow tier (session 34): the default run keeps the table against its float64 twin on fresh random entries at
#: [4.0-linear] (the strongest self-attenuation, kappa up to -ln(0.1) x 4) and [1.0-window] (where the first-order
#: error of review66's fault was measured, 0.016 against the bound's 3.4e-5); the other four in -m slow
TABLE_DEFAULT = {(4.0, "linear"), (1.0, "window")}


@pytest.mark.parametrize("f, kind", [pytest.param(f, kind, id=f"{f}-{kind}",
                                                  marks=[] if (f, kind) in TABLE_DEFAULT else [pytest.mark.slow])
                                     for f in (0.5, 1.0, 4.0) for kind in ("linear", "window")])
def test_table_matches_float64_integration(rng, kind, f):
    if kind == "linear":
        tf = LinearTF(np.c_[np.linspace(0, 10, 6), rng.uniform(0, 1, (6, 3)), rng.uniform(0, 0.9, 6)])
    else:
        tf = WindowTF(4.0, 4.8, color=(1, 0.5, 0.25), alpha=0.7, outside_color=(0.2, 0.2, 0.2))
    n, lo, hi = 65, 0.0, 10.0
    errs, twin = {}, {}
    for m in (64, 256):
        got, s_f, s_b = _entries(build_table(tf, lo, hi, n, 1.0 / f, m), n, lo, hi,
                                 np.random.default_rng(7), 200)
        err = 0.0
        for k in range(len(s_f)):
            # (session 37: the twin's entry computed once for both M: the same entries, seed 7, for each; the
            # twin's 400 integrations at 1e5 points were most of the test's 2.3 s cold)
            key = (float(s_f[k]), float(s_b[k]))
            if key not in twin:
                twin[key] = segment_ref(tf, key[0], key[1], 1.0 / f, points=100_000)
            C, alpha = twin[key]
            err = max(err, abs(got[k, 3] - alpha), float(np.abs(got[k, :3] - C).max()))
        errs[m] = err
    print(kind, f, errs)
    if kind == "linear":
        # Midpoint rule on piecewise-smooth integrands: error <= max|g''|/(24 M^2)
        # plus O(1/M^2) per kink. g'' grows with the self-attenuation (kappa^3,
        # kappa <= -ln(0.1)/f) and with the TF's slopes times the value span
        # of the segment (up to 10 units x 0.45 per unit here), so the constant
        # is checked as an order: four times the sub-segments cut the error at
        # least eightfold (second order), down to the float32 floor (4e-5),
        # and it stays below 1e-3 at M = 64.
        assert errs[64] < 1e-3
        assert errs[256] < max(errs[64] / 8, 4e-5)
    else:
        # A window TF: the table cuts each entry where its value crosses the window's ends (review66), so
        # alpha and colour are affine on every piece and integrated in closed form (the transmittance's mean
        # by 4-point Gauss-Legendre): no first-order term is left at any M. What remains is the twin's own
        # first-order error at 1e5 points (at most the jump in kappa times one of its steps) and float32
        # rounding (measured 2.3e-6 to 1.3e-5 at M = 64 and 256 alike; the 64 midpoint sub-segments before
        # gave about jump / M: 0.016 at f = 1, which this bound refuses).
        jump = -np.log1p(-0.7) / f
        for m, err in errs.items():
            assert err < 2 * jump / 100_000 + 1e-5, (m, err)


def test_equal_values_are_the_corrected_point_sample():
    # s_f = s_b = v: a homogeneous segment: alpha' = 1 - (1 - a)^(1/f), C = c alpha'.
    tf = LinearTF([[0, 0.2, 0.4, 0.6, 0.5], [1, 0.2, 0.4, 0.6, 0.5]])
    table = PreintegrationTable(tf, 0.0, 1.0, 17, 0.5)
    c, a = table.lookup(mi.Float(0.5), mi.Float(0.5))
    expected = 1 - 0.5**0.5
    assert abs(a[0] - expected) < 1e-6
    np.testing.assert_allclose(np.array(c).ravel(), [0.2, 0.4, 0.6], rtol=1e-5)


def _rmse(a, b):
    return float(np.sqrt(np.mean((a - b) ** 2)))


# slow tier (session 36): [layers.xml-kw1]; the default run keeps pre-integration at f=1 beating post-classification at
# f=8 against an f=64 reference in [iso.xml-kw0]
@pytest.mark.parametrize("scene, kw", [("iso.xml", {}), pytest.param("layers.xml", {}, marks=pytest.mark.slow)])
def test_preintegrated_at_f1_beats_post_at_f8(scene, kw):
    ref = render(load_scene(scene_path(scene), f="64", res="64", **kw))
    post8 = render(load_scene(scene_path(scene), f="8", res="64", **kw))
    pre1 = render(load_scene(scene_path(scene), f="1", res="64", order="preintegrated", **kw))
    print(scene, "post f=8", _rmse(post8, ref), "preintegrated f=1", _rmse(pre1, ref))
    assert _rmse(pre1, ref) < _rmse(post8, ref)


def _neighbour_correlation(err):
    e = err.mean(axis=-1)
    e = e - e.mean()
    num = (e[:, 1:] * e[:, :-1]).mean() + (e[1:, :] * e[:-1, :]).mean()
    return float(num / (2 * (e * e).mean() + 1e-30))


def test_jitter_turns_banding_into_noise():
    # Wood-grain banding is structured error: on a smooth volume sampled at
    # f = 1, neighbouring pixels err alike (error correlation near 1). Jitter
    # makes the error of one sample per pixel independent between pixels
    # (correlation near 0), and several samples per pixel average it out.
    # (session 35: the 16-spp images at 32^2, not 64^2, a quarter of the rays: the RMSEs there measured
    # 9.4e-6 jittered against 2.9e-5 plain, 9.1e-6 and 3.1e-5 at 64^2; the correlations keep 64^2, where the
    # plain error's is 0.78, 0.51 at 32^2)
    def img(jitter, spp, f=1.0, res="64"):
        s = load_scene(scene_path("absorb.xml"), res=res, spp=str(spp))
        s.integrator().set_options(jitter=jitter, samples_per_voxel=f, termination=0.0)
        return render(s, seed=1)

    ref = img(False, 1, 32.0)
    c_plain = _neighbour_correlation(img(False, 1) - ref)
    c_jit = _neighbour_correlation(img(True, 1) - ref)
    print("neighbour correlation of the error: plain", c_plain, "jitter", c_jit)
    assert c_plain > 0.5 and c_jit < 0.2
    ref16 = img(False, 16, 32.0, res="32")
    assert _rmse(img(True, 16, res="32"), ref16) < _rmse(img(False, 16, res="32"), ref16)


def test_preintegration_option_errors():
    with pytest.raises(OptionError, match="needs|integrates a transfer function"):
        RaycastOptions(order="preintegrated")
    with pytest.raises(OptionError, match="neither"):
        RaycastOptions(order="preintegrated", tf=WindowTF(0, 1), shading="phong")
    with pytest.raises(OptionError, match="'preintegration_table' must be 0 \\(auto\\) or an integer from 16 to 4096"):
        RaycastOptions(order="preintegrated", tf=WindowTF(0, 1), preintegration_table=8)
