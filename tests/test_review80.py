"""review80: small follow-ups of earlier reviews (the CLI run as a user runs it: in a subprocess, or in this process
through ``rcq.cli.main``, the ``here`` fixture)."""
import subprocess
import sys
import tempfile

import numpy as np
import pytest


def _rcq(*args, cwd=None):
    # the installed rcq (a wheel in run.sh test): run outside the checkout, whose rcq/ would hide it
    p = subprocess.run([sys.executable, "-m", "rcq", *map(str, args)], capture_output=True, text=True,
                       cwd=cwd or tempfile.gettempdir(), timeout=120)
    return p.returncode, p.stdout, p.stderr


@pytest.fixture
def here(capsys):
    """:func:`_rcq`'s commands called in this process (``rcq.cli.main``): its exit code, stdout and stderr (session
    34: no Python started a command; the same parser, checks and messages, which the module's other tests and
    tests/test_cli_errors.py see in a subprocess too)."""
    from rcq import cli

    def run(*args):
        capsys.readouterr()
        rc = cli.main([str(a) for a in args])
        cap = capsys.readouterr()
        return rc, cap.out, cap.err

    return run


def _exr(path):
    import OpenEXR

    return np.array(next(iter(OpenEXR.File(str(path)).channels().values())).pixels, dtype=np.float64)


def test_written_scene_of_a_doubled_scan_without_opacity_correction_names_the_flags(tmp_path, here):
    """A rotated 1 x 1 x 12 NIfTI (1.5 x 2 x 2.5 mm voxels; review69 writes its two one-voxel axes as two
    voxels, the written grid's h 0.75 mm, and pins opacity_unit_distance=1.5, the scan's own voxel), ``rcq scene
    line.nii -o s/scene.xml --preset mr-generic --res 16`` then ``rcq render s/scene.xml --raycast
    opacity_correction=false``.

    Before: "raycast: 'opacity_unit_distance' is the length ...: leave one of them at its default", of a unit
    the user never set, while ``rcq render line.nii --raycast opacity_correction=false`` renders (review74:
    samples 1.5 mm apart). Now the refusal names ``--raycast opacity_unit_distance=0 --raycast
    samples_per_voxel=0.5`` (the scene's f = 1 times h/u = 0.75/1.5), and with them the written scene renders
    the scan path's image: mean 0.0033717 both (equal within 1e-6 relative); opacity_unit_distance=0 alone
    (0.75 mm apart) is more opaque by more than 20 % (review74's +29 %). With samples_per_voxel=0.6 (0.3 of the
    written grid, below raycast's 0.5) the refusal names samples_per_voxel=0.5 or more."""
    import nibabel as nib

    from tests.test_review69 import _affine

    d = np.linspace(10, 100, 12).reshape(1, 1, 12).astype(np.float32)
    nib.Nifti1Image(d, _affine((1, 1, 12))).to_filename(tmp_path / "line.nii")
    xml = tmp_path / "s" / "scene.xml"
    rc, _, err = here("scene", tmp_path / "line.nii", "-o", xml, "--preset", "mr-generic", "--res", 16)
    assert rc == 0, err
    rc, _, err = here("render", xml, "-o", tmp_path / "x.exr", "-q", "--raycast", "opacity_correction=false")
    assert rc == 2 and "add --raycast opacity_unit_distance=0 --raycast samples_per_voxel=0.5 " in err, err
    assert "opacity_unit_distance=1.5" in err, err
    rc, _, err = here("render", xml, "-o", tmp_path / "a.exr", "-q", "--raycast", "opacity_correction=false",
                      "--raycast", "opacity_unit_distance=0", "--raycast", "samples_per_voxel=0.5")
    assert rc == 0, err
    rc, _, err = here("render", tmp_path / "line.nii", "-o", tmp_path / "b.exr", "-q", "--preset", "mr-generic",
                      "--res", 16, "--raycast", "opacity_correction=false")
    assert rc == 0, err
    rc, _, err = here("render", xml, "-o", tmp_path / "c.exr", "-q", "--raycast", "opacity_correction=false",
                      "--raycast", "opacity_unit_distance=0")
    assert rc == 0, err
    a, b, c = (_exr(tmp_path / f"{n}.exr") for n in "abc")
    assert a.shape == b.shape == (16, 16, 4)
    assert b[..., 3].mean() > 1e-3  # the line is seen
    np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
    assert c[..., 3].mean() > 1.2 * b[..., 3].mean()
    # samples_per_voxel=0.6 of the scan would need 0.3 of this grid, below raycast's 0.5: the least it takes named
    rc, _, err = here("render", xml, "-o", tmp_path / "x.exr", "-q", "--raycast", "opacity_correction=false",
                      "--raycast", "samples_per_voxel=0.6")
    assert rc == 2 and "--raycast samples_per_voxel=0.5 or more" in err and "samples_per_voxel=0.3, below" in err, err


def test_compare_raycast_errors_name_the_flag(tmp_path, here):
    """``rcq compare absorb -o DIR --quick --raycast bogus=1`` (and ``samples_per_voxel=1000``,
    ``opacity_correction=maybe``; ``rcq render demo --raycast samples_per_voxel=1000`` the same).

    Before: "raycast: unknown option(s) 'bogus'; known: ...", "raycast: 'samples_per_voxel' must lie in
    [0.5, 64] (got 1000.0)", "raycast: 'opacity_correction' must be true or false (got 'maybe')": the flag
    that gave them left out. Now each starts "--raycast NAME=VALUE: " (refused before anything renders: no
    output folder written)."""
    cases = {"bogus=1": "unknown option(s) 'bogus'; known: ",
             "samples_per_voxel=1000": "'samples_per_voxel' must lie in [0.5, 64] (got 1000.0)",
             "opacity_correction=maybe": "'opacity_correction' must be true or false (got 'maybe')"}
    for given, says in cases.items():
        rc, _, err = here("compare", "absorb", "-o", tmp_path / "cmp", "--quick", "-q", "--raycast", given)
        assert rc == 2 and err.startswith(f"rcq: error: --raycast {given}: {says}"), (given, err)
        assert not (tmp_path / "cmp").exists()
    rc, _, err = here("render", "demo", "-o", tmp_path / "x.png", "-q", "--raycast", "samples_per_voxel=1000")
    assert rc == 2 and err.startswith("rcq: error: --raycast samples_per_voxel=1000: 'samples_per_voxel' must"), err


def test_non_finite_float_flags_are_called_not_finite(tmp_path, here):
    """``rcq fit demo t.exr -D res=8 --lr inf`` (and ``nan``); a scan's ``rcq render line.nii --azimuth inf``,
    ``--elevation nan``, ``--samples-per-voxel inf``.

    Before: "the learning rate (--lr) must be a positive number (got inf)", of a positive number; "'elevation'
    must lie in [-90, 90] and both angles be finite (got inf, 0.0)" for the azimuth; "raycast:
    'samples_per_voxel' must be finite (got inf)" without its flag. Now "must be a finite number > 0 (got inf)",
    "'azimuth' (--azimuth) must be a finite number of degrees (got inf)", "'elevation' (--elevation) must be a
    finite number of degrees in [-90, 90] (got nan)", "--samples-per-voxel inf: 'samples_per_voxel' must be
    finite". (bits and precision already said so: review74; sweep has no float flags of its own.)"""
    import nibabel as nib

    rc, _, err = here("render", "demo", "-o", tmp_path / "t.exr", "-q", "-D", "res=8")
    assert rc == 0, err
    for lr in ("inf", "nan"):
        rc, _, err = here("fit", "demo", tmp_path / "t.exr", "-D", "res=8", "-o", tmp_path / "fo", "-q",
                          "--iterations", 1, "--lr", lr)
        assert rc == 2 and f"the learning rate (--lr) must be a finite number > 0 (got {lr})" in err, err
    nib.Nifti1Image(np.linspace(0, 100, 64, dtype=np.float32).reshape(4, 4, 4), np.eye(4)).to_filename(
        tmp_path / "c.nii")
    cases = {("--azimuth", "inf"): "'azimuth' (--azimuth) must be a finite number of degrees (got inf)",
             ("--elevation", "nan"): "'elevation' (--elevation) must be a finite number of degrees in [-90, 90] "
                                     "(got nan)",
             ("--samples-per-voxel", "inf"): "--samples-per-voxel inf: 'samples_per_voxel' must be finite (got inf)"}
    for flag, says in cases.items():
        rc, _, err = here("render", tmp_path / "c.nii", "-o", tmp_path / "r.png", "-q", "--res", 8, *flag)
        assert rc == 2 and says in err, (flag, err)
    rc, _, err = here("render", tmp_path / "c.nii", "-o", tmp_path / "r.png", "-q", "--res", 8, "--azimuth", 30,
                      "--elevation", -90, "--samples-per-voxel", 0.5)
    assert rc == 0, err  # the ends of the ranges are taken


def test_a_film_resized_between_mi_render_and_backward_says_render_again():
    """``img = mi.render(scene, params)`` on a 10 x 8 film, then ``params['sensor.film.size'] = [10, 6];
    params.update()``, then ``dr.backward(dr.sum(img))``.

    Before: Dr.Jit's "attempted to store a gradient of size 240 into AD variable a15, which has size 180" (the
    8 x 10 x 3 image's adjoint into the 6 x 10 x 3 film's splat). Now an OptionError: "the image's gradient is
    8 x 10 x 3 ... but the film now renders 6 x 10 x 3: the film changed (sensor.film.size ...) after
    mi.render; render again after changing the film"; and doing so gives a finite, nonzero gradient of the
    grid's data. A ``render_backward`` called with a 3 x 3 x 3 ``grad_in`` is told the film's shape too."""
    import drjit as dr
    import mitsuba as mi
    import pytest

    from rcq.errors import OptionError
    from tests.test_review71 import DATA, _scene

    scene = _scene({})
    params = mi.traverse(scene)
    dr.enable_grad(params[DATA])
    params.update()
    img = mi.render(scene, params, seed=5)
    assert img.shape == (8, 10, 3)
    params["sensor.film.size"] = [10, 6]
    params.update()
    with pytest.raises(OptionError) as info:
        dr.backward(dr.sum(img, axis=None))
    msg = str(info.value)
    assert "the image's gradient is 8 x 10 x 3" in msg and "the film now renders 6 x 10 x 3" in msg, msg
    assert "sensor.film.size" in msg and "render again after changing the film" in msg, msg
    img = mi.render(scene, params, seed=5)
    assert img.shape == (6, 10, 3)
    dr.backward(dr.sum(img, axis=None))
    g = np.array(dr.grad(params[DATA]), dtype=np.float64)
    assert np.isfinite(g).all() and np.abs(g).max() > 0
    with pytest.raises(OptionError, match=r"grad_in is 3 x 3 x 3 but the film renders 6 x 10 x 3"):
        scene.integrator().render_backward(scene, params, mi.TensorXf(np.ones((3, 3, 3), np.float32)), seed=5)


def test_a_string_for_a_boolean_option_is_refused_in_xml_as_mitsuba_does(tmp_path, here):
    """``<string name="jitter" value="true"/>`` in a raycast integrator (and ``mi.load_dict({"type": "raycast",
    "jitter": "true"})``).

    Before: taken as jitter=True, where Mitsuba's own plugins refuse a string for a boolean ("The property
    "hide_emitters" has the wrong type (expected boolean, got string)", path's, checked here too). Now refused
    naming the option and the ``<boolean name="jitter" value="true"/>`` to write. The CLI's ``--raycast
    jitter=true`` (typed to True before it reaches raycast) and a sweep's ``--param jitter=true,false`` (strings,
    through ``with_``, not the XML) still render (since session 35 through :func:`here`, in this process)."""
    import pytest

    import rcq

    rcq.set_variant("llvm_ad_rgb")
    import mitsuba as mi

    with pytest.raises(RuntimeError, match="expected boolean, got string"):
        mi.load_dict({"type": "path", "hide_emitters": "true"})
    for value in ("true", "False"):
        with pytest.raises(Exception) as info:
            mi.load_string(f'<scene version="3.0.0"><integrator type="raycast"><string name="jitter" '
                           f'value="{value}"/></integrator></scene>')
        assert f'<boolean name="jitter" value="{value.lower()}"/>' in str(info.value), str(info.value)
        assert "got the string" in str(info.value)
    with pytest.raises(Exception, match="'opacity_aov' must be true or false, a <boolean>"):  # (Mitsuba's wrapper)
        mi.load_dict({"type": "raycast", "opacity_aov": "true"})
    assert mi.load_string('<scene version="3.0.0"><integrator type="raycast"><boolean name="jitter" '
                          'value="true"/></integrator></scene>').integrator().renderer.options.jitter is True
    rc, _, err = here("render", "demo", "-o", tmp_path / "x.png", "-q", "-D", "res=8", "--raycast", "jitter=true")
    assert rc == 0, err
    rc, _, err = here("sweep", "demo", "--param", "jitter=true,false", "-D", "res=8", "-o", tmp_path / "sw", "-q")
    assert rc == 0, err
