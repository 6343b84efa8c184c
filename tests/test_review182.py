"""review182: a Mitsuba user's volume scenes, written the way Mitsuba's documentation writes them, with
``<integrator type="raycast">`` swapped in, loaded with ``mi.load_file`` and checked against volpath.

Found: ``rcq compare`` of a fog lit by a ``point`` light inside it (the classic "lamp in the fog") said
``FAIL: raycast and volpath disagree`` where both render the same image (their estimates at the light's pixel
have infinite variance); see :func:`test_a_point_light_inside_the_fog_is_compared_and_passes`.
"""

import math

import numpy as np
import pytest

from rcq.io.volfile import write_vol
from tests.conftest import compare_verdict

SCENE = """<scene version="3.0.0">
    <default name="spp" value="16"/>
    <default name="integrator" value="raycast"/>
    <integrator type="$integrator"/>
    <medium type="heterogeneous" id="smoke">
        <volume name="sigma_t" type="gridvolume">
            <string name="filename" value="blob.vol"/>
            <transform name="to_world"><translate value="-0.5, -0.5, -0.5"/><scale value="2"/></transform>
        </volume>
        <float name="albedo" value="0.8"/>
        <float name="scale" value="1"/>
    </medium>
    <sensor type="perspective">
        <float name="fov" value="45"/>
        <transform name="to_world"><lookat origin="0, 0.5, 4" target="0, 0, 0" up="0, 1, 0"/></transform>
        <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm"><integer name="width" value="32"/><integer name="height" value="32"/>
            <rfilter type="box"/></film>
    </sensor>
    <emitter type="point">
        <point name="position" x="LX" y="LY" z="LZ"/>
        <rgb name="intensity" value="1, 1, 1"/>
    </emitter>
    <shape type="cube">
        <bsdf type="null"/>
        <ref name="interior" id="smoke"/>
    </shape>
</scene>
"""

#: the point light of the failing scene, inside the blob's cube (world [-1, 1]^3)
LIGHT = (0.1, 0.05, 0.0)


def _fog_scene(tmp_path, light=LIGHT) -> str:
    """A 16^3 Gaussian blob (exp(-r^2 / 0.05) at the voxel centres, r from the grid's centre) in a unit cube made
    [-1, 1]^3, albedo 0.8, lit by a point light at ``light``; the medium declared at the top with an id and
    referenced by the cube, as in Mitsuba's documentation of the ``heterogeneous`` medium."""
    n = 16
    x = (np.arange(n) + 0.5) / n
    z, y, xx = np.meshgrid(x, x, x, indexing="ij")
    blob = np.exp(-((xx - 0.5) ** 2 + (y - 0.5) ** 2 + (z - 0.5) ** 2) / 0.05).astype(np.float32)
    write_vol(str(tmp_path / "blob.vol"), blob[..., None])
    text = SCENE.replace("LX", repr(light[0])).replace("LY", repr(light[1])).replace("LZ", repr(light[2]))
    path = tmp_path / "fog.xml"
    path.write_text(text, encoding="utf-8")
    return str(path)


def _light_pixel(res: int, light=LIGHT) -> tuple[float, float]:
    """The film position (x, y) in pixels of ``light`` in the scene's camera at ``res`` x ``res``, by hand:
    Mitsuba's ``lookat`` makes the camera's z the view direction f = (target - origin) / |.|, its x
    left = up x f (normalised) and its y f x left; ``perspective`` maps a point at camera coordinates (x, y, z)
    to the film's u = 1/2 - x / (2 z tan(fov / 2)) (fov along x, the default; left is the film's -u) and
    v = 1/2 - y / (2 z tan(fov / 2)) (a square film)."""
    origin, target, up = np.array([0.0, 0.5, 4.0]), np.zeros(3), np.array([0.0, 1.0, 0.0])
    f = (target - origin) / np.linalg.norm(target - origin)
    left = np.cross(up, f)
    left /= np.linalg.norm(left)
    newup = np.cross(f, left)
    q = np.asarray(light, np.float64) - origin
    xc, yc, zc = q @ left, q @ newup, q @ f
    tan = math.tan(math.radians(45.0) / 2)
    return res * (0.5 - xc / (2 * zc * tan)), res * (0.5 - yc / (2 * zc * tan))


def test_the_light_pixels_are_those_around_the_lights_projection(tmp_path):
    """:func:`rcq.analysis.compare.light_pixels` leaves out the pixels around the point light's projection: at
    32 x 32 the light projects to (16.96, 15.52) (by hand, :func:`_light_pixel`), so pixel (16, 15) (x, y) holds
    it; with the one-pixel margin, every pixel within a pixel of it is out, and none 3 or more pixels away."""
    import mitsuba as mi

    import rcq
    from rcq.analysis.compare import light_pixels

    rcq.set_variant("llvm_ad_rgb")
    scene = mi.load_file(_fog_scene(tmp_path))
    grids = scene.integrator().renderer.grids(scene)
    pixels, names = light_pixels(scene, grids)
    assert names == ["point light at (0.1, 0.05, 0)"]
    res = 32
    px, py = _light_pixel(res)
    assert pixels.shape == (res, res)
    ys, xs = np.nonzero(pixels)
    assert pixels[int(py), int(px)]
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            assert pixels[int(py) + dy, int(px) + dx]
    far = np.hypot(xs + 0.5 - px, ys + 0.5 - py)
    assert far.max() < 3.0, far.max()
    assert 9 <= pixels.sum() <= 16


def test_a_light_outside_the_medium_leaves_no_pixel_out(tmp_path):
    """The control: the same point light outside the cube (at (2, 2, 2)) is no singularity of the medium's
    light (every vertex is at least its distance to the box, 1.73, away): no pixel is left out."""
    import mitsuba as mi

    import rcq
    from rcq.analysis.compare import light_pixels

    rcq.set_variant("llvm_ad_rgb")
    scene = mi.load_file(_fog_scene(tmp_path, light=(2.0, 2.0, 2.0)))
    pixels, names = light_pixels(scene, scene.integrator().renderer.grids(scene))
    assert names == [] and not pixels.any()


# slow tier (session 34): the default run keeps the light's pixels left out (the fix) in
# tests/test_review182.py::test_the_light_pixels_are_those_around_the_lights_projection, and a compare against
# volpath at max_depth 2 under a point light in
# tests/test_review272.py::test_rcq_compare_of_a_floor_under_the_medium_passes_against_volpath[point-homogeneous]
# (this one: a 48 x 48 compare, 42 s cold in a process of its own)
@pytest.mark.slow
def test_a_point_light_inside_the_fog_is_compared_and_passes(tmp_path):
    """A user lights a fog blob (16^3, albedo 0.8) with a ``point`` light inside it and runs ``rcq compare
    fog.xml --quick -o cmp`` (48 x 48). Before: ``FAIL: raycast and volpath disagree``, p(image mean) = 0.0068,
    every other statistic passing: the light's pixel is 3.70 in raycast (f = 16, 4 x 32 spp) and 2.59 in
    volpath at 16 batches of 1024 spp, and the image means 0.0218 against 0.0165 at 4 spp. Yet the two render the
    same pixel: at 65536 spp a batch (8 batches) raycast's is 2.76 to 2.90 (f = 16 or 64, jitter or not) and
    volpath's 2.72 +- 0.06, and 6 pixels away the means are 0.003353 and 0.003343. The light's 1/r^2 makes both
    estimates of infinite variance there (raycast's pixel sample is pi / d for a ray passing at d; volpath's
    next-event estimate r^-2 at a vertex on the ray), so the test's batch variance is meaningless there. Now the
    pixels within a pixel of the light are left out with a NOTE (12 of 2304) and the rest passes
    (p(image mean) = 0.37)."""
    from rcq.analysis.compare import run_compare

    lines: list[str] = []
    result = run_compare(_fog_scene(tmp_path), str(tmp_path / "cmp"), res=48, quick=True, progress=lines.append)
    assert result["agreement"]["passed"], result["agreement"]
    assert result["light_pixels"]["lights"] == ["point light at (0.1, 0.05, 0)"]
    assert 9 <= result["light_pixels"]["pixels"] <= 16
    assert any(line.startswith("NOTE: ") and "point light at (0.1, 0.05, 0)" in line for line in lines)


def test_an_absorbing_fog_with_the_light_inside_leaves_nothing_out(tmp_path):
    """An absorbing fog (albedo 0) scatters none of the light: no vertex receives its 1/r^2, and nothing is left
    out (``light_pixels`` is asked of scattering media only)."""
    import mitsuba as mi

    import rcq
    from rcq.analysis.compare import light_pixels

    rcq.set_variant("llvm_ad_rgb")
    path = _fog_scene(tmp_path)
    text = open(path, encoding="utf-8").read().replace('name="albedo" value="0.8"', 'name="albedo" value="0"')
    open(path, "w", encoding="utf-8").write(text)
    scene = mi.load_file(path)
    pixels, names = light_pixels(scene, scene.integrator().renderer.grids(scene))
    assert names == [] and not pixels.any()


# ---------------------------------------------------------------------------------------------------------
# an <include>d file of version 2.1.0 in a 3.0.0 scene: Mitsuba reads it as the scene's


_CAMERA = """<scene version="VERSION">
    <sensor type="perspective">
        <float name="fov" value="45"/>
        <transform name="to_world"><lookat origin="0, 0, 4" target="0, 0, 0" up="0, 1, 0"/></transform>
        <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm"><integer name="width" value="64"/><integer name="height" value="48"/></film>
    </sensor>
    <shape type="rectangle" id="backdrop">
        <transform name="to_world"><scale value="3"/><translate z="-2"/></transform>
        <bsdf type="diffuse"/>
    </shape>
</scene>
"""

_MAIN = """<scene version="3.0.0">
    <default name="spp" value="16"/>
    <integrator type="raycast"/>
    <include filename="parts/camera.xml"/>
    <emitter type="constant"><rgb name="radiance" value="1.0, 0.8, 0.6"/></emitter>
    <medium type="heterogeneous" id="smoke">
        <volume name="sigma_t" type="gridvolume">
            <string name="filename" value="blob.vol"/>
            <transform name="to_world"><translate value="-0.5, -0.5, -0.5"/><scale value="2"/></transform>
        </volume>
        <float name="albedo" value="0"/>
        <float name="scale" value="4"/>
    </medium>
    <shape type="cube"><bsdf type="null"/><ref name="interior" id="smoke"/></shape>
</scene>
"""


def _included_camera_scene(tmp_path, version: str) -> str:
    """A 3.0.0 scene (a blob in a cube, absorbing) whose camera, and a diffuse backdrop behind the cube, are in
    parts/camera.xml, ``<scene version="{version}">``, as a Mitsuba 2 user's camera file is."""
    _fog_scene(tmp_path)  # its blob.vol
    (tmp_path / "parts").mkdir()
    (tmp_path / "parts" / "camera.xml").write_text(_CAMERA.replace("VERSION", version), encoding="utf-8")
    (tmp_path / "main.xml").write_text(_MAIN, encoding="utf-8")
    return str(tmp_path / "main.xml")


def test_same_names_follows_mitsubas_upgrade_below_2():
    """Mitsuba 3.9.1 upgrades a file's names where its version is below 2.0.0 alone (``transform_upgrade``):
    2.0.0, 2.1.0, 3.0.0 and 3.5.2 are read alike, 0.6.0 and 1.9.9 alike, and the two groups differ; a version
    that is no number is compared as written."""
    from rcq.io.scene import same_names

    for a, b in (("2.1.0", "3.0.0"), ("2.0.0", "3.0.0"), ("3.5.2", "3.0.0"), ("0.6.0", "1.9.9"), ("3.0", "3.0.0")):
        assert same_names(a, b) and same_names(b, a), (a, b)
    for a, b in (("0.6.0", "3.0.0"), ("1.9.9", "2.0.0"), ("0.5", "2.1.0")):
        assert not same_names(a, b) and not same_names(b, a), (a, b)
    assert same_names("x", "x") and not same_names("x", "3.0.0")


def _verdict(monkeypatch, path, out, progress=lambda line: None, **kw):
    """:func:`tests.conftest.compare_verdict` at res=12 (session 37)."""
    return compare_verdict(monkeypatch, path, out, res=12, progress=progress, **kw)


def test_compare_finds_the_film_of_a_camera_included_from_a_2_1_0_file(tmp_path, monkeypatch):
    """A user keeps the camera of their Mitsuba 2 scenes in parts/camera.xml (``<scene version="2.1.0">``, a
    64 x 48 film) and includes it in a new 3.0.0 scene; ``rcq render main.xml`` renders it (64 x 48). Before:
    ``rcq compare main.xml --res 12`` said ``scene 'main.xml' has no <film> in a <sensor> to set the image size
    of (nor has a file it includes)``, exit 2: rcq inlined included files of the scene's exact version alone,
    though Mitsuba reads 2.1.0's names as 3.0.0's. Now the camera's film is found and made 12 x 9 (the film's
    aspect), and the agreement is tested (--media-only, which leaves out the backdrop in that file)."""
    scene = _included_camera_scene(tmp_path, "2.1.0")
    lines: list[str] = []
    # (session 34: --res 12, was 24: the compare's renders were most of the test's 5 s; the sizing is the same rule)
    # (session 37: stopped at the verdict, _verdict; what --media-only dropped read from its line, compare.json's
    # media_only from the same list)
    verdict = _verdict(monkeypatch, scene, tmp_path / "cmp", lines.append, media_only=True)
    assert verdict.passed, verdict
    assert any("leave out 1 shape(s) that are no medium's boundary, with the area lights among them "
               "('backdrop' (Rectangle))" in line for line in lines), lines
    assert any("at 12x9" in line for line in lines), lines


def test_media_only_still_refuses_an_included_file_below_version_2(tmp_path):
    """The control: the same camera file of version 0.6.0, whose names Mitsuba upgrades (camelCase to
    snake_case) and rcq does not inline, keeps its backdrop under --media-only: refused, naming the file and
    both versions, before rendering."""
    from rcq.io.scene import media_only_includes

    scene = _included_camera_scene(tmp_path, "0.6.0")
    assert media_only_includes(scene) == ["'parts/camera.xml' (<scene version=\"0.6.0\">, the scene's is 3.0.0)"]
    (tmp_path / "parts" / "camera.xml").write_text(_CAMERA.replace("VERSION", "2.1.0"), encoding="utf-8")
    assert media_only_includes(scene) == []


def test_compare_sizes_the_default_film_of_a_camera_without_one(tmp_path, monkeypatch):
    """A user's camera without ``<film>`` (Mitsuba gives it an hdrfilm of 768 x 576, which ``rcq render`` and
    ``mi.load_file`` render). Before: ``rcq compare main.xml --res 12`` said ``has no <film> in a <sensor> to set
    the image size of``, exit 2. Now the default film is the one sized: 12 x 9 (768 x 576's aspect, 4:3), and the
    agreement is tested."""
    import re

    import mitsuba as mi

    import rcq
    from rcq.io.scene import load_scene_with

    _fog_scene(tmp_path)
    text = re.sub(r"<film .*?</film>", "", SCENE, flags=re.S)
    text = text.replace('value="0.8"/>', 'value="0"/>').replace('<emitter type="point">', '<emitter type="constant">'
                                                                  '<rgb name="radiance" value="1"/></emitter>'
                                                                  '<emitter type="point">')
    text = text.replace("LX", "3").replace("LY", "3").replace("LZ", "3")
    assert "<film" not in text
    (tmp_path / "nofilm.xml").write_text(text, encoding="utf-8")
    rcq.set_variant("llvm_ad_rgb")
    assert tuple(mi.load_file(str(tmp_path / "nofilm.xml")).sensors()[0].film().size()) == (768, 576)
    scene = load_scene_with(str(tmp_path / "nofilm.xml"), size=12)  # (session 34: 12, was 24, as above)
    assert tuple(scene.sensors()[0].film().size()) == (12, 9)
    verdict = _verdict(monkeypatch, tmp_path / "nofilm.xml", tmp_path / "cmp")  # (session 37: to its verdict)
    assert verdict.passed, verdict


# ---------------------------------------------------------------------------------------------------------
# refusals name the XML element: a shape without an id, the medium's id


_BOUNDED = """<scene version="3.0.0">
    <integrator type="raycast"/>
    <medium type="heterogeneous" id="smoke">
        <volume name="sigma_t" type="gridvolume">
            <string name="filename" value="blob.vol"/>
            <transform name="to_world"><translate value="-0.5, -0.5, -0.5"/><scale value="2"/></transform>
        </volume>
        ALBEDO
    </medium>
    <sensor type="perspective">
        <transform name="to_world"><lookat origin="0, 0, 4" target="0, 0, 0" up="0, 1, 0"/></transform>
        <film type="hdrfilm"><integer name="width" value="8"/><integer name="height" value="8"/></film>
    </sensor>
    <emitter type="directional"><vector name="direction" x="0" y="-1" z="0"/></emitter>
    <shape type="obj">
        <string name="filename" value="cube.obj"/>
        BSDF
        <ref name="interior" id="smoke"/>
    </shape>
</scene>
"""

#: the unit cube [-1, 1]^3 as an OBJ, its faces wound counter-clockwise seen from outside (normals out)
_CUBE_OBJ = ("v -1 -1 -1\nv 1 -1 -1\nv 1 1 -1\nv -1 1 -1\nv -1 -1 1\nv 1 -1 1\nv 1 1 1\nv -1 1 1\n"
             "f 1 4 3\nf 1 3 2\nf 5 6 7\nf 5 7 8\nf 1 2 6\nf 1 6 5\nf 4 8 7\nf 4 7 3\nf 1 5 8\nf 1 8 4\n"
             "f 2 3 7\nf 2 7 6\n")


def _render_error(tmp_path, bsdf: str, albedo: str = '<float name="albedo" value="0"/>') -> str:
    import mitsuba as mi

    import rcq

    rcq.set_variant("llvm_ad_rgb")
    _fog_scene(tmp_path)
    (tmp_path / "cube.obj").write_text(_CUBE_OBJ, encoding="utf-8")
    (tmp_path / "obj.xml").write_text(_BOUNDED.replace("BSDF", bsdf).replace("ALBEDO", albedo), encoding="utf-8")
    with pytest.raises(RuntimeError) as err:
        mi.render(mi.load_file(str(tmp_path / "obj.xml")))
    cause = err.value
    while cause.__cause__ is not None:
        cause = cause.__cause__
    return str(cause)


def test_a_dielectric_boundary_is_refused_naming_the_mesh_element(tmp_path):
    """A user puts the medium in an OBJ mesh (no id) with ``<bsdf type="dielectric"/>`` (Mitsuba's heterogeneous
    medium's documentation suggests one for an index-mismatched boundary) and renders with raycast. Before:
    "the medium's shape 'OBJMesh' has a SmoothDielectric BSDF (a shape without <bsdf> gets Mitsuba's default
    'diffuse'): ...": a class name that is no element of the XML, and a remark on a <bsdf> the user did write.
    Now: "the medium's shape <shape type="obj"> 'cube.obj' has a SmoothDielectric BSDF: volpath renders it as a
    surface, which raycast does not model; give the shape <bsdf type="null"/>"; the remark on Mitsuba's default
    comes where the shape has no <bsdf> (a SmoothDiffuse)."""
    said = _render_error(tmp_path, '<bsdf type="dielectric"/>')
    assert "the medium's shape <shape type=\"obj\"> 'cube.obj' has a SmoothDielectric BSDF: volpath" in said, said
    assert "OBJMesh" not in said and "default 'diffuse'" not in said, said
    said = _render_error(tmp_path, "")
    assert ("<shape type=\"obj\"> 'cube.obj' has a SmoothDiffuse BSDF (a shape without <bsdf> gets Mitsuba's "
            "default 'diffuse')") in said, said


def test_an_rgb_albedo_in_an_obj_mesh_renders(tmp_path, one_thread):
    """The medium 'smoke' (an id; its shape, an OBJ mesh, has none) with the RGB albedo 0.9, 0.5, 0.2 under a sun.
    Before: refused, "single scattering takes a grey albedo; the medium of <shape type="obj"> 'cube.obj' (medium
    'smoke') has the RGB albedo (0.9, 0.5, 0.2) ..." (this test checked that naming). Now (review262) it renders,
    channel c of the image that of the grey albedo a_c's render, bit for bit. On one thread (``one_thread``): the
    scene's film has Mitsuba's default gaussian filter, whose splats two threads sum in their own order (session
    33's fresh clone: 21 of 64 pixels 1-2 ulps apart, max 1.9e-9; at 2 threads 3 of 8 runs failed here, at 1
    thread 0 of 6)."""
    import mitsuba as mi

    import rcq

    rcq.set_variant("llvm_ad_rgb")
    _fog_scene(tmp_path)
    (tmp_path / "cube.obj").write_text(_CUBE_OBJ, encoding="utf-8")

    def render(albedo):
        (tmp_path / "obj.xml").write_text(_BOUNDED.replace("BSDF", '<bsdf type="null"/>').replace("ALBEDO", albedo),
                                          encoding="utf-8")
        return np.array(mi.render(mi.load_file(str(tmp_path / "obj.xml")), spp=1, seed=0))

    img = render('<rgb name="albedo" value="0.9, 0.5, 0.2"/>')
    for c, a in enumerate((0.9, 0.5, 0.2)):
        np.testing.assert_array_equal(img[..., c], render(f'<float name="albedo" value="{a}"/>')[..., c])
    assert img[..., 0].max() > img[..., 2].max() > 0.0


# ---------------------------------------------------------------------------------------------------------
# an index-matched thindielectric (int_ior = ext_ior) as the medium's boundary


_THIN = '<bsdf type="thindielectric"><float name="int_ior" value="IOR"/><float name="ext_ior" value="1"/></bsdf>'


# slow tier (session 35): [volpath] (volpath's 4 x 256 spp of each scene, most of 2.2 s cold); the default run keeps
# raycast's image of the index-matched sheet that of the null boundary in [raycast]
@pytest.mark.parametrize("with_volpath", [False, pytest.param(True, marks=pytest.mark.slow)],
                         ids=["raycast", "volpath"])
def test_an_index_matched_thindielectric_boundary_renders_as_a_null_one(tmp_path, with_volpath):
    """A user writes the medium's boundary as Mitsuba's thin dielectric with equal indices (int_ior = ext_ior =
    1, an index-matched sheet around the medium) under a sun. Before: refused, "the medium's shape ... has a
    ThinDielectric BSDF ...: volpath renders it as a surface, which raycast does not model". But volpath renders
    it as the null boundary (eta 1: Fresnel reflectance 0, camera rays straight on with weight 1, shadow rays
    through its null lobe of weight 1 - r = 1): measured on a 16^3 blob, albedo 0, 32 x 32, 8 x 512 spp, image
    mean 0.7170345 with it and 0.71703446 with a null BSDF (+- 1.0e-4), and under a sun, a point and a spot light
    (albedo 0.8) 0.007857302 both. Now it renders, raycast's image that of the null boundary (to float32 rounding:
    the film's gaussian filter sums in the threads' order), and volpath's mean the same within its noise."""
    import mitsuba as mi

    import rcq

    rcq.set_variant("llvm_ad_rgb")
    _fog_scene(tmp_path)
    (tmp_path / "cube.obj").write_text(_CUBE_OBJ, encoding="utf-8")
    images = {}
    for name, bsdf in (("null", '<bsdf type="null"/>'), ("thin", _THIN.replace("IOR", "1"))):
        text = _BOUNDED.replace("BSDF", bsdf).replace("ALBEDO", '<float name="albedo" value="0.8"/>')
        (tmp_path / f"{name}.xml").write_text(text, encoding="utf-8")
        scene = mi.load_file(str(tmp_path / f"{name}.xml"))
        images[name] = np.array(mi.render(scene, spp=4, seed=3))
        if not with_volpath:
            continue
        vp = mi.load_dict({"type": "volpath", "max_depth": 2})
        images[name + "_vp"] = np.array([np.array(mi.render(scene, integrator=vp, spp=256, seed=s))
                                         for s in range(4)]).mean(axis=(1, 2, 3))
    assert images["null"].mean() > 1e-3  # (a sun from above: 0.0038)
    # the same image to float32 rounding: the default gaussian film's pixels sum their samples in the order the
    # render threads race for (README, "to float32 rounding")
    assert np.allclose(images["thin"], images["null"], rtol=1e-5, atol=1e-9)
    if not with_volpath:
        return
    vt, vn = images["thin_vp"], images["null_vp"]
    se = math.sqrt((vt.var(ddof=1) + vn.var(ddof=1)) / 4)
    assert abs(vt.mean() - vn.mean()) <= 5 * se + 1e-6, (vt, vn)
    assert abs(vt.mean() - images["thin"].mean()) < 0.1 * images["thin"].mean()  # (single scattering, both)


def test_a_thindielectric_boundary_that_refracts_is_still_refused(tmp_path):
    """The control: int_ior 1.33 (water) against 1: a reflecting sheet (Fresnel reflectance 4 % head on) that
    volpath draws; refused as before, naming the mesh element."""
    said = _render_error(tmp_path, _THIN.replace("IOR", "1.33"))
    assert "the medium's shape <shape type=\"obj\"> 'cube.obj' has a ThinDielectric BSDF: volpath renders it" in said


def test_compare_names_a_medium_without_extinction_by_its_element(tmp_path):
    """``rcq compare`` of the OBJ cube's medium 'smoke' at scale 0 (its shape without an id). Before: "no medium has
    any extinction ('(no id)': scale 0, ...)". Now: "(<shape type="obj"> 'cube.obj' (medium 'smoke'): scale 0,
    ...)"."""
    from rcq.analysis.compare import run_compare
    from rcq.errors import OptionError

    _fog_scene(tmp_path)
    (tmp_path / "cube.obj").write_text(_CUBE_OBJ, encoding="utf-8")
    text = _BOUNDED.replace("BSDF", '<bsdf type="null"/>').replace(
        "ALBEDO", '<float name="albedo" value="0"/><float name="scale" value="0"/>').replace(
        '<emitter type="directional">', '<emitter type="constant"/><emitter type="directional">')
    (tmp_path / "zero.xml").write_text(text, encoding="utf-8")
    with pytest.raises(OptionError, match=r"no medium has any extinction \(<shape type=\"obj\"> 'cube.obj' "
                                          r"\(medium 'smoke'\): scale 0,"):
        run_compare(str(tmp_path / "zero.xml"), str(tmp_path / "cmp"), res=8, quick=True, progress=lambda s: None)
