"""review88: a Mitsuba user's own scenes for ``raycast`` (crop windows, border sampling, filters, sensors, the
``moment`` and ``aov`` integrators, gridvolume options, media on scaled shapes, a camera in the medium),
checked against Mitsuba 3.9.1's ``volpath``. Each test's docstring says what the user did, what happened
before and what happens now."""

from __future__ import annotations

import math
import warnings

import mitsuba as mi
import numpy as np
import pytest

from rcq import cli

T = mi.ScalarTransform4f


def _inside_scene(integrator, far_clip, *, kind="grid", hse=None, fov=4.0, res=8, env=True, near_clip=0.01,
                  origin=(0.0, 0.0, 0.5)):
    """A unit-extinction cube [-1, 1]^3 (a grid of ones, or a homogeneous medium) under a constant sky of 1, the
    camera inside it at z = 0.5 looking down -z (near_clip 0.01 by default), its sensor naming the medium 'm'; ``hse``:
    the medium's has_spectral_extinction (None: Mitsuba's default, true)."""
    if kind == "grid":
        med = {"type": "heterogeneous", "albedo": 0.0, "scale": 1.0,
               "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(np.ones((4, 4, 4, 1), np.float32)),
                           "to_world": T().translate([-1, -1, -1]).scale(2)}}
    else:
        med = {"type": "homogeneous", "sigma_t": 1.0, "albedo": 0.0}
    if hse is not None:
        med["has_spectral_extinction"] = hse
    sensor = {"type": "perspective", "fov": fov, "near_clip": near_clip, "far_clip": far_clip,
              "to_world": T().look_at(origin=list(origin), target=[0, 0, 0], up=[0, 1, 0]),
              "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}},
              "sampler": {"type": "independent", "sample_count": 1}, "medium": {"type": "ref", "id": "m"}}
    d = {"type": "scene", "integrator": integrator, "m": med, "sensor": sensor,
         "env": {"type": "constant", "radiance": 1.0},
         "box": {"type": "cube", "bsdf": {"type": "null"}, "interior": {"type": "ref", "id": "m"}}}
    if not env:
        del d["env"]
    return mi.load_dict(d)


def _far_clip_warnings(scene) -> list[str]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        img = np.array(mi.render(scene, spp=4, seed=1), dtype=np.float64)
    return img, [str(w.message) for w in caught if "_clip (" in str(w.message)]


# slow tier (session 35): [homogeneous]; the default run keeps the warning (rcq.march.extent.clip_in_medium: the
# medium's shape and has_spectral_extinction, whatever the medium's kind), the image and volpath's in [grid]
@pytest.mark.parametrize("kind", ["grid", pytest.param("homogeneous", marks=pytest.mark.slow)])
def test_a_far_clip_that_ends_rays_in_the_cameras_medium_is_said(kind):
    """A user flies a camera through fog (its sensor names the medium) with a far_clip shorter than the fog's
    extent: far_clip 1.0 from z = 0.5 in a unit-extinction cube whose far face is 1.49 away. volpath 3.9.1
    renders those rays 0: its tracking escapes at maxt with no surface found, and with has_spectral_extinction
    (every medium's default) the transmittance to that missing surface over its pdf is 0/0, taken as 0
    (``src/integrators/volpath.cpp``). raycast cuts the medium at the clip and shows the sky through it,
    exp(-0.99) = 0.3716 (volpath with has_spectral_extinction=false: 0.3701 at 1024 spp), with nothing said:
    the user saw 0.37 against volpath's black. Now raycast warns, naming the far_clip, the far_clip that ends
    no ray in the medium (2.08: the farthest corner of the cube, sqrt(1 + 1 + 1.5^2) = 2.06, x 1.01) and
    has_spectral_extinction=false; its image is unchanged. No warning at far_clip 2.5 (volpath and raycast
    agree: exp(-1.49) = 0.2254), nor with has_spectral_extinction=false (volpath then sees the sky too), nor in TF
    mode (no volpath image to differ from), nor with hide_emitters or without an environment emitter (neither
    shows a sky)."""
    scene = _inside_scene({"type": "raycast", "samples_per_voxel": 8}, 1.0, kind=kind)
    img, said = _far_clip_warnings(scene)
    assert len(said) == 1, said
    assert "far_clip (1)" in said[0] and "renders them 0" in said[0] and "2.08 or more" in said[0] \
        and 'name="has_spectral_extinction" value="false"' in said[0] and "'m'" in said[0], said[0]
    assert abs(img[..., 0].mean() - math.exp(-0.99)) < 2e-3  # raycast's image: the sky through the cut medium
    vp = np.array(mi.render(_inside_scene({"type": "volpath", "max_depth": -1}, 1.0, kind=kind), spp=16))
    assert np.abs(vp).max() == 0.0  # volpath's: black
    # has_spectral_extinction=false: volpath escapes at maxt and sees the sky as raycast does (2 sigma: 0.0094)
    vp = np.array(mi.render(_inside_scene({"type": "volpath", "max_depth": -1}, 1.0, kind=kind, hse=False),
                            spp=64, seed=3), dtype=np.float64)[..., 0]
    assert abs(vp.mean() - img[..., 0].mean()) < 3 * math.sqrt(0.37 * 0.63 / vp.size / 64)
    assert not _far_clip_warnings(_inside_scene({"type": "raycast"}, 1.0, kind=kind, hse=False))[1]
    far, said = _far_clip_warnings(_inside_scene({"type": "raycast", "samples_per_voxel": 8}, 2.5, kind=kind))
    assert not said and abs(far[..., 0].mean() - math.exp(-1.49)) < 2e-3
    # hide_emitters, or no environment emitter (neither shows a sky) says nothing
    assert not _far_clip_warnings(_inside_scene({"type": "raycast"}, 1.0, kind=kind, env=False))[1]
    assert not _far_clip_warnings(_inside_scene({"type": "raycast", "hide_emitters": True}, 1.0, kind=kind))[1]
    # a TF's image (no volpath counterpart) says nothing
    assert not _far_clip_warnings(_inside_scene({"type": "raycast", "tf": "window", "tf_lo": 0.5, "tf_hi": 2.0,
                                                 "tf_alpha": 0.1}, 1.0, kind=kind))[1]


def test_a_far_clip_that_ends_rays_in_the_medium_is_said_with_their_share_and_checked_again_when_changed():
    """The same fog seen through a 60 degree lens, far_clip 1.3 (the far face lies at depth 1.5): raycast's
    warning gives the share of its probe rays (the film's centre, corners and a 9 x 9 grid) that the clip ends
    in the medium: 98 %, all but the ray through the film's corner (probed twice), which runs along the cube's
    edge x = y and meets no surface at any length, the clip or not (volpath's 0 there is not the clip's: not
    counted). A far_clip changed through ``params.update()`` is checked anew (the camera's pose key held its
    near clip only): far_clip 3 (past the corner, 2.06) says nothing, 1.2 says it again. At 1.6 nothing is said:
    every ray meets the far face first."""
    scene = _inside_scene({"type": "raycast"}, 1.3, fov=60.0)
    _, said = _far_clip_warnings(scene)
    assert len(said) == 1 and "far_clip (1.3)" in said[0] and "(98% of the rays" in said[0], said
    params = mi.traverse(scene)
    params["sensor.far_clip"] = 3.0
    params.update()
    assert not _far_clip_warnings(scene)[1]
    params["sensor.far_clip"] = 1.2
    params.update()
    _, said = _far_clip_warnings(scene)
    assert len(said) == 1 and "far_clip (1.2)" in said[0], said
    assert not _far_clip_warnings(_inside_scene({"type": "raycast"}, 1.6, fov=60.0))[1]


def test_rcq_render_with_volpath_says_the_far_clip_too(tmp_path, capsys):
    """``rcq render`` of the user's scene with volpath (its XML's integrator) rendered a black image with
    nothing said; now it warns as raycast does, prefixed 'volpath:'."""
    xml = tmp_path / "fog.xml"
    xml.write_text("""<scene version="3.0.0">
    <integrator type="volpath"><integer name="max_depth" value="2"/></integrator>
    <medium type="homogeneous" id="fog"><float name="sigma_t" value="1"/><float name="albedo" value="0"/></medium>
    <sensor type="perspective">
        <float name="fov" value="30"/><float name="far_clip" value="1"/><ref id="fog" name="medium"/>
        <transform name="to_world"><lookat origin="0, 0, 0.5" target="0, 0, 0" up="0, 1, 0"/></transform>
        <film type="hdrfilm"><integer name="width" value="4"/><integer name="height" value="4"/></film>
    </sensor>
    <emitter type="constant"/>
    <shape type="cube"><bsdf type="null"/><ref id="fog" name="interior"/></shape>
</scene>""", encoding="utf-8")
    assert cli.main(["render", str(xml), "--spp", "4", "-o", str(tmp_path / "fog.exr")]) == 0
    err = capsys.readouterr().err
    assert "rcq: warning: volpath: the sensor is in the medium 'fog' and its far_clip (1) ends camera rays" in err, err


@pytest.mark.parametrize("hse", [True, False])
def test_compare_names_the_far_clip_and_keeps_what_volpath_renders_alike(hse):
    """``rcq compare`` of such a scene left the clipped pixels out with a NOTE blaming a sensor's medium the
    camera is outside of, whose remedy (remove the sensor's medium) was wrong: the camera is in the fog. Now
    the NOTE (and the refusal where every pixel is left out) names the far_clip and its remedies. A homogeneous
    medium with has_spectral_extinction=false was left out too, although volpath escapes at maxt there and
    agrees with raycast (0.3701 against 0.3716): its pixels are kept now (every pixel before)."""
    from rcq.analysis.compare import escapes_line, volpath_escapes
    from rcq.march.extent import clip_in_medium

    scene = _inside_scene({"type": "raycast"}, 1.0, kind="homogeneous", hse=hse)
    pixels, media = volpath_escapes(scene)
    clip = clip_in_medium(scene, scene.sensors()[0])
    if hse:
        assert pixels.all() and media == ["m"] and clip is not None
        line = escapes_line(int(pixels.sum()), int(pixels.size), media, clip, scene.sensors()[0])
        assert line.startswith("NOTE: 64 of 64 pixels") and "far_clip (1)" in line and "2.08 or more" in line
    else:
        assert not pixels.any() and clip is None
    far = _inside_scene({"type": "raycast"}, 2.5, kind="homogeneous", hse=hse)
    assert not volpath_escapes(far)[0].any() and clip_in_medium(far, far.sensors()[0]) is None


def _blob(n=8):
    z, y, x = np.mgrid[0:n, 0:n, 0:n] / (n - 1)
    return np.exp(-((x - .5) ** 2 + (y - .5) ** 2 + (z - .5) ** 2) / 0.08).astype(np.float32)


def _blob_scene(integrator, max_value=None, scale=2.0):
    grid = {"type": "gridvolume", "data": mi.TensorXf(_blob()[..., None]),
            "to_world": T().translate([-1, -1, -1]).scale(2)}
    if max_value is not None:
        grid["max_value"] = max_value
    return mi.load_dict({
        "type": "scene", "integrator": integrator,
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[0, 0, 4], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 16, "height": 16, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 1}},
        "env": {"type": "constant", "radiance": 1.0},
        "vol": {"type": "cube", "bsdf": {"type": "null"},
                "interior": {"type": "heterogeneous", "albedo": 0.0, "scale": scale, "sigma_t": grid}}})


def _majorant_warnings(scene) -> list[str]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        mi.render(scene, spp=1)
    return [str(w.message) for w in caught if "majorant" in str(w.message)]


def test_a_gridvolume_max_value_below_its_data_is_said():
    """A user copies a gridvolume with ``max_value`` (Mitsuba's undocumented fixed maximum, which an optimisation
    sets to keep the majorant still) onto data whose largest value is above it: 0.3 on an 8^3 blob of largest
    value 0.826, at scale 2. volpath's majorant is scale x max_value = 0.6, below the extinction (1.65), and its
    delta tracking takes each tentative collision there as real: an extinction of at most 0.6 tracked, image
    mean 0.8952 at 8 x 256 spp against raycast's 0.8844 (which renders the grid's values; the agreement test's
    largest |t| 21.6), with nothing said. Now raycast warns, naming both values and the max_value to set
    (0.826135 or more); none where max_value is at or above the data's largest value (5: volpath then agrees,
    0.88426 against 0.88444), or not given."""
    said = _majorant_warnings(_blob_scene({"type": "raycast"}, max_value=0.3))
    top = 2.0 * float(_blob().max())
    assert len(said) == 1 and "majorant of 0.6 " in said[0] and f"{top:.4g}" in said[0] \
        and "max_value" in said[0] and f"{float(_blob().max()):.6g} or more" in said[0], said
    assert not _majorant_warnings(_blob_scene({"type": "raycast"}, max_value=5.0))
    assert not _majorant_warnings(_blob_scene({"type": "raycast"}, max_value=float(_blob().max())))
    assert not _majorant_warnings(_blob_scene({"type": "raycast"}))


# slow tier (session 36): [default-grid] and [has_spectral_extinction=false-homogeneous]; the default run keeps the
# warning where volpath renders 0 (and its 9 % and 1.21 of the wide view) in [default-homogeneous], and no word where
# volpath escapes to the sky too in [has_spectral_extinction=false-grid]
@pytest.mark.parametrize("hse, kind", [
    pytest.param(h, k, id=f"{i}-{k}", marks=() if (h, k) in ((None, "homogeneous"), (False, "grid")) else
                 pytest.mark.slow)
    for h, i in ((None, "default"), (False, "has_spectral_extinction=false")) for k in ("grid", "homogeneous")])
def test_a_near_clip_past_the_mediums_far_side_is_said(kind, hse):
    """The camera in the fog cube (z = 0.5, the far face 1.5 away) with near_clip 2: its rays start beyond the cube,
    with no surface ahead. volpath starts them in the sensor's medium and they end in it: 0 in every pixel (0/0 of
    the transmittance to the missing surface with has_spectral_extinction; a homogeneous medium is unbounded and
    absorbs them with it false too; a grid medium with it false escapes and sees the sky). raycast, whose medium is
    inside the cube, showed the sky (1.0) with nothing said. Now it warns where volpath renders 0, naming the
    near_clip and one that starts no ray beyond the cube (below 1.5 x 0.99 = 1.485); a 60 degree view from
    (0.2, 0.1, 0.5) towards the centre at near_clip 1.3 says 9 % of its probe rays (16^2 image mean: volpath 0.7343
    at 1024 spp, raycast 0.7667) and suggests 1.21, at which nothing is said and the two agree (0.6930 against
    0.6948, volpath's standard error 0.0009)."""
    scene = _inside_scene({"type": "raycast"}, 100.0, kind=kind, hse=hse, near_clip=2.0)
    img, said = _far_clip_warnings(scene)
    assert img.min() == 1.0  # raycast's image: the sky
    vp = np.array(mi.render(_inside_scene({"type": "volpath", "max_depth": -1}, 100.0, kind=kind, hse=hse,
                                          near_clip=2.0), spp=16))
    if kind == "grid" and hse is False:
        assert vp.min() == 1.0 and not said  # volpath escapes and sees the sky too
        return
    assert np.abs(vp).max() == 0.0
    assert len(said) == 1 and "near_clip (2) starts camera rays beyond the surface of shape 'box'" in said[0] \
        and "(100% of the rays" in said[0] and "below 1.48 " in said[0], said
    wide = _inside_scene({"type": "raycast"}, 100.0, kind=kind, hse=hse, near_clip=1.3, fov=60.0,
                         origin=(0.2, 0.1, 0.5))
    _, said = _far_clip_warnings(wide)
    assert len(said) == 1 and "(9% of the rays" in said[0] and "below 1.21 " in said[0], said
    params = mi.traverse(wide)
    params["sensor.near_clip"] = 1.21
    params.update()
    assert not _far_clip_warnings(wide)[1]


def test_rcq_compare_names_the_near_clip(tmp_path):
    """``rcq compare`` of the near_clip case refused with a reason for a camera outside the medium (every pixel
    left out: "remove the sensor's medium if the camera is outside it", while it is inside); now it names the
    near_clip and its remedy."""
    from rcq.analysis.compare import escapes_line, volpath_escapes
    from rcq.march.extent import clip_in_medium

    scene = _inside_scene({"type": "raycast"}, 100.0, kind="homogeneous", near_clip=2.0)
    pixels, media = volpath_escapes(scene)
    clip = clip_in_medium(scene, scene.sensors()[0])
    assert pixels.all() and media == ["m"] and clip["kind"] == "near"
    line = escapes_line(int(pixels.sum()), int(pixels.size), media, clip, scene.sensors()[0])
    assert "near_clip (2) starts camera rays beyond" in line and "lower the sensor's near_clip below" in line, line


def test_a_camera_moving_in_the_medium_compiles_no_kernel_per_pose(rng):
    """A fly-through: the camera moves inside the fog each frame. raycast's camera check (run for each new pose)
    tested the camera's position against the medium's shape with the point as a Dr.Jit literal, so every pose
    compiled new kernels (about 75 ms of compilation a frame: benchmarks/review88_clip_check.py, a 64^2 frame at
    4 spp 75.6 ms before against 15.6 ms now, the check 80 ms against 5.9 ms; BENCHMARKS.md, review88). Now the
    point is opaque: after a first pose, checks (``point_inside_shape``, ``clip_in_medium``) at new random
    points compile nothing (every JIT kernel an in-memory cache hit; Dr.Jit's kernel history)."""
    import drjit as dr

    from rcq.march.extent import clip_in_medium, point_inside_shape

    scene = _inside_scene({"type": "raycast"}, 1.0, fov=60.0)
    shape = scene.shapes()[0]
    params = mi.traverse(scene)

    def poses():
        p = rng.uniform(-0.5, 0.5, 3)
        assert point_inside_shape(scene, shape, p)
        params["sensor.to_world"] = T().look_at(origin=p.tolist(), target=[0, 0, -1], up=[0, 1, 0])
        params.update()
        clip_in_medium(scene, scene.sensors()[0])

    poses()  # the first pose compiles
    was = dr.flag(dr.JitFlag.KernelHistory)
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history()  # (emptied)
        for _ in range(3):
            poses()
        compiled = [k for k in dr.kernel_history() if k["type"] == dr.KernelType.JIT and not k["cache_hit"]]
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, was)
    assert not compiled, f"{len(compiled)} kernels compiled for 3 new poses"


def test_compare_leaves_out_every_pixel_part_of_which_a_clip_ends_in_the_medium():
    """The 60 degree view from (0.2, 0.1, 0.5) in the fog cube at near_clip 1.3: the rays the near plane starts
    beyond the cube cover a region of the film whose edge runs down its left side as a sliver, 7.6 % of pixel
    (2, 0) and 1 % of (3, 0), which none of compare's 4 x 4 probe rays a pixel met (and a single escaping probe
    ray is dropped as a crack between a mesh's triangles). Those pixels were kept in the agreement, volpath 0.928
    against raycast's 0.997 in (2, 0) at 16 x 256 spp: ``rcq compare`` FAILed (max |t| 12.6, p(regions) 6e-9 at
    16x16, 8 x 256 spp). Now the rays the clips end in the medium are also found at the probe cells' corners and
    are never taken for cracks: every pixel with any of its area so cut (found here on a 32 x 32 grid a pixel) is
    left out (19 pixels, 15 before; 16 have some on the 32 x 32 grid), and compare agrees (max |t| 4.0)."""
    from rcq.analysis.compare import volpath_escapes

    scene = _inside_scene({"type": "raycast"}, 100.0, fov=60.0, origin=(0.2, 0.1, 0.5), near_clip=1.3, res=16)
    pixels, media = volpath_escapes(scene)
    n, W = 32, 16
    y, x = np.mgrid[0:W * n, 0:W * n]
    ray, _ = scene.sensors()[0].sample_ray(0.0, 0.5, mi.Point2f(((x.ravel() + 0.5) / (W * n)).astype(np.float32),
                                                               ((y.ravel() + 0.5) / (W * n)).astype(np.float32)),
                                           mi.Point2f(0.5, 0.5))
    outside = np.any(np.abs(np.array(ray.o)) >= 1.0, axis=0).reshape(W, n, W, n).any(axis=(1, 3))
    assert outside[2, 0] and outside[3, 0], outside.sum()
    assert media == ["m"] and not (outside & ~pixels).any(), np.argwhere(outside & ~pixels)
    assert pixels.sum() <= outside.sum() + 4 * W  # and not much more: the band of the filter's reach at most


def _two_sensor_scene(integrator):
    """The 8^3 blob (scale 2) under a sun and a sky, seen by sensor 0 from z = 4 and sensor 1 from (3, 1, 2)."""
    def cam(origin):
        return {"type": "perspective", "fov": 40,
                "to_world": T().look_at(origin=list(origin), target=[0, 0, 0], up=[0, 1, 0]),
                "film": {"type": "hdrfilm", "width": 12, "height": 12, "rfilter": {"type": "box"}},
                "sampler": {"type": "independent", "sample_count": 1}}
    grid = {"type": "gridvolume", "data": mi.TensorXf(_blob()[..., None]),
            "to_world": T().translate([-1, -1, -1]).scale(2)}
    return mi.load_dict({
        "type": "scene", "integrator": integrator, "cam0": cam([0, 0, 4]), "cam1": cam([3, 1, 2]),
        "env": {"type": "constant", "radiance": 1.0},
        "sun": {"type": "directional", "direction": [0.3, -1, -0.4], "irradiance": 2.0},
        "vol": {"type": "cube", "bsdf": {"type": "null"},
                "interior": {"type": "heterogeneous", "albedo": 0.0, "scale": 2.0, "sigma_t": grid}}})


SHADED_PRE = {"type": "raycast", "order": "pre", "shading": "phong", "tf": "window", "tf_lo": 0.3, "tf_hi": 1.0,
              "tf_alpha": 0.3}


# slow tier (session 36): [0-aov] and [0-moment]; the default run keeps the nested raycast shading for the rendered
# sensor, the case that was wrong (sensor 1), in [1-aov] and [1-moment]
@pytest.mark.parametrize("sensor, outer", [
    pytest.param(n, o, id=f"{n}-{o}", marks=pytest.mark.slow if n == 0 else ())
    for n in (0, 1) for o in ("aov", "moment")])
def test_raycast_nested_in_aov_or_moment_shades_for_the_rendered_sensor(outer, sensor):
    """A user nests raycast (order="pre" with Phong shading: the grid classified for one view direction) in
    Mitsuba's ``aov`` integrator (``"aovs": "dd.y:depth"``) or its ``moment`` integrator and renders sensor 1
    with ``mi.render(scene, sensor=1)``. ``aov`` renders the nested image through raycast's ``render`` (which
    notes the sensor) and then its own channels, and ``moment`` everything, through raycast's ``sample``,
    which shaded for the scene's first sensor: the film's colour channels (what ``film.bitmap()`` and an EXR
    hold; moment's image itself) were 0.138 off raycast's own image of sensor 1 here (0.218 on a 16^2 view). Now
    ``sample`` takes the sensor of the ``mi.render`` that called it: within 1e-6 (same seed), for sensor 0 as
    before."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # (the medium's scale has no effect with a TF)
        alone = np.array(mi.render(_two_sensor_scene(SHADED_PRE), sensor=sensor, spp=4, seed=1))
        wrapped = {"type": outer, "my": SHADED_PRE} if outer == "moment" else \
            {"type": "aov", "aovs": "dd.y:depth", "my": SHADED_PRE}
        scene = _two_sensor_scene(wrapped)
        img = np.array(mi.render(scene, sensor=sensor, spp=4, seed=1))
    if outer == "aov":
        bitmap = scene.sensors()[sensor].film().bitmap()
        names = [f.name for f in bitmap.struct_()]
        film = np.array(bitmap)
        colour = np.stack([film[..., names.index(c)] for c in ("my.R", "my.G", "my.B")], axis=-1)
        assert np.abs(film[..., :3] - alone[..., :3]).max() < 1e-6
    else:
        colour = img[..., :3]
    assert np.abs(colour - alone[..., :3]).max() < 1e-6, np.abs(colour - alone[..., :3]).max()
    assert alone[..., :3].std() > 0.01  # an image that shading changes
