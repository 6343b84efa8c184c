"""review224: rcq scripted as Mitsuba's own tutorials script a scene (``mi.load_dict``, ``mi.traverse``,
``mi.render(scene, params, spp, seed, sensor=...)``, ``dr.backward``/``dr.forward_to``, ``mi.ad.Adam``).

Nothing here needed a fix: these tests pin what a user met working, where other sessions change the gradient
code and the forward march at the same time. Each docstring says what the user did and what came out
(measured on this tree, llvm_ad_rgb, December 2026)."""

from __future__ import annotations

import warnings

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import rcq

T = mi.ScalarTransform4f
DATA = "cube.interior_medium.sigma_t.data"
ALPHA = "rc.tf_points_alpha"


def _ball(n: int) -> np.ndarray:
    """A (n, n, n, 1) ball: 1 - r clipped at 0, r the distance from the centre in [-1, 1]^3 (its shell of
    voxels at exactly 0 the hard input: a TF point's value and a density's clamp)."""
    z, y, x = np.meshgrid(*(np.linspace(-1.0, 1.0, n),) * 3, indexing="ij")
    return np.clip(1.0 - np.sqrt(x * x + y * y + z * z), 0.0, 1.0).astype(np.float32)[..., None]


def _scene(physical: bool, data: np.ndarray | None = None, film: dict | None = None) -> mi.Scene:
    """Nested dicts as the tutorials write them: a cube holding a gridvolume, two cameras (the second with
    the film options under test), a constant environment."""
    integrator = {"type": "raycast", "id": "rc"}
    if physical:
        integrator["tf"] = "none"
    else:
        integrator.update(tf="linear", tf_points="0 0 0 0 0; 0.5 1 0.5 0 0.3; 1 1 1 1 0.9")
    film = film or {"rfilter": {"type": "box"}}
    return mi.load_dict({
        "type": "scene",
        "integrator": integrator,
        "s0": {"type": "perspective", "fov": 40,
               "to_world": T().look_at(origin=[0, 0.3, 4], target=[0, 0, 0], up=[0, 1, 0]),
               "film": {"type": "hdrfilm", "width": 16, "height": 16, "rfilter": {"type": "box"}}},
        "s1": {"type": "perspective", "fov": 35,
               "to_world": T().look_at(origin=[3, 1, 2], target=[0, 0, 0], up=[0, 1, 0]),
               "film": {"type": "hdrfilm", "width": 10, "height": 7, **film}},
        "cube": {"type": "cube", "bsdf": {"type": "null"},
                 "interior": {"type": "heterogeneous", "scale": 4.0, "albedo": 0.0,
                              "sigma_t": {"type": "gridvolume",
                                          "data": mi.TensorXf(_ball(8) if data is None else data),
                                          "to_world": T().translate([-1, -1, -1]).scale(2)}}},
        "env": {"type": "constant", "radiance": {"type": "rgb", "value": [0.1, 0.1, 0.2]}},
    })


def _assign(params, key, values: np.ndarray) -> None:
    params[key] = mi.TensorXf(values) if key == DATA else mi.Float(values.ravel())
    params.update()


@pytest.mark.parametrize("physical, key", [(True, DATA), (False, ALPHA)])
def test_second_sensor_crop_window_gaussian_three_derivatives_agree(physical, key):
    """The user renders sensor 1 (``mi.render(..., sensor=1)``) of a film cropped to 6x4 of its 10x7
    pixels at offset (3, 2), with Mitsuba's gaussian filter (each sample splatted into several pixels), and
    takes a weighted sum of the image (fixed weights, every pixel and channel its own) as the loss.

    Checked: ``dr.backward``'s gradient, ``dr.forward_to``'s tangent along the same entry, and central
    differences of ``mi.render(..., seed=5)`` (the same rays and jitter: raycast's image is a deterministic
    function of the parameters at a fixed seed) agree, for the grid voxel (physical mode) or the TF
    opacity (linear TF) whose reverse gradient is largest. Measured: voxel 370, -0.386876 reverse and
    forward against -0.38687 central; opacity 0, -12.8053 both against -12.8056. The bound: 2e-3 relative
    plus 1e-4 (the float32 central difference's rounding at h = 1e-2 for the data, 1e-3 for the opacity)."""
    film = {"rfilter": {"type": "gaussian"}, "crop_offset_x": 3, "crop_offset_y": 2,
            "crop_width": 6, "crop_height": 4}
    scene = _scene(physical, film=film)
    params = mi.traverse(scene)
    if not physical:
        _assign(params, ALPHA, np.array([0.1, 0.3, 0.9], np.float32))  # off the [0, 1] bounds: both sides
    base = np.array(params[key])
    weights = mi.TensorXf(np.random.default_rng(0).random((4, 6, 3)).astype(np.float32))

    def loss_of(image):
        assert image.shape == (4, 6, 3)  # the crop's size, height first
        return dr.sum(image * weights)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the TF scene's "scale has no effect" warning
        dr.enable_grad(params[key])
        params.update()
        dr.backward(loss_of(mi.render(scene, params, spp=4, seed=5, sensor=1)))
        reverse = np.array(dr.grad(params[key])).ravel()
        dr.disable_grad(params[key])
        params.update()
        h = 1e-2 if key == DATA else 1e-3
        # the largest gradient where a central difference is the derivative: a datum of exactly 0 takes its
        # derivative from above since review289 (the density's clamp max(v, 0) has a kink there, and a central
        # difference across it averages the slope above with 0: voxel 223 of the ball's zero shell read -0.286
        # reverse against -0.182 central), so the data's voxels within h of 0 are left to test_review289
        smooth = np.ones(reverse.size, bool) if key != DATA else base.ravel() > h
        i = int(np.argmax(np.where(smooth, np.abs(reverse), 0.0)))
        assert reverse[i] != 0.0

        def render_loss(delta):
            moved = base.ravel().copy()
            moved[i] += delta
            _assign(params, key, moved.reshape(base.shape))
            with dr.suspend_grad():
                return float(loss_of(mi.render(scene, params, spp=4, seed=5, sensor=1)).array[0])

        central = (render_loss(h) - render_loss(-h)) / (2 * h)
        _assign(params, key, base)

        tangent = np.zeros(base.size, np.float32)
        tangent[i] = 1.0
        dr.enable_grad(params[key])
        params.update()
        dr.set_grad(params[key], mi.TensorXf(tangent.reshape(base.shape)) if key == DATA else mi.Float(tangent))
        loss = loss_of(mi.render(scene, params, spp=4, seed=5, sensor=1))
        dr.forward_to(loss)
        forward = float(dr.grad(loss).array[0])
        dr.disable_grad(params[key])
        params.update()

    bound = 2e-3 * abs(central) + 1e-4
    assert abs(reverse[i] - central) <= bound, (i, reverse[i], central)
    assert abs(forward - central) <= bound, (i, forward, central)


def test_tutorial_upsampling_loop_renders_the_new_resolution():
    """Mitsuba's volume-optimisation tutorial, with raycast: Adam on ``sigma_t.data`` from a 4^3 constant
    start, ``dr.clip`` after each step, spp switching between 2 and 4 with ``seed=it``, and
    ``opt[key] = dr.upsample(opt[key], scale_factor=(2, 2, 2, 1))`` twice (4^3 -> 8^3 -> 16^3).

    Checked: the loss over four views falls (measured: 0.565 at the first iteration, 0.077 at the
    twelfth), every step's gradient has the grid's current shape, and after the loop the image of the
    optimised 16^3 grid equals bit for bit that of a fresh scene loaded with the same tensor (the
    rebound grid renders as a newly read one: no stale size or placement)."""
    sensors = [mi.load_dict({"type": "perspective", "fov": 45,
                             "to_world": T().look_at(target=[0, 0, 0], up=[0, 1, 0],
                                                     origin=[4 * np.sin(a), 0.5, 4 * np.cos(a)]),
                             "film": {"type": "hdrfilm", "width": 16, "height": 16, "rfilter": {"type": "box"}}})
               for a in np.linspace(0, 2 * np.pi, 4, endpoint=False)]
    target_scene = _scene(True, data=_ball(16) * 0.8)
    targets = [mi.render(target_scene, sensor=s, spp=8) for s in sensors]
    scene = _scene(True, data=np.full((4, 4, 4, 1), 0.002, np.float32))
    params = mi.traverse(scene)
    opt = mi.ad.Adam(lr=0.02)
    opt[DATA] = params[DATA]
    params.update(opt)
    losses = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # dr.upsample, as the tutorial calls it
        for it in range(12):
            total = 0.0
            for sensor, target in zip(sensors, targets, strict=True):
                image = mi.render(scene, params, sensor=sensor, spp=(2, 4)[it % 2], seed=it)
                loss = dr.mean(dr.abs(image - target))
                dr.backward(loss)
                assert dr.grad(opt[DATA]).shape == params[DATA].shape
                opt.step()
                opt[DATA] = dr.clip(opt[DATA], 1e-6, 1.0)
                params.update(opt)
                total += float(loss.array[0])
            losses.append(total)
            if it in (4, 8):
                opt[DATA] = dr.upsample(opt[DATA], scale_factor=(2, 2, 2, 1))
                params.update(opt)
    assert params[DATA].shape == (16, 16, 16, 1)
    assert losses[-1] < 0.5 * losses[0], losses
    data = np.array(params[DATA])
    assert np.isfinite(data).all() and data.min() >= 1e-6
    with dr.suspend_grad():
        image = np.array(mi.render(scene, sensor=sensors[0], spp=4, seed=3))
        fresh = np.array(mi.render(_scene(True, data=data), sensor=sensors[0], spp=4, seed=3))
    assert np.array_equal(image, fresh), np.abs(image - fresh).max()


def test_bad_input_from_python_names_the_parameter():
    """Bad values assigned the Mitsuba way (``params[key] = ...; params.update()``) and given in
    ``mi.load_dict``: each refused naming the parameter and what is allowed, the interpreter alive and
    the scene still rendering afterwards; none renders NaN."""
    scene = _scene(False)
    params = mi.traverse(scene)
    for key, value, said in [
        ("rc.samples_per_voxel", mi.Float(float("nan")), "'samples_per_voxel' must be finite"),
        ("rc.samples_per_voxel", 1e9, "'samples_per_voxel' must lie in [0.5, 64]"),
        ("rc.jitter", 0.5, "'jitter' is true or false"),
        (ALPHA, mi.Float([0.0, float("nan"), 0.9]), "alpha must be finite"),
        (ALPHA, mi.Float([0.0, 0.2]), "'tf_points_alpha' must keep the shape (3,)"),
        ("rc.tf_points_value", mi.Float([0.0, 0.7, 0.6]), "strictly increasing"),
    ]:
        before = params[key]
        params[key] = value
        with pytest.raises(rcq.OptionError) as err:
            params.update()
        assert said in str(err.value), str(err.value)
        params[key] = before
        params.update()
    with pytest.raises(RuntimeError) as err:  # Mitsuba's parser wraps the plugin's error
        mi.load_dict({"type": "raycast", "samples_per_voxle": 2.0})
    assert "unknown option(s) 'samples_per_voxle'" in str(err.value)
    for data, said in [(np.where(_ball(8) > 0.5, np.nan, _ball(8)), "NaN/Inf values"),
                       (np.zeros((0, 4, 4, 1), np.float32), "is empty")]:
        params[DATA] = mi.TensorXf(data.astype(np.float32))
        params.update()
        with pytest.raises(RuntimeError) as err:
            mi.render(scene, spp=1)
        assert isinstance(err.value.__cause__, rcq.SceneError) and said in str(err.value.__cause__)
    params[DATA] = mi.TensorXf(_ball(8))
    params.update()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert np.isfinite(np.array(mi.render(scene, spp=1))).all()


@pytest.mark.parametrize("child, said", [
    ('<rfilter type="box"/>', "a BoxFilter without a name"),
    ('<integrator type="path" name="inner"/>', "a PathIntegrator named 'inner'"),
])
def test_an_object_nested_in_raycast_is_named_as_such(child, said):
    """A user moves a film's ``<rfilter type="box"/>`` into the integrator by mistake (or nests another
    integrator in raycast, as aov nests one): ``mi.load_string`` of
    ``<integrator type="raycast"><rfilter type="box"/></integrator>``.

    Before: "raycast: unknown option(s) '_arg_0'; known: accumulation_bits, ..." (Mitsuba's internal name of
    an unnamed child, then the 36 option names: nothing said that a nested object was the fault). Now:
    "raycast: takes no nested objects, and holds a BoxFilter without a name: a reconstruction filter
    (rfilter) belongs in the sensor's <film> ...", the object's kind and name (Mitsuba's own plugins say
    'unreferenced property ... object "_arg_0": BoxFilter'); ``mi.load_dict`` with a nested dict alike."""
    xml = f'<scene version="3.0.0"><integrator type="raycast">{child}</integrator></scene>'
    with pytest.raises(RuntimeError) as err:
        mi.load_string(xml)
    text = str(err.value)
    assert "takes no nested objects" in text and said in text, text
    assert "_arg_0" not in text.splitlines()[-1] and "known: accumulation_bits" not in text, text
    if "PathIntegrator" in said:
        with pytest.raises(RuntimeError) as err:
            mi.load_dict({"type": "raycast", "inner": {"type": "path"}})
        assert "takes no nested objects, and holds a PathIntegrator named 'inner'" in str(err.value)
    # the options' own values are not objects: a TF's points given as a tensor still load
    rc = mi.load_dict({"type": "raycast", "tf": "linear",
                       "tf_points": mi.TensorXf(np.array([[0, 0, 0, 0, 0], [1, 1, 1, 1, 1]], np.float32))})
    assert rc.options.tf is not None


def test_a_sample_count_dr_jit_cannot_launch_is_refused_not_rendered_black(tmp_path):
    """``mi.render(scene, spp=16777215)`` of a 16x16 film: 2^32 - 256 lanes, below the 2^32 - 1 that
    Mitsuba splits into passes. Dr.Jit's LLVM backend counts a launch's blocks of 16384 lanes as
    ``(size + 16383) / 16384`` in uint32, which wraps to 0 blocks: the image came back all zeros in 0.05 s
    (2^20 spp took 33 s and gave the mean 0.1596), and Mitsuba's own ``path`` does the same (0.0 in 0.13 s).
    Now an OptionError naming the lanes, the bound 2^32 - 16384 and the largest spp that fits
    (16777152), before anything is traced; ``rcq render --spp 16777215`` exits 2 alike (it took lanes up to
    2^32 - 1). Also refused, in rcq's words: ``spp=-1`` and ``spp=2**32`` (nanobind's "incompatible function
    arguments" and both signatures), ``spp=2**31`` (Mitsuba's passes of 2^31 // 129 samples, which do not
    make 2^31: "sample_count should be a multiple of samples_per_wavefront!"). The bound itself renders:
    the check at 16777152 spp passes (not rendered here: 4.3e9 lanes)."""
    from rcq import cli
    from rcq.plugins.raycast import _refuse_nothing_to_render

    scene = _scene(False)
    for spp, said in [(16777215, "16x16 pixels x 16777215 samples = 4294967040 lanes in one pass"),
                      (-1, "spp must be an integer from 1 to 2^32 - 1"),
                      (2**32, "spp must be an integer from 1 to 2^32 - 1"),
                      (2**31, "passes of 2147483648 // 129 = 16647160 samples, which do not make 2147483648")]:
        with pytest.raises(RuntimeError) as err:
            mi.render(scene, spp=spp)
        cause = err.value.__cause__
        assert isinstance(cause, rcq.OptionError) and said in str(cause), (spp, str(err.value), cause)
    assert "at most 16777152" in str(cause)
    _refuse_nothing_to_render(scene, 0, 16777152)  # 16x16 x 16777152 = 2^32 - 16384 lanes: launched whole
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert np.array(mi.render(scene, spp=4)).mean() > 0.05  # the scene renders at an ordinary count
    scene_file = tmp_path / "s.xml"
    scene_file.write_text(
        '<scene version="3.0.0"><integrator type="raycast"/><sensor type="perspective"><film type="hdrfilm">'
        '<integer name="width" value="16"/><integer name="height" value="16"/></film></sensor>'
        '<shape type="cube"><bsdf type="null"/><medium type="heterogeneous" name="interior">'
        '<volume type="constvolume" name="sigma_t"><float name="value" value="1"/></volume></medium></shape>'
        '</scene>')
    out = tmp_path / "o.exr"
    assert cli.main(["render", str(scene_file), "-o", str(out), "--spp", "16777215"]) == 2
    assert not out.exists()


def test_the_lane_bound_follows_mitsubas_passes_and_border():
    """session 25's reader: the one-pass lane bound took ``samples_per_pass`` without Mitsuba's wavefront split
    and the film's size without its filter's border. Mitsuba's ``SamplingIntegrator::render``
    (src/render/integrator.cpp) first takes passes of min(samples_per_pass, spp), then splits a pass of more than
    2^32 - 1 lanes into k passes of spp_per_pass // k, over the crop's size plus 2 * the filter's border where the
    film samples its border. So:
    - 16x16 at samples_per_pass = 2^24 (2^32 lanes) and spp 2^25: Mitsuba splits it into passes of 2^23 (2^31
      lanes): launched; before, refused as 2^32 lanes in one pass;
    - samples_per_pass = 16777215 (2^32 - 256 lanes, under Mitsuba's split, over MAX_LANES): refused, and the
      fix named is samples_per_pass, not spp: one that divides spp (Mitsuba refuses any other), the largest
      that fits given (the largest divisor of 16777215 at most 16777152: 16777215 / 3 = 5592405);
    - the 10x7 camera's gaussian film with sample_border (border 2 * 2 = 4: 14x11 lanes a sample) at 27889292 spp:
      14 * 11 * 27889292 = 4294950968 lanes, over MAX_LANES (4294950912) and under Mitsuba's split (2^32 - 1),
      though 10 * 7 * 27889292 is 1.95e9: refused (before, let through); 27889291 spp (4294950814 lanes) passes."""
    from rcq.plugins.raycast import _refuse_nothing_to_render

    scene = _scene(False)
    _refuse_nothing_to_render(scene, 0, 2**25, samples_per_pass=2**24)
    with pytest.raises(rcq.OptionError, match=r"samples_per_pass that divides 16777215 and is at most 16777152 "
                                              r"\(e.g. 5592405\)"):  # 16777215 = 3 * 5592405: the largest that fits
        _refuse_nothing_to_render(scene, 0, 16777215, samples_per_pass=16777215)
    bordered = _scene(False, film={"rfilter": {"type": "gaussian"}, "sample_border": True})
    film = bordered.sensors()[1].film()
    assert film.sample_border() and int(film.rfilter().border_size()) == 2, film
    _refuse_nothing_to_render(bordered, 1, 27889291)
    said = r"14x11 pixels \(the film.s 10x7 pixels and its filter.s border\) x 27889292 samples"
    with pytest.raises(rcq.OptionError, match=said):
        _refuse_nothing_to_render(bordered, 1, 27889292)


def test_the_lane_bound_takes_the_samplers_count_and_refuses_a_pass_of_0(tmp_path):
    """session 25's second reader: the bound took the spp asked of ``mi.render``, while Mitsuba renders the count
    the sampler takes (``set_sample_count``: a stratified sampler rounds up to a square). A 1x41 film at
    104750000 spp is 4294750000 lanes, under MAX_LANES (2^32 - 16384 = 4294950912), but stratified takes
    10235^2 = 104755225 (4294964225 lanes: over MAX_LANES, under Mitsuba's split at 2^32 - 1, so one pass of
    zeros): refused now, let through before. And ``samples_per_pass`` 0 passed the check (min(0, spp) = 0 lanes)
    and then Mitsuba's ``spp % 0`` killed the process (SIGFPE): refused when the integrator is made."""
    from rcq.plugins.raycast import _refuse_nothing_to_render

    def scene(sampler, integrator=None):
        return mi.load_dict({
            "type": "scene", "integrator": {"type": "raycast", **(integrator or {})},
            "s": {"type": "perspective", "film": {"type": "hdrfilm", "width": 1, "height": 41,
                                                   "rfilter": {"type": "box"}}, "sampler": {"type": sampler}},
            "cube": {"type": "cube", "bsdf": {"type": "null"},
                     "interior": {"type": "heterogeneous", "albedo": 0.0,
                                  "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(_ball(4))}}}})

    _refuse_nothing_to_render(scene("independent"), 0, 104750000)
    with warnings.catch_warnings(), pytest.raises(rcq.OptionError, match="1x41 pixels x 104755225 samples"):
        warnings.simplefilter("ignore")
        _refuse_nothing_to_render(scene("stratified"), 0, 104750000)
    with pytest.raises(RuntimeError, match="samples_per_pass must be a positive integer"):
        scene("independent", {"samples_per_pass": 0})
