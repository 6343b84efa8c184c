r"""review192: the pre-integrated TF gradient's backward pass (issue 17, goal 3: a gradient at most 3 forward renders).

A user fits a linear TF's colours and opacities with ``order="preintegrated"`` (``mi.render(scene, params)``, then
``dr.backward``). Before, the backward pass marched the rays' primal once more (the forward render kept no final
state for a pre-integrated TF), and its replay took each sample's table entry adjoint by Dr.Jit's AD of the lookups'
zero-valued entries ``Z`` (:meth:`~rcq.volume.preintegrate.PreintegrationTable.tf_carried`), reading the segment's
front value a second time for a derivative of value 0: MNI, 256^2, 7-point TF: 4.32 forward renders idle (Session
22), 4.09 in CPU time on the loaded machine here. Now the forward render keeps its final state (the gradient plan's
bits), the replay leaves the front value's lookup out where the data are not differentiated, and the entries' adjoint
is written out (:class:`rcq.march.adjoint_tf.TableAdjoint`: one 4-wide scatter-add per bilinear corner, none for an
entry of opacity 0): 3.17 in CPU time alternated with it (BENCHMARKS.md, "review192").
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from rcq.march.adjoint import PACKED_BUDGET, expand_copies
from rcq.march.adjoint_tf import TableAdjoint
from rcq.renderer import VolumeRenderer
from rcq.volume.preintegrate import PreintegrationTable
from tests.test_gradients import PTS, _scene

# opacity 1 at the second point (entries of infinite depth: the table's depths, and partial segments of them read
# there) and 0 at the third (entries of opacity 0)
HARD = "0 0.1 0.2 0.9 0.05; 0.35 0.9 0.4 0.1 1; 0.7 0.3 0.8 0.5 0; 1 0.95 0.9 0.2 0.9"
KEYS = ("integrator.tf_points_color", "integrator.tf_points_alpha")
EPS = 2.0**-24


def _gradient(scene, w, seed=4):
    """mi.render with both TF arrays enabled, dr.backward of sum(w * image); the two gradients (NumPy)."""
    params = mi.traverse(scene)
    for k in KEYS:
        dr.enable_grad(params[k])
    params.update()
    img = mi.render(scene, params=params, seed=seed)
    dr.backward(dr.sum(img * mi.TensorXf(w)))
    out = [np.array(dr.grad(params[k]), dtype=np.float64) for k in KEYS]
    for k in KEYS:
        dr.set_grad(params[k], 0)
    return out


def _weights(scene, rng):
    with dr.suspend_grad():
        shape = np.array(mi.render(scene, seed=4)).shape
    return rng.uniform(0, 1, shape).astype(np.float32)


@pytest.fixture
def restore(monkeypatch):
    """Flags set through monkeypatch come back after the test."""
    return monkeypatch


def test_the_backward_pass_marches_no_primal_of_its_own(rng, restore):
    """mi.render then dr.backward of a pre-integrated TF's colours and opacities. Before (tf_final_preintegrated
    False): the backward pass traced two marches (its primal, then the replay). Now one (the replay, from the state
    the forward render kept), and the gradients are those of before: the same per-sample terms from the same primal
    bits, summed in another order only by the threads' copies of the entries' adjoint (a few float32 roundings of
    sums of at most a few hundred terms here: within 1e-5 of the largest; measured 0 to 1e-7)."""
    scene, _ = _scene(np.random.default_rng(3), {"tf": "linear", "tf_points": PTS, "order": "preintegrated",
                                                 "jitter": True})
    w = _weights(scene, rng)
    traces = []
    orig = VolumeRenderer.trace

    def counted(self, *a, **k):
        traces.append(k.get("replay") is not None)
        return orig(self, *a, **k)

    restore.setattr(VolumeRenderer, "trace", counted)
    out = {}
    for flag in (False, True):
        restore.setattr(VolumeRenderer, "tf_final_preintegrated", flag)
        del traces[:]
        out[flag] = _gradient(scene, w)
        # the forward render's trace, then the backward pass's
        backward = traces[1:]
        print(f"tf_final_preintegrated={flag}: backward traces {backward} (True: the replay)")
        assert backward == ([False, True] if not flag else [True])
    for a, b in zip(out[False], out[True], strict=True):
        assert np.abs(b).max() > 1e-3
        assert np.abs(a - b).max() <= 1e-5 * np.abs(b).max()


def _entries(scene, w, restore, explicit: bool, magnitude=None):
    """The entries' adjoint (4 per entry, and 1 per entry by the depth, or None) that the replay hands to the
    table's tf_gradient: TableAdjoint's sums (explicit) or Z's gradient by AD."""
    restore.setattr(VolumeRenderer, "table_explicit", explicit)
    restore.setattr(TableAdjoint, "magnitude", magnitude)
    seen, used = [], []
    orig = PreintegrationTable.tf_gradient
    orig_grad = TableAdjoint.gradient

    def tf_gradient(self, given=None):
        if given is None:
            Z, Zt = self._tf_delta[:2]
            with dr.resume_grad():
                given = (dr.grad(Z), None if Zt is None else dr.grad(Zt))
        seen.append(tuple(None if g is None else np.array(g, dtype=np.float64) for g in given))
        return orig(self, given)

    def gradient(self):
        used.append(True)
        return orig_grad(self)

    restore.setattr(PreintegrationTable, "tf_gradient", tf_gradient)
    restore.setattr(TableAdjoint, "gradient", gradient)
    _gradient(scene, w)
    assert len(seen) == 1 and bool(used) == explicit
    return seen[0]


# slow tier (session 35): [pts]; the default run keeps the entries' adjoint against the AD replay's on the hard TF
# (with jitter) in [hard-jitter] and at f = 3 on a table of 32 in [f3-n32]
@pytest.mark.parametrize("integrator", [
    pytest.param({"tf": "linear", "tf_points": PTS, "order": "preintegrated"}, marks=pytest.mark.slow),
    {"tf": "linear", "tf_points": HARD, "order": "preintegrated", "jitter": True},
    {"tf": "linear", "tf_points": PTS, "order": "preintegrated", "samples_per_voxel": 3.0, "preintegration_table": 32},
], ids=["pts", "hard-jitter", "f3-n32"])
def test_the_written_out_entries_adjoint_is_the_ad_replays(rng, restore, integrator):
    r"""The table entries' adjoint of the replay, entry by entry: TableAdjoint's sums (now) against the AD replay's
    gradient of Z (before), for each of the 4 channels and the depths.

    Bound, derived: both sum the same terms per entry e (each sample's corner weight times its channel's adjoint,
    the chain of TableAdjoint's docstring), each formed within 4 float32 roundings of its exact value by either path
    and the opacity's series differentiated within :math:`2^{-28}` relatively by AD; a float32 sum of :math:`S_e`
    terms of magnitudes summing to :math:`A_e` errs by at most :math:`(S_e - 1)\,\varepsilon A_e`. So
    :math:`|G_e - G'_e| \le (2 S_e + 16)\,\varepsilon A_e` with :math:`S_e` and :math:`A_e` counted and summed by
    the same replay (TableAdjoint.magnitude, "count" and "abs"). Measured: at most 0.22 of the bound. The hard case
    has entries of opacity 0 and 1, so the table's depths and their partial segments (jitter) are read: their
    adjoint is checked too, and is not all 0."""
    scene, _ = _scene(np.random.default_rng(3), integrator)
    w = _weights(scene, rng)
    ad = _entries(scene, w, restore, False)
    ex = _entries(scene, w, restore, True)
    A = _entries(scene, w, restore, True, "abs")
    S = _entries(scene, w, restore, True, "count")
    if integrator["tf_points"] == HARD:
        assert ad[1] is not None and np.abs(ad[1]).max() > 1e-4  # the depths' adjoint, of partial segments
    for j, name in enumerate(("entries", "depths")):
        if ad[j] is None:
            assert ex[j] is None
            continue
        bound = (2.0 * S[j] + 16.0) * EPS * A[j]
        diff = np.abs(ex[j] - ad[j])
        print(f"{name}: largest {np.abs(ad[j]).max():.3g}, largest difference {diff.max():.3g}, worst share of the "
              f"bound {np.max(diff / np.maximum(bound, 1e-300)):.3g}, most terms {S[j].max():.0f}")
        if j == 0:
            assert np.abs(ad[j]).max() > 1e-4
        assert np.all(diff <= bound)
        assert np.all(ad[j][A[j] == 0.0] == 0.0)  # no term (opacity 0, or no sample): 0 by AD too


def test_entries_of_opacity_zero_are_left_out_with_the_same_sums(rng, restore):
    """SKIP_CLEAR: a sample whose entry has opacity 0 (its colour's factor 1/alpha and the depth's derivative both
    0: an adjoint of 0) scatters nothing. The same entries' adjoint as every sample scattering, within the bound of
    the summation order (1e-6 of the largest: the adds left out are of zeros)."""
    scene, _ = _scene(np.random.default_rng(3), {"tf": "linear", "tf_points": HARD, "order": "preintegrated",
                                                 "jitter": True})
    w = _weights(scene, rng)
    restore.setattr(TableAdjoint, "SKIP_CLEAR", False)
    every = _entries(scene, w, restore, True)
    restore.setattr(TableAdjoint, "SKIP_CLEAR", True)
    skipped = _entries(scene, w, restore, True)
    zero = _entries(scene, w, restore, True, "count")[0] == 0.0  # (entries no term reaches)
    assert not np.all(zero)
    for a, b in zip(every, skipped, strict=True):
        assert np.abs(a).max() > 0.0
        assert np.abs(a - b).max() <= 1e-6 * np.abs(a).max()


def test_the_entries_adjoint_expands_where_its_copies_fit():
    """The scatter-adds' mode: LLVM expands the entries' adjoint (a copy per thread) where the copies, 20 bytes per
    entry, fit PACKED_BUDGET (a table of 1024^2, the 64-point TF's, on this machine's threads), else Dr.Jit's
    choice. Before: AD's Auto, which takes atomics above Dr.Jit's expand threshold (the 1024^2 table's replay 4.2
    forward marches, now 1.4)."""
    if dr.backend_v(mi.Float) != dr.JitBackend.LLVM:
        pytest.skip("Expand is the LLVM backend's")
    fits = lambda n: 20 * n * n * expand_copies() <= PACKED_BUDGET  # noqa: E731
    for n in (32, 256, 1024, 4096):
        assert TableAdjoint.default_mode(n) == (dr.ReduceMode.Expand if fits(n) else dr.ReduceMode.Auto), n
    assert TableAdjoint.default_mode(4096) == dr.ReduceMode.Auto  # 320 MiB a copy


def test_the_backward_pass_reads_the_checked_tf_arrays_back_no_more(rng, restore):
    """mi.render then dr.backward of the TF's arrays. Before (TF_CHECK_KEPT False): the backward pass read the
    arrays back to NumPy to check them against the options (2 reads), which waited for the forward render's march
    kernel before the replay was traced (MNI, loaded machine: 142 ms waited, the replay traced after). Now the
    arrays the forward render checked, the same Dr.Jit variables under the same options, are not read again: no
    read in the backward pass (the replay traced while the forward's kernel runs), and the same gradients."""
    import rcq.renderer as renderer

    scene, _ = _scene(np.random.default_rng(3), {"tf": "linear", "tf_points": PTS, "order": "preintegrated"})
    w = _weights(scene, rng)
    reads = []
    orig = renderer._check_tf_values

    def counted(opts, inputs):
        reads.append(sorted(inputs))
        return orig(opts, inputs)

    restore.setattr(renderer, "_check_tf_values", counted)
    out = {}
    for kept in (False, True):
        restore.setattr(renderer, "TF_CHECK_KEPT", kept)
        params = mi.traverse(scene)
        for k in KEYS:
            dr.enable_grad(params[k])
        params.update()
        img = mi.render(scene, params=params, seed=4)
        del reads[:]
        dr.backward(dr.sum(img * mi.TensorXf(w)))
        out[kept] = [np.array(dr.grad(params[k]), dtype=np.float64) for k in KEYS]
        for k in KEYS:
            dr.set_grad(params[k], 0)
        print(f"TF_CHECK_KEPT={kept}: {len(reads)} reads of the arrays in the backward pass")
        assert (len(reads) == 0) == kept
    for a, b in zip(out[False], out[True], strict=True):
        assert np.abs(a - b).max() <= 1e-5 * np.abs(a).max()


def test_a_tf_array_written_after_a_checked_gradient_is_still_refused(rng):
    """The check kept (TF_CHECK_KEPT): a gradient, then the user writes into the traversed opacities in place
    (``dr.scatter``) or assigns new ones, without ``params.update()``. The image is rendered with the options' TF,
    the arrays hold other values: refused as before (the write gives the array a new Dr.Jit variable, which the kept
    check does not know), saying to call params.update()."""
    from rcq.errors import OptionError
    from tests.test_review7 import _innermost

    key = "integrator.tf_points_alpha"
    for how in ("scatter", "assign"):
        scene, _ = _scene(np.random.default_rng(3), {"tf": "linear", "tf_points": PTS, "order": "preintegrated"})
        w = _weights(scene, rng)
        _gradient(scene, w)  # checked, and kept
        params = mi.traverse(scene)
        if how == "scatter":
            dr.scatter(params[key], 0.6, 1)
        else:
            params[key] = mi.Float([0.3, 0.2, 0.8, 0.4])
        dr.enable_grad(params[key])
        with pytest.raises(Exception) as e:
            img = mi.render(scene, params=params, seed=4)
            dr.backward(dr.sum(img * mi.TensorXf(w)))
        inner = _innermost(e.value)
        assert isinstance(inner, OptionError) and "call params.update()" in str(inner), how
