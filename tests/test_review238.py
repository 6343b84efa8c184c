r"""review238: what last session's users found refused, made to work or refused with what to do.

1. ``rcq compare -s/--sensor``: a scene with several sensors was tested on its first sensor alone (a NOTE); now
   ``-s N`` picks the sensor for both rcq's render and volpath's, an index out of range names the number of sensors.
2. Physical mode's single scattering refused the ``rayleigh`` and ``blendphase`` phase functions; now their values
   come from their formulas (Mitsuba's ``src/phase/rayleigh.cpp``, ``blendphase.cpp``), in the kernel and in the
   float64 twin (which shares no code with it), checked against ``volpath`` by ``rcq compare``.
3. ``DEVICE_ENTRIES`` (review217): ``tf_gradient`` converted the replay's entries' adjoint to ``mi.Float`` whatever
   path ``tf_adjoint`` then took, so where it took its NumPy branch (no fused walk: ``FUSED_WALK`` off, a leveled
   table without ``LEVELED_FUSED``, ``method`` "lanes" or "pieces") the arrays were copied to NumPy there again;
   now it hands NumPy where the NumPy branch reads them (the code before), the same values.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from tests.conftest import grid_scene

PTS = "0 0.1 0.2 0.9 0.05; 0.35 0.9 0.4 0.1 0.5; 0.7 0.3 0.8 0.5 0.25; 1 0.95 0.9 0.2 0.9"


# -- 1. rcq compare -s/--sensor -----------------------------------------------------------------------------------
def _two_cameras(tmp_path):
    """test_review223's user scene: a fog's cube, a camera outside it, and a second, ``inside``, in the fog (its
    ``<ref id="fog" name="medium"/>``, Mitsuba's default gaussian film filter)."""
    from tests.test_review223 import _INSIDE, _TWO_CAMERAS

    (tmp_path / "data").mkdir()
    z, y, x = np.mgrid[0:8, 0:8, 0:8] / 7.0
    mi.VolumeGrid(np.exp(-((x - .5) ** 2 + (y - .5) ** 2 + (z - .5) ** 2) / 0.1).astype(np.float32)[..., None]
                  ).write(str(tmp_path / "data" / "fog.vol"))
    xml = tmp_path / "two.xml"
    xml.write_text(_TWO_CAMERAS.replace("SECOND", _INSIDE), encoding="utf-8")
    return xml


def test_compare_tests_the_sensor_that_s_names(tmp_path, capsys):
    """A user's scene has two cameras, the second ``inside`` the fog; they run ``rcq compare two.xml -s 1``, as
    Mitsuba's ``mitsuba -s 1``. Before: argparse refused ``-s`` (exit 2), and without it compare tested the first
    camera alone, with a NOTE. Now both renderers render sensor 1 (the scene loaded with that sensor alone): every
    one of the 12 x 12 pixels is a medium pixel (the camera is in the fog; sensor 0 sees 125 of 144 through the
    cube, the agreement's own count), its gaussian film filter is the one replaced by a box for the agreement (sensor
    0's film has a box already), they agree (PASS), no NOTE of untested sensors, and compare.json says
    ``"sensor": 1``. ``-s 2`` is refused naming the scene's 2 sensors; ``-s -1`` by argparse."""
    import json

    import rcq.cli as cli

    xml = _two_cameras(tmp_path)
    seen = {}
    for s in (0, 1):
        out = tmp_path / f"s{s}"
        assert cli.main(["compare", str(xml), "-o", str(out), "--quick", "--res", "12", "-s", str(s), "-q"]) == 0
        text = capsys.readouterr().out
        assert "PASS" in text and "NOTE: the scene has 2 sensors" not in text, text
        seen[s] = json.loads((out / "compare.json").read_text(encoding="utf-8"))
        assert seen[s]["sensor"] == s and seen[s]["key"]["extra"]["sensor"] == s
    assert seen[1]["agreement"]["pixels"] == 144 and seen[0]["agreement"]["pixels"] < 144
    assert "agreement_rfilter" in seen[1] and "agreement_rfilter" not in seen[0]
    assert cli.main(["compare", str(xml), "-o", str(tmp_path / "bad"), "--quick", "--res", "12", "-s", "2"]) == 2
    err = capsys.readouterr().err
    assert "-s/--sensor 2: the scene has 2 sensors" in err, err
    assert cli.main(["compare", str(xml), "-o", str(tmp_path / "bad"), "-s", "-1"]) == 2
    assert "-s/--sensor: must be a sensor index, 0 or more (got '-1')" in capsys.readouterr().err


def test_one_sensor_keeps_the_chosen_sensor_of_an_included_file(tmp_path):
    """load_scene_with(sensor=N) counts the sensors as Mitsuba does, in declaration order with those of an
    ``<include>``d file in its place: a scene whose second sensor comes from ``cams.xml`` (with a third after the
    include) keeps the one asked for alone (its fov read back), sized by ``size``; an index past the last names
    how many there are (3); a run without ``sensor`` is as before (3 sensors)."""
    from rcq.errors import OptionError
    from rcq.io.scene import load_scene_with

    def cam(fov, name):
        return (f'<sensor type="perspective" id="{name}"><float name="fov" value="{fov}"/>'
                '<film type="hdrfilm"><integer name="width" value="30"/><integer name="height" value="20"/></film>'
                '</sensor>')

    (tmp_path / "cams.xml").write_text(f'<scene version="3.0.0">{cam(41, "b")}</scene>', encoding="utf-8")
    xml = tmp_path / "scene.xml"
    xml.write_text(f'<scene version="3.0.0">{cam(30, "a")}<include filename="cams.xml"/>{cam(52, "c")}'
                   '<emitter type="constant"/></scene>', encoding="utf-8")
    assert [s.id() for s in load_scene_with(str(xml)).sensors()] == ["a", "b", "c"]
    for i, (name, fov) in enumerate((("a", 30), ("b", 41), ("c", 52))):
        sc = load_scene_with(str(xml), size=15, sensor=i)
        assert [s.id() for s in sc.sensors()] == [name]
        assert abs(float(mi.traverse(sc)[f"{name}.x_fov"][0]) - fov) < 1e-4
        assert tuple(sc.sensors()[0].film().size()) == (15, 10)
    with pytest.raises(OptionError, match=r"-s/--sensor 3: the scene has 3 sensors"):
        load_scene_with(str(xml), sensor=3)


# -- 4. DEVICE_ENTRIES' False path and tf_gradient's NumPy branch ----------------------------------------------------
def _tf_grads(scene):
    """A user's gradient (examples/fit_tf.py's): ``mi.render`` with the params, ``dr.backward`` of the image's sum,
    the TF's control-point colours' and opacities' gradients (NumPy)."""
    params = mi.traverse(scene)
    kc = [k for k in params.keys() if k.endswith("tf_points_color")][0]
    ka = [k for k in params.keys() if k.endswith("tf_points_alpha")][0]
    dr.enable_grad(params[kc], params[ka])
    params.update()
    img = mi.render(scene, params, spp=2, seed=3)
    dr.backward(dr.sum(dr.sum(img[..., :3] * mi.TensorXf(np.array([0.3, 1.0, 0.6], np.float32)))))
    return np.array(dr.grad(params[kc])), np.array(dr.grad(params[ka]))


@pytest.mark.parametrize("fused", [True, False])
def test_device_entries_off_and_on_give_the_same_tf_gradient(rng, monkeypatch, one_thread, fused):
    """A user fits a 4-point TF with ``order="preintegrated"`` (mi.render, dr.backward). DEVICE_ENTRIES off (the code
    before review217: NumPy throughout) and on give the same gradient, bit for bit on one thread, with the fused walk
    (the device branch: the same entries in the same order, the same float32 values) and without it (FUSED_WALK off:
    tf_adjoint's NumPy branch either way). And where tf_adjoint reads NumPy, tf_gradient hands it NumPy (a spy on
    tf_adjoint's ``g``): before, with DEVICE_ENTRIES on it handed a ``mi.Float`` that the NumPy branch copied back
    (checked to fail so: the spy saw ``Float`` with FUSED_WALK off)."""
    from rcq.volume import preintegrate as P

    monkeypatch.setattr(P, "FUSED_WALK", fused)
    data = rng.uniform(0, 1, (5, 6, 7)).astype(np.float32)
    data[0, 0, 0], data[-1, -1, -1] = 0.0, 1.0  # the range's ends exactly
    integrator = {"type": "raycast", "tf": "linear", "tf_points": PTS, "order": "preintegrated",
                  "preintegration_table": 64}
    seen = []
    orig = P.tf_adjoint

    def spy(*a, **k):
        seen.append(type(a[5]).__name__)
        return orig(*a, **k)

    monkeypatch.setattr(P, "tf_adjoint", spy)
    out = {}
    for on in (False, True, False):
        monkeypatch.setattr(P, "DEVICE_ENTRIES", on)
        seen.clear()
        out.setdefault(on, []).append(_tf_grads(mi.load_dict(grid_scene(data, integrator=integrator,
                                                                         res=(16, 16)))))
        assert seen == [("Float" if on and fused else "ndarray")], (on, fused, seen)
    (c0, a0), (c1, a1), (c2, a2) = out[False][0], out[True][0], out[False][1]
    assert np.abs(c0).max() > 1e-3 and np.abs(a0).max() > 1e-3
    assert np.array_equal(c0, c2) and np.array_equal(a0, a2)  # (a render's own run-to-run: none on one thread)
    assert np.array_equal(c0, c1) and np.array_equal(a0, a1)
