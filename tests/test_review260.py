r"""review260: the replay's shadow rays walked once, their segments kept in Dr.Jit's local memory (issue 17, goal 3).

A user differentiates a scattering medium (physical mode, albedo > 0, a sun, the sky, lamps) in reverse mode. In the
replay each camera sample's shadow ray was walked twice: once for its transmittance T_l (the sample's colour), once
more to write each segment's corner shares :math:`\omega\,[v > 0]\,s\,\ell\,W_c` with :math:`\omega = -(w_c\cdot
\varpi\,p\,E_l)\,T_l`, known only at the first walk's end (review245, review252's "What is left (2)"). Now
(:data:`rcq.march.adjoint.SHADOW_KEPT`) the first walk keeps each segment's midpoint, length and value in a per-lane
local array (``dr.alloc_local``, :func:`~rcq.march.adjoint.kept_size` entries: the power of two past the most
segments of the grid's box at the shadow step, at most :data:`~rcq.march.adjoint.SHADOW_KEPT_SIZE`) and the adjoint
writes the
shares from those entries (:func:`rcq.march.adjoint.flush_kept`: no stepping, no lookup, no ``ray_intersect``); a ray
of more segments than K in some medium is walked again as before, on its lane alone. Measured (BENCHMARKS.md,
"review260"; ``benchmarks/review260_grad.py --res 64``, alternated, load 2 to 3): on the blob under a sun the replay's
kernel 33 -> 30 ms (paired median 0.917), sigma_t.data's gradient / forward render 3.13 -> 2.98; 0.93 to 0.96 of the
two walks' time on review245's cases, 0.94 at 128^3.

**Why the results are the same terms.** Each entry holds the walk's own midpoint t (``0.5 (s + e)``), length
``e - s`` and value v (``lookup.eval``, :meth:`~rcq.volume.lookup.DataLookup.cell`'s bits); the flush forms p = a +
b t with the walk's a, b and the cell's base and fractions by the lookup's own ``_cell``, the same operations on the
same floats: every term :math:`t_i` is the second walk's, bit for bit (:meth:`ShadowShares.write` for both). Only the
order of the sums may change: lanes of one packet whose segment counts differ (pieces of a shape or of several media,
an overflowing lane walked after the others' flush) and Dr.Jit's per-thread copies (which packet a thread takes).

**The bound.** Per voxel v both paths sum the same :math:`m_v` terms in some order (the packet scatter's per-thread
copies, :func:`~rcq.march.adjoint.corner_sums`, the padding's fold: a tree of additions, with zeros, which are
exact); each order's float sum is within :math:`(m_v - 1)\,\varepsilon\,S_v` of the exact sum (first order, each
partial sum's rounding at most :math:`\varepsilon` times the magnitudes so far; :math:`\varepsilon = 2^{-24}`,
:math:`S_v = \sum|t_i|`). So :math:`|g_{kept} - g_{two}| \le 2\,m_v\,\varepsilon\,S_v` (the factor rounded up
from :math:`m_v - 1`), :math:`S_v` and :math:`m_v` measured by the explicit path's own magnitudes and counts
(``ShadowShares.term_magnitude``, as test_review245 does). On one thread, where the box walk's lanes step together
(their counts equal: the same order of scatters as the second walk's), the whole gradient is the same bits.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import rcq.march.adjoint as adjoint_module
import rcq.march.scatter as scatter_module
from tests.test_review181 import KEY, _backward, _grids, _rays
from tests.test_review188 import TOL, _twin_directional
from tests.test_review188 import _scene as _media_scene
from tests.test_review245 import MED, TURNED, _blob, _camera_detached, _gradient

EPS = 2.0**-24

pytestmark = [pytest.mark.filterwarnings("ignore:the medium's scale"),
              pytest.mark.filterwarnings("ignore:albedo 0.6 and an environment emitter"),
              pytest.mark.filterwarnings("ignore:the 6x5x4-voxel medium")]


def _lamp_blob(kind):
    """test_review245's blob (sun off) lit by a point light at (1.5, 2.5, 1) (finite t_max) or by an ``area`` emitter
    on a 1.4 x 1.4 rectangle above it (a point drawn per march sample, shadow rays up to it)."""
    scene = _blob(sun=False)
    d = {"type": "scene", "integrator": {"type": "raycast", "env_samples": 0}, "object": scene.shapes()[0],
         "sensor": scene.sensors()[0]}
    if kind == "point":
        d["lamp"] = {"type": "point", "position": [1.5, 2.5, 1.0], "intensity": {"type": "rgb", "value": [6, 5, 4]}}
    else:
        d["lamp"] = {"type": "rectangle", "to_world": mi.ScalarTransform4f().translate([0, 2.5, 0])
                     .rotate([1, 0, 0], 90.0).scale(0.7),
                     "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [5, 4, 3]}}}
    return mi.load_dict(d)


CASES = {"sun": lambda: (_blob(), None), "sky": lambda: (_blob(sun=False, env=True), None),
         "sun and sky in a sphere": lambda: (_blob(env=True, shape="sphere"), None),
         "turned grid": lambda: (_blob(place=TURNED), None),
         "point light": lambda: (_lamp_blob("point"), None), "area light": lambda: (_lamp_blob("area"), None),
         "two media": lambda: (_media_scene(), _rays())}


def _shadow_gradient(case, which="A"):
    """The data gradient of ``case`` (flat, float64): through mi.render, or review188's two media by
    ``VolumeRenderer.backward`` of medium ``which``'s data (40 rays)."""
    scene, rays = CASES[case]()
    if rays is None:
        return _gradient(scene, [MED + "sigma_t.data"])[0]
    key = KEY[which]
    return _backward(scene, [key], *rays)[key]


def _order_bound(case, monkeypatch):
    """Per voxel 2 m_v eps S_v (the module docstring), from the explicit path's magnitudes and counts."""
    out = {}
    for mode in ("abs", "count"):
        monkeypatch.setattr(adjoint_module.ShadowShares, "term_magnitude", mode)
        out[mode] = _shadow_gradient(case)
    monkeypatch.setattr(adjoint_module.ShadowShares, "term_magnitude", None)
    S, m = out["abs"], out["count"]
    assert np.all(S >= 0.0) and np.all(m == np.round(m))
    return 2.0 * m * EPS * S, m


def _flushes(monkeypatch):
    """A list whose first entry counts the traced flushes of kept segments (the kept path taken)."""
    calls = [0]
    real = adjoint_module._flush_one

    def flush(*args):
        calls[0] += 1
        return real(*args)

    monkeypatch.setattr(adjoint_module, "_flush_one", flush)
    return calls


#: review269: (bound, m, two walks, the kept path's flushes in them) per case, made once in a worker (the
#: camera's depths detached: deterministic, no random input); the tests below took the same three gradients each
_BOUND_TWO: dict = {}
#: K as shipped: the bound's magnitudes and counts are made with it whatever K a test sets (review320)
_K_SHIPPED = adjoint_module.SHADOW_KEPT_SIZE


def _kept_and_two_walks(case, monkeypatch):
    """(kept, two walks, bound, m): the shadow adjoint alone (camera depths detached) with the switch on (the kept
    path traced: its flushes counted) and off (none); the bound and the two walks' gradient made once per case in
    a process. (review320: once per case, not per case and K: the two walks do not read K, and S_v and m_v are sums
    of the same terms t_i whichever K the kept path had, every term the second walk's bits (the module docstring),
    in another order: within m_v eps of the exact sums either way, which the bound's factor rounded up from m_v - 1
    covers; so they are made with K as shipped, two kernels fewer per case for K = 4, the two media's replay
    kernels among them.)"""
    _camera_detached(monkeypatch)
    calls = _flushes(monkeypatch)
    kept = _shadow_gradient(case)
    assert calls[0] > 0
    key = case
    if key not in _BOUND_TWO:
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(adjoint_module, "SHADOW_KEPT_SIZE", _K_SHIPPED)
            bound, m = _order_bound(case, mp)
            mp.setattr(adjoint_module, "SHADOW_KEPT", False)
            calls[0] = 0
            two = _shadow_gradient(case)
        _BOUND_TWO[key] = (bound, m, two, calls[0])
    bound, m, two, two_calls = (np.copy(v) if isinstance(v, np.ndarray) else v for v in _BOUND_TWO[key])
    assert two_calls == 0
    return kept, two, bound, m


# slow tier (session 34): [two media-*] (10.7 s cold: the two media's bound, three replays of review188's scene) and
# [*-4] but the sun's; the default run keeps the two media's kept path against the float64 twin (and a kept entry
# dropped failing it) in test_two_scattering_media_match_the_float64_twin[A-None] below, and K = 4's overflow path
# within the bound in [sun-4] and test_rays_past_k_are_walked_again_and_k_covers_the_blob[sun]; and [sky-None] and
# [turned grid-None]: the kept path against the second walks there, bit for bit on one thread, in
# test_on_one_thread_the_box_walk_gives_the_same_bits[sky] and [turned grid]
_KEPT_PARAMS = [pytest.param(case, size, id=f"{case}-{size}",
                             marks=pytest.mark.slow if case in ("two media", "sky", "turned grid")
                             or (size == 4 and case != "sun") else ())
                for size in (None, 4) for case in CASES]


@pytest.mark.xdist_group("test_review260_bound_two")  # (review269: one worker, _BOUND_TWO)
@pytest.mark.parametrize("case,size", _KEPT_PARAMS)
def test_the_kept_segments_give_the_second_walks_shares_within_their_order(case, size, monkeypatch):
    """The shadow adjoint alone: per voxel |g_kept - g_two| <= 2 m_v eps S_v (the module docstring), on every voxel,
    the gradient not all zero; a sun, the sky (the environment's directions), both in a sphere (the shape's walk,
    pieces), a turned and unevenly scaled grid (the to-local frame), a point light (t_max finite), an area light (a
    point per sample), two media (the media's walk: a medium's entries per medium); K as shipped and K = 4 (rays of
    more segments walked again: the overflow path, test below). Measured: max |diff| / bound 0 to 0.03 (printed; 0 to
    0.045 in review320's run, the bound made with K as shipped for K = 4 too)."""
    if size is not None:
        monkeypatch.setattr(adjoint_module, "SHADOW_KEPT_SIZE", size)
    kept, two, bound, m = _kept_and_two_walks(case, monkeypatch)
    diff = np.abs(kept - two)
    print(f"{case}, K {adjoint_module.SHADOW_KEPT_SIZE}: max |g| {np.max(np.abs(two)):.3g}, max |diff| "
          f"{np.max(diff):.3g}, max diff / bound {np.max(diff / np.maximum(bound, 1e-300)):.3g}, voxels differing "
          f"{int(np.sum(diff > 0))} of {diff.size}, terms per voxel up to {np.max(m):.0f}")
    assert np.max(np.abs(two)) > 0.0
    assert np.all(diff <= bound)


# slow tier (session 34): [two media] (the two media's bound and replays); the default run keeps the overflow lanes
# found and carried in [sun], the two media's kept path in test_two_scattering_media_match_the_float64_twin[A-None]
@pytest.mark.xdist_group("test_review260_bound_two")
@pytest.mark.parametrize("case", ["sun", pytest.param("two media", marks=pytest.mark.slow)])
def test_rays_past_k_are_walked_again_and_k_covers_the_blob(case, monkeypatch):
    """With K = 4 some shadow rays have more segments than K: with their second walk left out (``flush_kept`` saying
    no lane needs it) the gradient leaves the bound above, so the overflow lanes exist and the fallback carries them
    (the test above: within the bound with it). With ``kept_size``'s K (the cap 128: 64 for the 8^3 blob, whose cube's
    diagonal 2 sqrt(3) is 28 shadow steps of 1/8, plus 8) the same omission changes nothing under a sun: no ray of it
    passes K."""
    monkeypatch.setattr(adjoint_module, "SHADOW_KEPT_SIZE", 4)
    kept, two, bound, _ = _kept_and_two_walks(case, monkeypatch)
    assert np.all(np.abs(kept - two) <= bound)
    real = adjoint_module.flush_kept

    def never_again(kept, weight):
        return real(kept, weight) & False

    monkeypatch.setattr(adjoint_module, "flush_kept", never_again)
    lost = _shadow_gradient(case)
    excess = np.max(np.abs(lost - two) / np.maximum(bound, 1e-300))
    print(f"{case}, K 4 without the second walk: max diff / bound {excess:.3g}")
    assert excess > 1.0
    if case == "sun":
        monkeypatch.setattr(adjoint_module, "SHADOW_KEPT_SIZE", 128)
        sizes = []
        real_size = adjoint_module.kept_size

        def size(grid, dt):
            sizes.append(real_size(grid, dt))
            return sizes[-1]

        monkeypatch.setattr(adjoint_module, "kept_size", size)
        assert np.all(np.abs(_shadow_gradient(case) - two) <= bound)
        assert sizes and set(sizes) == {64}


def _drop_third(monkeypatch):
    """Planted: every ray's third kept segment overwritten by its fourth (the count held back once)."""
    real = adjoint_module.keep_segment

    def dropped(kept, mid, length, v):
        kept = real(kept, mid, length, v)
        kept.count = dr.select(kept.count == 3, mi.UInt32(2), kept.count)
        return kept

    monkeypatch.setattr(adjoint_module, "keep_segment", dropped)


def _swap_rays(monkeypatch):
    """Planted: each sample's two shadow rays (the sun's, the sky's one direction) flushed with each other's weight,
    T_l of the wrong ray (a lane's neighbour cannot be read inside the march's loop: this is the slip the code can
    make, the kept sets of one sample mixed up)."""
    real = scatter_module._shadow_adjoint
    pending = []

    def swapped(shadow, x, w, t_max, weight, kept):
        pending.append((shadow, x, w, t_max, weight, kept))
        if len(pending) == 2:
            (s1, x1, w1, t1, g1, k1), (s2, x2, w2, t2, g2, k2) = pending
            pending.clear()
            real(s1, x1, w1, t1, g2, k1)
            real(s2, x2, w2, t2, g1, k2)

    monkeypatch.setattr(scatter_module, "_shadow_adjoint", swapped)


# slow tier (session 34): [a kept entry dropped-two media]; the default run keeps that planted fault on the two media
# in test_two_scattering_media_match_the_float64_twin[A-None] (its third entry dropped: off the twin by more than
# 2e-4), and on the bound in [a kept entry dropped-sun]
@pytest.mark.xdist_group("test_review260_bound_two")
@pytest.mark.parametrize("planted,case", [("a kept entry dropped", "sun"),
                                          pytest.param("a kept entry dropped", "two media", marks=pytest.mark.slow),
                                          ("T_l of the other ray", "sun and sky in a sphere")])
def test_a_planted_error_breaks_the_bound(planted, case, monkeypatch):
    """The bound above sees an error in the kept path: a ray's third entry dropped (overwritten by its fourth), or a
    sample's two shadow rays flushed with each other's weight; some voxel's |g_kept - g_two| exceeds it."""
    _, two, bound, _ = _kept_and_two_walks(case, monkeypatch)
    (_drop_third if planted == "a kept entry dropped" else _swap_rays)(monkeypatch)
    wrong = _shadow_gradient(case)
    excess = np.max(np.abs(wrong - two) / np.maximum(bound, 1e-300))
    print(f"{case}, {planted}: max diff / bound {excess:.3g}")
    assert excess > 1.0


@pytest.mark.parametrize("case", ["sun", "sky", "turned grid"])
def test_on_one_thread_the_box_walk_gives_the_same_bits(case, monkeypatch):
    """On one thread (one copy of the packed array, the packets in order) and the grid's box (the lanes of a packet
    step together: the entries flushed in the order the second walk wrote them), the whole gradient (camera samples,
    colour walks, the albedo's and the data's) with the switch on is the switch off's bit for bit."""
    keys = [MED + "albedo.value.value", MED + "sigma_t.data"]
    threads = dr.thread_count()
    dr.set_thread_count(1)
    try:
        calls = _flushes(monkeypatch)
        kept = _gradient(CASES[case]()[0], keys)
        assert calls[0] > 0
        monkeypatch.setattr(adjoint_module, "SHADOW_KEPT", False)
        two = _gradient(CASES[case]()[0], keys)
    finally:
        dr.set_thread_count(threads)
    for a, b in zip(kept, two, strict=True):
        assert np.max(np.abs(b)) > 0.0
        assert np.array_equal(a, b)


# slow: [*-3] (review320: each another build of the two media's replay kernel, 8-10 CPU s cold); K = 3's overflow
# lanes are checked in the default run by test_rays_past_k_are_walked_again_and_k_covers_the_blob[two media] and
# test_the_kept_segments_give_the_second_walks_shares_within_their_order[two media-4] (within rounding of the two
# walks' gradient), the kept path against the twin by [A-None], [B-None] here and test_review245's twin test
# slow tier (session 34): [B-None] too (6.4 s cold); the default run keeps the kept path of review188's two media (its
# second medium's entries walked in the same media's walk) against the twin, and its planted drop, in [A-None]
@pytest.mark.parametrize("size", [None, pytest.param(3, marks=pytest.mark.slow)])
@pytest.mark.parametrize("which", ["A", pytest.param("B", marks=pytest.mark.slow)])
def test_two_scattering_media_match_the_float64_twin(which, size, monkeypatch):
    """review188's two media (A, B, A along x; the media's shadow walk, a kept array per medium): each medium's
    sigma_t.data gradient along a random direction, the kept path taken (K as shipped, and K = 3: most rays walked
    again), is within review188's 2e-4 of the float64 twin's central difference (its derivation in
    tests/test_review188.py; the twin shares no kernel code); with every ray's third entry dropped it is more than
    2e-4 off (K as shipped)."""
    if size is not None:
        monkeypatch.setattr(adjoint_module, "SHADOW_KEPT_SIZE", size)
    scene = _media_scene()
    o, d, dL = _rays()
    key = KEY[which]
    calls = _flushes(monkeypatch)
    g = _backward(scene, [key], o, d, dL)[key]
    assert calls[0] > 0
    t = np.random.default_rng(17 if which == "A" else 18).uniform(-1.0, 1.0, _grids(scene)[which].data.shape)
    fd = _twin_directional(scene, o, d, dL, which, t)
    rev = float(np.sum(g.reshape(t.shape) * t))
    print(f"{which}, K {adjoint_module.SHADOW_KEPT_SIZE}: fd {fd:.6g}, reverse {rev:.6g} "
          f"({abs(rev - fd) / abs(fd):.3g})")
    assert abs(fd) > 0.05
    assert abs(rev - fd) <= TOL * abs(fd)
    if size is None:
        _drop_third(monkeypatch)
        wrong = float(np.sum(_backward(scene, [key], o, d, dL)[key].reshape(t.shape) * t))
        print(f"  an entry dropped: {wrong:.6g} ({abs(wrong - fd) / abs(fd):.3g})")
        assert abs(wrong - fd) > TOL * abs(fd)
