r"""review246: a TF fit's gradient takes the pre-integration table its forward render built (issue 17, goal 3).

A user fits a linear TF with ``order="preintegrated"`` as DiffDVR does: each step edits the TF's points
(``params.update()``), renders, and back-propagates. Goal 3 compares the gradient with a forward render of the same
image. review246 measured what each pays (BENCHMARKS.md review246; the MNI scan at 256^2, the 64-point TF's table of
1024^2): the table's build is one 1 M-lane kernel of about 3200 operations, 3.6 times the forward's march (190 of 53
ms at load 5). ``benchmarks/grad_cost_preintegrated.py`` edits nothing, so neither its forward nor its gradient
builds (4.4 to 5.6 forward renders); a fit's step builds in the gradient's render, and a forward of the same image
after the same edit builds too (1.73 forward renders with the build in both, load 5); a gradient after a forward of
the same TF builds nothing (0.87 of that forward). That last figure holds only while the table cache's key is the
TF's values, whatever their AD state: the gradient's render takes the TF's arrays with gradients enabled (the
parameters ``mi.render(scene, params)`` is given), the forward's without (``dr.suspend_grad``); a key that told
them apart would build the table again in every gradient after its forward (3.6 marches more), and a key that missed
an edit would differentiate a stale table (a wrong gradient, silently).

Checked here on a small scene (a 9-point TF, table 32, 8^2): after an edit, the forward builds once and the gradient
of the same TF builds nothing and takes the forward's table object; its gradient is the gradient with a table built
afresh for it bit for bit (one thread: the build is deterministic, so reuse changes no bit); an edit before a
gradient builds once, in it. How the test was checked to fail: the table cache cleared between the forward and
the gradient (a stand-in for a key that tells the two renders apart) makes the gradient build (2 builds, not 1).

And ``rcq.march.adjoint_tf.COMPACT_TABLE`` (shipped off: measured no faster under load, BENCHMARKS.md review246):
the replay's sums into the tiles of the cells the render marked equal the whole table's bit for bit on one thread
(the same terms in the same order). Checked to fail: marks set at opacity > 0.5 instead of > 0 (a sample's terms
dropped where its cell is not marked) differ in 27 of the 27 components.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

KEYS = ("integrator.tf_points_color", "integrator.tf_points_alpha")


def _fit_scene(rng):
    from tests.test_gradients import _scene

    x = np.linspace(0.0, 1.0, 9)
    # hard values besides random ones: an opacity of exactly 0 at the ends, 1 inside, colours at 0 and 1
    alpha = rng.uniform(0.05, 0.9, 9)
    alpha[0] = alpha[-1] = 0.0
    alpha[4] = 1.0
    color = rng.uniform(0, 1, (9, 3))
    color[2] = (0.0, 1.0, 0.0)
    pts = np.column_stack([x, color, alpha])
    integrator = {"tf": "linear", "tf_points": "; ".join(" ".join(f"{v:.9g}" for v in r) for r in pts),
                  "order": "preintegrated", "preintegration_table": 32}
    data = rng.uniform(0, 1, (4, 5, 6)).astype(np.float32)
    data[0, 0, 0], data[-1, -1, -1] = 0.0, 1.0
    return _scene(rng, integrator, data=data)[0]


def _counting(monkeypatch):
    """A list that gets one item per table built (``PreintegrationTable`` builds through ``build_tables``)."""
    from rcq.volume import preintegrate as P

    built = []
    orig = P.build_tables

    def counted(*a, **k):
        built.append(a[3])  # (the table's n)
        return orig(*a, **k)

    monkeypatch.setattr(P, "build_tables", counted)
    return built


def _edit(params, factor):
    """A fit's step: every opacity but those at 0 and 1 times ``factor``."""
    a = np.array(dr.detach(params[KEYS[1]]), np.float32)
    inner = (a > 0.0) & (a < 1.0)
    a[inner] *= np.float32(factor)
    params[KEYS[1]] = mi.Float(a)
    for k in KEYS:
        dr.enable_grad(params[k])
    params.update()


def _gradient(scene, params):
    img = mi.render(scene, params, seed=3)
    dr.backward(dr.sum(img, axis=None))
    out = [np.array(dr.grad(params[k]), np.float64) for k in KEYS]
    for k in KEYS:
        dr.set_grad(params[k], 0)
    return out


def test_the_gradient_after_a_forward_of_the_same_tf_builds_no_table(rng, monkeypatch, one_thread):
    scene = _fit_scene(rng)
    R = scene.integrator().renderer
    params = mi.traverse(scene)
    built = _counting(monkeypatch)
    _edit(params, 0.75)
    with dr.suspend_grad():
        dr.eval(mi.render(scene, seed=3))
    assert built == [32], built  # the edit builds, in the forward
    table = R.plan(scene).table
    g = _gradient(scene, params)
    assert built == [32], f"the gradient of the forward's TF built the table again: {len(built)} builds"
    assert R.plan(scene).table is table
    assert np.abs(g[1]).max() > 0 and np.abs(g[0]).max() > 0  # (a gradient that reached the table's entries)

    # the same gradient with a table built afresh for it: reuse changes no bit
    R.caches["table"].clear()
    fresh = _gradient(scene, params)
    assert len(built) == 2
    for a, b in zip(g, fresh, strict=True):
        np.testing.assert_array_equal(a, b)

    # an edit before a gradient: one build, in the gradient's render, and another gradient
    _edit(params, 0.5)
    moved = _gradient(scene, params)
    assert len(built) == 3, built
    assert R.plan(scene).table is not table
    assert np.abs(moved[1] - g[1]).max() > 0


def test_compact_table_sums_change_no_bit_of_the_gradient(rng, monkeypatch, one_thread):
    """(review246, ``rcq.march.adjoint_tf.COMPACT_TABLE``) The gradient's render marks the cells its lookups read
    and the replay sums the entries' adjoint into their tiles alone: the same terms in the same order into the same
    float32 sums, so on one thread the same bits as the whole table's sums, at both TFs' tables (the entries the
    compacted sums hold must be every entry the replay reaches: a miss drops a sample's terms, and this fails)."""
    from rcq.march import adjoint_tf as AT

    scene = _fit_scene(rng)
    params = mi.traverse(scene)
    _edit(params, 0.9)
    seen = []
    orig = AT.TableAdjoint.gradient

    def kept(self):
        seen.append(self.entries is not None)
        return orig(self)

    monkeypatch.setattr(AT.TableAdjoint, "gradient", kept)
    out = {}
    for on in (False, True):
        monkeypatch.setattr(AT, "COMPACT_TABLE", on)
        out[on] = _gradient(scene, params)
    assert seen == [False, True]  # (the switch took the compacted sums)
    for a, b in zip(out[True], out[False], strict=True):
        assert np.abs(b).max() > 0
        np.testing.assert_array_equal(a, b)
