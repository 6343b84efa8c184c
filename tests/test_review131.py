r"""review131: ``error_target`` with ``order='preintegrated'`` (per-step tables, ``LeveledTable``) takes the data's
gradient as review117 made the uniform rate's: the table's range moves with the least and largest voxels, and the
lookup's slope comes from differences of neighbouring entries; and a fit step whose new data keep the least and
largest values (and the TF) keeps the table and its range derivatives instead of building them again.

The user's steps: ``params = mi.traverse(scene)``, ``dr.enable_grad(params['...sigma_t.data'])``,
``params.update()``, ``img = mi.render(scene, params, seed=s)``, then ``dr.backward`` (or ``dr.forward_to``),
with ``order='preintegrated'`` and ``error_target`` > 0.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from tests.conftest import columns, grid_scene
from tests.test_review117 import DATA, ENV, KEY, LINEAR, TOL, WINDOW, _rays, _reverse, _twin_directional

T4 = mi.ScalarTransform4f


def _scene(data, n, tf=None, target=1.0 / 255, f=0.5):
    d = grid_scene(data, integrator={"type": "raycast", **(tf or LINEAR), "order": "preintegrated",
                                     "preintegration_table": n, "error_target": target, "samples_per_voxel": f},
                   res=(8, 8), env=ENV.tolist(), scale=2.0,
                   to_world=T4().translate([0.1, -0.2, 0.05]).scale([1.0, 0.8, 1.2]))
    return mi.load_dict(d)


def _levels_used(scene, o, d):
    """The distinct step levels the float64 twin's rays take (``adaptive_step_ref``'s steps, as log2 of h/f
    over the step)."""
    import rcq.march.march_ref as ref

    seen = []
    kept = ref.adaptive_step_ref

    def spy(*a, **k):
        seen.append(kept(*a, **k))
        return seen[-1]

    ref.adaptive_step_ref = spy
    try:
        R = scene.integrator().renderer
        ref.march_ref(R.grid(scene), R.options, o, d)
    finally:
        ref.adaptive_step_ref = kept
    R = scene.integrator().renderer
    h = R.grid(scene).voxel_length / R.options.samples_per_voxel
    return sorted(set(np.rint(np.log2(h / seen[0][seen[0] > 0])).astype(int).tolist()))


def _agreeing_rays(scene, o, d, tol=2e-6):
    """The rays whose radiance the kernel and the float64 twin give within ``tol``: where the kernel's bound
    rounds a ray's step to another level than the twin's (``adaptive_step_ref``), the two march different
    images (at error_target 0.2 on test_review117's rays, 4 of 48: 5.7e-6 to 2.8e-5 apart, the rest within
    3e-7), and the twin's central difference is not of the kernel's image."""
    from rcq.march.march_ref import march_ref

    R = scene.integrator().renderer
    ray = mi.Ray3f(columns(mi.Point3f, o), columns(mi.Vector3f, d))
    L = np.array(R.sample(scene, ray)[0], dtype=np.float64).reshape(3, -1).T
    C, T = march_ref(R.grid(scene), R.options, o, d)
    return np.abs(L - (C + T[:, None] * ENV)).max(axis=1) <= tol


def _forward(scene, o, d, dL, u):
    """sum dL . dL/du (L the rays' radiance) by forward mode (``dr.set_grad`` on the data, ``dr.forward_to``)
    through the gradient plan the renderer's ``render_forward`` marches."""
    params = mi.traverse(scene)
    dr.enable_grad(params[KEY])
    params.update()
    R = scene.integrator().renderer
    ray = mi.Ray3f(columns(mi.Point3f, o), columns(mi.Vector3f, d))
    with dr.resume_grad():
        dr.set_grad(params[KEY], mi.TensorXf(u.astype(np.float32)))
        plan = R.gradient_plan(scene)
        L, _ = R.sample(scene, ray, mi.Bool(True), None, plan=plan)
        dr.forward_to(L)
        g = np.array(dr.grad(L), dtype=np.float64).reshape(3, -1).T
    return float(np.sum(dL * g))


# slow tier (session 34): the default run keeps the table's range in the gradient (several step levels, against the
# twin's central differences, and held it fails) and forward mode against the twin in this test's window case (the
# linear case 8.8 + 6.0 s cold)
_TFS = [pytest.param(LINEAR, 0.2, id="linear", marks=pytest.mark.slow), pytest.param(WINDOW, 1.0, id="window")]


@pytest.mark.parametrize("tf,target", _TFS)
def test_error_target_gradient_includes_the_tables_range_as_the_uniform_rates(tf, target):
    """test_review117's 4x5x6 grid and 48 random rays, a 256-entry table, now with ``error_target`` (0.2 for the
    linear TF, 1.0 for the window: the twin's rays take levels 5 and 6, and 5 to 7, of the 8 at f = 0.5, asserted;
    at 1/255 every ray took the finest) : reverse mode through the replay against the float64 twin's central
    differences (``_twin_directional``, h = 1e-6; the twin rebuilds each level's table from the perturbed data's
    range and rounds each ray's step alike) for the least voxel, the largest and one other, on the rays whose
    image the two agree on (``_agreeing_rays``: 44 and 48 of 48). Before (the stack's lookup took Dr.Jit's
    texture derivative and held the range): the linear TF's least and largest voxels 6.447e-3 and 6.818e-2
    against the twin's 4.729e-3 and 6.638e-2 (2.4e-3 and 2.5e-3 of the largest entry, 0.7243; TOL = 2e-4), the
    window's 0.152 and -0.137 against 1.575 and 4.893 (0.29 and 1.03 of it). Now 4.717e-3, 6.635e-2 (1.7e-5,
    4.1e-5) and 1.5748, 4.8925 (2.0e-5, 2.6e-5); the others (three before session 34) within 6e-6, before and now. With
    ``table_range_gradient = False`` the range is held again (the window's least voxel off by > 10 TOL).

    And (session 37: review131's forward-mode test folded in here, 5.7 s cold in the default run, sharing this
    test's scene, rays and the twin's central differences along the least and largest voxels) the same rays and
    levels in forward mode (``dr.set_grad`` on the data, ``dr.forward_to`` of the rays' radiance through the
    gradient plan, as ``render_forward`` marches it) along the least voxel, the largest and a random direction of
    every voxel, against the twin's central differences along them; tolerance TOL of the largest of the three.
    Before (the range held, Dr.Jit's texture derivative): the linear TF's 6.447e-3, 6.818e-2 and 0.84153 against
    4.729e-3, 6.638e-2 and 0.84202 (2.0e-3 of 0.842 off), the window's 0.152, -0.137, -3.875 against 1.575,
    4.893, -4.202 (1.0 of 4.89 off); now within 3.6e-5 (linear) and 2.5e-5 (window) of the largest."""
    rng = np.random.default_rng(11)
    o, d = _rays(rng)
    dL = rng.uniform(0, 1, (48, 3))
    scene = _scene(DATA, 256, tf, target)
    levels = _levels_used(scene, o, d)
    same = _agreeing_rays(scene, o, d)
    print("levels the twin's rays take", levels, "rays of the same image", same.sum())
    assert len(levels) >= 2 and same.sum() >= 40
    dL = dL * same[:, None]  # (the others: another level in the twin, see _agreeing_rays)
    g = _reverse(scene, o, d, dL)
    # (session 34: the least, the largest and one other, was three others: each a central difference of the twin,
    # most of the test's time; the range's share is at the least and largest)
    voxels = [np.unravel_index(np.argmin(DATA), DATA.shape), np.unravel_index(np.argmax(DATA), DATA.shape),
              (1, 0, 3)]
    units = []
    for v in voxels:
        u = np.zeros(DATA.shape)
        u[v] = 1.0
        units.append(u)
    fd = np.array([_twin_directional(scene, DATA, o, d, dL, u) for u in units])
    got = np.array([g[v] for v in voxels])
    scale = max(np.abs(fd).max(), np.abs(g).max())
    print("gradient", got, "twin", fd, "error / largest", np.abs(got - fd) / scale)
    assert np.all(np.abs(got - fd) <= TOL * scale)
    if tf is WINDOW:  # the range's share: what the held gradient lacks (the linear TF's is 6e-4 here)
        held = _scene(DATA, 256, tf, target)
        held.integrator().renderer.table_range_gradient = False
        g_held = _reverse(held, o, d, dL)
        print("held: least", g_held[voxels[0]], "largest", g_held[voxels[1]])
        assert max(abs(g_held[voxels[0]] - fd[0]), abs(g_held[voxels[1]] - fd[1])) > 10 * TOL * scale
    # forward mode along the least voxel, the largest (their central differences above) and a random direction
    us = units[:2] + [np.random.default_rng(2).uniform(-1, 1, DATA.shape)]
    fwd = np.array([_forward(scene, o, d, dL, u) for u in us])
    fd_f = np.array([fd[0], fd[1], _twin_directional(scene, DATA, o, d, dL, us[2])])
    scale_f = np.abs(fd_f).max()
    print("forward", fwd, "twin", fd_f, "error / largest", np.abs(fwd - fd_f) / scale_f)
    assert np.all(np.abs(fwd - fd_f) <= TOL * scale_f)


# --- the table kept through new data of the same range (review131's second part) ---------------------------


def _counting(monkeypatch):
    """Counts of the tables built and of their range derivatives (``range_derivatives``) made."""
    import rcq.volume.preintegrate as pre

    counts = {"tables": 0, "derivatives": 0}
    init, derive = pre.PreintegrationTable.__init__, pre.range_derivatives

    def counted_init(self, *a, **k):
        counts["tables"] += 1
        init(self, *a, **k)

    def counted_derive(*a, **k):
        counts["derivatives"] += 1
        return derive(*a, **k)

    monkeypatch.setattr(pre.PreintegrationTable, "__init__", counted_init)
    monkeypatch.setattr(pre, "range_derivatives", counted_derive)
    return counts


def _fresh_image(data, n, tf=None, **options):
    """The image of a scene loaded afresh with ``data`` (no cache of another's)."""
    from tests.test_review117 import _scene as uniform_scene

    scene = uniform_scene(data, n, tf)
    if options:
        scene.integrator().set_options(**options)
    return np.array(mi.render(scene, seed=3))


def _gradient_step(scene, data):
    """A fit's step: the data set (``params.update()``), rendered with it attached, ``dr.backward`` of the
    image's sum; the data's gradient."""
    params = mi.traverse(scene)
    params[KEY] = mi.TensorXf(data[..., None])
    params.update()
    dr.enable_grad(params[KEY])
    params.update()
    img = mi.render(scene, params, seed=3)
    dr.backward(dr.sum(img, axis=None))
    return np.array(dr.grad(params[KEY]), dtype=np.float64), np.array(img)


def test_new_data_of_the_same_range_keep_the_table_and_its_derivatives(monkeypatch):
    """A fit's steps with ``order='preintegrated'`` whose new data keep the least and largest values (an interior
    voxel moved: 0.5 -> 0.52 -> 0.47; or every interior one): before, each ``params.update()`` of the data
    cleared the table cache, so each step built the table again (1 table) and, for its gradient, the entries'
    range derivatives (2 forward passes of the build, 5 to 11 builds' time, review117); now the second step
    builds neither (0 and 0), and its image and gradient are those of a scene loaded afresh with the same
    data (the image bit for bit; the gradient within 1e-6 relatively, the replay's atomic sums). (session 36:
    one step of every interior voxel, not also one of three voxels first: the same cache key, range kept)"""
    from tests.test_review117 import _scene as uniform_scene

    counts = _counting(monkeypatch)
    data = DATA.copy()
    scene = uniform_scene(data, 64)
    _gradient_step(scene, data)
    assert counts == {"tables": 1, "derivatives": 1}
    interior = (data != data.min()) & (data != data.max())
    for change in (None,):
        new = data.copy()
        if change is None:
            new[interior] = np.clip(new[interior] * np.float32(1.01), data.min(), data.max())
        else:
            new[change] += np.float32(0.02)
        assert new.min() == data.min() and new.max() == data.max()
        g, img = _gradient_step(scene, new)
        print("after a step of the same range:", counts)
        assert counts == {"tables": 1, "derivatives": 1}
        fresh = uniform_scene(new, 64)
        g_fresh, img_fresh = _gradient_step(fresh, new)
        assert np.array_equal(img, img_fresh)
        assert np.allclose(g, g_fresh, rtol=1e-6, atol=1e-6 * np.abs(g_fresh).max())
        counts.update(tables=1, derivatives=1)  # (the fresh scene's own)
        data = new


# slow tier (session 36): [least] and [table size]; the default run keeps a table rebuilt when its range moves in
# [largest], its TF in [tf] and samples_per_voxel in [samples_per_voxel], each image a fresh scene's bit for bit
@pytest.mark.parametrize("change", [c if c in ("largest", "tf", "samples_per_voxel") else
                                    pytest.param(c, marks=pytest.mark.slow)
                                    for c in ["least", "largest", "tf", "table size", "samples_per_voxel"]])
def test_the_table_is_rebuilt_when_what_makes_it_changes(change, monkeypatch):
    """The kept table's cache key is honest: new data whose least (or largest) value moved (by 1e-3), another
    TF (a window's ``tf_hi`` by ``params.update()``), another table size (``set_options(preintegration_table=
    128)``) or another ``samples_per_voxel`` (``params.update()``, 2 -> 3) each builds a table, and the image is
    bit for bit that of a scene loaded afresh with the same data and options. (Checked against a key without the
    range: the least and largest cases then keep the stale table, and their images differ.)"""
    from tests.test_review117 import _scene as uniform_scene

    counts = _counting(monkeypatch)
    data = DATA.copy()
    tf = WINDOW if change == "tf" else None
    scene = uniform_scene(data, 64, tf)
    params = mi.traverse(scene)
    np.array(mi.render(scene, seed=3))
    assert counts["tables"] == 1
    options = {}
    if change in ("least", "largest"):
        new = data.copy()
        at = np.argmin(data) if change == "least" else np.argmax(data)
        new.flat[at] += np.float32(1e-3 if change == "least" else -1e-3)
        params[KEY] = mi.TensorXf(new[..., None])
        params.update()
        data = new
    elif change == "tf":
        name = next(k for k in params.keys() if k.endswith("tf_hi"))
        params[name] = 0.7
        params.update()
        tf = {**WINDOW, "tf_hi": 0.7}
    elif change == "table size":
        scene.integrator().set_options(preintegration_table=128)
        options = {"preintegration_table": 128}
    else:
        name = next(k for k in params.keys() if k.endswith("samples_per_voxel"))
        params[name] = 3.0
        params.update()
        options = {"samples_per_voxel": 3.0}
    img = np.array(mi.render(scene, seed=3))
    print(change, counts)
    assert counts["tables"] == 2
    assert np.array_equal(img, _fresh_image(data, 64, tf, **options))
