"""review237: a Mitsuba 3 user's scenes, variants and installs (the open world, part 1).

A user who knows Mitsuba well and rcq from its README and ``rcq --help`` installed rcq with ``pip install .``,
loaded Mitsuba's own habits of scene (the volumetric tutorial's cube, ``<ref>`` media, ``$`` defaults, other
emitters, films and cameras) and changed them through ``mi.traverse``. What they met:

1. After ``pip install .`` they ran ``python -c "import rcq"`` in the checkout, where they had installed it from:
   "rcq is not installed", of an installed rcq (the checkout's rcq/, first on sys.path, hid it). Now the error
   names the installed rcq and says why it is not the one imported.
2. ``rcq sweep`` of their volpath scene's ``max_depth`` ended: "run it again with --reference
   samples_per_voxel=64", which the same sweep then refuses ("raycast options but the scene's integrator is not
   raycast"). Now it suggests a setting of the scene's own where raycast did not render.
3. An area light on a ``rectangle`` over a scattering medium was refused as "not AreaLight", a class name that no
   scene file holds, without the shape. Now "the <emitter type="area"> of shape 'lamp'" and what to use instead.
"""

from __future__ import annotations

import os
import shutil
import struct
import subprocess
import sys

import mitsuba as mi
import numpy as np
import pytest

from tests.conftest import no_figures

RCQ = os.path.join(os.path.dirname(sys.executable), "rcq")
CHECKOUT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_import_in_the_checkout_names_the_installed_rcq_it_hides(tmp_path):
    """The user did ``pip install .`` in their checkout, then, still there, ``python -c "import rcq"``. Python puts
    the working folder first on sys.path, so the checkout's rcq/ (no rcq.plugins: plugins/ becomes it when
    installed) is imported, not the installed one. Before: ``ImportError: rcq is not installed: ... run `pip
    install -e .` (to edit) or `pip install .` in the checkout``, which they had just done. Now the error names
    the installed rcq it hides and what to do. The installed rcq is here a package folder of its own (a
    site-packages stand-in, appended to sys.path as site-packages is); ``-S`` keeps this suite's own install
    out of the way. Without an rcq elsewhere the message is the old one (nothing is installed)."""
    checkout = tmp_path / "checkout"
    shutil.copytree(os.path.join(CHECKOUT, "rcq"), checkout / "rcq", ignore=shutil.ignore_patterns(
        "__pycache__", "plugins", "scenes"))
    site = tmp_path / "site-packages"
    (site / "rcq").mkdir(parents=True)
    (site / "rcq" / "__init__.py").write_text("")

    def import_rcq(*path):
        code = "import sys; sys.path.extend(sys.argv[1:]); import rcq"
        return subprocess.run([sys.executable, "-S", "-c", code, *map(str, path)], capture_output=True, text=True,
                              cwd=checkout, timeout=60, env={k: v for k, v in os.environ.items() if k != "PYTHONPATH"})

    proc = import_rcq(site)
    assert proc.returncode != 0
    last = proc.stderr.strip().splitlines()[-1]
    assert "rcq is not installed" not in last, last
    assert f"hides the rcq installed at {site / 'rcq'}" in last, last
    assert "start Python outside the checkout" in last and "pip install -e ." in last, last
    proc = import_rcq()  # nothing installed elsewhere: "not installed" is true
    assert proc.returncode != 0 and "rcq is not installed" in proc.stderr.strip().splitlines()[-1], proc.stderr


def _write_vol(path, data, bbox=(0.0, 0.0, 0.0, 1.0, 1.0, 1.0)):
    """A Mitsuba .vol (version 3, float32, one channel) written by hand, as a user's own tool writes it."""
    z, y, x = data.shape
    with open(path, "wb") as f:
        f.write(b"VOL" + bytes([3]) + struct.pack("<i", 1) + struct.pack("<3i", x, y, z) + struct.pack("<i", 1))
        f.write(struct.pack("<6f", *bbox) + np.asarray(data, "<f4").tobytes())


VOLPATH_XML = """<scene version="3.0.0">
    <default name="spp" value="1"/>
    <default name="res" value="8"/>
    <default name="max_depth" value="2"/>
    <integrator type="volpath">
        <integer name="max_depth" value="$max_depth"/>
        <integer name="rr_depth" value="5"/>
    </integrator>
    <medium type="heterogeneous" id="smoke">
        <volume name="sigma_t" type="gridvolume">
            <string name="filename" value="blob.vol"/>
            <boolean name="accel" value="false"/>
            <transform name="to_world"><translate x="-0.5" y="-0.5" z="-0.5"/><scale value="2"/></transform>
        </volume>
        <float name="albedo" value="0.8"/>
        <float name="scale" value="3"/>
    </medium>
    <sensor type="perspective">
        <float name="fov" value="40"/>
        <transform name="to_world"><lookat origin="0, 0, 4" target="0, 0, 0" up="0, 1, 0"/></transform>
        <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm"><integer name="width" value="$res"/><integer name="height" value="$res"/>
            <rfilter type="box"/></film>
    </sensor>
    <shape type="cube"><bsdf type="null"/><ref name="interior" id="smoke"/></shape>
    <emitter type="constant"><rgb name="radiance" value="1.0"/></emitter>
</scene>
"""


@pytest.fixture
def here(capsys, monkeypatch):
    """``rcq ARGS`` called in this process (``rcq.cli.main``) in the folder ``cwd``: what ``subprocess.run([RCQ,
    *ARGS], capture_output=True)`` gives, its ``returncode`` and its ``stdout`` and ``stderr`` as bytes (session 34: no
    Python started a command, 3 to 10 s each at a load of 8; the installed ``rcq`` command itself runs in
    tests/test_review18.py and tests/test_review47.py)."""
    from types import SimpleNamespace

    from rcq import cli

    def run(args, cwd):
        monkeypatch.chdir(cwd)
        capsys.readouterr()
        rc = cli.main([str(a) for a in args])
        cap = capsys.readouterr()
        return SimpleNamespace(returncode=rc, stdout=cap.out.encode(), stderr=cap.err.encode())

    return run


def _last_line(proc) -> str:
    return proc.stdout.decode("utf-8", "replace").strip().splitlines()[-1]


def test_a_volpath_sweep_is_not_told_to_rerun_with_a_raycast_option(tmp_path, here, monkeypatch):
    """``rcq sweep user.xml --param max_depth=2,3`` on the user's volpath scene (a ``$max_depth`` default, as
    Mitsuba's scenes have). Before, its last line: "run it again with --reference samples_per_voxel=64, or the
    setting you trust", and that rerun was refused ("sweep: ['samples_per_voxel'] are raycast options but the
    scene's integrator is not raycast"). Now it names a setting of the scene's own (``--reference NAME=VALUE``,
    more samples per pixel), no raycast option; the same sweep with ``--integrator raycast`` (raycast renders)
    still suggests ``samples_per_voxel=64``, which that rerun takes."""
    no_figures(monkeypatch)  # (session 37) figures laid out, written empty: this test reads none
    z, y, x = np.mgrid[0:8, 0:8, 0:8]
    _write_vol(tmp_path / "blob.vol", np.clip(1 - np.sqrt((x - 3.5) ** 2 + (y - 3.5) ** 2 + (z - 3.5) ** 2) / 4, 0, 1))
    (tmp_path / "user.xml").write_text(VOLPATH_XML, encoding="utf-8")
    run = lambda *a: here(["sweep", "user.xml", *a], tmp_path)  # noqa: E731
    proc = run("--param", "max_depth=2,3", "-o", "vp")
    assert proc.returncode == 0, proc.stderr[-2000:]
    hint = _last_line(proc)
    assert hint.startswith("(no --reference") and "samples_per_voxel" in hint, hint  # "has no samples_per_voxel"
    assert "--reference samples_per_voxel" not in hint and "--reference NAME=VALUE" in hint, hint
    assert "volpath has no samples_per_voxel" in hint, hint
    proc = run("--integrator", "raycast", "--param", "samples_per_voxel=1,2", "-o", "rc")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "--reference samples_per_voxel=64" in _last_line(proc), _last_line(proc)
    proc = run("--integrator", "raycast", "--param", "samples_per_voxel=1,2", "-o", "rc", "--reference",
               "samples_per_voxel=64")
    assert proc.returncode == 0, proc.stderr[-2000:]


def test_an_area_light_over_a_scattering_medium_is_named_as_the_scene_file_has_it(monkeypatch):
    """The user's scene, written as Mitsuba's are: a ``rectangle`` with an ``area`` emitter above a ball of
    scattering fog (albedo 0.7), raycast in physical mode. Area lights are not among single scattering's lights
    (``directional``, ``point``, ``spot``, the environment). Before, the cause of mi.render's error said "not
    AreaLight" (Mitsuba's C++ class name, in no scene file), not which emitter. Now it names
    ``<emitter type="area">`` and the shape 'lamp' it is on, and the lights that can stand in for it. (review249:
    single scattering takes area lights now; the refusal checked here is that of ``AREA_SCATTERING`` off.)"""
    from rcq.errors import SceneError
    from rcq.march import lights

    monkeypatch.setattr(lights, "AREA_SCATTERING", False)

    T = mi.ScalarTransform4f
    scene = mi.load_dict({
        "type": "scene", "integrator": {"type": "raycast"},
        "fog": {"type": "homogeneous", "sigma_t": 1.0, "albedo": 0.7},
        "cam": {"type": "perspective", "to_world": T().look_at(origin=[0, 0, 4], target=[0, 0, 0], up=[0, 1, 0]),
                "film": {"type": "hdrfilm", "width": 4, "height": 4}},
        "lamp": {"type": "rectangle", "to_world": T().translate([0, 3, 0]).rotate([1, 0, 0], 90),
                 "emitter": {"type": "area", "radiance": 5.0}},
        "ball": {"type": "sphere", "bsdf": {"type": "null"}, "interior": {"type": "ref", "id": "fog"}}})
    with pytest.raises(RuntimeError) as info:
        mi.render(scene, spp=1)
    inner = info.value
    while inner.__cause__ is not None:
        inner = inner.__cause__
    assert isinstance(inner, SceneError), repr(inner)
    said = str(inner)
    assert "not the <emitter type=\"area\"> of shape 'lamp'" in said, said
    assert "AreaLight" not in said and "a 'point' light at its place" in said and "albedo 0" in said, said


def _read_exr(path) -> np.ndarray:
    import OpenEXR

    with OpenEXR.File(str(path)) as f:
        return np.asarray(f.channels()["RGB"].pixels, np.float64)


def test_integrator_raycast_keeps_the_scenes_hidden_emitters(tmp_path, here):
    """The user's volpath scene hides the emitters seen directly (``<boolean name="hide_emitters" value="true"/>``
    on its volpath, as Mitsuba's scenes of a medium over a transparent background do) and they render it with
    ``rcq render user.xml --integrator raycast``. Before: raycast's default, the constant sky drawn, image mean
    0.890 (32x32, 16 spp) where volpath's own render is 0.092 (its 64 spp), with a warning that the scene's
    integrator's settings are not used; ``rcq compare`` already carried it (review121). Now render and sweep carry
    it, said in the warning: the corner pixels, whose rays miss the cube (its silhouette is inside the 40 degree
    view from 4 away), are 0 exactly, as volpath's, and ``--raycast hide_emitters=false`` shows the sky (1 there:
    the constant emitter's radiance, nothing in front of it)."""
    z, y, x = np.mgrid[0:8, 0:8, 0:8]
    _write_vol(tmp_path / "blob.vol", np.clip(1 - np.sqrt((x - 3.5) ** 2 + (y - 3.5) ** 2 + (z - 3.5) ** 2) / 4, 0, 1))
    xml = VOLPATH_XML.replace('<integer name="rr_depth" value="5"/>',
                              '<integer name="rr_depth" value="5"/><boolean name="hide_emitters" value="true"/>')
    (tmp_path / "user.xml").write_text(xml, encoding="utf-8")

    def render(out, *more):
        proc = here(["render", "user.xml", "--integrator", "raycast", "-o", out, *more], tmp_path)
        assert proc.returncode == 0, proc.stderr[-2000:]
        return _read_exr(tmp_path / out), proc.stderr.decode()

    img, err = render("hidden.exr")
    assert "but its hide_emitters=true, which raycast takes (--raycast hide_emitters=false shows them)" in err, err
    corners = img[[0, 0, -1, -1], [0, -1, 0, -1]]
    assert np.all(corners == 0.0), corners
    assert img.max() > 0.05  # the fog's scattered light is still drawn
    img, err = render("shown.exr", "--raycast", "hide_emitters=false")
    assert "hide_emitters=true" not in err, err
    assert np.all(img[[0, 0, -1, -1], [0, -1, 0, -1]] == 1.0)
    proc = here(["sweep", "user.xml", "--integrator", "raycast", "--param", "samples_per_voxel=1,2", "-o", "sw"],
                tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    out = proc.stdout.decode() + proc.stderr.decode()
    assert "which raycast takes (--param hide_emitters=false shows them)" in out, out
    swept = _read_exr(next((tmp_path / "sw").rglob("*samples_per_voxel-1*.exr")))
    assert np.all(swept[[0, 0, -1, -1], [0, -1, 0, -1]] == 0.0)


@pytest.mark.parametrize("tf", [{}, {"tf": "window", "tf_lo": 0.2, "tf_hi": 0.9, "shading": "phong"}])
def test_a_blackbody_lamp_in_an_rgb_variant_is_refused_by_name(tf):
    """The user lights their fog with a warm lamp written as in their spectral scenes, ``<emitter type="point">``
    with ``<spectrum type="blackbody" name="intensity">`` (3000 K), and renders it in ``llvm_ad_rgb`` (single
    scattering, albedo 0.7; and a Phong-shaded TF). Mitsuba's volpath stops there too ("[BlackBodySpectrum] Not
    implemented for non-spectral modes"). Before: raycast raised a bare ``KeyError: 'intensity.value'`` (the
    traversal holds ``intensity.temperature``). Now a SceneError names the light, what it holds and what to
    write; a directional light's irradiance goes through the same check (its ``<rgb>`` renders)."""
    from rcq.errors import SceneError

    T = mi.ScalarTransform4f

    def scene(lamp):
        return mi.load_dict({
            "type": "scene", "integrator": {"type": "raycast", **tf},
            "fog": {"type": "heterogeneous", "albedo": 0.7,
                    "sigma_t": {"type": "gridvolume", "grid": mi.VolumeGrid(np.full((4, 4, 4, 1), 0.5, np.float32)),
                                "to_world": T().translate(-1).scale(2)}},
            "cam": {"type": "perspective", "to_world": T().look_at(origin=[0, 0, 4], target=[0, 0, 0], up=[0, 1, 0]),
                    "film": {"type": "hdrfilm", "width": 4, "height": 4}},
            "lamp": lamp,
            "box": {"type": "cube", "bsdf": {"type": "null"}, "interior": {"type": "ref", "id": "fog"}}})

    with pytest.raises(RuntimeError) as info:
        mi.render(scene({"type": "point", "position": [2, 2, 2],
                         "intensity": {"type": "blackbody", "temperature": 3000}}), spp=1)
    inner = info.value
    while inner.__cause__ is not None:
        inner = inner.__cause__
    assert isinstance(inner, SceneError), repr(inner)
    said = str(inner)
    assert "a point light's intensity as one RGB value; 'lamp' has none (intensity.temperature" in said, said
    assert '<rgb name="intensity" value="..."/>' in said, said
    img = np.array(mi.render(scene({"type": "directional", "direction": [0, -1, -1],
                                    "irradiance": {"type": "rgb", "value": [0.5, 0.7, 0.9]}}), spp=1))
    assert np.isfinite(img).all() and img.max() > 0
