"""review208 (issue 19): every empty gap skipped by default, where that costs less than it saves.

What a user did: rendered a sparse scene (separate objects along the view, sparse balls) with the defaults. Each
ray jumped only its longest empty gap (``skip_gaps`` 1 was the default): on the five slabs below, seen obliquely,
the march took 1.18 times the samples of ``skip_gaps`` 4 (1.23 seen by an orthographic camera); on 40 sparse balls
1.12 times (BENCHMARKS.md, "review208"), though the K longest gaps are exact and the option existed. Now the default
``skip_gaps`` is 0 (``auto``): per scene and camera the renderer estimates from the block flags, on the host, the
time of each K (:func:`rcq.march.skip.choose_gap_count`) and takes the least, K = 1 (today's kernel) unless another
saves more than 5 %; the image stays the same bits as with skipping off.

Can-fail: on main (default 1) the default's samples equal ``skip_gaps=1``'s, so
``test_the_default_jumps_every_gap_of_a_sparse_scene`` fails; the estimate's expectations are derived by hand below.
"""

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from rcq.errors import OptionError
from rcq.io.scene import render
from rcq.march import skip
from rcq.options import RaycastOptions
from tests.conftest import grid_scene

TF = "0 0 0 0 0; 0.1 0.2 0.4 0.9 0.05; 1 1 0.8 0.3 0.3"
#: non-empty block columns (x) of the hand-made flags: gaps of 4, 1, 4 and 2 blocks in a span of 16
COLUMNS = (0, 5, 7, 12, 15)


def _columns():
    empty = np.ones((16, 16, 16), bool)  # (z, y, x)
    empty[:, :, list(COLUMNS)] = False
    return empty


def test_gains_of_walls_seen_along_their_normal():
    # A camera 50 box sizes away on the x axis: its rays through the cube are within 0.6 degrees of x, each
    # crosses all 16 block columns, and its times scale with x, so each ray's gaps are the columns' gaps in
    # proportion: 4, 4, 2, 1 blocks of 16. The K longest hold (4, 8, 10, 11) / 16 of the span: S = 0.25, 0.5,
    # 0.625, 0.6875, and no more for K > 4. Probes every half block put 2 in each block (one more or less where a
    # ray's probes straddle a face: 1/32 of the span).
    S = skip.gap_gains(_columns(), origin=(-50.0, 0.5, 0.5))
    expected = np.array([0.0, 4, 8, 10, 11, 11, 11, 11, 11]) / 16.0
    assert np.allclose(S, expected, atol=1.0 / 32.0), S
    # seen along y (or z) every ray lies in one column or between two: inside a wall or in empty space, no
    # interior gap at all
    assert np.array_equal(skip.gap_gains(_columns(), origin=(0.5, -50.0, 0.5)), np.zeros(9))
    assert np.array_equal(skip.gap_gains(_columns(), origin=(0.5, 0.5, 60.0)), np.zeros(9))
    # without a camera: the lines along x and the body diagonals cross the walls, those along y and z do not
    S = skip.gap_gains(_columns())
    assert 0.0 < S[1] < S[2] < S[4] < 0.69


def test_the_choice_weighs_samples_against_compares():
    # Along x the times are, in one sample's units (choose_gap_count's model, f = 2, k = 8: a probe 8 samples),
    # walk c_W W (1 + c_w (K - 1)) plus samples (32 - 2 S_K 16) 8 (1 + c_s (K - 1)) per ray: the samples
    # fall to 0.75, 0.5, 0.375, 0.3125 of the span for K = 1, 2, 3, 4, so 4 is least (5 and up only add compares).
    assert skip.choose_gap_count(_columns(), 2.0, origin=(-50.0, 0.5, 0.5)) == 4
    times = skip.gap_times(_columns(), 2.0, origin=(-50.0, 0.5, 0.5))
    assert times[0] == 1.0 and times[3] == min(times) and times[3] < times[4] < times[7]
    # no interior gap (seen along y): K = 1, the kernel of before
    assert skip.choose_gap_count(_columns(), 2.0, origin=(0.5, -50.0, 0.5)) == 1
    times = skip.gap_times(_columns(), 2.0, origin=(0.5, -50.0, 0.5))  # only the compares' costs
    assert times[0] == 1.0 and all(a < b for a, b in zip(times, times[1:], strict=False))
    # a gain under the margin stays with K = 1: besides the longest gap (20 blocks of a span of 64) one of a
    # block, S = 20/64 and 21/64: K = 2 would take 43/44 of K = 1's samples, 2.3 % fewer, for 1.7 % more a sample
    empty = np.ones((4, 4, 64), bool)
    empty[:, :, list(range(10)) + list(range(11, 30)) + list(range(50, 64))] = False
    gains = skip.gap_gains(empty, origin=(-50.0, 0.5, 0.5))
    assert np.allclose(gains[1:3], [20 / 64, 21 / 64], atol=1 / 128), gains
    assert skip.choose_gap_count(empty, 2.0, origin=(-50.0, 0.5, 0.5)) == 1
    # nothing non-empty: nothing to choose
    assert skip.choose_gap_count(np.ones((4, 4, 4), bool), 2.0) == 1


def _slabs(rng):
    data = np.zeros((96, 24, 24), np.float32)
    for z0 in (2, 21, 40, 59, 80):  # five slabs across z, empty blocks between: four gaps per ray
        data[z0:z0 + 4] = rng.uniform(0.3, 1.0, (4, 24, 24))
    return data


def _sensor(kind):
    film = {"type": "hdrfilm", "width": 32, "height": 32, "rfilter": {"type": "box"}}
    sampler = {"type": "independent", "sample_count": 1}
    if kind == "perspective":
        return {"type": "perspective", "fov": 40, "film": film, "sampler": sampler,
                "to_world": mi.ScalarTransform4f().look_at(origin=[1.2, 0.9, 3.4], target=[0, 0, 0], up=[0, 1, 0])}
    return {"type": "orthographic", "film": film, "sampler": sampler,
            "to_world": mi.ScalarTransform4f().look_at(origin=[0.3, 0.2, 5], target=[0, 0, 0], up=[0, 1, 0])
            @ mi.ScalarTransform4f().scale([0.8, 0.8, 1])}


def _render(scene, **options):
    r = scene.integrator().renderer
    r.set_options(**options)
    r.count_samples = True
    img = render(scene, seed=3)
    return img, float(dr.sum(r.last_steps)[0])


CASES = {
    "post": {},
    "post, back to front, jitter": {"compositing": "back_to_front", "jitter": True},
    "post, fixed point 12": {"accumulation_bits": 12},
    "post, fixed point, back to front, f = 1": {"accumulation_bits": 12, "compositing": "back_to_front",
                                                "samples_per_voxel": 1.0},
    "post, error target": {"error_target": 1.0 / 255.0},
    "pre, goss": {"order": "pre", "interpolation": "goss"},
    "physical": {"tf": "none"},
    "physical, back to front": {"tf": "none", "compositing": "back_to_front"},
}


def _kept_208(i: int, case: str, sensor: str) -> bool:
    """(session 34) The default run's parametrisations: "post" with both sensors, each other case with one (the
    sensors alternating down the list): every option and both cameras' gap estimates still seen there."""
    return case == "post" or sensor == ("perspective", "orthographic")[i % 2]


# slow tier (session 34): the default run keeps every case once and both sensors here (:func:`_kept_208`)
@pytest.mark.parametrize("case,sensor", [pytest.param(c, s, id=f"{c}-{s}",
                                                      marks=() if _kept_208(i, c, s) else pytest.mark.slow)
                                         for i, c in enumerate(CASES) for s in ("perspective", "orthographic")])
def test_the_default_jumps_every_gap_of_a_sparse_scene(rng, case, sensor):
    options = dict(CASES[case])
    physical = options.pop("tf", None) == "none"
    integ = {"type": "raycast", "samples_per_voxel": 2.0, "termination": 0.0}
    if not physical:
        integ.update(tf="linear", tf_points=TF)
    scene = mi.load_dict(grid_scene(_slabs(rng), sensor=_sensor(sensor), env=[0.2, 0.2, 0.2], integrator=integ,
                                    scale=2.0 if physical else 1.0))
    scene.integrator().set_options(**options)
    default, n_default = _render(scene)  # skip_gaps left at its default
    r = scene.integrator().renderer
    chosen = getattr(r, "last_skip_gaps", None)
    off, _ = _render(scene, empty_space_skipping=False)
    one, n_one = _render(scene, empty_space_skipping=True, skip_gaps=1)
    four, n_four = _render(scene, skip_gaps=4)
    assert float(np.abs(off).max()) > 0.0
    assert np.array_equal(off, default) and np.array_equal(off, one) and np.array_equal(off, four)
    # measured 0.83 to 0.86 (perspective; f = 1 and the error target's own steps at the ends), 0.80 to 0.83
    # (orthographic): what skip_gaps = 4 takes, to the sample
    assert n_default < 0.88 * n_one, (n_default, n_one)
    assert n_default <= 1.001 * n_four
    # four gaps per ray, each 2 to 3 blocks of the 12 along z: the estimate takes them all (3 or 4: the fourth
    # gap is the shortest on many rays)
    assert chosen in (3, 4), chosen
    # the choice is the option's own kernel: the same samples as skip_gaps = chosen
    _, n_chosen = _render(scene, skip_gaps=chosen)
    assert n_chosen == n_default


def test_preintegrated_keeps_only_the_ends(rng):
    # pre-integrated segments carry their end value: no gap is jumped, whatever skip_gaps says
    scene = mi.load_dict(grid_scene(_slabs(rng), sensor=_sensor("perspective"), env=[0.2, 0.2, 0.2], integrator={
        "type": "raycast", "tf": "linear", "tf_points": TF, "order": "preintegrated", "termination": 0.0}))
    default, n_default = _render(scene)
    off, _ = _render(scene, empty_space_skipping=False)
    _, n_one = _render(scene, empty_space_skipping=True, skip_gaps=1)
    assert np.array_equal(off, default) and n_default == n_one


def test_a_ball_keeps_the_longest_gap_alone(rng):
    # one ball, no interior gap: auto takes K = 1, today's kernel, the same samples
    c = (np.arange(48, dtype=np.float32) + 0.5) / 48 - 0.5
    z, y, x = np.meshgrid(c, c, c, indexing="ij", sparse=True)
    ball = np.clip(1.0 - (x * x + y * y + z * z) / 0.3 ** 2, 0.0, 1.0).astype(np.float32)
    scene = mi.load_dict(grid_scene(ball, sensor=_sensor("perspective"), env=[0.2, 0.2, 0.2], integrator={
        "type": "raycast", "tf": "linear", "tf_points": TF, "termination": 0.0}))
    default, n_default = _render(scene)
    assert scene.integrator().renderer.last_skip_gaps == 1
    one, n_one = _render(scene, skip_gaps=1)
    assert np.array_equal(default, one) and n_default == n_one


def test_auto_off_is_the_longest_gap(rng, monkeypatch):
    # AUTO_GAPS False: auto is K = 1, the default before review208
    monkeypatch.setattr(skip, "AUTO_GAPS", False)
    scene = mi.load_dict(grid_scene(_slabs(rng), sensor=_sensor("perspective"), env=[0.2, 0.2, 0.2], integrator={
        "type": "raycast", "tf": "linear", "tf_points": TF, "termination": 0.0}))
    default, n_default = _render(scene)
    assert scene.integrator().renderer.last_skip_gaps == 1
    one, n_one = _render(scene, skip_gaps=1)
    assert np.array_equal(default, one) and n_default == n_one


def test_the_estimate_predicts_the_samples(rng):
    # The estimate's samples ratio (1 - S_K) / (1 - S_1) against the march's, on the slabs seen by the pinhole
    # (the estimate's fan is the camera's rays through a grid on the plane across the view, the march's the
    # film's): within 0.03 for every K.
    scene = mi.load_dict(grid_scene(_slabs(rng), sensor=_sensor("perspective"), env=[0.2, 0.2, 0.2], integrator={
        "type": "raycast", "tf": "linear", "tf_points": TF, "termination": 0.0}))
    _, n_one = _render(scene, skip_gaps=1)
    plan = scene.integrator().renderer.plans(scene)[0]
    m = np.array(scene.sensors()[0].world_transform().matrix, np.float64).reshape(4, 4)
    camera = tuple(np.asarray(plan.grid.to_local, np.float64) @ m[:, 3])[:3]
    S = skip.gap_gains(plan.skipper.empty, origin=camera)
    for K in (2, 3, 4):
        _, n_K = _render(scene, skip_gaps=K)
        assert abs(n_K / n_one - (1.0 - S[K]) / (1.0 - S[1])) < 0.03, (K, n_K / n_one, S)


@pytest.mark.parametrize("bad", [-1, 9, 2.5, True, "auto"])
def test_skip_gaps_refuses_what_it_cannot_keep(bad):
    with pytest.raises(OptionError, match="skip_gaps"):
        RaycastOptions(skip_gaps=bad)


def test_skip_gaps_zero_is_auto_and_the_default():
    assert RaycastOptions().skip_gaps == 0
    assert RaycastOptions(skip_gaps=0).skip_gaps == 0 and RaycastOptions(skip_gaps=8).skip_gaps == 8
    with pytest.raises(OptionError, match=r"'skip_gaps' must be 0 \(auto\) or an integer from 1 to 8"):
        RaycastOptions(skip_gaps=9)


def test_the_gradient_with_the_gaps_auto_keeps(rng):
    # The gradient's plan takes auto's K for the scene's camera too (renderer.gradient_plan), its primal and replay
    # jump the same gaps: the gradient of the TF's opacities equals the one without skipping, bit for bit ray by
    # ray (one ray a render: its contributions added in the same order), within RTOL over 64 rays.
    from tests import test_gradients_skip
    from tests.march import test_every_gap

    key = "integrator.tf_points_alpha"
    data = test_every_gap._slabs(np.random.default_rng(7))
    grads, kept = {}, []
    for name, skipping in (("off", False), ("auto", True)):
        scene = test_every_gap._scene(data, {"type": "raycast", "termination": 0.0, "tf": "linear",
                                             "tf_points": test_every_gap.TF})
        grads[name] = []
        for n, seed in ((1, 1), (1, 2), (64, 3)):
            g, plan = test_gradients_skip._gradient(scene, key, skipping, n=n, seed=seed)
            grads[name].append(g)
            if skipping:
                kept.append(plan.skip_gaps)
    assert kept == [2, 2, 2]  # the slabs' two gaps, both kept
    assert np.abs(grads["off"][2]).max() > 1e-4
    for one_off, one_auto in zip(grads["off"][:2], grads["auto"][:2], strict=True):
        assert np.array_equal(one_off, one_auto)
    scale = np.abs(grads["off"][2]).max()
    assert np.abs(grads["off"][2] - grads["auto"][2]).max() <= test_gradients_skip.RTOL * scale


@pytest.mark.parametrize("options", [{}, {"compositing": "back_to_front", "jitter": True}])
def test_four_gaps_jumped_take_fewer_samples(rng, options):
    # the chain of K = 4 selects jumps the slabs' gaps: fewer samples than K = 1 (review222: the trial of a summed
    # jump, skip.JUMP_SUM, which this compared with the chain, taken out)
    scene = mi.load_dict(grid_scene(_slabs(rng), sensor=_sensor("perspective"), env=[0.2, 0.2, 0.2], integrator={
        "type": "raycast", "tf": "linear", "tf_points": TF, "termination": 0.0, **options}))
    _, n_four = _render(scene, skip_gaps=4)
    _, n_one = _render(scene, skip_gaps=1)
    assert n_four < 0.9 * n_one, (n_four, n_one)


# slow tier (session 36): [mni] (0.5 s cold, the largest grid); the default run keeps auto's K = 1 on a bundled scene
# in [demo], [iso], [layers] and [selfocc]
@pytest.mark.parametrize("name", ["demo", "iso", "layers", pytest.param("mni", marks=pytest.mark.slow), "selfocc"])
def test_the_bundled_scenes_keep_the_kernel_of_before(name):
    # Their rays cross little interior empty space besides the longest gap (MNI: 1.1 % of the samples at K = 2): auto
    # keeps K = 1 there, the kernel and the samples of the default before (BENCHMARKS.md, "review208")
    import rcq.scenes
    from rcq.io.scene import load_scene

    scene = load_scene(rcq.scenes.path(f"{name}.xml"), res="32", spp="1")
    r = scene.integrator().renderer
    plans = r.plans(scene)
    assert any(p.skipper is not None for p in plans)
    assert r.last_skip_gaps == 1
