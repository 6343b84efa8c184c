r"""review272: camera rays that meet an opaque surface (a floor, a wall, a mesh behind or inside the medium).

A user put a floor under the medium and a wall beside it (Mitsuba ``rectangle``s, the default ``diffuse``). Before,
raycast drew media only: it warned "raycast draws media only: 1 other shape 'wall' (Rectangle) is not drawn and does
not block the volume (volpath draws it); the environment is seen through", the camera saw the medium behind the
wall and the sky through the floor. Now (:mod:`rcq.march.surfaces`, option ``surfaces="lit"``) the camera ray's
march ends at the first surface whose BSDF has no null lobe (volpath's test of a surface) and the surface's light,
as Mitsuba's ``direct`` integrator estimates it, takes the environment's place behind the volume.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from tests.conftest import compare_verdict, grid_scene

T = mi.ScalarTransform4f

#: the wall's plane (z) and half-size: a rectangle at z = Z_WALL facing +z, |x|, |y| < HALF
Z_WALL, HALF = -0.3, 0.6
EYE = np.array([0.1, 0.05, 0.8])


def _data():
    """A smooth 12^3 grid with exact values 0 and 1 among them (its corners 0, a blob of 1 at the centre)."""
    z, y, x = np.mgrid[0:12, 0:12, 0:12] / 11.0 - 0.5
    d = np.exp(-(x ** 2 + y ** 2 + z ** 2) / 0.12)
    d = np.clip(1.3 * d - 0.15, 0.0, 1.0)
    return d.astype(np.float32)


def _wall(emit: float | None = 1.0, z: float = Z_WALL, half: float = HALF, reflectance: float = 0.0):
    sh = {"type": "rectangle", "to_world": T().translate([0, 0, z]).scale(half),
          "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": reflectance}}}
    if emit is not None:
        sh["emitter"] = {"type": "area", "radiance": {"type": "rgb", "value": emit}}
    return sh


def _inside_scene(integrator: dict, res: int = 8):
    """The grid's cube [-1, 1]^3 seen from EYE inside it, looking down -z through the emitting wall (radiance 1,
    reflectance 0) at z = -0.3: rays that meet it stop there."""
    sensor = {"type": "perspective", "fov": 70.0,
              "to_world": T().look_at(origin=EYE.tolist(), target=(EYE - [0, 0, 1]).tolist(), up=[0, 1, 0]),
              "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}},
              "sampler": {"type": "independent", "sample_count": 1}}
    d = grid_scene(_data(), integrator={"type": "raycast", **integrator}, sensor=sensor, scale=3.0)
    d["wall"] = _wall()
    return mi.load_dict(d)


def _rays(scene, res: int = 8):
    u = (np.arange(res) + 0.5) / res
    x, y = np.meshgrid(u, u)
    ray, _ = scene.sensors()[0].sample_ray(mi.Float(0.0), mi.Float(0.5), mi.Point2f(x.ravel(), y.ravel()),
                                           mi.Point2f(0.5, 0.5))
    return ray


def _wall_distance(o, d):
    r"""The analytic distance to the wall: the plane z = Z_WALL met at :math:`t = (Z_{wall} - o_z)/d_z`, where
    :math:`|o + t d|` lies within the rectangle's half-size in x and y; inf elsewhere."""
    t = (Z_WALL - o[:, 2]) / d[:, 2]
    p = o + t[:, None] * d
    hit = (t > 0) & (np.abs(p[:, 0]) < HALF) & (np.abs(p[:, 1]) < HALF)
    return np.where(hit, t, np.inf), hit


TWIN_MODES = {
    "physical": {"albedo_dummy": None},
    "tf_post": {"tf": "linear", "tf_points": "0 0 0 0 0; 1 1 0.6 0.2 0.9"},
    "tf_pre": {"tf": "linear", "tf_points": "0 0 0 0 0; 1 1 0.6 0.2 0.9", "order": "pre"},
    "tf_preintegrated": {"tf": "linear", "tf_points": "0 0 0 0 0; 1 1 0.6 0.2 0.9", "order": "preintegrated"},
    "skipping": {"tf": "linear", "tf_points": "0 0 0 0 0; 0.3 0 0 0 0; 1 1 0.6 0.2 0.9",
                 "empty_space_skipping": True},
    "error_target": {"tf": "linear", "tf_points": "0 0 0 0 0; 1 1 0.6 0.2 0.9", "error_target": 0.002},
}


# slow tier (session 35): [error_target], [tf_pre], [tf_preintegrated]; the default run keeps the march ending at
# the wall's analytic distance against the float64 twin in [physical], [tf_post] and [skipping] (the extent is the
# orders' and the step's one interval, clipped at the hit)
@pytest.mark.parametrize("mode", [pytest.param(m, marks=pytest.mark.slow)
                                  if m in ("error_target", "tf_pre", "tf_preintegrated") else m
                                  for m in sorted(TWIN_MODES)])
def test_the_march_ends_at_the_wall_as_a_float64_twin_clipped_at_the_planes_distance(mode):
    r"""The camera inside the medium (``camera_medium`` its medium) looks through the emitting wall at z = -0.3
    (radiance 1, reflectance 0): each ray's march must end at the plane's analytic distance
    :math:`(Z - o_z)/d_z` (:func:`_wall_distance`). The twin: :func:`rcq.march.march_ref.march_ref`, rcq's float64
    NumPy march (no code shared with the kernel's extent), given that distance as the ray's ``maxt`` (a camera
    inside the box: its interval cut there). C and T within 2e-5 of it (float32's march; review120's twin agreed to
    1.5e-6 with no wall: the wall's distance is Embree's float32 hit); ``L_env`` (the light behind the volume) is the
    wall's radiance 1 where the ray meets it, 0 elsewhere (no sky). Before review272: the march ran to the box's far
    face (T 0.19-0.46 lower on the wall's rays in physical mode) and the wall gave no light."""
    from rcq.march.march_ref import march_ref

    opts = {k: v for k, v in TWIN_MODES[mode].items() if v is not None}
    scene = _inside_scene(opts)
    mi.render(scene, spp=1)
    ray = _rays(scene)
    R = scene.integrator().renderer
    g = R.grid(scene)
    C, Tr, L_env, _ = R.trace(scene, ray, camera_medium=g.medium)
    o, d = np.array(ray.o, np.float64).T, np.array(ray.d, np.float64).T
    t_wall, hit = _wall_distance(o, d)
    assert 20 < hit.sum() < 64  # the wall covers the middle of the view, the box's far face the rest
    C_ref, T_ref = march_ref(g, R.options, o, d, maxt=t_wall)
    assert np.abs(np.array(Tr, np.float64) - T_ref).max() <= 2e-5
    if C is not None:
        assert np.abs(np.array(C, np.float64).T - C_ref).max() <= 2e-5
    L = np.array(L_env, np.float64).T
    assert np.array_equal(L[hit], np.ones((hit.sum(), 3))) and not L[~hit].any()
    # the wall's rays end before the box's far face: the twin to the far face is another transmittance there
    _, T_far = march_ref(g, R.options, o, d)
    # (not T_far <= T_ref: to the far face the segment across the wall is whole, sampled at another midpoint than
    # the clipped one, so where the TF's opacity beyond the wall is 0 T_far can lie above T_ref by 5e-4)
    assert (np.abs(T_far[hit] - T_ref[hit]) > 1e-3 * T_ref[hit]).sum() >= 8


@pytest.mark.parametrize("mode", ["back_to_front", "fixed_point"])
def test_back_to_front_and_fixed_point_end_at_the_wall(mode):
    r"""Back to front starts at the surface: its C is the twin's :math:`C + T L` (the wall's radiance 1 as the
    background on its rays, 0 elsewhere), within 1e-3 (measured 5.4e-4: float32 back to front, each sample's
    :math:`C \leftarrow c + (1 - \alpha) C` rounded, against the float64 front-to-back twin); the wall's rays differ
    from the far face's by more (the background is the wall's 1, not the sky's 0: T_ref >= 2e-3 on 8 of them at
    least).
    Fixed point (``accumulation_bits`` 20): within
    :math:`n\,2^{-20}` of the twin (n <= 64 samples a ray, each coded to 20 bits: 6.1e-5)."""
    from rcq.march.march_ref import march_ref

    tf = {"tf": "linear", "tf_points": "0 0 0 0 0; 1 1 0.6 0.2 0.9"}
    extra = {"compositing": "back_to_front"} if mode == "back_to_front" else {"accumulation_bits": 20}
    scene = _inside_scene({**tf, **extra})
    mi.render(scene, spp=1)
    ray = _rays(scene)
    R = scene.integrator().renderer
    g = R.grid(scene)
    C, Tr, L_env, steps = R.trace(scene, ray, camera_medium=g.medium)
    o, d = np.array(ray.o, np.float64).T, np.array(ray.d, np.float64).T
    t_wall, hit = _wall_distance(o, d)
    C_ref, T_ref = march_ref(g, R.options, o, d, maxt=t_wall)
    C = np.array(C, np.float64).T
    if mode == "back_to_front":
        assert Tr is None
        assert np.abs(C - (C_ref + T_ref[:, None] * hit[:, None])).max() <= 1e-3
        assert (T_ref[hit] >= 2e-3).sum() >= 8
    else:
        assert np.array(steps).max() <= 64
        bound = 64 * 2.0 ** -20
        assert np.abs(C - C_ref).max() <= bound and np.abs(np.array(Tr, np.float64) - T_ref).max() <= bound


def _front_scene(integrator: dict, wall: bool = True, res: int = 8, albedo: float = 0.0, **wall_kw):
    """The grid's cube seen from z = 5 (orthographic, the view 1 x 1), a black wall (reflectance 0, no
    emitter) at z = 2 covering the whole view, a sky of radiance 1 (and a point light above)."""
    d = grid_scene(_data(), integrator={"type": "raycast", **integrator}, env=[1.0, 1.0, 1.0], albedo=albedo,
                   scale=3.0, res=(res, res))
    d["lamp"] = {"type": "point", "position": [0, 3, 0], "intensity": {"type": "rgb", "value": [5, 4, 3]}}
    if wall:
        d["wall"] = _wall(emit=None, z=2.0, half=3.0, **wall_kw)
    return mi.load_dict(d)


# slow tier (session 35): [back_to_front], [fixed_point]; the default run keeps the black wall hiding the medium
# in [tf] and [physical_scattering] (the compositing's and the buffer's arithmetic: the wall's stop is the march's)
@pytest.mark.parametrize("integrator", [
    {"tf": "linear", "tf_points": "0 0 0 0 0; 1 1 0.6 0.2 0.9"},
    pytest.param({"tf": "linear", "tf_points": "0 0 0 0 0; 1 1 0.6 0.2 0.9", "compositing": "back_to_front"},
                 marks=pytest.mark.slow),
    pytest.param({"tf": "linear", "tf_points": "0 0 0 0 0; 1 1 0.6 0.2 0.9", "accumulation_bits": 16},
                 marks=pytest.mark.slow),
    {"albedo_dummy": None},
], ids=["tf", "back_to_front", "fixed_point", "physical_scattering"])
def test_a_black_wall_in_front_of_the_medium_hides_it(integrator):
    """A black wall (diffuse reflectance 0) between the camera and the medium: every pixel exactly 0 (the medium's
    colour, the sky, the lamp's light all behind it; the wall reflects nothing). Before (``surfaces="none"``, the
    code before): the medium's colour over the sky, every pixel's r + g + b > 0.2."""
    integrator = {k: v for k, v in integrator.items() if v is not None}
    albedo = 0.8 if not integrator else 0.0
    img = np.array(mi.render(_front_scene(integrator, albedo=albedo), spp=4))
    assert img.shape == (8, 8, 3) and not img.any()
    before = np.array(mi.render(_front_scene({**integrator, "surfaces": "none"}, albedo=albedo), spp=4))
    assert (before.sum(axis=2) > 0.2).all()


def test_no_surface_in_the_scene_builds_the_same_kernel_and_bits():
    """A scene with no opaque surface (the grid's cube and a null-BSDF sphere in front of it, which volpath passes
    through) renders the same bits with :data:`rcq.march.surfaces.DRAW_SURFACES` on and off, its largest kernel
    the same operation count and hash (the brief: a compiled kernel holds only the work the scene calls for); and a
    floor's scene with ``surfaces="none"`` renders the code before (the switch off) bit for bit."""
    from rcq.analysis.kernels import largest
    from rcq.march import surfaces

    def scene(**kw):
        d = grid_scene(_data(), integrator={"type": "raycast", "tf": "linear",
                                            "tf_points": "0 0 0 0 0; 1 1 0.6 0.2 0.9", **kw}, env=[0.5, 0.5, 0.5])
        d["ghost"] = {"type": "sphere", "center": [0, 0, 2], "radius": 0.5, "bsdf": {"type": "null"}}
        return mi.load_dict(d)

    out = {}
    for on in (True, False):
        surfaces.DRAW_SURFACES = on
        try:
            s = scene()
            img = []
            k = largest(lambda s=s, img=img: img.append(np.array(mi.render(s, spp=2, seed=3))))
            out[on] = (img[0], k["operation_count"], k["hash"])
        finally:
            surfaces.DRAW_SURFACES = True
    assert np.array_equal(out[True][0], out[False][0]) and out[True][1:] == out[False][1:]
    # a floor, not drawn on request: the code before, bit for bit
    imgs = []
    for on, opt in ((True, "none"), (False, "lit")):
        surfaces.DRAW_SURFACES = on
        try:
            imgs.append(np.array(mi.render(_front_scene({"tf": "linear", "tf_points": "0 0 0 0 0; 1 1 0.6 0.2 0.9",
                                                         "surfaces": opt}), spp=2, seed=1)))
        finally:
            surfaces.DRAW_SURFACES = True
    assert np.array_equal(imgs[0], imgs[1]) and (imgs[0].sum(axis=2) > 0.2).all()


def test_a_gradient_with_a_surface_drawn_is_refused_naming_the_option():
    """Reverse mode of the grid's data where a wall is drawn: an OptionError naming ``surfaces`` and the wall
    (not a wrong gradient: the surface's light and its stop are left out of the adjoint); with
    ``surfaces="none"`` the gradient runs as before."""
    from rcq.errors import OptionError

    for opt, refused in (("lit", True), ("none", False)):
        scene = _front_scene({"surfaces": opt}, res=4)
        params = mi.traverse(scene)
        key = [k for k in params.keys() if k.endswith("sigma_t.data")][0]
        dr.enable_grad(params[key])
        params.update()
        if refused:
            with pytest.raises(Exception) as e:  # (mi.render's custom op raises it as its RuntimeError's cause)
                img = mi.render(scene, params, spp=1)
                dr.backward(dr.mean(img, axis=None))
            err = e.value
            while not isinstance(err, OptionError) and err.__cause__ is not None:
                err = err.__cause__
            assert isinstance(err, OptionError), e.value
            assert "'wall'" in str(err) and 'surfaces="none"' in str(err), err
        else:
            img = mi.render(scene, params, spp=1)
            dr.backward(dr.mean(img, axis=None))
            assert dr.any(dr.grad(params[key]) != 0.0)


_COMPARE_XML = """<scene version="3.0.0">
  <integrator type="raycast"/>
  <medium type="{kind}" id="fog">
    {sigma}
    <rgb name="albedo" value="{albedo}"/>
  </medium>
  <shape type="cube" id="box"><bsdf type="null"/><ref id="fog" name="interior"/></shape>
  <shape type="rectangle" id="floor"><transform name="to_world"><scale value="4"/>
    <rotate x="1" angle="-90"/><translate y="-1.2"/></transform>
    <bsdf type="diffuse"><rgb name="reflectance" value="0.5"/></bsdf></shape>
  {light}
  <sensor type="perspective" id="cam">
    <float name="fov" value="55"/>
    <transform name="to_world"><lookat origin="0.9,1.6,4.4" target="0,-0.5,0" up="0,1,0"/></transform>
    <film type="hdrfilm"><integer name="width" value="16"/><integer name="height" value="16"/></film>
  </sensor>
</scene>
"""
_LIGHTS = {"point": '<emitter type="point"><point name="position" x="0.5" y="3" z="0.5"/>'
                    '<rgb name="intensity" value="5,4,3"/></emitter>',
           "sky": '<emitter type="constant"><rgb name="radiance" value="0.5"/></emitter>'}


def _compare_xml(tmp_path, kind: str, light: str) -> str:
    """A cube of fog on a diffuse floor (reflectance 0.5, y = -1.2) under a point light or a constant sky: a
    homogeneous medium (sigma_t 0.6) or test_review44's 16^3 blob (scale 3); albedo 0.5."""
    import struct

    if kind == "homogeneous":
        sigma = '<rgb name="sigma_t" value="0.6"/>'
    else:
        from tests.test_review44 import _blob

        a = _blob()[..., 0]
        with open(tmp_path / "g.vol", "wb") as f:
            f.write(b"VOL" + bytes([3]) + struct.pack("<iiiii", 1, *a.shape, 1)
                    + struct.pack("<6f", -1, -1, -1, 1, 1, 1))
            f.write(a.astype("<f4").tobytes())
        sigma = ('<volume name="sigma_t" type="gridvolume"><string name="filename" value="g.vol"/>'
                 '<boolean name="use_grid_bbox" value="true"/></volume><float name="scale" value="3"/>')
    path = tmp_path / f"{kind}_{light}.xml"
    path.write_text(_COMPARE_XML.format(kind=kind, sigma=sigma, albedo=0.5, light=_LIGHTS[light]))
    return str(path)


def _verdict(monkeypatch, path, out, progress=lambda line: None, **kw):
    """:func:`tests.conftest.compare_verdict` at res=16 (session 37)."""
    return compare_verdict(monkeypatch, path, out, res=16, progress=progress, **kw)


# slow tier (session 34): the default run keeps a floor compared under a scattering medium in this test's
# point-homogeneous case, and a floor under a heterogeneous medium, a sky and a sun in
# tests/test_review291.py::test_absorbing_cube_over_a_floor_and_a_wall_passes_at_max_depth_2 (each case 9 to 16 s
# cold: three compares of a floor against volpath)
_SLOW = pytest.mark.slow


@pytest.mark.parametrize("light,kind", [
    ("point", "homogeneous"),
    pytest.param("point", "heterogeneous", marks=_SLOW),
    pytest.param("sky", "homogeneous", marks=_SLOW),
    pytest.param("sky", "heterogeneous", marks=_SLOW),
], ids=["point-homogeneous", "point-heterogeneous", "sky-homogeneous", "sky-heterogeneous"])
def test_rcq_compare_of_a_floor_under_the_medium_passes_against_volpath(tmp_path, kind, light, monkeypatch):
    """``rcq compare fog.xml --res 16 --quick`` of a scattering cube (albedo 0.5) on a diffuse floor, under a point
    light or a constant sky: the floor's pixels are compared now (no ``undrawn_shapes``) and PASS, the floor lit
    by one emitter and one BSDF sample, its shadow rays through the medium. Before (raycast's ``surfaces="none"``,
    the code before, the floor's pixels compared): FAIL, raycast saw the sky (or nothing) through the floor.
    (Session 37: each compare stopped at its agreement's verdict, :func:`_verdict`: its speed rows are not this
    test's; no pixel left out as an undrawn shape's is read from compare's NOTE of them, said before the verdict,
    that sets ``undrawn_shapes``.)"""
    from rcq.analysis import compare

    path = _compare_xml(tmp_path, kind, light)
    said = []
    r = _verdict(monkeypatch, path, tmp_path / "out", said.append)
    assert not [s for s in said if "their camera rays meet" in s], said  # compare's undrawn_shapes NOTE
    assert r.passed, r
    assert r.pixels >= 150, r  # (of 256: the floor's among them)
    print(kind, light, "now", r)
    with pytest.MonkeyPatch.context() as mp:  # the code before's image, its floor's pixels compared
        mp.setattr(compare, "undrawn_shapes", lambda *a, **k: [])
        before = _verdict(monkeypatch, path, tmp_path / "before", raycast_options={"surfaces": "none"})
    assert not before.passed, before
    print(kind, light, "before", before)
