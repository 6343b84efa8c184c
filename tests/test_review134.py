"""review134: ``rcq compare`` takes its raycast rate from review132's quadrature error of the step's optical depth.

Before, compare's agreement (and its volpath rows' reference) took f = 64 for every scattering volume under 16
voxels across, dense or thin, and 16 for any other, however dense; its NOTE on a low rate given by the scene or
--raycast spoke of homogeneous media alone, below a fixed 16. Now it takes f = 16, or the power of two at or above
rcq.renderer.scatter_samples_per_voxel(depth, 0.05 %) of the densest scattering medium's optical depth a voxel
(rcq.renderer.scatter_voxel_depth), at most 64: at 0.05 % (b = a; up to 0.15 % where a sun grazes the faces in
view) well under the image mean's standard errors at compare's sample counts (about 0.05 % at 8 x 256 spp at 48^2,
0.12 % at --quick's 6 x 64). f = sigma h / (2 arccosh(1 / (1 - 0.0005))) = sigma h / 0.063257 = 15.81 sigma h.
"""

import json
import math
import warnings

import mitsuba as mi
import numpy as np
import pytest

from rcq.cli import main

#: the rate that meets 0.05 % at b = a, written out (1 - sech(x/2) = 0.0005 at x = 2 arccosh(1/0.9995))
PER_DEPTH = 1.0 / (2.0 * math.acosh(1.0 / 0.9995))


def _xml(tmp_path, n: int, scale: float, albedo: float = 0.8, sun: bool = True) -> str:
    """A cube [-1, 1]^3 holding an n^3 grid of ones at ``scale`` (optical depth 2 scale across, 2 scale / n a
    voxel), isotropic, under a sky of 1 and a sun of irradiance 3 from (0.5, 1, 0.3) (review132's cube), 16x16."""
    vol = tmp_path / f"g{n}.vol"
    mi.VolumeGrid(np.ones((n, n, n, 1), np.float32)).write(str(vol))
    path = tmp_path / f"cube{n}_{scale:g}.xml"
    light = ('<emitter type="directional"><vector name="direction" value="-0.5, -1, -0.3"/>'
             '<rgb name="irradiance" value="3.0"/></emitter>') if sun else ""
    path.write_text(f"""<scene version="3.0.0">
    <integrator type="raycast"/>
    <sensor type="perspective"><float name="fov" value="40"/>
        <transform name="to_world"><lookat origin="0.9, 1.1, 3.4" target="0, 0, 0" up="0, 1, 0"/></transform>
        <sampler type="independent"/>
        <film type="hdrfilm"><integer name="width" value="16"/><integer name="height" value="16"/>
            <rfilter type="box"/></film>
    </sensor>
    <emitter type="constant"><rgb name="radiance" value="1.0"/></emitter>
    {light}
    <shape type="cube" id="cube"><bsdf type="null"/>
        <medium type="heterogeneous" name="interior">
            <float name="albedo" value="{albedo}"/><float name="scale" value="{scale}"/>
            <phase type="isotropic"/>
            <volume type="gridvolume" name="sigma_t"><string name="filename" value="{vol}"/>
                <boolean name="accel" value="false"/>
                <transform name="to_world"><translate value="-1, -1, -1"/><scale value="2"/></transform>
            </volume>
        </medium>
    </shape>
</scene>""", encoding="utf-8")
    return str(path)


def _rate(path: str) -> float:
    from rcq.analysis.compare import reference_rate
    from rcq.io.scene import load_scene_with

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        scene = load_scene_with(path)
        return reference_rate(mi.load_dict({"type": "raycast"}).renderer.grids(scene))


@pytest.mark.parametrize(("n", "scale", "albedo", "expect", "before"), [
    (3, 2.0, 0.8, 32.0, 64.0),   # depth 4/3 a voxel: 21.08 needed (review132's 3^3 grid of depth 4 across)
    (8, 0.25, 0.8, 16.0, 64.0),  # depth 1/16: 0.99 needed, a small thin grid is not oversampled now
    (32, 32.0, 0.8, 32.0, 16.0),  # depth 2: 31.6 needed (a large dense grid got 16 before: 0.2 % lost at b = a)
    (3, 20.0, 0.8, 64.0, 64.0),  # depth 13.3: 211 needed, the largest rate 64
    (3, 2.0, 0.0, 16.0, 16.0),   # absorption only: no single scattering to sample
])
def test_compares_rate_follows_the_mediums_optical_depth_not_its_voxel_count(tmp_path, n, scale, albedo, expect,
                                                                              before):
    """A user runs ``rcq compare`` on a cube of an n^3 constant grid. Before: 64 for n under 16, else 16, whatever
    the extinction (the ``before`` column). Now the power of two >= 16 at or above 15.81 x the optical depth a
    voxel (2 scale / n), at most 64: 3^3 at scale 2 (depth 1.333, 21.08) takes 32; 8^3 at 0.25 (0.0625) 16; 32^3
    at 32 (2.0, 31.6) 32; 3^3 at 20 (13.3, 211) 64; an absorbing one 16."""
    from rcq.renderer import scatter_samples_per_voxel

    depth = 2.0 * scale / n
    need = scatter_samples_per_voxel(depth, 0.0005)
    assert abs(need - depth * PER_DEPTH) < 1e-9 * need, (need, depth * PER_DEPTH)
    assert _rate(_xml(tmp_path, n, scale, albedo)) == expect
    if albedo:
        assert expect == min(64.0, max(16.0, 2.0 ** math.ceil(math.log2(need)))), (expect, need)


@pytest.mark.parametrize("name", ["absorb.xml", "demo.xml", "scatter.xml"])
def test_the_bundled_scenes_keep_their_rate(name):
    """The bundled scenes' compare rate is 16, as before: absorb and demo absorb only, scatter.xml's 48^3 medium
    scatters (albedo 0.8) at an optical depth of 0.103 a voxel, 1.63 needed."""
    import rcq.scenes

    assert _rate(rcq.scenes.path(name)) == 16.0


def test_a_3x3x3_dense_grid_passes_compare_quick_at_its_rate(tmp_path, capsys, monkeypatch):
    """review132's 3^3 grid of optical depth 4 across (scale 2), albedo 0.8, a sun, 16x16: ``rcq compare --quick``.
    Before: f = 64 (few voxels). Now f = 32 (21.08 needed at 0.05 %: a loss of 0.022 % at b = a there; review132
    measured -0.18 % against volpath at 16), and the agreement passes; the report says why 32 (the depth a voxel)."""
    # (session 37: compare's timed rows by one warm render each, its charts not drawn: the reference and the agreement
    # are checked here)
    from tests.test_review41 import cheap_compare

    cheap_compare(monkeypatch)
    path = _xml(tmp_path, 3, 2.0)
    out = tmp_path / "cmp"
    assert main(["compare", path, "-o", str(out), "--quick", "--res", "16"]) == 0
    said = capsys.readouterr().out
    ref = json.loads((out / "compare.json").read_text(encoding="utf-8"))["volpath_reference"]
    assert ref["f"] == 32.0 and abs(ref["voxel_depth"] - 4.0 / 3.0) < 1e-5, ref
    assert "raycast f=32 (a scattering volume 3 voxel(s) across, of optical depth 1.33 a voxel" in said, said


def test_the_note_on_a_low_rate_names_a_grids_depth_and_compares_choice(tmp_path, monkeypatch):
    """The same 3^3 grid with ``--raycast samples_per_voxel=4``: each step of optical depth 0.333 loses 1.37 % of
    its scattered light (1 - sech(1/6)). Before: no NOTE (it spoke of homogeneous media alone, below 16), and
    raycast's own warning was filtered out. Now the NOTE names the depth a voxel (1.33), the loss, the 21.1 samples
    meeting compare's 0.05 % (6.65 the renderer's 0.5 %) and compare's own choice, 32."""
    from rcq.analysis import compare

    class Stop(Exception):
        pass

    def stop(*a, **k):
        raise Stop

    path = _xml(tmp_path, 3, 2.0)
    # (session 34) the NOTE is said before the agreement's first render, which is stopped here (the whole compare
    # before; 3.8 s cold): run_compare as `rcq compare PATH --quick --res 16 --raycast samples_per_voxel=4` calls it
    monkeypatch.setattr(compare, "render_batches", stop)
    lines = []
    with pytest.raises(Stop):
        compare.run_compare(path, str(tmp_path / "cmp"), res=16, quick=True, progress=lines.append,
                            raycast_options={"samples_per_voxel": 4.0})
    said = "\n".join(lines)
    assert ("NOTE: the agreement's raycast takes samples_per_voxel=4 (from --raycast) in a scattering medium 'cube' "
            "of optical depth 1.33 a voxel") in said, said
    assert "loses about 1.37 %" in said, said
    # (review147's rule: the rate that meets compare's 0.05 %, 21.08, then the renderer's 0.5 %, 6.65)
    assert "21.1 or more meet compare's 0.05 % (6.65 the renderer's 0.5 %), its own choice is 32" in said, said
