"""review79: follow-ups of reviews 76 and 77 -- a scan's extraction hint, nested media, booleans given as
integers."""

import re

import numpy as np
import pytest

from rcq.errors import SceneError
from rcq.io.readers import read_scan


@pytest.mark.parametrize("shape", [(4, 5, 6, 1, 3), (4, 5, 6, 2, 3), (4, 5, 6, 2, 1, 3), (4, 5, 6, 2, 3, 2)])
def test_a_scan_with_axes_beyond_the_fourth_is_told_the_slice_that_gives_one_3d_volume(shape, tmp_path):
    """A user renders a NIfTI of shape ``shape`` (a vector field saved without the vector intent; a time series
    of vectors) and follows the message's suggestion to extract one 3D volume with nibabel. Before: the
    (4, 5, 6, 1, 3) file (ITK drops its axis of 1: a 4D scan of 3 volumes) was told ``img.slicer[..., 0]``,
    which gives (4, 5, 6, 1), not a 3D volume; a 6D file (NIfTI holds 7 axes, ITK reads 5) failed with
    SimpleITK's own "RuntimeError: ... Unsupported number of dimensions specified by size: [ 1, 1, 1, 1, 1, 1 ]"
    from rcq's diagnostic. Now every case is a SceneError whose suggested ``img.slicer[...]`` has one index
    per axis beyond the third of the file: applied as written it gives (4, 5, 6), which rcq reads."""
    import nibabel as nib

    path = tmp_path / "v.nii"
    nib.save(nib.Nifti1Image(np.arange(np.prod(shape), dtype=np.float32).reshape(shape), np.eye(4)), str(path))
    with pytest.raises(SceneError) as err:
        read_scan(str(path))
    m = re.search(r"img\.slicer\[\.\.\.((?:, 0)+)\]", str(err.value))
    assert m, str(err.value)
    index = (Ellipsis,) + (0,) * m.group(1).count("0")
    one = nib.load(str(path)).slicer[index]
    assert one.shape == (4, 5, 6), (one.shape, str(err.value))
    nib.save(one, str(tmp_path / "one.nii"))
    scan = read_scan(str(tmp_path / "one.nii"))
    assert scan.data.shape == (6, 5, 4)  # (z, y, x), the file's first voxels: the volume at index 0 of each axis
    assert float(scan.data[0, 0, 1]) == float(np.arange(np.prod(shape)).reshape(shape)[1, 0, 0].ravel()[0])


@pytest.mark.parametrize("prop", ["jitter", "opacity_correction", "empty_space_skipping"])
def test_a_boolean_given_as_an_integer_is_refused_as_mitsuba_refuses_it_saying_to_write_a_boolean(prop):
    """A user writes ``<integer name="jitter" value="1"/>`` in raycast's XML (as ``params['jitter'] = 1``
    works after ``mi.traverse``). Mitsuba's own plugins refuse an integer for a boolean property (Mitsuba
    3.9.1's ``path``: "The property "hide_emitters" has the wrong type (expected boolean, got integer)";
    checked here on ``path`` itself), so raycast keeps the refusal; before, it said only "'jitter' must be
    true or false (got 1)", not that the XML needs a <boolean>. Now the message names the parameter, the
    ``<boolean name="jitter" value="true"/>`` to write and Mitsuba's own rule; ``<boolean>`` renders, and
    ``params['jitter'] = 1`` still switches it on (Python's 1 is True, as a Mitsuba Bool parameter takes it)."""
    import mitsuba as mi

    import rcq.plugins  # noqa: F401  (registers raycast)

    def scene(tag, value, integrator="raycast"):
        return (f'<scene version="3.0.0"><integrator type="{integrator}"><{tag} name="{prop}" value="{value}"/>'
                '</integrator></scene>')

    # the specification: Mitsuba's own path tracer on its boolean; raycast's hide_emitters is read by
    # Mitsuba's SamplingIntegrator before raycast's options, with this very message
    for integrator in ("path", "raycast"):
        with pytest.raises(Exception, match=r"\"hide_emitters\" has the wrong type \(expected boolean, got integer\)"):
            mi.load_string(scene("integer", 1, integrator).replace(f'name="{prop}"', 'name="hide_emitters"'))
    with pytest.raises(Exception) as err:
        mi.load_string(scene("integer", 1))
    msg = str(err.value)
    assert f"'{prop}' must be true or false, a <boolean>: <boolean name=\"{prop}\" value=\"true\"/> in XML" in msg, msg
    assert "got the integer 1" in msg and "expected boolean, got integer" in msg, msg
    with pytest.raises(Exception, match=rf"<boolean name=\"{prop}\" value=\"false\"/>.*got the integer 0"):
        mi.load_string(scene("integer", 0))
    with pytest.raises(Exception, match=rf"<boolean name=\"{prop}\" value=\"true\"/>.*got the number 1\.0"):
        mi.load_dict({"type": "raycast", prop: 1.0})
    on = mi.load_string(scene("boolean", "true")).integrator()
    assert getattr(on.renderer.options, prop) is True
    if prop == "jitter":  # traversed: 1 is taken, as before
        off = mi.load_string(scene("boolean", "false")).integrator()
        params = mi.traverse(off)
        params["jitter"] = 1
        params.update()
        assert off.renderer.options.jitter is True


def _nested_xml(tmp_path, exterior: str = "", integrator: str = "raycast") -> str:
    """A cube [-1, 1]^3 of fog (sigma_t 1) holding a sphere of smoke (radius 0.5, sigma_t 2), absorption only,
    under a unit sky, seen along -z by a narrow orthographic camera (4 x 4 pixels within 0.05 of the axis)."""
    from rcq.io.volfile import write_vol

    write_vol(str(tmp_path / "fog.vol"), np.ones((2, 2, 2, 1), np.float32))
    write_vol(str(tmp_path / "smoke.vol"), np.full((2, 2, 2, 1), 2.0, np.float32))

    def medium(mid, s):
        return (f'<medium type="heterogeneous" id="{mid}"><float name="albedo" value="0"/>'
                f'<volume type="gridvolume" name="sigma_t"><string name="filename" value="{tmp_path}/{mid}.vol"/>'
                f'<boolean name="accel" value="false"/><transform name="to_world"><scale value="{2 * s}"/>'
                f'<translate value="{-s}, {-s}, {-s}"/></transform></volume></medium>')

    path = tmp_path / "nested.xml"
    path.write_text(f'''<scene version="3.0.0"><integrator type="{integrator}"/>
<sensor type="orthographic"><transform name="to_world"><scale x="0.05" y="0.05"/>
<lookat origin="0, 0, 4" target="0, 0, 0" up="0, 1, 0"/></transform>
<sampler type="independent"><integer name="sample_count" value="1"/></sampler>
<film type="hdrfilm"><integer name="width" value="4"/><integer name="height" value="4"/><rfilter type="box"/></film>
</sensor><emitter type="constant"><rgb name="radiance" value="1"/></emitter>
{medium("fog", 1)}{medium("smoke", 0.5)}
<shape type="cube" id="box"><bsdf type="null"/><ref id="fog" name="interior"/></shape>
<shape type="sphere" id="ball"><float name="radius" value="0.5"/><bsdf type="null"/><ref id="smoke" name="interior"/>
{exterior}</shape></scene>''')
    return str(path)


def test_a_medium_nested_in_another_without_an_exterior_is_warned_and_the_suggested_ref_fixes_it(tmp_path):
    """A user puts a sphere of smoke (sigma_t 2, radius 0.5) inside a cube of fog (sigma_t 1, [-1, 1]^3) and
    gives the sphere only its ``interior``. Mitsuba's volpath takes, at every surface, the surface's target
    medium (``si.target_medium(ray.d)``: the exterior when leaving), so a ray leaving the sphere is in no
    medium until the cube's face; raycast follows the same rule. Down the axis the ray sees fog 0.5, smoke 1,
    then nothing: T = exp(-(0.5 + 2)) = exp(-2.5) = 0.0821, where the fog the user meant gives
    exp(-(0.5 + 2 + 0.5)) = exp(-3) = 0.0498. Before: no word, T 0.0825 (the pixels are within 0.05 of the
    axis: the chord is over 0.997). Now raycast warns, naming both shapes and the
    ``<ref id="fog" name="exterior"/>`` to add; added as written, there is no warning and T = exp(-3) (0.0500).
    (The cube's own exterior, a shape with no interior, and the bundled scenes get no such warning.)"""
    import warnings

    import mitsuba as mi

    import rcq.plugins  # noqa: F401  (registers raycast)

    def render(path):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            img = np.array(mi.render(mi.load_file(path)))
        said = [str(w.message) for w in caught if "lies inside shape" in str(w.message)]
        return float(img[..., :3].mean()), said

    t, said = render(_nested_xml(tmp_path))
    assert abs(t - np.exp(-2.5)) < 0.02 * np.exp(-2.5), t
    assert len(said) == 1, said
    assert ("shape 'ball' (interior medium 'smoke') lies inside shape 'box', whose interior medium is 'fog', and "
            "names no exterior") in said[0] and "si.target_medium" in said[0], said[0]
    ref = re.search(r'add (<ref id="fog" name="exterior"/>) to shape \'ball\'', said[0])
    assert ref, said[0]
    t, said = render(_nested_xml(tmp_path, ref.group(1)))
    assert not said and abs(t - np.exp(-3.0)) < 0.02 * np.exp(-3.0), (t, said)
    # an exterior that names another medium is no nesting either
    t, said = render(_nested_xml(tmp_path, '<ref id="smoke" name="exterior"/>'))
    assert len(said) == 1 and "names the medium 'smoke' as its exterior" in said[0], said


def test_volpath_rendered_by_rcq_render_gets_the_same_warning(tmp_path, capsys):
    """``rcq render nested.xml`` with the scene's own volpath: the warning of the raycast test above, on
    stderr, said by volpath, and none once the sphere names the fog as its exterior."""
    from rcq import cli

    for exterior, n in (("", 1), ('<ref id="fog" name="exterior"/>', 0)):
        path = _nested_xml(tmp_path, exterior, integrator="volpath")
        assert cli.main(["render", path, "-o", str(tmp_path / "v.exr"), "--spp", "1"]) == 0
        err = [ln for ln in capsys.readouterr().err.splitlines() if "lies inside shape" in ln]
        assert len(err) == n, err
        if n:
            assert err[0].startswith("rcq: warning: volpath: shape 'ball'") and \
                '<ref id="fog" name="exterior"/>' in err[0], err


# slow tier (session 36): six of the seven; the default run keeps the check silent on a bundled scene in [absorb.xml]
# (each of the seven is one cube shape holding its one medium as interior: the same structure, read by the same check)
@pytest.mark.parametrize("name", ["absorb.xml"] + [pytest.param(n, marks=pytest.mark.slow) for n in (
    "demo.xml", "fog.xml", "iso.xml", "layers.xml", "scatter.xml", "selfocc.xml")])
def test_the_bundled_scenes_have_no_unnested_medium(name):
    """The check finds nothing to say on the project's own scenes (one medium each, or media side by side)."""
    from rcq.io.scene import load_scene_with
    from rcq.march.extent import unnested_interiors
    from tests.conftest import scene_path

    assert unnested_interiors(load_scene_with(scene_path(name), {"res": "8"})) == []


def _spectral_grid_scene(tmp_path, data_zyxc, name):
    import mitsuba as mi

    from rcq.io.volfile import write_vol
    from tests.conftest import grid_scene

    write_vol(str(tmp_path / name), data_zyxc)
    d = grid_scene(np.zeros((2, 2, 2), np.float32), env=1.0, res=(8, 8), scale=1.5,
                   integrator={"type": "raycast", "termination": 0.0})
    vol = d["cube"]["interior"]["sigma_t"]
    d["cube"]["interior"]["sigma_t"] = {"type": "gridvolume", "filename": str(tmp_path / name),
                                        "to_world": vol["to_world"], "accel": False}
    return mi.load_dict(d)


@pytest.mark.skipif("llvm_ad_spectral" not in __import__("mitsuba").variants(), reason="no llvm_ad_spectral")
def test_a_grey_rgb_extinction_grid_renders_in_a_spectral_variant(tmp_path):
    """A user in ``llvm_ad_spectral`` renders a gridvolume written as RGB with three equal channels (a grey
    field, 0.05 + a Gaussian blob on 6 x 7 x 8 voxels, every voxel > 0). volpath renders it; before, raycast
    refused it ("the 'sigma_t' grid is an RGB grid ... rcq reads one-channel grids there"). Mitsuba holds such
    a grid as sigmoid coefficients and a scale (2 x the value) per voxel and evaluates lerp(model) x
    lerp(scale) (src/volumes/grid.cpp); for a grey voxel the model is the constant 0.5 (coefficients 0, 0 and 0
    or -5.96e-8), so the field is lerp(scale / 2): the one channel rcq now reads. Checked two ways: Mitsuba's
    own gridvolume.eval of the RGB file at 200 random points equals trilinear interpolation of the values within
    1e-6 relative (the twin: NumPy, voxel centres at (i + 0.5) / n), and raycast's image of the RGB file equals
    its image of the one-channel file (max difference 0; within 1e-6 after the merge with review74's
    reading). A grey grid with a voxel of 0 stays refused, saying
    why (Mitsuba's v/4 halfway to a 0 voxel, where one channel gives v/2)."""
    import mitsuba as mi

    import rcq

    z, y, x = np.meshgrid(*(np.linspace(-1, 1, n) for n in (6, 7, 8)), indexing="ij")
    grey = (0.05 + 2.0 * np.exp(-3 * (x ** 2 + y ** 2 + z ** 2))).astype(np.float32)
    try:
        rcq.set_variant("llvm_ad_spectral")
        rgb = _spectral_grid_scene(tmp_path, np.repeat(grey[..., None], 3, axis=3), "rgb.vol")
        one = _spectral_grid_scene(tmp_path, grey[..., None], "one.vol")
        # Mitsuba's evaluation of the RGB grid, against trilinear interpolation of the grey values
        vol = mi.load_dict({"type": "gridvolume", "filename": str(tmp_path / "rgb.vol"), "accel": False})
        rng = np.random.default_rng(1)
        p = rng.uniform(0.1, 0.9, (200, 3))  # local (x, y, z) in [0, 1]^3, clear of the clamped border half-voxel
        it = mi.Interaction3f()
        it.p = mi.Point3f(*(p[:, k].astype(np.float32) for k in range(3)))
        it.wavelengths = mi.Spectrum(*(np.full(200, w, np.float32) for w in (400, 500, 600, 700)))
        got = np.array(vol.eval(it))  # (4 wavelengths, 200)

        def lerp(q):
            idx = q * np.array([8, 7, 6]) - 0.5  # x, y, z voxel coordinates
            i0 = np.clip(np.floor(idx).astype(int), 0, [6, 5, 4])
            w = idx - i0
            out = 0.0
            for dz in (0, 1):
                for dy in (0, 1):
                    for dx in (0, 1):
                        wt = (w[0] if dx else 1 - w[0]) * (w[1] if dy else 1 - w[1]) * (w[2] if dz else 1 - w[2])
                        out = out + wt * float(grey[i0[2] + dz, i0[1] + dy, i0[0] + dx])
            return out

        want = np.array([lerp(q) for q in p])
        got = got.reshape(4, -1) if got.shape[0] == 4 else got.reshape(-1, 4).T
        np.testing.assert_allclose(got, np.broadcast_to(want, got.shape), rtol=1e-6)
        a, b = np.array(mi.render(rgb, spp=1, seed=0)), np.array(mi.render(one, spp=1, seed=0))
        # (merged with review74, whose reading multiplies the scale by the model's 0.5 in float64: 1 ulp apart at most)
        assert a.shape == b.shape and np.abs(a - b).max() <= 1e-6 and 0.05 < a.mean() < 0.95, (a.mean(), b.mean())
        holed = np.repeat(grey[..., None], 3, axis=3)
        holed[0, 0, 0] = 0.0
        with pytest.raises(Exception, match=r"1 of its .* voxels are 0"):
            sc = _spectral_grid_scene(tmp_path, holed, "holed.vol")
            sc.integrator().render(sc, 0, seed=0, spp=1)  # mi.render wraps the message in Dr.Jit's own
        colour = np.repeat(grey[..., None], 3, axis=3)
        colour[..., 0] *= 0.5
        with pytest.raises(Exception, match=r"grid's 3 channels differ"):
            sc = _spectral_grid_scene(tmp_path, colour, "colour.vol")
            sc.integrator().render(sc, 0, seed=0, spp=1)
    finally:
        rcq.set_variant("llvm_ad_rgb")
