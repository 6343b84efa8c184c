"""review110: what `rcq compare` and `rcq render` pay besides their renders, cut without changing a result.

(1) `rcq compare`'s check of volpath's ray offsets (:func:`rcq.analysis.offsets.offset_optical_depth`) integrated
each segment by a Python loop over its 512 midpoint steps, one grid lookup a step (1.0 s of `rcq compare absorb
--quick` under load, review106). The steps are now looked up in chunks of 16 Ki points and the trilinear twin
reads its corners through one flat index; the same points, the same lookups and the same sum order, so the
same bits (the bundled scenes' arrays equal to main's: BENCHMARKS.md, "review110"). The null-collision estimate
(:func:`rcq.analysis.collisions.null_collisions_in`) takes the same chunks.

Timings are in BENCHMARKS.md ("review110"), not here.
"""

from __future__ import annotations

import mitsuba as mi
import numpy as np
import pytest

from rcq.analysis import collisions, offsets
from rcq.volume.grid import find_grid, trilinear_ref

T = mi.ScalarTransform4f
EPS = np.finfo(np.float64).eps / 2  # the unit roundoff u of float64


def _data(shape=(6, 5, 7), seed=3):
    rng = np.random.default_rng(seed)
    return (0.2 + rng.uniform(size=shape)).astype(np.float32)


def _grid(data, scale=3.0):
    """A grid on the box [-1, 1]^3 (to_world = translate(-1) scale(2): every coordinate of the world -> unit
    cube map a power of two, so the twin's map below is exact and the same as rcq's), in a cube of half-size 1."""
    sc = mi.load_dict({
        "type": "scene",
        "cube": {"type": "cube", "bsdf": {"type": "null"},
                 "interior": {"type": "heterogeneous", "albedo": 0.0, "scale": scale,
                              "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(data[..., None]),
                                          "to_world": T().translate([-1, -1, -1]).scale(2)}}}})
    return find_grid(sc)


def _twin_sigma(data, scale, p):
    """The medium's sigma_t * scale at world points p (N, 3), written here from the gridvolume convention alone:
    u = (p + 1) / 2 on [0, 1]^3, 0 outside the box (its faces inside), voxel centres at (i + 0.5) / n, clamped at
    the border, and the trilinear interpolant as three nested lerps (x, then y, then z), not a sum of 8 weighted
    corners."""
    Z, Y, X = data.shape
    d = data.astype(np.float64)
    out = np.zeros(p.shape[0])
    for r in range(p.shape[0]):
        if np.any(p[r] < -1.0) or np.any(p[r] > 1.0):
            continue
        u = (p[r] + 1.0) * 0.5
        i, f = [], []
        for axis, n in enumerate((X, Y, Z)):
            g = min(max(u[axis] * n - 0.5, 0.0), n - 1.0)
            i0 = min(int(np.floor(g)), max(n - 2, 0))
            i.append((i0, min(i0 + 1, n - 1)))
            f.append(g - i0)

        def lerp(a, b, t):
            return a + t * (b - a)

        c = [[lerp(d[i[2][z], i[1][y], i[0][0]], d[i[2][z], i[1][y], i[0][1]], f[0]) for y in (0, 1)] for z in (0, 1)]
        v = lerp(lerp(c[0][0], c[0][1], f[1]), lerp(c[1][0], c[1][1], f[1]), f[2])
        out[r] = max(v, 0.0) * scale
    return out


def _twin_tau(data, scale, a, b, steps):
    """The loop as it was before review110 (offsets._tau_segment): tau += sigma(a + (b - a) * ((k + 0.5) / steps))
    for k = 0 .. steps - 1, times |b - a| / steps; with the twin's own lookup."""
    tau = np.zeros(a.shape[0])
    for k in range(steps):
        tau += _twin_sigma(data, scale, a + (b - a) * ((k + 0.5) / steps))
    return tau * np.linalg.norm(b - a, axis=1) / steps


def _bound(data, scale, a, b, steps):
    r"""|tau - tau_twin| allowed, per segment. Both sum the same steps' points (the same formula, the same
    bits), so they differ only in the lookup's arithmetic and its sum. A lookup: the unit-cube coordinate is exact
    in both (powers of two), g = u n - 0.5 and f = g - i0 the same ops; rcq's sum of 8 weighted corners
    :math:`\sum_c w_c v_c` (weights of 3 factors: (1 - f) one rounding, two products; then the product with v and
    7 additions) is within 11 u V of the exact interpolant (V = the grid's largest value, the weights summing to
    1); the lerps (3 levels, 3 roundings each: b - a, t (b - a), a + ...) within 9 u V; so the two within 20 u V
    a step, times the scale. The sums of S steps each (sequential) add at most (S - 1) u sum|sigma| <= S^2 u V
    scale each. Then the factor |b - a| / S (2 roundings on a value <= L V scale): in all
    :math:`|\Delta| \le L\,V\,\mathrm{scale}\,u\,(20 + 2S + 4)`, with L = |b - a|. Doubled for safety: a bound,
    not an estimate (the measured differences are 0 to a few ulp of tau)."""
    V = float(np.max(data)) * scale
    L = np.linalg.norm(b - a, axis=1)
    return 2 * L * V * EPS * (24 + 2 * steps) + 1e-300


CASES = {
    # rays grazing the box: along the face x = -1 (inside: the faces belong to the box), one ulp outside it (0),
    # and along the edge x = y = 1
    "grazing": (np.array([[-1.0, -0.9, -0.8], [np.nextafter(-1.0, -2.0), -0.9, -0.8], [1.0, 1.0, -1.0]]),
                np.array([[-1.0, 0.9, 0.7], [np.nextafter(-1.0, -2.0), 0.9, 0.7], [1.0, 1.0, 1.0]])),
    # a zero step: a segment of no length (tau exactly 0), and one of a single float's length
    "zero step": (np.array([[0.1, 0.2, 0.3], [0.1, 0.2, 0.3]]),
                  np.array([[0.1, 0.2, 0.3], [0.1, 0.2, np.nextafter(0.3, 1.0)]])),
    # the whole chord inside the box, and chords from outside through it (points beyond the box: 0)
    "inside": (np.array([[-0.7, -0.2, 0.5], [-2.0, -0.3, 0.1], [0.0, 0.0, -3.0]]),
               np.array([[0.6, 0.4, -0.9], [2.0, 0.2, -0.1], [0.05, -0.02, 3.0]])),
}


@pytest.mark.parametrize("case", list(CASES))
@pytest.mark.parametrize("steps", [1, 7, 512])
def test_tau_segment_equals_the_loop_it_replaced(case, steps):
    """A user runs `rcq compare`: its offsets check sums 512 midpoint steps of each segment. Before: one lookup
    of the segments a step in a Python loop; now the steps in chunks. On the hard cases (grazing the box's face,
    one ulp outside it, a zero-length segment, the chord inside) the chunked sum equals an independent twin of
    the loop within the bound derived in :func:`_bound`, and equals the old loop itself (offsets' own lookup a
    step, the code before review110) bit for bit; a zero-length segment gives exactly 0 and a segment one ulp
    outside the box 0."""
    data = _data()
    g = _grid(data)
    a, b = CASES[case]
    got = offsets._tau_segment(g, a, b, steps)
    twin = _twin_tau(data, g.scale, a, b, steps)
    assert np.all(np.abs(got - twin) <= _bound(data, g.scale, a, b, steps)), (got, twin)
    old = np.zeros(a.shape[0])
    for k in range(steps):
        old += offsets._sigma_world(g, a + (b - a) * ((k + 0.5) / steps))
    old = old * np.linalg.norm(b - a, axis=1) / steps
    assert np.array_equal(got, old)
    if case == "zero step":
        assert got[0] == 0.0
    if case == "grazing":
        assert got[0] > 0 and got[1] == 0.0 and got[2] > 0
    if case == "inside":
        assert np.all(got > 0)


def test_tau_segment_constant_grid_is_sigma_times_length():
    """The analytic case: a constant grid v (every trilinear weight's sum 1) gives tau = v scale L on a chord
    inside the box, within the bound above (0.3 of the grid's values; L = |b - a| of each segment)."""
    data = np.full((4, 4, 4), 0.3, np.float32)
    g = _grid(data, scale=2.0)
    a, b = CASES["inside"][0][:1], CASES["inside"][1][:1]
    L = np.linalg.norm(b - a, axis=1)
    got = offsets._tau_segment(g, a, b, 512)
    assert np.all(np.abs(got - float(np.float32(0.3)) * 2.0 * L) <= _bound(data, 2.0, a, b, 512))


@pytest.mark.parametrize("n_rays", [0, 1, 3000, offsets.CHUNK_POINTS + 5])
def test_tau_segment_chunk_edges(n_rays):
    """Rays enough that a chunk of steps does not divide 512 (3000 rays: 5 steps a chunk, the last of 2), more rays
    than a chunk's points (one step a chunk), one ray, none: the old loop's bits in each."""
    rng = np.random.default_rng(n_rays)
    data = _data((5, 4, 3))
    g = _grid(data)
    a = rng.uniform(-1.3, 1.3, size=(n_rays, 3))
    b = rng.uniform(-1.3, 1.3, size=(n_rays, 3))
    steps = 512 if n_rays <= 3000 else 3
    got = offsets._tau_segment(g, a, b, steps)
    old = np.zeros(n_rays)
    for k in range(steps):
        old += offsets._sigma_world(g, a + (b - a) * ((k + 0.5) / steps))
    assert np.array_equal(got, old * np.linalg.norm(b - a, axis=1) / steps)


def test_tau_segment_looks_up_chunks_not_steps(monkeypatch):
    """What made the loop slow: `rcq compare absorb` integrates 38 to 2000 rays a segment, 512 steps, and made 512
    lookups of them (one a step, each paying NumPy's per-call overhead on a few thousand points). Now 38 rays take
    two lookups (431 steps, then 81: 16 Ki points a chunk), 2000 rays 64 (8 steps each)."""
    data = _data()
    g = _grid(data)
    calls = []
    real = offsets._sigma_world
    monkeypatch.setattr(offsets, "_sigma_world", lambda grid, p: calls.append(p.shape) or real(grid, p))
    for n, expect in ((38, 2), (2000, 64)):
        calls.clear()
        a = np.zeros((n, 3))
        offsets._tau_segment(g, a, a + 0.5, 512)
        assert len(calls) == expect, calls[:3]


@pytest.mark.parametrize("shape", [(6, 5, 7), (1, 4, 3), (2, 1, 2), (1, 1, 2)])
def test_trilinear_flat_index_same_bits_as_the_fancy_index(shape):
    """trilinear_ref's clamped lookup of a C-contiguous grid now reads corners through one flat index; a grid that
    is not C-contiguous (a strided view) still takes the (z, y, x) index of before. The same bits on
    voxel centres, cell faces, beyond the border (clamped), and axes of one and two voxels."""
    data = _data(shape, seed=sum(shape))
    Z, Y, X = shape
    centres = np.stack(np.meshgrid((np.arange(X) + 0.5) / X, (np.arange(Y) + 0.5) / Y, (np.arange(Z) + 0.5) / Z,
                                   indexing="ij"), axis=-1).reshape(-1, 3)
    rng = np.random.default_rng(1)
    u = np.concatenate([centres, np.round(rng.uniform(-0.25, 1.25, (500, 3)) * 8) / 8,
                        rng.uniform(-0.5, 1.5, (2000, 3)), [[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]]])
    wide = np.zeros((Z, Y, 2 * X), np.float32)
    wide[:, :, ::2] = data
    strided = wide[:, :, ::2]  # the same values, every other float of a wider grid: not C-contiguous
    assert data.flags.c_contiguous and not strided.flags.c_contiguous
    a, b = trilinear_ref(data, u), trilinear_ref(strided, u)
    assert np.array_equal(a, b)
    # at voxel centres the interpolant is the voxel's value (to the rounding of u n - 0.5 there)
    np.testing.assert_allclose(a[:centres.shape[0]], data.transpose(2, 1, 0).reshape(-1), rtol=1e-12)


def test_null_collisions_in_same_bits_as_the_step_loop():
    """The null-collision estimate (before `rcq compare` renders volpath, and `rcq render` of a volpath scene) took
    one lookup a step too: the chunked version gives the loop's bits (the loop written out here, as it was)."""
    data = _data()
    g = _grid(data)
    rng = np.random.default_rng(5)
    n = 700
    o = np.tile([0.0, 0.0, -3.0], (n, 1)) + rng.uniform(-0.2, 0.2, (n, 3))
    d = np.tile([0.0, 0.0, 1.0], (n, 1)) + rng.uniform(-0.3, 0.3, (n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    t0, t1 = collisions.box_chords(g, o, d)
    t1 = np.where(np.arange(n) % 7 == 0, t0, t1)  # empty pieces among them
    pieces = [(np.maximum(t0, 0.0), t1, np.zeros(n, np.int64))]
    got = collisions.null_collisions_in([g], o, d, pieces, steps=37)
    mu = collisions.majorant(g)
    want = np.zeros(n)
    here = np.flatnonzero(t1 > t0)
    a = np.maximum(t0, 0.0)[here]
    h = (t1[here] - a) / 37
    nn, tt = np.zeros(here.size), np.zeros(here.size)
    for k in range(37):
        sig = np.minimum(offsets._sigma_world(g, o[here] + d[here] * (a + (k + 0.5) * h)[:, None]), mu)
        sh = sig * h
        with np.errstate(divide="ignore", invalid="ignore"):
            seg = np.where(sh > 1e-12, -np.expm1(-sh) / np.where(sig > 0, sig, 1.0), h)
        nn += (mu - sig) * np.exp(-tt) * seg
        tt = tt + sh
    want[here] = nn
    assert mu > 0 and np.count_nonzero(got) == here.size
    assert np.array_equal(got, want)


# (2) `rcq render`'s TF warnings (rcq.scan.check.tf_warnings): before review110 a float64 copy of the grid's sample
# (every voxel of a 128^3 grid), its opacities and four float64 passes for the shares inside and beyond the TF's
# points, whatever the TF (0.11 s of every `rcq render demo`, 0.28 s here under load). Now the opacities slab by
# slab until one has opacity, and the shares only where the "other units" warning can follow from them.


def _tf_cases():
    from rcq.optics import transfer

    def lin(points):  # value, r, g, b, alpha
        return transfer.LinearTF(np.array(points, dtype=np.float64))

    rng = np.random.default_rng(7)
    ramp = np.linspace(0, 1, 16 ** 3, dtype=np.float32).reshape(16, 16, 16)
    hu = rng.uniform(-1000, 2000, (20, 18, 16)).astype(np.float32)
    pad = hu.copy()
    pad[:, :, :3] = -32768
    steps = np.zeros((8, 8, 8), np.float32)
    steps[4:] = 10.0
    end_opaque = lin([[0, 1, 1, 1, 0], [1, 1, 1, 1, 1]])
    return {
        "same value": (np.full((6, 6, 6), 0.5, np.float32), transfer.WindowTF(0.4, 0.6), {}),
        "between voxels": (steps, transfer.WindowTF(4.0, 6.0), {}),
        "between voxels, pre": (steps, transfer.WindowTF(4.0, 6.0), {"interpolated": False}),
        "empty": (ramp, transfer.WindowTF(2.0, 3.0), {}),
        "empty, no opacity anywhere": (ramp, lin([[0, 1, 1, 1, 0], [1, 1, 1, 1, 0]]), {}),
        "faces opaque": (ramp + 1.0, lin([[0, 1, 1, 1, 1], [3, 1, 1, 1, 1]]), {}),
        "other units": (hu, end_opaque, {}),
        "other units, padding": (pad, end_opaque, {}),
        "other units, file padding": (pad, end_opaque, {"padding": (-32768, -32768)}),
        "narrow, transparent ends": (hu, lin([[0, 1, 1, 1, 0], [0.5, 1, 1, 1, 1], [1, 1, 1, 1, 0]]), {}),
        "narrow, opaque below": (hu, lin([[0, 1, 1, 1, 1], [1, 1, 1, 1, 0]]), {}),
        "only a few inside": (hu, lin([[0, 1, 1, 1, 0], [20, 1, 1, 1, 1]]), {}),
        "narrow, 3 % inside": (hu, lin([[0, 1, 1, 1, 0], [100, 1, 1, 1, 1]]), {}),
        "fits": (hu, lin([[-1000, 1, 1, 1, 0], [2000, 1, 1, 1, 1]]), {}),
    }


EXPECTED_WARNINGS = {  # main's tf_warnings before review110, on the cases of _tf_cases()
    'same value': [
        ("every voxel holds the same value (0.5): the image can show only the grid's box"),
        ("every voxel on the grid's faces has opacity >= 0.9 per voxel: rays stop at the first voxel and t"
         "he image shows the box's surface (the data spans [0.5, 0.5]; the TF's points span [0.4, 0.6] and"
         ' it has opacity [0.4, 0.6])'),
    ],
    'between voxels': [
        ('no voxel falls where the transfer function has opacity: only values interpolated between voxels '
         "reach it (in 14% of the cells), so at most thin layers show, and nothing with order='pre' (the d"
         "ata spans [0, 10]; the TF's points span [4, 6] and it has opacity [4, 6])"),
    ],
    'between voxels, pre': [
        ('no voxel falls where the transfer function has opacity: the image will be empty (the data spans '
         "[0, 10]; the TF's points span [4, 6] and it has opacity [4, 6])"),
    ],
    'empty': [
        ('no voxel falls where the transfer function has opacity, nor any value between neighbouring voxel'
         "s: the image will be empty (the data spans [0, 1]; the TF's points span [2, 3] and it has opacit"
         'y [2, 3])'),
    ],
    'empty, no opacity anywhere': [
        ('no voxel falls where the transfer function has opacity, nor any value between neighbouring voxel'
         "s: the image will be empty (the data spans [0, 1]; the TF's points span [0, 1] and it has opacit"
         'y nowhere)'),
    ],
    'faces opaque': [
        ("every voxel on the grid's faces has opacity >= 0.9 per voxel: rays stop at the first voxel and t"
         "he image shows the box's surface (the data spans [1, 2]; the TF's points span [0, 3] and it has "
         'opacity below 0, (0, 3), above 3 (opacity 1))'),
    ],
    'other units': [
        ("no voxel lies between the TF's first and last points; the TF may be written for other units (its"
         " end values hold beyond them) (the data spans [-998.03, 1998.29]; the TF's points span [0, 1] an"
         'd it has opacity (0, 1), above 1 (opacity 1))'),
    ],
    'other units, padding': [
        ("no voxel lies between the TF's first and last points; the TF may be written for other units (its"
         ' end values hold beyond them) (the data spans [-998.03, 1998.29] (and 18.8% of the voxels hold -'
         "32768, the scanner's padding); the TF's points span [0, 1] and it has opacity (0, 1), above 1 (o"
         'pacity 1))'),
    ],
    'other units, file padding': [
        ("no voxel lies between the TF's first and last points; the TF may be written for other units (its"
         ' end values hold beyond them) (the data spans [-998.03, 1998.29] (and 18.8% of the voxels hold -'
         "32768, the scanner's padding); the TF's points span [0, 1] and it has opacity (0, 1), above 1 (o"
         'pacity 1))'),
    ],
    'narrow, transparent ends': [
        ('no voxel falls where the transfer function has opacity: only values interpolated between voxels '
         "reach it (in 96% of the cells), so at most thin layers show, and nothing with order='pre' (the d"
         "ata spans [-998.03, 1998.29]; the TF's points span [0, 1] and it has opacity (0, 1))"),
    ],
    'narrow, opaque below': [
        ("no voxel lies between the TF's first and last points; the TF may be written for other units (its"
         " end values hold beyond them) (the data spans [-998.03, 1998.29]; the TF's points span [0, 1] an"
         'd it has opacity below 0, (0, 1))'),
    ],
    'only a few inside': [
        ("only 0.78% of the voxels lie between the TF's first and last points; the TF may be written for o"
         "ther units (its end values hold beyond them) (the data spans [-998.03, 1998.29]; the TF's points"
         ' span [0, 20] and it has opacity (0, 20), above 20 (opacity 1))'),
    ],
    'narrow, 3 % inside': [],
    'fits': [],
}


@pytest.mark.parametrize("case", list(EXPECTED_WARNINGS))
def test_tf_warnings_the_same_as_before(case):
    """A user renders a grid whose TF cannot show it: each warning (every voxel the same value; no voxel where the
    TF has opacity, with values between voxels reaching it or not, under post and pre; the faces opaque; a TF of
    other units, with a scanner's padding found or given, and with only 0.78 % of the voxels between its points)
    and each near miss (a narrow TF transparent beyond its points, one with 3 % of the voxels between them, a TF
    that fits) gives the same warnings, word for word, as tf_warnings gave before review110 (the strings
    below: main's output on these cases)."""
    from rcq.scan.check import tf_warnings

    data, tf, kw = _tf_cases()[case]
    assert tf_warnings(data, tf, **kw) == EXPECTED_WARNINGS[case]


LAYERS_WARNING = ("no voxel falls where the transfer function has opacity: only values interpolated between voxels "
                  "reach it (in 3.1% of the cells), so at most thin layers show, and nothing with order='pre' (the "
                  "data spans [1, 189]; the TF's points span [69.2, 70.8] and it has opacity [69.2, 70.8])")


def test_tf_warnings_of_the_bundled_scenes():
    """`rcq render` of each bundled scene: the warnings it printed before review110 (none but layers.xml's thin
    window, which post shows between voxels; absorb and scatter are physical, no TF)."""
    import rcq.scenes
    from rcq.scan.check import scene_warnings

    got = {name: scene_warnings(mi.load_file(rcq.scenes.path(name))) for name in rcq.scenes.names()}
    assert got == {name: ([LAYERS_WARNING] if name.startswith("layers") else []) for name in got}, got
    assert len(got) >= 8


def test_tf_warnings_look_up_one_slab_where_the_tf_shows_the_data(monkeypatch):
    """What the check cost: a 64^3 grid (262144 voxels) and a TF that shows it. Before, the opacities of every
    voxel and of the faces: 262144 + 24576 + 2 values. Now the first slab of 16 z-slices (65536 values) has
    opacity, so the rest is not looked up: 65536 + 24576 + 2 (the faces, the TF's two end values), and since
    review292's flat-TF check 2 more (the TF at the data's least and greatest values: this TF has no point
    strictly inside the data's range [0, 1])."""
    from rcq.optics import transfer
    from rcq.scan.check import tf_warnings

    counted = []
    real = transfer.LinearTF.alpha_ref
    monkeypatch.setattr(transfer.LinearTF, "alpha_ref", lambda self, v: counted.append(np.size(v)) or real(self, v))
    data = np.linspace(0, 1, 64 ** 3, dtype=np.float32).reshape(64, 64, 64)
    tf = transfer.LinearTF(np.array([[0, 1, 1, 1, 0.1], [1, 1, 1, 1, 0.5]]))
    assert tf_warnings(data, tf) == []
    assert sum(counted) == 65536 + 6 * 64 * 64 + 2 + 2, counted


# (3) `rcq compare`'s agreement test imported scipy.stats (1.1 s of `rcq compare absorb --quick`, review106) for
# two functions that scipy.stats itself evaluates with scipy.special.


def test_t_and_normal_tails_are_scipy_stats_bit_for_bit():
    """The agreement test's p values: Student's t and the normal tail through scipy.special, the same bits as
    scipy.stats.t.sf / norm.sf (the twin: scipy.stats' public functions, their argument checks included) on
    zeros, subnormals, ties at 1, huge values, +-inf and nan, for df 1 (the clip's lower end), fractional, 1e6
    (the upper), and inf."""
    from scipy import stats

    from rcq.analysis.stats import _norm_sf, _t_sf

    x = np.array([0.0, -0.0, 5e-324, 1e-300, 1e-8, 0.5, 1.0, 2.5, 7.0, 40.0, 1e3, 1e300, np.inf, -np.inf, np.nan,
                  -3.0])
    for df in (1.0, 1.5, 2.0, 3.7, 30.0, 1e6, np.inf):
        assert np.array_equal(_t_sf(x, df), stats.t.sf(x, df), equal_nan=True), df
        for v in (0.0, 1.0, 7.0, np.inf):
            assert float(_t_sf(v, df)) == float(stats.t.sf(v, df))
    z = np.concatenate([x, -x])
    assert np.array_equal(_norm_sf(z), stats.norm.sf(z), equal_nan=True)


AGREEMENT_CHILD = r"""
import json, sys
import numpy as np
from rcq.analysis.stats import agreement
rng = np.random.default_rng(0)
a = rng.normal(0.5, 0.1, (6, 12, 10))
b = rng.normal(0.5, 0.1, (8, 12, 10))
a[:, 0, 0] = b[:, 0, 0] = 0.25  # a pixel both render exactly
res, t = agreement(a, b, floor=1e-4)
print(json.dumps({"scipy.stats": "scipy.stats" in sys.modules, "p": [res.p_pixel, res.p_sumsq, res.p_mean,
                  res.p_region], "passed": res.passed}))
"""


def test_agreement_does_not_import_scipy_stats(tmp_path):
    """A user runs `rcq compare`: its agreement test (per-pixel Welch t, the sum of t^2, the image mean, the
    regions) imported scipy.stats, 1.0 to 2.4 s under load, before review110; now it does not, and its p values
    are those scipy.stats gives (the pixels' p through scipy.stats.t.sf computed here beside it)."""
    import json
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-c", AGREEMENT_CHILD], capture_output=True, text=True, cwd=tmp_path,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    assert got["scipy.stats"] is False
    from scipy import stats

    from rcq.analysis.stats import agreement

    rng = np.random.default_rng(0)
    a = rng.normal(0.5, 0.1, (6, 12, 10))
    b = rng.normal(0.5, 0.1, (8, 12, 10))
    a[:, 0, 0] = b[:, 0, 0] = 0.25
    res, t = agreement(a, b, floor=1e-4)
    assert got["p"] == [res.p_pixel, res.p_sumsq, res.p_mean, res.p_region] and got["passed"] == res.passed
    # the pixels' p, from scipy.stats (Welch's dof per pixel, clipped as the test clips it)
    from rcq.analysis.stats import welch_t

    tt, dof, _, _ = welch_t(a, b, 1e-4)
    # review291: the per-pixel test's dof at most B - 1 of the side whose estimated variance of the mean is the
    # larger (written out here, not rcq's pixel_dof: 6 - 1 or 8 - 1 batches)
    va, vb = a.var(axis=0, ddof=1) / a.shape[0], b.var(axis=0, ddof=1) / b.shape[0]
    dof = np.minimum(dof, np.where(va >= vb, a.shape[0] - 1, b.shape[0] - 1))
    use = t != 0
    p_min = float((2.0 * stats.t.sf(np.abs(tt[use]), np.clip(dof[use], 1.0, 1e6))).min())
    assert res.p_pixel == float(-np.expm1(int(use.sum()) * np.log1p(-p_min)))


FLIP_CHILD = r"""
import json, os, sys
import numpy as np
import rcq
rcq.set_variant("llvm_ad_rgb")
from rcq.io import images as io
rng = np.random.default_rng(0)
a = rng.random((48, 48, 3)).astype(np.float32)
b = np.clip(a + rng.normal(0, 0.05, a.shape).astype(np.float32), 0, 1)
if sys.argv[1] == "helper":
    flip = io.flip_evaluator()
else:
    import flip_evaluator as flip
err, mean = flip.evaluate(a, b, "LDR")[:2]
print(json.dumps({"mean": repr(float(mean)), "sum": repr(float(np.asarray(err, np.float64).sum())),
                  "env": os.environ.get("OMP_WAIT_POLICY"), "again": io.flip_evaluator() is flip}))
"""


@pytest.mark.parametrize("user_policy", [None, "ACTIVE"])
def test_flip_imported_with_passive_openmp_threads_same_numbers(tmp_path, user_policy):
    """`rcq compare` computes FLIP for each of its rows: 9 calls of 0.09 s each on a 48^2 image before review110 (the
    OpenMP threads FLIP brings spinning against Dr.Jit's; 3 to 10 ms each where they wait passively). Now
    flip_evaluator is imported with OMP_WAIT_POLICY=PASSIVE for the import alone: the same FLIP map and mean as a
    plain import, bit for bit, the environment as it was after (a user's own OMP_WAIT_POLICY left as set, and
    used), and the module imported once."""
    import json
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    if user_policy:
        env["OMP_WAIT_POLICY"] = user_policy
    got = {}
    for how in ("helper", "plain"):
        proc = subprocess.run([sys.executable, "-c", FLIP_CHILD, how], capture_output=True, text=True, cwd=tmp_path,
                              env=env, timeout=300)
        assert proc.returncode == 0, proc.stderr
        got[how] = json.loads(proc.stdout.strip().splitlines()[-1])
    assert got["helper"]["mean"] == got["plain"]["mean"] and got["helper"]["sum"] == got["plain"]["sum"]
    assert got["helper"]["env"] == user_policy and got["helper"]["again"] is True
    assert 0 < float(got["helper"]["mean"]) < 1
