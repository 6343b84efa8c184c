"""review148: ``rcq compare`` where volpath draws a heterogeneous medium outside its box (Mitsuba's box test).

review142 found that Mitsuba 3.9.1's ``BoundingBox3f::ray_intersect`` (``include/mitsuba/core/bbox.h``, called by
``HeterogeneousMedium::intersect_aabb``, from which ``Medium::sample_interaction`` takes the t's volpath samples
between) hits a box it misses for a ray along z (``d.x == d.y == 0``) inside the box's x slab and outside its y
slab: x's t's are (-inf, inf), y's (inf, inf) or (-inf, -inf), its check ``t_min.x > t_max.y || t_min.y > t_max.x``
is never true, its "NaN-safe" merge drops the infinite t's, and z's finite t's pass. Every other zero pattern is
decided right (a finite t is merged in before an infinite one is compared): along x or y, or one zero component.

The user's scene (:func:`_scene`): the ``cube`` [-1, 1]^3 holding a heterogeneous medium whose ``sigma_t`` is the
float 1.5 (Mitsuba's constvolume, box [0, 1]^3), albedo 0, a sky of 1, an orthographic view along -z whose film is
the cube's face [-1, 1]^2, 16x16, box filter. Its analytic image mean is 0.805783 (a quarter of the film sees
exp(-1.5): review142); volpath draws exp(-1.5) over x in [0, 1] at every y, 0.61159 (review142, 32x32).

Before, ``rcq compare --quick --res 16`` said "DISAGREE: p(image mean)=1.95e-11, max|t|=177 over 190 values" and
FAIL, no word of why: the user was told raycast is wrong where volpath is. Now it finds the pixels volpath gets
wrong (:func:`rcq.analysis.compare.volpath_box_pixels`: Mitsuba's own test against rcq's on the probe rays), says so
in a NOTE naming the medium, the axis and Mitsuba's function, leaves them out of the agreement (81 of 256 pixels:
the 8x8 quarter x in [0, 1], y in [-1, 0] and the one-probe-spacing margin every such NOTE's pixels carry), and
PASSES on the rest (p(image mean) 0.67). Where every medium pixel is such a pixel it refuses, saying what to change.
"""

import json

import mitsuba as mi
import numpy as np
import pytest

from rcq import cli
from rcq.analysis.compare import volpath_box_pixels
from rcq.io.scene import load_scene_with
from tests.conftest import no_figures

ORTHO = """<sensor type="orthographic">
        <transform name="to_world"><scale x="{half}" y="{half}"/><translate x="{cx}" y="{cy}"/>{tilt}
            <lookat origin="0, 0, 4" target="0, 0, 0" up="0, 1, 0"/></transform>"""
PERSPECTIVE = """<sensor type="perspective">
        <float name="fov" value="40"/>
        <transform name="to_world"><lookat origin="0, 0, 4" target="0, 0, 0" up="0, 1, 0"/></transform>"""


def _scene(tmp_path, sensor="ortho", half=1.0, cx=0.0, cy=0.0, tilt=""):
    head = ORTHO.format(half=half, cx=cx, cy=cy, tilt=tilt) if sensor == "ortho" else PERSPECTIVE
    text = f"""<scene version="3.0.0">
    <integrator type="raycast"/>
    {head}
        <sampler type="independent"><integer name="sample_count" value="16"/></sampler>
        <film type="hdrfilm"><integer name="width" value="16"/><integer name="height" value="16"/>
            <rfilter type="box"/></film>
    </sensor>
    <emitter type="constant"><rgb name="radiance" value="1"/></emitter>
    <shape type="cube" id="box">
        <bsdf type="null"/>
        <medium type="heterogeneous" name="interior" id="fog">
            <float name="sigma_t" value="1.5"/><float name="albedo" value="0"/>
        </medium>
    </shape>
</scene>"""
    path = tmp_path / f"{sensor}{half}{cx}{cy}{bool(tilt)}.xml"
    path.write_text(text, encoding="utf-8")
    return str(path)


def _bug_block():
    """The twin (NumPy, from the condition above, no ray traced): pixel column i of the 16x16 film [-1, 1]^2 seen
    along -z with up +y spans world x in [-1 + i/8, -1 + (i+1)/8], row j spans y in [1 - (j+1)/8, 1 - j/8]; the rays
    Mitsuba gets wrong have x in the box's x slab [0, 1] and y outside [0, 1] (and inside the cube): columns 8-15,
    rows 8-15, 64 pixels."""
    lo, hi = np.arange(16) / 8.0 - 1.0, np.arange(1, 17) / 8.0 - 1.0  # column i: x in [lo, hi]
    x_in = (lo >= 0.0) & (hi <= 1.0)  # the whole footprint in the x slab [0, 1]
    top, bottom = 1.0 - np.arange(16) / 8.0, 1.0 - np.arange(1, 17) / 8.0  # row j: y in [bottom, top]
    y_out = (top <= 0.0) | (bottom >= 1.0)  # the whole footprint outside the y slab [0, 1]
    return y_out[:, None] & x_in[None, :]


def test_mitsubas_box_test_is_wrong_for_rays_along_z_alone():
    """The behaviour the NOTE names, on Mitsuba's own ``BoundingBox3f.ray_intersect`` and the box [0, 1]^3: a ray
    along -z at (0.5, -0.5) (x in the slab, y out) is reported a hit on [3, 4] (it misses); at (-0.5, 0.5) (x out, y
    in) a miss, as it should; along -y or -x with the other coordinate out, a miss; tilted by 1e-4 a miss. Should a
    later Mitsuba fix it, the first assertion fails and this NOTE is to be revisited."""
    box = mi.BoundingBox3f(mi.Point3f(0.0, 0.0, 0.0), mi.Point3f(1.0, 1.0, 1.0))

    def hit(o, d):
        ok, a, b = box.ray_intersect(mi.Ray3f(mi.Point3f(*o), mi.Vector3f(*d)))
        return bool(ok[0]), float(a[0]), float(b[0])

    assert hit([0.5, -0.5, 4.0], [0.0, 0.0, -1.0]) == (True, 3.0, 4.0)  # the bug
    assert hit([0.5, 1.5, 4.0], [0.0, 0.0, -1.0])[0]  # y out on the other side: the same
    assert not hit([-0.5, 0.5, 4.0], [0.0, 0.0, -1.0])[0]  # x out, y in: right
    assert not hit([0.5, 4.0, -0.5], [0.0, -1.0, 0.0])[0]  # along -y, z out: right
    assert not hit([4.0, 0.5, -0.5], [-1.0, 0.0, 0.0])[0]  # along -x, z out: right
    assert not hit([4.0, -0.5, 0.5], [-1.0, 0.0, 0.0])[0]  # along -x, y out: right
    d = np.array([1e-4, 0.0, -1.0])
    assert not hit([0.5, -0.5, 4.0], (d / np.linalg.norm(d)).tolist())[0]  # one zero component: right
    assert hit([0.5, 0.5, 4.0], [0.0, 0.0, -1.0]) == (True, 3.0, 4.0)  # inside both slabs: the true hit


def test_the_pixels_found_are_the_twins_quarter_and_its_margin(tmp_path):
    """:func:`volpath_box_pixels` on the user's scene finds the twin's 64 pixels (:func:`_bug_block`) and no pixel
    more than one away from them (the margin of a probe spacing that every left-out set carries: 81 in all), names
    the medium 'fog' and the axis z; tilted by 0.01 degrees about x (every ray's d.y about 1.7e-4, d.x still 0), or
    the perspective view of the same scene, none."""
    scene = load_scene_with(_scene(tmp_path), {}, size=16)
    px, found = volpath_box_pixels(scene)
    block = _bug_block()
    assert block.sum() == 64 and (px | ~block).all()  # every pixel of the twin's quarter
    p = np.pad(block, 1)
    grown = np.zeros_like(block)
    for dy in (0, 1, 2):
        for dx in (0, 1, 2):
            grown |= p[dy:dy + 16, dx:dx + 16]  # the block and every pixel next to it
    assert not (px & ~grown).any() and int(px.sum()) == 81
    assert [(f["medium"], f["axis"]) for f in found] == [("fog", "z")]
    assert found[0]["box"] == [[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]]
    tilted = load_scene_with(_scene(tmp_path, tilt='<rotate x="1" angle="0.01"/>'), {}, size=16)
    assert volpath_box_pixels(tilted)[0].sum() == 0 and volpath_box_pixels(tilted)[1] == []
    persp = load_scene_with(_scene(tmp_path, "perspective"), {}, size=16)
    assert volpath_box_pixels(persp)[0].sum() == 0


# slow tier (session 34): [perspective]; the default run keeps the NOTE, the box test's pixels and the PASS on the
# others in this test's [ortho], and the perspective view's having no such pixels in
# tests/test_review148.py::test_the_pixels_found_are_the_twins_quarter_and_its_margin
@pytest.mark.parametrize("sensor", ["ortho", pytest.param("perspective", marks=pytest.mark.slow)])
def test_compare_says_why_volpath_is_wrong_along_z_and_tests_the_rest(tmp_path, capsys, sensor, monkeypatch):
    """A user runs ``rcq compare scene.xml --quick --res 16``. Orthographic along -z: before, FAIL (p(image mean)
    1.95e-11, max|t| 177 over 190 values) and no NOTE; now a NOTE ("81 of 256 pixels left out ... volpath draws
    the medium outside its box ... medium 'fog' ... along the z axis ... BoundingBox3f::ray_intersect ... raycast
    follows the medium's box, as volpath should ... turn the camera by a small angle ... make the shape fit the
    medium's box"), compare.json's ``volpath_box_test``, and PASS on the other pixels (p(image mean) 0.67). The
    perspective view of the same scene (from (0, 0, 4), fov 40: no ray exactly along z) has no such NOTE, and
    passes."""
    no_figures(monkeypatch)  # (session 37) figures laid out, written empty: this test reads none
    out = tmp_path / "cmp"
    rc = cli.main(["compare", _scene(tmp_path, sensor), "-o", str(out), "--quick", "--res", "16"])
    text = capsys.readouterr().out
    res = json.load(open(out / "compare.json", encoding="utf-8"))
    assert rc == 0 and res["agreement"]["passed"], text
    if sensor == "ortho":
        note = [line for line in text.splitlines() if "outside its box" in line]
        assert len(note) == 1 and note[0].startswith("NOTE: 81 of 256 pixels left out of the agreement"), text
        for said in ("'fog'", "z axis", "BoundingBox3f::ray_intersect", "HeterogeneousMedium::intersect_aabb",
                     "raycast follows the medium's box, as volpath should", "turn the camera by a small angle",
                     "make the shape fit the medium's box"):
            assert said in note[0], said
        assert res["volpath_box_test"]["pixels"] == 81
        assert [m["medium"] for m in res["volpath_box_test"]["media"]] == ["fog"]
        assert note[0] in res["findings"]
    else:
        assert "outside its box" not in text and "volpath_box_test" not in res


def test_compare_refuses_where_every_medium_pixel_is_volpaths_wrong_one(tmp_path, capsys):
    """The film [0.1, 0.9] x [-0.9, -0.1] (orthographic along -z, centred at world (0.5, -0.5): the camera's x is
    the world's -x, look_at's "left"): every ray is in the
    box's x slab and below its y slab, so volpath is wrong in every pixel and nothing would be tested. Before,
    compare rendered and FAILED; now it refuses (exit 2) before rendering, saying why and what to change."""
    rc = cli.main(["compare", _scene(tmp_path, half=0.4, cx=-0.5, cy=-0.5), "-o", str(tmp_path / "cmp"),
                   "--quick", "--res", "16"])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert "every pixel that sees a medium is left out" in err and "volpath draws the medium outside its box" in err
    assert "turn the camera by a small angle" in err
