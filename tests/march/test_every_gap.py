"""Every empty gap, found lazily (rcq.march.skip.gap_walker, ``Skipper.every_gap``), and the walk's K longest
gaps (the ``skip_gaps`` option): the same image bit for bit as skipping off, and fewer samples than the walk's
longest gap alone.

The scene: three slabs of random values across the view (z), each 6 voxels thick, with empty blocks between.
Blocks of 8 along z read one voxel beyond their ends, so the slabs at z 4..9, 30..35 and 52..57 make blocks
0, 1 | 3, 4 | 6, 7 non-empty and blocks 2 and 5 empty: two interior gaps of one block each per ray. The
longest-gap walk jumps one of them, the lazy walk both.

Can-fail: a non-empty block marked empty (the slab's middle block) changes the image when the lazy walk
jumps it (``test_a_wrong_gap_changes_the_image``), so the equality above is not vacuous.
"""

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from rcq.io.scene import render
from rcq.march.skip import Skipper
from tests import test_gradients_skip
from tests.conftest import grid_scene
from tests.march import test_adaptive, test_extent, test_skip, test_volumes, test_wrap_skip

TF = "0 0 0 0 0; 0.1 0.2 0.4 0.9 0.05; 1 1 0.8 0.3 0.3"
SLABS = (4, 30, 52)


def _slabs(rng, n_xy=16):
    data = np.zeros((64, n_xy, n_xy), np.float32)
    for z0 in SLABS:
        data[z0:z0 + 6] = rng.uniform(0.2, 1.0, (6, n_xy, n_xy))
    return data


def _scene(data, integrator, scale=1.0, light=False, albedo=0.0):
    sensor = {"type": "orthographic",
              "to_world": mi.ScalarTransform4f().look_at(origin=[0.05, 0.1, 5], target=[0, 0, 0], up=[0, 1, 0])
              @ mi.ScalarTransform4f().scale([0.5, 0.5, 1]),
              "film": {"type": "hdrfilm", "width": 24, "height": 24, "rfilter": {"type": "box"}},
              "sampler": {"type": "independent", "sample_count": 1}}
    d = grid_scene(data, sensor=sensor, env=[1, 1, 1], integrator=integrator, scale=scale, albedo=albedo)
    if light:
        d["sun"] = {"type": "directional", "direction": [0.3, -0.5, -1.0], "irradiance": 2.0}
    return mi.load_dict(d)


def _render(scene, skip, monkeypatch, every_gap=False, per_sample=False, gap_count=1):
    monkeypatch.setattr(Skipper, "every_gap", every_gap)
    monkeypatch.setattr(Skipper, "per_sample", per_sample)
    r = scene.integrator().renderer
    r.set_options(empty_space_skipping=skip, skip_gaps=gap_count)
    r.count_samples = True
    img = render(scene, seed=2)
    return img, float(dr.sum(r.last_steps)[0])


CASES = {
    "post": {},
    "post, back to front": {"compositing": "back_to_front"},
    "post, fixed point": {"accumulation_bits": 12},
    "post, fixed point, f = 1": {"accumulation_bits": 12, "samples_per_voxel": 1.0},
    "post, jitter": {"jitter": True},
    "post, jitter, back to front, f = 0.5": {"jitter": True, "compositing": "back_to_front", "samples_per_voxel": 0.5},
    "post, phong": {"shading": "phong"},
    "pre": {"order": "pre"},
    "pre, goss, back to front": {"order": "pre", "interpolation": "goss", "compositing": "back_to_front"},
    "physical": {"tf": "none"},
    "physical, back to front, jitter": {"tf": "none", "compositing": "back_to_front", "jitter": True},
    "physical, single scattering": {"tf": "none", "albedo": 0.7},
}


# slow tier (session 34): four cases of several settings, each of whose settings the default run keeps here alone:
# f = 1 (post, fixed point), jitter with back to front at f = 0.5 (post, jitter; post, back to front), goss with back to
# front (pre; goss in test_iso_skipping_with_every_gap), physical with back to front and jitter (physical; post, jitter)
_CASES_KEPT = ("post", "post, back to front", "post, fixed point", "post, jitter", "post, phong", "pre", "physical",
               "physical, single scattering")


@pytest.mark.parametrize("case", [c if c in _CASES_KEPT else pytest.param(c, marks=pytest.mark.slow) for c in CASES])
def test_every_gap_changes_no_bit_and_takes_fewer_samples(rng, monkeypatch, case):
    options = dict(CASES[case])
    integ = {"type": "raycast", "termination": 0.0}
    physical = options.pop("tf", None) == "none"
    if not physical:
        integ.update(tf="linear", tf_points=TF)
    albedo = options.pop("albedo", 0.0)
    scene = _scene(_slabs(rng), integ, scale=2.0 if physical else 1.0, albedo=albedo,
                   light=albedo > 0.0 or options.get("shading") == "phong")
    scene.integrator().set_options(**options)
    off, n_off = _render(scene, False, monkeypatch)
    longest, n_longest = _render(scene, True, monkeypatch)
    every, n_every = _render(scene, True, monkeypatch, every_gap=True)
    two, n_two = _render(scene, True, monkeypatch, gap_count=2)  # the walk's two longest gaps: both
    assert np.array_equal(off, longest) and np.array_equal(off, every) and np.array_equal(off, two)
    assert n_two == n_every  # the same gaps by the same rule
    assert float(np.abs(off).max()) > 0.0
    # Of the 8 blocks along z the longest gap leaves 7 to march, every gap 6: 6/7 of the samples,
    # plus the segments at the gaps' edges that straddle a block face (a segment is jumped only when
    # it lies wholly inside the gap): measured 0.868 at f = 2, 0.90 at f = 0.5.
    assert n_every < 0.95 * n_longest
    assert n_every > 0.8 * n_longest  # no more than the two gaps were jumped
    assert n_longest < 0.95 * n_off


@pytest.mark.parametrize("options", [{}, {"compositing": "back_to_front"}])
def test_every_gap_takes_about_what_the_per_sample_jump_takes(rng, monkeypatch, options):
    # The per-sample jump takes every empty block's whole segments one block at a time, the lazy walk
    # every run of them at once. The jump also drops the segment that begins within the nudge (a quarter
    # voxel) before an empty block, whose probe lands in it; the walk's gap begins where the walk stands
    # (visit_range's rule). Here the block faces fall on segment starts (f = 2, axis-aligned): the walk
    # visits at most one segment more per gap, two per ray.
    scene = _scene(_slabs(rng), {"type": "raycast", "termination": 0.0, "tf": "linear", "tf_points": TF})
    scene.integrator().set_options(**options)
    _, n_longest = _render(scene, True, monkeypatch)
    every, n_every = _render(scene, True, monkeypatch, every_gap=True)
    jumps, n_jumps = _render(scene, True, monkeypatch, per_sample=True)
    rays = 24 * 24
    assert np.array_equal(every, jumps)
    assert n_jumps - 2 * rays <= n_every <= n_jumps + 2 * rays
    assert n_longest - n_every > 10 * rays  # each gap is one block: 16 segments at f = 2, less the edges


# slow tier (session 35): [options1] and [options2]; the default run keeps the rotated view's many gaps (every gap and
# the k longest) in [options0], and back to front, jitter and fixed point under every gap and the two longest in
# ::test_every_gap_changes_no_bit_and_takes_fewer_samples
@pytest.mark.parametrize("options", [{}, pytest.param({"compositing": "back_to_front", "jitter": True},
                                                      marks=pytest.mark.slow),
                                     pytest.param({"accumulation_bits": 12}, marks=pytest.mark.slow)])
def test_many_gaps_per_ray_with_a_rotated_view(rng, monkeypatch, options):
    # Five slabs seen obliquely: rays cross several gaps of various lengths, some shorter than a segment
    # (passed over) and block edges at every angle. Coarse f = 0.5 makes an off-by-one segment visible.
    data = np.zeros((96, 24, 24), np.float32)
    for z0 in (2, 21, 40, 59, 80):
        data[z0:z0 + 4] = rng.uniform(0.3, 1.0, (4, 24, 24))
    data[45:47, 5:9, 5:9] = 0.0  # a hole: the slab's blocks keep it non-empty
    sensor = {"type": "perspective", "fov": 40,
              "film": {"type": "hdrfilm", "width": 32, "height": 32, "rfilter": {"type": "box"}},
              "to_world": mi.ScalarTransform4f().look_at(origin=[1.2, 0.9, 3.4], target=[0, 0, 0], up=[0, 1, 0]),
              "sampler": {"type": "independent", "sample_count": 1}}
    scene = mi.load_dict(grid_scene(data, sensor=sensor, env=[0.2, 0.2, 0.2], integrator={
        "type": "raycast", "tf": "linear", "tf_points": TF, "samples_per_voxel": 0.5, "termination": 0.0}))
    scene.integrator().set_options(**options)
    off, n_off = _render(scene, False, monkeypatch)
    longest, n_longest = _render(scene, True, monkeypatch)
    every, n_every = _render(scene, True, monkeypatch, every_gap=True)
    assert np.array_equal(off, longest) and np.array_equal(off, every), options
    assert n_every < 0.9 * n_longest, options
    counts = [n_longest]
    for k in (2, 3, 4):  # the k longest: four gaps per ray, so k = 4 takes what the lazy walk takes
        img, n_k = _render(scene, True, monkeypatch, gap_count=k)
        assert np.array_equal(off, img), (options, k)
        counts.append(n_k)
    assert counts == sorted(counts, reverse=True) and counts[1] < counts[0], (options, counts)
    assert counts[3] <= n_every, (options, counts, n_every)


def test_a_wrong_gap_changes_the_image(rng, monkeypatch):
    # Slabs at z 4..9, 22..27 and 52..57: blocks 0 to 3 and 6, 7 non-empty, 4 and 5 empty (the one gap).
    # Block 2 (it holds z 22, 23 of the middle slab) marked empty as well: a one-block gap before the
    # two-block one. The longest-gap walk jumps 4..5 only and gives the right image all the same; the
    # lazy walk jumps block 2 too, drops its samples, and the image changes.
    import rcq.renderer as renderer_module

    data = _slabs(rng)
    data[:] = 0.0
    for z0 in (4, 22, 52):
        data[z0:z0 + 6] = rng.uniform(0.2, 1.0, (6, 16, 16))
    scene = _scene(data, {"type": "raycast", "termination": 0.0, "tf": "linear", "tf_points": TF})
    off, _ = _render(scene, False, monkeypatch)

    def wrong(empty, res, wrap="clamp"):
        assert empty[4:6].all() and not empty[[0, 1, 2, 3, 6, 7]].any()
        empty = empty.copy()
        empty[2] = True
        return Skipper(empty, res, wrap=wrap)

    monkeypatch.setattr(renderer_module, "Skipper", wrong)
    scene.integrator().renderer.caches["skip"].clear()
    longest, _ = _render(scene, True, monkeypatch)
    every, _ = _render(scene, True, monkeypatch, every_gap=True)
    two, _ = _render(scene, True, monkeypatch, gap_count=2)
    assert np.array_equal(off, longest)  # the wrong block is not in the longest gap
    assert not np.array_equal(off, every) and not np.array_equal(off, two)


# The existing skipping tests, again with every gap on.
#
# review317: the default run keeps a part of each product below (each case with one wrap mode; the volumes and
# the gradients of each order), the rest are marked slow (`bash run.sh test -m slow`): the lazy walk is the
# same code in every case (rcq.march.skip.gap_walker), and what each case adds (its march, its replay) is checked
# without every_gap by the test it calls, in the default run. The file's own tests above (the slabs, the rotated
# view, the wrong gap) stay whole, and so do the error_target and tight-bounds products. In the lead's run of
# session 32 (cold kernel cache, load 8 to 12) the products below took 562 worker-seconds; 229 of them are left
# in the default run (the 19 marked slow: 334).


def _slow_but(params, keep, names=1):
    """``params`` (of ``names`` argument names) as pytest params, those whose index is not in ``keep`` marked
    slow."""
    return [p if i in keep else pytest.param(*(p if names > 1 else (p,)), marks=pytest.mark.slow)
            for i, p in enumerate(params)]

# pre-integrated keeps only leading and trailing space, as before
# post, phong, pre with goss, fixed point, preintegrated with back to front and jitter (their siblings: slow)
# slow tier (session 35): [d0] and [d4] (post; post, fixed point); the default run keeps every gap in post and in
# fixed point in ::test_every_gap_changes_no_bit_and_takes_fewer_samples, the iso scene with every gap in [d1]
@pytest.mark.parametrize("d", _slow_but(test_skip.ISO_CASES, {1, 3, 7}))
def test_iso_skipping_with_every_gap(monkeypatch, d):
    monkeypatch.setattr(Skipper, "every_gap", True)
    test_skip.test_skipping_changes_no_bit(d)


@pytest.mark.parametrize("options", [{}, {"compositing": "back_to_front"}, {"jitter": True},
                                     {"samples_per_voxel": 1.0, "accumulation_bits": 12}])
def test_tight_bounds_with_every_gap(rng, monkeypatch, options):
    monkeypatch.setattr(Skipper, "every_gap", True)
    test_skip.test_walk_and_gap_bounds_are_tight_enough(rng, options)


# every case under one wrap mode, the two modes in turn (the other seven: slow)
_WRAP_CASES = [(case, wrap) for case in test_wrap_skip.CASES for wrap in ("repeat", "mirror")]
_WRAP_KEPT = {2 * i + i % 2 for i in range(len(test_wrap_skip.CASES))}  # physical-repeat, post-mirror, ...


@pytest.mark.parametrize("case, wrap", _slow_but(_WRAP_CASES, _WRAP_KEPT, 2),
                         ids=[f"{c}-{w}" for c, w in _WRAP_CASES])
def test_wrap_skipping_with_every_gap(rng, monkeypatch, wrap, case):
    monkeypatch.setattr(Skipper, "every_gap", True)
    test_wrap_skip.test_skipping_changes_no_bit_under_wrap(rng, wrap, case)


# post (back to front, pre, preintegrated and fixed point: slow)
# slow tier (session 35): [options3] (preintegrated, 1.4 s cold); the default run keeps two volumes with every gap
# in [options0], and preintegrated with every gap in ::test_iso_skipping_with_every_gap
@pytest.mark.parametrize("options", _slow_but([{}, {"compositing": "back_to_front"}, {"order": "pre"},
                                               {"order": "preintegrated"}, {"accumulation_bits": 12}], {0}))
def test_two_volumes_with_every_gap(monkeypatch, options):
    monkeypatch.setattr(Skipper, "every_gap", True)
    test_volumes.test_skipping_changes_no_bit_with_two_volumes(options)


# the TF's colours and the data (post), the opacities with early termination, pre-classified data, physical data
# and scale (phong, goss, preintegrated and the others: slow)
@pytest.mark.parametrize("case", _slow_but(test_gradients_skip.CASES, {0, 2, 6, 9, 10, 11}),
                         ids=[test_gradients_skip._id(c) for c in test_gradients_skip.CASES])
def test_gradients_with_every_gap(monkeypatch, case):
    # The replay runs the march's loop again, jumps included: the gradient with skipping on equals the
    # one without (one ray: bit for bit).
    monkeypatch.setattr(Skipper, "every_gap", True)
    test_gradients_skip.test_kept_skipping_gives_the_gradient_without_skipping(case)


def test_the_gradient_through_several_gaps(monkeypatch):
    # The slabs (two gaps per ray): the replay jumps both, as the primal did; the gradient of the TF's
    # opacities equals the one without skipping, bit for bit, ray by ray (one ray per render).
    key = "integrator.tf_points_alpha"
    data = _slabs(np.random.default_rng(7))
    grads = {}
    for name, skip, lazy in (("off", False, False), ("every", True, True)):
        monkeypatch.setattr(Skipper, "every_gap", lazy)
        scene = _scene(data, {"type": "raycast", "termination": 0.0, "tf": "linear", "tf_points": TF})
        grads[name] = [test_gradients_skip._gradient(scene, key, skip, n=n, seed=seed)[0]
                       for n, seed in ((1, 1), (1, 2), (64, 3))]
    assert np.abs(grads["off"][2]).max() > 1e-4
    for one_off, one_every in zip(grads["off"][:2], grads["every"][:2], strict=True):
        assert np.array_equal(one_off, one_every)
    scale = np.abs(grads["off"][2]).max()
    assert np.abs(grads["off"][2] - grads["every"][2]).max() <= test_gradients_skip.RTOL * scale


# slow tier (session 34): Phong (1.6 s cold); the default run keeps every gap under Phong in
# test_every_gap_changes_no_bit_and_takes_fewer_samples[post, phong], error_target with every gap in the other four
@pytest.mark.parametrize("options", [{}, {"compositing": "back_to_front"}, {"accumulation_bits": 12}, {"jitter": True},
                                     pytest.param({"shading": "phong"}, marks=pytest.mark.slow)])
def test_error_target_with_every_gap(monkeypatch, options):
    # error_target walks before the march for its step: the lazy walk then starts unseeded (gap_walker).
    monkeypatch.setattr(Skipper, "every_gap", True)
    test_adaptive.test_skipping_changes_no_bit_with_error_target(options)


# slow tier (session 35): each case under the other wrap mode (4 of 8); the default run keeps every case once, the
# two wrap modes in turn, in [physical-repeat], [post-mirror], [post, back to front, jitter-repeat] and
# [post, fixed point-mirror]
_WRAP3 = [(c, w) for c in ["physical", "post", "post, back to front, jitter", "post, fixed point"]
          for w in ("repeat", "mirror")]


@pytest.mark.parametrize("case, wrap", _slow_but(_WRAP3, {0, 3, 4, 7}, 2), ids=[f"{c}-{w}" for c, w in _WRAP3])
def test_wrap_skipping_with_three_gaps_kept(rng, monkeypatch, wrap, case):
    monkeypatch.setitem(test_wrap_skip.CASES, case, {**test_wrap_skip.CASES[case], "skip_gaps": 3})
    test_wrap_skip.test_skipping_changes_no_bit_under_wrap(rng, wrap, case)


# slow tier (session 36): [tf=linear-tf_points_alpha] and [tf=linear-data]; the default run keeps the replay with three
# gaps kept in [tf=linear-tf_points_color], the opacities' and the data's gradients through every gap in
# ::test_gradients_with_every_gap
@pytest.mark.parametrize("case", _slow_but(test_gradients_skip.CASES[:3], {0}),
                         ids=[test_gradients_skip._id(c) for c in test_gradients_skip.CASES[:3]])
def test_gradients_with_three_gaps_kept(case):
    integrator, light, key = case
    test_gradients_skip.test_kept_skipping_gives_the_gradient_without_skipping(
        ({**integrator, "skip_gaps": 3}, light, key))


@pytest.mark.parametrize("bad", [9, -1, "two", 1.5])  # (0 is auto since review208: tests/test_review208.py)
def test_skip_gaps_refuses_what_it_cannot_keep(bad):
    from rcq.errors import OptionError
    from rcq.options import RaycastOptions

    with pytest.raises(OptionError, match="skip_gaps"):
        RaycastOptions(skip_gaps=bad)


# slow tier (session 36): [options1] and [options2] (back to front, fixed point); the default run keeps error_target's
# walk with the K longest gaps kept in [options0], error_target with every gap in back to front and in fixed point
# in ::test_error_target_with_every_gap
@pytest.mark.parametrize("options", _slow_but([{"skip_gaps": 3}, {"skip_gaps": 3, "compositing": "back_to_front"},
                                               {"skip_gaps": 2, "accumulation_bits": 12}], {0}))
def test_error_target_with_several_gaps_kept(options):
    # error_target's walk keeps the K longest gaps for the march (the walk that sums the bound).
    test_adaptive.test_skipping_changes_no_bit_with_error_target(options)


@pytest.mark.parametrize("d", [
    {"order": "post", "options": {"skip_gaps": 4}},
    {"order": "pre", "options": {"skip_gaps": 2, "interpolation": "goss", "compositing": "back_to_front"}},
    {"order": "post", "options": {"skip_gaps": 3, "jitter": True, "accumulation_bits": 12}},
    # slow tier (session 36): [d3]; the default run keeps preintegrated's leading and trailing space (all it skips,
    # whatever skip_gaps) in ::test_iso_skipping_with_every_gap
    pytest.param({"order": "preintegrated", "options": {"skip_gaps": 3}}, marks=pytest.mark.slow),
])
def test_iso_skipping_with_several_gaps_kept(d):
    test_skip.test_skipping_changes_no_bit(d)


@pytest.mark.parametrize("options", [{"skip_gaps": 2}, {"skip_gaps": 2, "compositing": "back_to_front"},
                                     {"skip_gaps": 3, "jitter": True},
                                     {"skip_gaps": 2, "samples_per_voxel": 1.0, "accumulation_bits": 12}])
def test_tight_bounds_with_several_gaps_kept(rng, options):
    test_skip.test_walk_and_gap_bounds_are_tight_enough(rng, options)


# slow tier (session 35): [options1] and [options2]; the default run keeps two volumes with gaps kept in [options0],
# back to front and pre with several gaps kept in ::test_iso_skipping_with_several_gaps_kept
@pytest.mark.parametrize("options", _slow_but([{"skip_gaps": 3}, {"skip_gaps": 3, "compositing": "back_to_front"},
                                               {"skip_gaps": 2, "order": "pre"}], {0}))
def test_two_volumes_with_several_gaps_kept(options):
    test_volumes.test_skipping_changes_no_bit_with_two_volumes(options)


# slow tier (session 35): [lazy-sphere in a larger grid] and [3 longest-torus mesh]; the default run keeps each
# case and each mode once, in [lazy-torus mesh] and [3 longest-sphere in a larger grid]
_GENERAL = [(m, c) for m in ("lazy", "3 longest") for c in ("sphere in a larger grid", "torus mesh")]


@pytest.mark.parametrize("mode, case", _slow_but(_GENERAL, {1, 2}, 2), ids=[f"{m}-{c}" for m, c in _GENERAL])
def test_general_path_with_every_gap(tmp_path, monkeypatch, case, mode):
    # the medium in pieces along each ray (a torus: two), each piece marched with its own walk
    if mode == "lazy":
        monkeypatch.setattr(Skipper, "every_gap", True)
    else:
        monkeypatch.setattr(test_extent, "_scene", lambda integrator, _s=test_extent._scene, **kw: _s(
            integrator={**integrator, "skip_gaps": 3}, **kw))
    test_extent.test_skipping_stays_exact_on_the_general_path(tmp_path, case)
