r"""review284: the single-scattering replay's shadow flush with less work an entry (issue 17, goal 3).

A user differentiates a scattering medium (physical mode, albedo > 0, a sun or the sky) in reverse mode. The replay
keeps each shadow segment of a camera sample in local memory (review260, review273: the cell's base and fractions,
the length, the value) and, once the ray's transmittance is known, writes each entry's eight corner shares
:math:`g_c = gv\,W_c`, :math:`gv = \omega\,[v > 0]\,s\,\ell` (:meth:`rcq.march.adjoint.ShadowShares.write`); that
flush loop, not its scatter-adds' memory traffic, kept the gradient over 3 forward renders (BENCHMARKS.md, "review273":
without it 2.0 to 3.0; idle at 60e8d90, "Session 29": 3.11-3.37 under a sun, 3.03-3.42 under a sky). Two switches
take work out of each entry (BENCHMARKS.md, "review284", for the figures):

* :data:`rcq.march.adjoint.SHADOW_KEPT_MASKED`: where the walk's scale is not attached the value serves only
  :math:`[v > 0]`, so the entry keeps :math:`\ell\,[v > 0]` for the length and no value (two local arrays, not
  three; one select less in the flush). Where v > 0, gv is weight s l, the switch off's bits; elsewhere gv is 0
  either way (written by neither: ``gv != 0``). The same terms flushed in the same order: on one thread (one copy of
  the packed array, the packets in order) the whole gradient is the switch off's bit for bit.
* :data:`rcq.march.adjoint.SHADOW_FOLDED_TERMS` (tried; shipped off): the eight terms as :math:`(w_x w_y)(gv\,w_z)`
  (14 multiplications) in place of :math:`gv\,((w_x w_y) w_z)` (20: the corner weights, then gv times each).

Neither is a measurable speed on the loaded 2-core box: after LLVM's -O3 the flush loop is 226 x86 instructions a
packet iteration with the masked entries as without (220 with the folded terms), some 130 of them the packet
scatter's 16 lanes; the masked entries stay on for their memory (20 bytes an entry, not 24) at no cost.

**The bound of the folded terms.** Both forms are the same product of four floats (gv, w_x, w_y, w_z: each w the
fraction f or 1 - f, the same rounded float in both) with three roundings, so each is within :math:`\gamma_3 \le
3.0000001\,\varepsilon` of the exact product (:math:`\varepsilon = 2^{-24}`) and they differ by at most
:math:`6.0000002\,\varepsilon\,|t_i|`. On one thread the terms are added in the same order and tree in both (the
packet scatter's sums, :func:`~rcq.march.adjoint.corner_sums`, the padding's fold); a float sum of :math:`m_v` terms
is within :math:`(m_v - 1)\,\varepsilon\,S_v` of the exact sum of its own terms (first order; :math:`S_v = \sum|t_i|`).
So per voxel

.. math::

    |g_{on} - g_{off}| \le 6.0000002\,\varepsilon\,S_v + 2 (m_v - 1)\,\varepsilon\,S_v \le (2 m_v + 5)\,\varepsilon\,S_v
        ,

:math:`S_v` and :math:`m_v` measured by the flush itself (``ShadowShares.term_magnitude``: each term's magnitude, or
1 per corner, summed the same way; within :math:`m_v\varepsilon` of themselves, which the rounded-up factor
covers), on the shadow adjoint alone (the camera samples' depths detached in both: their terms are the same bits and
would only add to :math:`S_v`). Planted: the two z-halves' factors swapped (each term at the other z-corner) or
one corner's term dropped break it by orders of magnitude.

The float64 twin's central differences (review188's two media, test_review260's check) hold with both on, and the
attached scale (whose share needs v itself) keeps the value (the entries of review273).
"""

from __future__ import annotations

import drjit as dr
import numpy as np
import pytest

import rcq.march.adjoint as adjoint_module
from tests.test_review245 import MED, _blob, _camera_detached, _gradient
from tests.test_review245 import test_an_attached_scale_has_the_ad_paths_gradient as _scale_245
from tests.test_review260 import CASES, _shadow_gradient
from tests.test_review260 import test_two_scattering_media_match_the_float64_twin as _twin_260

EPS = 2.0**-24
_FOLDED = adjoint_module.folded_terms  # (the shipped terms, for a planted variant of them)

pytestmark = [pytest.mark.filterwarnings("ignore:the medium's scale"),
              pytest.mark.filterwarnings("ignore:albedo 0.6 and an environment emitter"),
              pytest.mark.filterwarnings("ignore:the 6x5x4-voxel medium"),
              pytest.mark.filterwarnings("ignore:raycast draws media only")]


def _layouts(monkeypatch):
    """A list of each traced flush's ``(frame.cells, frame.masked)`` (which layout of entries the kept path took)."""
    seen = []
    real = adjoint_module._flush_one

    def flush(kept, weight, active):
        seen.append((kept.frame.cells, kept.frame.masked))
        return real(kept, weight, active)

    monkeypatch.setattr(adjoint_module, "_flush_one", flush)
    return seen


def _one_thread(fn):
    threads = dr.thread_count()
    dr.set_thread_count(1)
    try:
        return fn()
    finally:
        dr.set_thread_count(threads)


def _holes():
    """test_review245's blob under a sun and the sky with hard values: the voxels of x < 0 exactly 0 (x < -1/2:
    -0.3) and every third voxel of the rest's lowest z-layer -0.3, so that many shadow segments read v = 0 or v < 0
    ([v >= 0] = 0 for these, review289: the select of :data:`~rcq.march.adjoint.SHADOW_KEPT_MASKED`) and the cells
    straddling them positive values."""
    import mitsuba as mi

    scene = _blob(env=True)
    params = mi.traverse(scene)
    key = MED + "sigma_t.data"
    data = np.array(params[key], dtype=np.float32)
    n = data.shape[2]
    data[:, :, : n // 2] = 0.0
    # (review289: [v >= 0] since, the derivative from above at 0: the select matters where v < 0, so a slab of them)
    data[:, :, : n // 4] = -0.3
    low = data[0, :, n // 2:]
    low.reshape(-1)[::3] = -0.3
    params[key] = mi.TensorXf(data)
    params.update()
    return scene, None


@pytest.fixture
def holes(monkeypatch):
    """The case ``holes`` (:func:`_holes`) among test_review260's."""
    monkeypatch.setitem(CASES, "holes", _holes)
    return "holes"


def test_the_switches_ship_as_measured():
    """The masked entries on (the same bits, a sixth less local memory), the folded terms off (tried: no measurable
    gain for other bits; BENCHMARKS.md, "review284"), on review260's and review273's kept cells."""
    assert adjoint_module.SHADOW_KEPT_MASKED and not adjoint_module.SHADOW_FOLDED_TERMS
    assert adjoint_module.SHADOW_KEPT and adjoint_module.SHADOW_KEPT_CELLS


# slow tier (session 34): [two media] (2.5 s cold); the default run keeps the masked entries on review188's two media
# in test_two_media_match_the_float64_twin_with_both_switches (against the float64 twin), the same bits in the seven
# other cases here
@pytest.mark.parametrize("case", [*[pytest.param(c, marks=pytest.mark.slow) if c == "two media" else c for c in CASES],
                                  "holes"])
def test_on_one_thread_the_masked_entries_give_the_same_bits(case, monkeypatch, holes):
    """The data gradient (camera samples and shadow walks) with l [v > 0] kept for the value is the switch off's bit
    for bit on one thread (the folded terms off in both: their own rounding is the next test's): the grid's box
    under a sun and the sky, both in a sphere (a shape's pieces), a turned and unevenly scaled grid, a point light, an
    area light, review188's two media (an array per medium), the blob with zero and negative voxels (``holes``); each
    run checked to have taken its layout."""
    monkeypatch.setattr(adjoint_module, "SHADOW_FOLDED_TERMS", False)
    seen = _layouts(monkeypatch)
    out = []
    for on in (True, False):
        monkeypatch.setattr(adjoint_module, "SHADOW_KEPT_MASKED", on)
        seen.clear()
        out.append(_one_thread(lambda: _shadow_gradient(case)))
        assert seen and set(seen) == {(True, on)}
    assert np.max(np.abs(out[1])) > 0.0
    assert np.array_equal(out[0], out[1])


def _unmasked(monkeypatch):
    """Planted: the masked entries keep the length without [v > 0] (the select left out)."""
    import mitsuba as mi

    real = adjoint_module.keep_segment

    def keep(kept, mid, length, v):
        frame = kept.frame
        if not frame.masked:
            return real(kept, mid, length, v)
        at, room = dr.minimum(kept.count, frame.size - 1), kept.count < frame.size
        base, w = frame.shares.rows._cell(frame.a + frame.b * mid)
        kept.entries[0].write(mi.Vector4f(w[0], w[1], w[2], length), at, room)
        kept.entries[2].write(base, at, room)
        kept.count = kept.count + 1
        return kept

    monkeypatch.setattr(adjoint_module, "keep_segment", keep)


def test_the_select_left_out_breaks_the_bits_where_values_are_not_positive(monkeypatch, holes):
    """With the planted slip (:func:`_unmasked`) the ``holes`` blob's gradient is not the switch off's (its shares
    at v <= 0 written), by more than a rounding: the test above sees the select (on the plain blob, every v > 0, it
    could not)."""
    monkeypatch.setattr(adjoint_module, "SHADOW_FOLDED_TERMS", False)
    monkeypatch.setattr(adjoint_module, "SHADOW_KEPT_MASKED", False)
    off = _one_thread(lambda: _shadow_gradient(holes))
    monkeypatch.setattr(adjoint_module, "SHADOW_KEPT_MASKED", True)
    _unmasked(monkeypatch)
    wrong = _one_thread(lambda: _shadow_gradient(holes))
    rel = np.max(np.abs(wrong - off)) / np.max(np.abs(off))
    print(f"the select left out: max |diff| / max |g| {rel:.3g}")
    assert rel > 1e-3


def test_the_albedo_and_data_gradients_are_the_same_bits_masked(monkeypatch):
    """Under a sun, the albedo's and the data's gradients through mi.render together: the same bits both ways."""
    monkeypatch.setattr(adjoint_module, "SHADOW_FOLDED_TERMS", False)
    keys = [MED + "albedo.value.value", MED + "sigma_t.data"]
    out = []
    for on in (True, False):
        monkeypatch.setattr(adjoint_module, "SHADOW_KEPT_MASKED", on)
        out.append(_one_thread(lambda: _gradient(CASES["sun"]()[0], keys)))
    for a, b in zip(*out, strict=True):
        assert np.max(np.abs(b)) > 0.0
        assert np.array_equal(a, b)


def test_an_attached_scale_keeps_the_value(monkeypatch):
    """test_review245's attached scale (its share weight max(v, 0) l needs v, not l [v > 0]): the flush takes the
    entries with the value (masked False) and the scale's and the data's gradients are AD's (review245's check)."""
    seen = _layouts(monkeypatch)
    _scale_245(monkeypatch)
    assert seen and (True, False) in seen and (True, True) not in seen


def _folded_pair(case, monkeypatch):
    """(on, off, bound): the shadow adjoint alone (camera depths detached) on one thread with the folded terms on and
    off, and the bound (2 m_v + 5) eps S_v of the module docstring."""
    _camera_detached(monkeypatch)
    out = {}
    for on in (True, False):
        monkeypatch.setattr(adjoint_module, "SHADOW_FOLDED_TERMS", on)
        out[on] = _one_thread(lambda: _shadow_gradient(case))
    mags = {}
    for mode in ("abs", "count"):
        monkeypatch.setattr(adjoint_module.ShadowShares, "term_magnitude", mode)
        mags[mode] = _one_thread(lambda: _shadow_gradient(case))
    monkeypatch.setattr(adjoint_module.ShadowShares, "term_magnitude", None)
    S, m = mags["abs"], mags["count"]
    assert np.all(S >= 0.0) and np.all(m == np.round(m)) and np.max(m) > 1
    return out[True], out[False], (2.0 * m + 5.0) * EPS * S


_PAIRS = {}


# slow tier (session 34): [two media] (3.8 s cold); the default run keeps the folded terms on review188's two media in
# test_two_media_match_the_float64_twin_with_both_switches (against the float64 twin), their bound in the five
# other cases here
@pytest.mark.parametrize("case", ["sun", "sky", "sun and sky in a sphere", "turned grid",
                                  pytest.param("two media", marks=pytest.mark.slow), "holes"])
def test_the_folded_terms_are_within_their_rounding(case, monkeypatch, holes):
    """Per voxel |g_on - g_off| <= (2 m_v + 5) eps S_v (the module docstring) on every voxel, the gradient not all
    zero (max |diff| / bound printed)."""
    on, off, bound = _folded_pair(case, monkeypatch)
    _PAIRS[case] = (off, bound)
    diff = np.abs(on - off)
    print(f"{case}: max |g| {np.max(np.abs(off)):.3g}, max |diff| {np.max(diff):.3g}, max diff / bound "
          f"{np.max(diff / np.maximum(bound, 1e-300)):.3g}, voxels differing {int(np.sum(diff > 0))} of {diff.size}")
    assert np.max(np.abs(off)) > 0.0
    assert np.all(diff <= bound)


def _swapped_z(gv, w):
    """Planted: the folded terms with the z-halves' factors swapped (gv f_z for the lower corners)."""
    fx, fy, fz = w
    gx, gy, gz = 1.0 - fx, 1.0 - fy, 1.0 - fz
    lo, hi = gv * fz, gv * gz
    xy = (gx * gy, fx * gy, gx * fy, fx * fy)
    return tuple(q * lo for q in xy) + tuple(q * hi for q in xy)


def _dropped_corner(gv, w):
    """Planted: the folded terms with the last corner's dropped."""
    t = _FOLDED(gv, w)
    return (*t[:7], t[7] * 0.0)


# slow tier (session 36): [sun-a corner dropped] and [sky-z-halves swapped] (0.1 to 0.2 s cold each); the default
# run keeps each planted error and each case once, in [sun-z-halves swapped] and [sky-a corner dropped]
@pytest.mark.parametrize("case,planted", [
    pytest.param(c, p, id=f"{c}-{p}", marks=() if (c == "sun") == (p == "z-halves swapped") else pytest.mark.slow)
    for c in ("sun", "sky") for p in ("z-halves swapped", "a corner dropped")])
def test_a_planted_error_breaks_the_folded_bound(planted, case, monkeypatch):
    """The bound above sees an error in the folded terms: the z-halves' factors swapped, or a corner's term dropped;
    some voxel's |g_on - g_off| exceeds it."""
    if case not in _PAIRS:
        _, off, bound = _folded_pair(case, monkeypatch)
        _PAIRS[case] = (off, bound)
    off, bound = _PAIRS[case]
    _camera_detached(monkeypatch)
    monkeypatch.setattr(adjoint_module, "SHADOW_FOLDED_TERMS", True)
    planted_terms = _swapped_z if planted == "z-halves swapped" else _dropped_corner
    monkeypatch.setattr(adjoint_module, "folded_terms", planted_terms)
    wrong = _one_thread(lambda: _shadow_gradient(case))
    excess = np.max(np.abs(wrong - off) / np.maximum(bound, 1e-300))
    print(f"{case}, {planted}: max diff / bound {excess:.3g}")
    assert excess > 1.0


def test_two_media_match_the_float64_twin_with_both_switches(monkeypatch):
    """review188's two media against the float64 twin's central difference (test_review260's check, review188's 2e-4;
    the twin shares no kernel code), with the masked entries and the folded terms taken."""
    monkeypatch.setattr(adjoint_module, "SHADOW_KEPT_MASKED", True)
    monkeypatch.setattr(adjoint_module, "SHADOW_FOLDED_TERMS", True)
    seen = _layouts(monkeypatch)
    _twin_260("A", None, monkeypatch)
    assert seen and set(seen) == {(True, True)}
