r"""review117: ``order='preintegrated'`` gradients of the grid's data (issue 17: gradients against central
differences of the float64 twin), the pre-integration table's range and its lookup's slope.

The user's steps: ``params = mi.traverse(scene)``, ``dr.enable_grad(params['...sigma_t.data'])``,
``params.update()``, ``img = mi.render(scene, params, seed=s)``, then ``dr.backward`` (or ``dr.set_grad`` and
``dr.forward_to(img)``), with ``order='preintegrated'``.

* The table spans the data's range, its least to its largest value (``make_table``), and is rebuilt with new
  data, so the rendered image depends on the least and the largest voxel through every entry too. The gradient
  held the range fixed: the float64 twin's central difference of the least voxel (h = 1e-6; the twin rebuilds
  its own table from the perturbed data, as the kernel does) was 5.55e-3 against the gradient's 1.13e-2, the
  largest voxel's 6.655e-2 against 7.163e-2 (8e-3 and 7e-3 of the largest entry, 0.715, beside TOL = 2e-4 of
  tests/test_gradients.py; a window TF's 0.18 and 0.29 of it). The range's derivative is now in the
  gradient, from each entry's derivative with respect to the range (forward-mode AD of the float32 build):
  5.577e-3 and 6.656e-2, within 3.5e-5 of the largest entry. It is no user's fixed choice (no option sets the
  range, and the TF's own domain is not it).
* Forward and reverse mode differed more as the table grew (review105's view, the range kept: 2.9e-5 at
  N = 256, 5.2e-4 at 1024, 3.1e-3 at 2048): the lookup's derivative was the float32 sum of four corners' products
  that cancels to the slope, rounded at about 2^-24 N relatively per lookup, in a loss whose pixel blocks
  cancel (each block within 2e-4, the total 0.19 of blocks of 0.6). The slope is now taken from differences of
  neighbouring entries (exact in float32, Sterbenz): 4.3e-6, 1.2e-6 and 9.1e-6.
* ``dr.minimum``'s derivative at a tie took the wrong operand in the table's piece ends (a cut that lands
  exactly on the entry's end after a break): 1.5 % of a 64-entry table's range derivatives were wrong by up to
  2.1 (0.9 of the largest); now the end's own derivative (``_piece_end``), the values bit for bit the same.

A float32 central difference along the least voxel cannot check the range's share: every rebuilt entry rounds
afresh, which moves review105's loss (236.7) by 1e-6 to 1e-5 whatever the step (its difference quotient along
the table's lower end alone swung between -1e-3 and +2e-2 for steps 1e-2 to 3e-5), more than the share itself
(5e-4); the float64 twin has no such noise, so it is the reference here.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from rcq.march.march_ref import march_ref, preintegral_ref
from tests.conftest import columns, grid_scene

T4 = mi.ScalarTransform4f
KEY = "cube.interior_medium.sigma_t.data"
ENV = np.array([0.5, 0.7, 1.0])
TF2 = "0 0.1 0.2 0.9 0.0; 1 0.95 0.9 0.2 0.9"  # linear over [0, 1]: no control point inside the data
# a control point inside the data, opacity 1 beyond it: the pieces cut at a break and the entries near opaque
OPAQUE = "0 0.1 0.2 0.9 0.0; 0.5 0.9 0.4 0.1 0.99; 1 0.95 0.9 0.2 1.0"
#: the tolerance of tests/test_gradients.py (its derivation: float32 kernel against the float64 twin)
TOL = 2e-4
DATA = np.random.default_rng(3).uniform(0.05, 0.95, (4, 5, 6)).astype(np.float32)


LINEAR = {"tf": "linear", "tf_points": TF2}
WINDOW = {"tf": "window", "tf_lo": 0.3, "tf_hi": 0.6, "tf_alpha": 0.3}


def _scene(data, n, tf=None):
    d = grid_scene(data, integrator={"type": "raycast", **(tf or LINEAR), "order": "preintegrated",
                                     "preintegration_table": n},
                   res=(8, 8), env=ENV.tolist(), scale=2.0,
                   to_world=T4().translate([0.1, -0.2, 0.05]).scale([1.0, 0.8, 1.2]))
    return mi.load_dict(d)


def _rays(rng, n=48):
    o = rng.normal(size=(n, 3))
    o = 3 * o / np.linalg.norm(o, axis=1, keepdims=True)
    d = rng.uniform(-0.6, 0.6, (n, 3)) - o
    return o, d / np.linalg.norm(d, axis=1, keepdims=True)


def _reverse(scene, o, d, dL):
    """The replay's gradient of sum dL . L (L the rays' radiance) with respect to the grid's data."""
    params = mi.traverse(scene)
    dr.enable_grad(params[KEY])
    params.update()
    ray = mi.Ray3f(columns(mi.Point3f, o), columns(mi.Vector3f, d))
    scene.integrator().renderer.backward(scene, ray, None, columns(mi.Color3f, dL))
    return np.array(dr.grad(params[KEY]), dtype=np.float64).reshape(DATA.shape)  # (all grids here: DATA's shape)


def _twin_loss(scene, data, o, d, dL):
    """sum dL . L of the float64 twin on ``data`` (its table from that data's own range, as make_table's)."""
    R = scene.integrator().renderer
    grid = R.grid(scene)
    kept = grid.data
    grid.data = data
    try:
        C, T = march_ref(grid, R.options, o, d)
    finally:
        grid.data = kept
    return float(np.sum(dL * (C + T[:, None] * ENV)))


def _twin_directional(scene, data, o, d, dL, u, h=1e-6):
    """The twin's central difference along the direction u of the data. h = 1e-6: the twin is bilinear in the
    table's cells, whose nodes move with the range's ends, so a stencil that a node crosses measures a mix of two
    slopes; at 1e-4 the least voxel's difference was 7.44e-3, at 1e-5 5.93e-3, at 1e-6 5.55e-3 (converged: an
    interior voxel's agreed to 1e-4 from 1e-5 on)."""
    x = data.astype(np.float64)
    return (_twin_loss(scene, x + h * u, o, d, dL) - _twin_loss(scene, x - h * u, o, d, dL)) / (2 * h)


@pytest.mark.parametrize("tf", [{"tf": "linear", "tf_points": OPAQUE}, WINDOW], ids=["linear", "window"])
def test_the_tables_derivatives_by_its_range_match_the_float64_pre_integral(tf):
    """Every entry's derivative with respect to the range's ends (``range_derivatives``: forward-mode AD of the
    float32 build) against central differences (h = 1e-6) of the float64 pre-integral
    (:func:`rcq.march.march_ref.preintegral_ref`, which shares no code with the builder), through the entry's end
    values lo + i (hi - lo)/(n - 1): d/dlo = (1 - i/(n-1)) d/ds_f + (1 - j/(n-1)) d/ds_b, d/dhi alike. A 64-entry
    table over [0.05, 0.95]. Measured within 7.4e-4 of the channel's largest (the opaque TF's blue; 1.2e-5 for
    its others, 1.9e-7 the window's); before ``_piece_end`` 1.5 % of the linear TF's entries were off by up to
    2.1, 0.9 of the largest (a tie of ``dr.minimum`` at the entry's end after a break: entry (31, 32), -1.67
    against 0.40). Tolerance 2e-3 of the largest: the float32 build is within 2e-5 of the twin's values
    (rcq.volume.preintegrate), its derivative by the steep near-opaque colour weights within the measured 7.4e-4."""
    from rcq.options import RaycastOptions
    from rcq.volume.preintegrate import _entries, range_derivatives

    opts = RaycastOptions(order="preintegrated", **tf)
    n, lo, hi = 64, 0.05, 0.95
    D, D_tau = range_derivatives(opts.tf, lo, hi, n, 1.0)
    D = np.array(D, dtype=np.float64).reshape(n * n, 8)
    D_tau = np.array(D_tau, dtype=np.float64).reshape(n * n, 2)
    _, s_f, s_b = _entries(lo, hi, n)
    s_f, s_b = np.array(s_f, np.float64), np.array(s_b, np.float64)  # the build's own float32 end values

    def entry(a, b):
        C, tau = preintegral_ref(opts.tf, a, b, 1.0, depth=True)
        return np.c_[C, -np.expm1(-tau), tau]

    h = 1e-6
    d_f = (entry(s_f + h, s_b) - entry(s_f - h, s_b)) / (2 * h)
    d_b = (entry(s_f, s_b + h) - entry(s_f, s_b - h)) / (2 * h)
    a_i, a_j = np.arange(n * n) // n / (n - 1), np.arange(n * n) % n / (n - 1)
    for k, (w_f, w_b) in enumerate(((1 - a_i, 1 - a_j), (a_i, a_j))):
        ref = w_f[:, None] * d_f + w_b[:, None] * d_b
        got = np.c_[D[:, 4 * k:4 * k + 4], D_tau[:, k]]
        err = np.abs(got - ref).max(axis=0) / np.abs(ref).max(axis=0)
        print(f"{opts.tf.kind} d/d{('lo', 'hi')[k]}: max error / largest per channel (C, alpha, tau) {err}")
        assert np.abs(ref).max() > 1.0  # the range moves the entries: a derivative to compare
        assert np.all(err < 2e-3)


# slow tier (session 35): [linear] (2.3 s cold); the default run keeps the least and largest voxels' gradient against
# the twin's central differences, and the held range's gradient off, in [window] (its jumps crossing every entry),
# and the linear TF's range derivatives in ::test_voxels_tied_at_the_least_value_share_its_derivative
@pytest.mark.parametrize("tf", [pytest.param(LINEAR, marks=pytest.mark.slow), WINDOW], ids=["linear", "window"])
def test_the_least_and_largest_voxels_gradient_includes_the_tables_range(tf):
    """Reverse mode through the replay against the float64 twin's central differences (module docstring), on
    test_gradients.py's 4x5x6 grid of values in [0.05, 0.95] and 48 random rays, a 256-entry table: the least
    voxel, the largest, and three others. Before (linear TF): the least voxel's gradient 1.129e-2 against the
    twin's 5.553e-3, the largest's 7.163e-2 against 6.655e-2 (8e-3 and 7e-3 of the largest entry); now 5.577e-3
    and 6.656e-2 (3.4e-5 and 1.7e-5 of it), the others as before (within 1.1e-4 of it); the window TF's within
    3.8e-5 (held: 0.18 and 0.29 of it off: its jumps move every entry they cross). With
    ``VolumeRenderer.table_range_gradient = False`` (the range held, the gradient before) the least voxel's is
    the old 1.129e-2 again."""
    rng = np.random.default_rng(11)
    o, d = _rays(rng)
    dL = rng.uniform(0, 1, (48, 3))
    scene = _scene(DATA, 256, tf)
    g = _reverse(scene, o, d, dL)
    voxels = [np.unravel_index(np.argmin(DATA), DATA.shape), np.unravel_index(np.argmax(DATA), DATA.shape),
              (0, 1, 1), (1, 0, 3), (2, 3, 2)]
    fd = []
    for v in voxels:
        u = np.zeros(DATA.shape)
        u[v] = 1.0
        fd.append(_twin_directional(scene, DATA, o, d, dL, u))
    fd = np.array(fd)
    got = np.array([g[v] for v in voxels])
    scale = max(np.abs(fd).max(), np.abs(g).max())
    print("gradient", got, "twin", fd, "error / largest", np.abs(got - fd) / scale)
    assert np.all(np.abs(got - fd) <= TOL * scale)

    held = _scene(DATA, 256, tf)
    held.integrator().renderer.table_range_gradient = False
    g_held = _reverse(held, o, d, dL)
    print("held: least", g_held[voxels[0]], "largest", g_held[voxels[1]], "error / largest",
          abs(g_held[voxels[0]] - fd[0]) / scale, abs(g_held[voxels[1]] - fd[1]) / scale)
    # the range's share: what the held gradient lacks
    assert max(abs(g_held[voxels[0]] - fd[0]), abs(g_held[voxels[1]] - fd[1])) > 10 * TOL * scale


def test_voxels_tied_at_the_least_value_share_its_derivative():
    """Four voxels at the data's least value (three set to it besides the one that held it: a tie, so the least
    is not differentiable along one of them alone: the twin's one-sided differences of one of them differ by the
    range's share, 1.7e-3, up leaving the least where it is). Along the direction that moves all four alike the
    least moves with them, and the gradient's sum over them (each gets a quarter of the range's derivative) is
    that direction's derivative: against the twin's central difference along it, within TOL of the largest
    entry (measured 1.1e-4; before, the range held: 1.7e-3 of it)."""
    data = DATA.copy()
    for v in [(0, 0, 0), (2, 2, 2), (3, 4, 5)]:
        data[v] = data.min()
    tied = [tuple(v) for v in np.argwhere(data == data.min())]
    assert len(tied) == 4  # the three and the one that held the least value
    rng = np.random.default_rng(12)
    o, d = _rays(rng)
    dL = rng.uniform(0, 1, (48, 3))
    scene = _scene(data, 256)
    g = _reverse(scene, o, d, dL)
    u = np.zeros(data.shape)
    for v in tied:
        u[v] = 1.0
    fd = _twin_directional(scene, data, o, d, dL, u)
    got = float(np.sum(g * u))
    scale = np.abs(g).max()
    print(f"tied: gradient along them {got:.6e}, twin {fd:.6e}, error / largest {abs(got - fd) / scale:.1e}")
    assert abs(got - fd) <= TOL * scale


def _forward_and_reverse(n, directions):
    """[(fwd, rev)] of review105's view (16x16 perspective, 6x7x8 grid, a 2-point TF) at table size n, one a
    direction u of ``directions``: fwd = sum(W * dimg/du) by ``dr.forward_to``, rev = sum(u * dL/dx) by
    ``dr.backward`` of L = sum(W * img). (Session 37: one scene and one backward for every direction, each
    direction's u the same draw masked by it, as when each direction built its scene: the same numbers.)"""
    data = np.random.default_rng(5).uniform(0.05, 0.95, (6, 7, 8)).astype(np.float32)
    pose = T4().look_at(origin=[0.6, 0.8, 4.0], target=[0, 0, 0], up=[0, 1, 0])
    sensor = {"type": "perspective", "fov": 40, "to_world": pose,
              "film": {"type": "hdrfilm", "width": 16, "height": 16, "rfilter": {"type": "box"}},
              "sampler": {"type": "independent", "sample_count": 1}}
    d = grid_scene(data, integrator={"type": "raycast", "tf": "linear", "tf_points": TF2, "termination": 0,
                                     "order": "preintegrated", "preintegration_table": n},
                   env=[0.5, 0.7, 1.0], scale=2.0, sensor=sensor,
                   to_world=T4().translate([0.1, -0.2, 0.05]).scale([1.0, 0.8, 1.2]))
    scene = mi.load_dict(d)
    params = mi.traverse(scene)
    x0 = np.array(params[KEY], dtype=np.float32)
    rng = np.random.default_rng(7)
    base = rng.uniform(-1, 1, x0.shape)
    us = [base * direction(x0) for direction in directions]
    img = mi.render(scene, params, seed=3)
    W = rng.uniform(0, 1, np.array(img).shape)
    dr.enable_grad(params[KEY])
    params.update()
    img = mi.render(scene, params, seed=3)
    dr.backward(dr.sum(mi.TensorXf(W.astype(np.float32)) * img, axis=None))
    grad = np.array(dr.grad(params[KEY]), dtype=np.float64)
    out = []
    for u in us:
        params[KEY] = mi.TensorXf(x0)
        params.update()
        dr.enable_grad(params[KEY])
        params.update()
        dr.set_grad(params[KEY], mi.TensorXf(u.astype(np.float32)))
        img = mi.render(scene, params, seed=3)
        dr.forward_to(img)
        out.append((float(np.sum(W * np.array(dr.grad(img), dtype=np.float64))), float(np.sum(grad * u))))
    return out


def test_forward_and_reverse_agree_at_a_large_table():
    """review105's view at a 1024-entry table, along a random direction that leaves the least and largest voxel
    alone (the lookup's slope alone) and along one that moves them too (the range's derivative, carried by both
    modes). Before: 5.2e-4 apart along the first (2.9e-5 at 256 entries, 3.1e-3 at 2048); now 1.2e-6 (9.1e-6 at
    2048); along the second 1.4e-5 where the least voxel alone moves. Tolerance 5e-5: float32 rounding of
    forward and reverse arithmetic over the view's cancelling sum (its pixel blocks of about 0.6 sum to 0.19)."""
    def kept(x):
        return ((x != x.min()) & (x != x.max())).astype(np.float64)

    pairs = _forward_and_reverse(1024, (kept, lambda x: np.ones_like(x, dtype=np.float64)))
    for (fwd, rev), name in zip(pairs, ("range kept", "every voxel"), strict=True):
        err = abs(fwd - rev) / abs(rev)
        print(f"{name}: forward {fwd:.7e} reverse {rev:.7e} ({err:.1e})")
        assert err <= 5e-5
