"""Review 54: items earlier reviews found and left open (each test fails without its fix)."""

import warnings

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import rcq.plugins  # noqa: F401  (registers raycast)


class _EvalOnly(mi.Emitter):
    """An environment emitter defined in Python that implements ``eval`` alone (no ``sample_direction``
    or ``pdf_direction``): radiance ``c + s max(d.z, 0)`` (brightest, c + s, straight up)."""

    def __init__(self, props):
        mi.Emitter.__init__(self, props)
        self.m_flags = mi.EmitterFlags.Infinite
        self.c = props.get("c", 1.0)
        self.s = props.get("s", 0.0)

    def eval(self, si, active=True):
        return mi.Color3f(self.c + self.s * dr.maximum(-si.wi.z, 0.0))

    def set_scene(self, scene):
        pass

    def traverse(self, callback):
        pass

    def to_string(self):
        return "_EvalOnly"


mi.register_emitter("review54_eval_only", lambda props: _EvalOnly(props))


def _env_scene(env, integrator, albedo=0.0):
    medium = {"type": "heterogeneous", "scale": 0.5,
              "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(np.full((4, 4, 4, 1), 0.5, np.float32))}}
    if albedo:
        medium["albedo"] = albedo
    return mi.load_dict({
        "type": "scene", "env": env, "integrator": dict(type="raycast", **integrator),
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": mi.ScalarTransform4f().look_at(origin=[0, -0.3, -3], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 16, "height": 16, "rfilter": {"type": "box"}}},
        "cube": {"type": "cube", "bsdf": {"type": "null"}, "interior": medium}})


def test_a_python_environment_emitter_without_sample_direction_renders():
    """A user registers an environment emitter of their own in Python (``mi.register_emitter``) that
    implements ``eval`` alone, radiance 2 + 3 max(d.z, 0) (5 at the top), and renders with
    ``accumulation_bits=12, compositing='back_to_front'``: the environment's bound (which sizes the
    fixed-point buffer's integer bits) called the emitter's ``sample_direction``, and the render failed
    ('get_trampoline(...sample_direction()): tried to call a pure virtual function!'). Physical mode with
    ``env_samples=2`` (an albedo) failed the same way (its balance heuristic draws from the emitter). Now the
    bound takes 256^2 uniform directions, with a warning naming the emitter (4.99, the top is 5), and
    physical mode samples the phase function alone: the fixed-point image's brightest pixel is within 0.1 %
    of float's; the physical render of a constant 1.5 written in Python equals Mitsuba's ``constant`` of
    1.5 (both sample the phase function alone), max |difference| below 1e-5."""
    from rcq.renderer import environment_bound

    env = {"type": "review54_eval_only", "c": 2.0, "s": 3.0}
    fixed_scene = _env_scene(env, {"accumulation_bits": 12, "compositing": "back_to_front"})
    with pytest.warns(UserWarning, match="'_EvalOnly' has no sample_direction"):
        bound = environment_bound(fixed_scene)
    assert 4.9 <= bound <= 5.0, bound
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fixed = np.asarray(mi.render(fixed_scene, spp=1))
        ref = np.asarray(mi.render(_env_scene(env, {"compositing": "back_to_front"}), spp=1))
    assert ref.max() > 2.0, ref.max()  # the environment above 1 is seen behind the slab
    assert np.all(np.isfinite(fixed)) and abs(fixed.max() - ref.max()) <= 1e-3 * ref.max(), (fixed.max(), ref.max())

    py = np.asarray(mi.render(_env_scene({"type": "review54_eval_only", "c": 1.5}, {"env_samples": 2}, 0.8),
                              spp=2))
    own = np.asarray(mi.render(_env_scene({"type": "constant", "radiance": 1.5}, {"env_samples": 2}, 0.8), spp=2))
    assert own.max() > 0.1 and np.abs(py - own).max() < 1e-5, (np.abs(py - own).max(), own.max())


def _headroom_twin(bound) -> int:
    """The smallest m >= 0 with 2^m >= bound, on the bound's exact rational value (capped at 24)."""
    from fractions import Fraction

    f, m = Fraction(float(bound)), 0
    while Fraction(2) ** m < f and m < 24:
        m += 1
    return m


def test_headroom_for_is_exact_at_powers_of_two():
    """Fixed point sizes its colour buffer with ``headroom_for(bound)``: the integer bits for colours up to
    ``bound`` (review43). A bound one float64 ulp above 2^k (e.g. 16.000000000000004, a radiance of
    2^4 + 2^-48) got k bits from ``ceil(np.log2(bound))`` (log2 rounded to 4.0), so the buffer held only up
    to 2^k: 20 values of k (4 to 23) were one bit short. Now the bits come from the binary exponent: each of
    2^k, one ulp above and below (float64 and float32), for k = -3 to 25, equals the integer twin. A NaN
    bound got 0 bits though documented as the most (24): now 24."""
    from rcq.optics.composite.fixed import MAX_HEADROOM, headroom_for

    for k in range(-3, 26):
        p = 2.0 ** k
        for b in (p, np.nextafter(p, np.inf), np.nextafter(p, 0.0), np.nextafter(np.float32(p), np.float32(np.inf)),
                  np.nextafter(np.float32(p), np.float32(0.0))):
            assert headroom_for(b) == min(_headroom_twin(b), MAX_HEADROOM), (k, float(b), headroom_for(b))
    assert headroom_for(float("inf")) == MAX_HEADROOM and headroom_for(float("nan")) == MAX_HEADROOM
    assert headroom_for(1.0) == 0 and headroom_for(0.0) == 0 and headroom_for(-5.0) == 0


def test_composite_takes_colours_above_one_as_the_integrator_does():
    """``rcq.composite(colors, alphas, accumulation_bits=12)`` with shaded colours up to 3 (what raycast's
    fixed point composites since review43: its buffer gets the integer bits the brightest colour needs):
    refused, "composite: 'colors' must be finite and in [0, 1]", so a precision study could not composite
    the integrator's own shaded samples. Now colours >= 0 are taken: float mode matches a float64 loop
    (max |diff| 1.6e-7 measured), fixed point gets 2 integer bits (max |diff| 4.8e-4 against float64, colours
    up to 2.18) and equals the integer twin exactly (whose
    ``headroom=None`` now also holds the colours: it clipped them to 1), front to back and back to front;
    negative or NaN colours and colours beyond 2^24 are still refused, naming 'colors'."""
    import rcq
    from rcq.errors import OptionError
    from rcq.optics.composite.twins import composite_int_ref

    rng = np.random.default_rng(54)
    colors = rng.uniform(0.0, 3.0, (6, 9, 3))
    alphas = rng.uniform(0.0, 0.6, (6, 9))
    bg = np.array([0.2, 1.5, 0.7])
    C64 = np.zeros((6, 3))
    T = np.ones(6)
    for k in range(9):
        C64 += (T * alphas[:, k])[:, None] * colors[:, k]
        T *= 1.0 - alphas[:, k]
    C64 += T[:, None] * bg
    for compositing in ("front_to_back", "back_to_front"):
        Cf, _ = rcq.composite(colors, alphas, bg, compositing=compositing)
        assert np.abs(Cf - C64).max() < 1e-5, (compositing, np.abs(Cf - C64).max())
        C, _ = rcq.composite(colors, alphas, bg, compositing=compositing, accumulation_bits=12)
        Ct, _ = composite_int_ref(colors, alphas, bg, compositing=compositing, accumulation_bits=12)
        assert np.array_equal(C, Ct), (compositing, np.abs(C - Ct).max())
        assert np.abs(C - C64).max() < 9 * 2.0**-12, (compositing, np.abs(C - C64).max())  # unclipped
    for bad in (-colors, colors * np.nan, colors * 2.0**24):
        with pytest.raises(OptionError, match="'colors'"):
            rcq.composite(bad, alphas, accumulation_bits=12)


def test_rcq_exact_warns_of_a_near_clip_that_starts_the_rays_inside_the_cube():
    """The scene of test_review51's near_clip test (camera at z=4 outside a fog cube on [-1, 1]^3,
    ``near_clip=3.5``, the sensor names no medium) rendered with ``rcq_exact``: the rays start inside the
    cube, outside every medium (volpath's rule), and see none of the fog: image mean 1.0 (0.719 with the
    default near_clip). raycast warns of it (review51); rcq_exact said nothing. Now it warns as raycast does,
    naming the sensor, the shape and the near_clip, once per scene; the default near_clip gives no warning.
    A camera inside the cube (z=0.5) is warned of too."""
    from tests.test_review51 import _render, _scene

    with pytest.warns(UserWarning) as rec:
        img = _render(_scene({"type": "rcq_exact"}, near_clip=3.5))
    said = [str(w.message) for w in rec if "near_clip" in str(w.message)]
    assert said and said[0].startswith("rcq_exact: ") and "sensor 'sensor'" in said[0], said
    assert "'box'" in said[0] and "near_clip=3.5" in said[0], said
    assert np.allclose(img, 1.0)
    with warnings.catch_warnings():
        warnings.filterwarnings("error", message=".*(inside|near_clip).*")
        img = _render(_scene({"type": "rcq_exact"}))
    assert 0.6 < img.mean() < 0.8
    with pytest.warns(UserWarning, match=r"rcq_exact: .*sensor 'sensor'.*'box'"):
        _render(_scene({"type": "rcq_exact"}, origin=(0.0, 0.0, 0.5)))


@pytest.mark.parametrize("preset", ["auto", "auto@data"])
def test_an_error_about_the_preset_auto_picked_says_auto_picked_it(preset):
    """``rcq render big.npy`` (the default ``--preset auto``) on data spanning 1e37 to 1.7e38: refused with
    "preset 'mr-generic': the scan's values span [1e+37, 1.7e+38], too wide a range for float32 ...": a preset
    the user never named, with no word that auto chose it. Now the error starts "preset 'auto' picked
    'mr-generic' (the data does not look like CT in Hounsfield units ...; name another with --preset ...)",
    then the same reason ('auto@data': "auto@data: a preset in percentile units follows each scan already",
    which did not say the preset was mr-generic); a preset named by the user keeps its error as it was."""
    from rcq.errors import OptionError
    from rcq.io.readers import Scan
    from rcq.scan import render

    data = np.linspace(1e37, 1.7e38, 16 ** 3, dtype=np.float64).reshape(16, 16, 16).astype(np.float32)
    scan = Scan(data=data, spacing=np.ones(3), origin=np.zeros(3), direction=np.eye(3), source="big.npy")
    with pytest.raises(OptionError) as info:
        render.prepare(scan, preset=preset, res=32)
    msg = str(info.value)
    assert msg.startswith("preset 'auto' picked 'mr-generic' (the data does not look like CT"), msg
    reason = "'@' rescales a preset in data units" if "@" in preset else "scan's values span [1e+37, 1.7e+38]"
    assert "--preset" in msg and reason in msg, msg
    with pytest.raises(OptionError) as info:
        render.prepare(scan, preset="mr-generic", res=32)
    assert "auto" not in str(info.value) and str(info.value).startswith("preset 'mr-generic'"), str(info.value)


def test_a_traversed_boolean_refuses_other_numbers():
    """``params = mi.traverse(rc); params['jitter'] = 2.0; params.update()``: jitter was traversed as an
    ``mi.Bool``, which turned 2.0 (and 0.5, -1, NaN) into True: jitter on, silently, where
    ``set_options(jitter=2.0)`` is refused ("'jitter' must be true or false"). Now jitter is traversed as an
    ``mi.Float`` holding 1 or 0: True, False, 1, 0 and ``mi.Bool`` are taken; another number is refused,
    naming 'jitter' and what it takes, and the parameter shows the option in force again. (No integer
    option is traversed; ``set_options``/``load_dict`` refuse 2.5 for an integer option already.)"""
    from rcq.errors import OptionError

    rc = mi.load_dict({"type": "raycast"})
    params = mi.traverse(rc)
    for value, want in ((True, True), (False, False), (1, True), (0.0, False), (mi.Bool(True), True)):
        params["jitter"] = value
        params.update()
        assert rc.renderer.options.jitter is want, (value, rc.renderer.options.jitter)
    for bad in (2.0, 0.5, -1, float("nan"), mi.Float(3.0)):
        params["jitter"] = bad
        with pytest.raises(OptionError, match=r"'jitter' is true or false: assign True or False"):
            params.update()
        assert rc.renderer.options.jitter is True and float(np.asarray(params["jitter"])[0]) == 1.0
    with pytest.raises(OptionError, match=r"'accumulation_bits' must be an integer \(got 2.5\)"):
        rc.set_options(accumulation_bits=2.5)


def test_a_long_step_gets_heartbeat_lines_in_a_log(monkeypatch, capsys):
    """``rcq study ... > log 2>&1`` (stderr not a terminal): the plain progress lines (review50) were said only
    when the bar stepped, so one long step (a render of several minutes) left the log without a line for its
    whole length. Now a daemon thread says a heartbeat line, "... (working on the next)", once no line was
    said for LINE_EVERY (20) s. Fake clock, the heartbeat's check called directly (no waiting): after 2
    steps 9 s apart (no line yet) and 25 s more without a step, one heartbeat line at 43 s; another check
    5 s later says nothing (a line was said 5 s ago); the next step at 70 s says its line as before. The
    thread runs only with lines on, is a daemon, and is gone once the bar is closed."""
    from rcq.analysis import progress

    now = [0.0]
    monkeypatch.setattr(progress, "_clock", lambda: now[0])
    try:
        progress.configure(False, lines=True)
        with progress.bar(9, "[3/9] reference") as b:
            assert b._heart is not None and b._heart.daemon and b._heart.is_alive()
            for _ in range(2):
                now[0] += 9.0
                b.update()
            now[0] += 25.0
            b._beat()
            now[0] += 5.0
            b._beat()
            now[0] += 22.0
            b.update()
        assert not b._heart.is_alive()
        err = capsys.readouterr().err.splitlines()
        assert err == ["rcq: [3/9] reference: 2/9 renders, 43 s (working on the next)",
                       "rcq: [3/9] reference: 3/9 renders, 70 s"], err
        progress.configure(False, lines=False)
        with progress.bar(6, "sweep") as b:
            assert b._heart is None
            now[0] += 60.0
            b._beat()
        assert capsys.readouterr().err == ""
    finally:
        progress.configure(False)


def test_no_entry_point_hands_a_user_string_to_a_tensor_and_fit_names_a_file_name_target(tmp_path):
    """``mi.TensorXf("abc")`` hangs Dr.Jit 1.5.0 (measured: killed after 20 s). rcq's only TensorXf of a user's
    value is fit's target, made from :func:`rcq.analysis.fit.check_target`'s float32 array, so a string never
    reaches it; ``set_options(tf_points="abc")`` is parsed as text and refused. But
    ``fit_parameters(scene, "target.exr", keys)`` (a path where an image is taken) said "10 target image(s)
    for 1 sensor(s)" (the path's characters counted), and ``["target.exr"]`` NumPy's "could not convert
    string to float: 'target.exr'". Now both are refused naming the target, that it is a file name, and how
    to read it (read_targets, or ``rcq fit``)."""
    from rcq.analysis.fit import fit_parameters
    from rcq.errors import OptionError

    rc = mi.load_dict({"type": "raycast", "tf": "linear", "tf_points": "0 0 0 0 0; 1 1 1 1 1"})
    with pytest.raises(OptionError, match="tf_points"):
        rc.set_options(tf_points="abc")
    scene = _env_scene({"type": "constant"}, {"tf": "linear", "tf_points": "0 0 0 0 0; 1 1 1 1 1"})
    for targets in ("target.exr", ["target.exr"], [tmp_path / "t.exr"]):
        with pytest.raises(OptionError, match=r"fit: target 1 is a file name .*read_targets"):
            fit_parameters(scene, targets, ["integrator.tf_points_alpha"], iterations=1)
