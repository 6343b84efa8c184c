r"""review283: an opaque floor under a medium that is not its grid's box, and under several volumes.

A user put a diffuse floor under a ``sphere`` holding a ``heterogeneous`` medium (the way Mitsuba's docs write it),
under two spheres of fog side by side, under a turned ``cube`` mesh and under a concave OBJ mesh. review272 drew the
floor (``surfaces="lit"``) but attenuated its shadow rays only where the medium is its grid's box and alone; here it
warned "the opaque surfaces' shadow rays are not attenuated by a medium in a shape that is not its grid's box, nor
by several volumes (not modelled): a floor under such a medium is lit as if it were not there", the floor had no
shadow, and ``rcq compare`` against volpath FAILed (max |t| 6.5 to 129 at 16^2, --quick, on 8 such scenes). Now
(:meth:`rcq.renderer.VolumeRenderer._surface_light`, :data:`~rcq.renderer.VolumeRenderer.SURFACE_MEDIA_SHADOWS`)
the medium where the camera ray meets the surface is walked for (:func:`rcq.march.extent.medium_at`) and the
shadow rays walk every volume from there (:func:`rcq.march.scatter.media_shadow_transmittance`'s ``start``): the
scenes PASS (max |t| 2.6 to 4.4).

**The twin** (:func:`_sphere_chord`, :func:`_boxes_chord`): a homogeneous medium of extinction :math:`\sigma` in a
sphere of centre c and radius r. A shadow ray :math:`x + t w` (unit w) meets the sphere where
:math:`|x - c + t w|^2 = r^2`, i.e. :math:`t^2 + 2 b t + q = 0` with :math:`b = w\cdot(x - c)`,
:math:`q = |x - c|^2 - r^2`: at :math:`t_\mp = -b \mp \sqrt{b^2 - q}` where :math:`b^2 > q`. The ray is inside for
:math:`t_- < t < t_+` (a convex solid: one chord), so over :math:`[0, t_{max}]` its length there is
:math:`\ell = \max(0, \min(t_+, t_{max}) - \max(t_-, 0))` -- which also holds for a ray starting inside
(:math:`t_- < 0`) -- and, :math:`\sigma` constant, the transmittance is :math:`e^{-\sigma \ell}` (several media:
:math:`e^{-\sum_v \sigma_v \ell_v}`, the chords of disjoint solids adding). A union of disjoint axis-aligned boxes
(the concave U mesh cut into three) takes each box's slab interval :math:`[\max_i t^{lo}_i, \min_i t^{hi}_i]`,
:math:`t^{lo, hi}_i` the ray's crossings of the planes bounding axis i. The midpoint march of a constant
:math:`\sigma` is exact, so the kernel differs from the twin by float32 roundings of the ends alone.
"""

from __future__ import annotations

import warnings

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

T4 = mi.ScalarTransform4f

#: the floor's height and the point light's position of the twin's scenes
FLOOR_Y = -1.2
LIGHT = np.array([0.3, 3.0, 0.2])
EYE = np.array([0.9, 1.6, 4.4])


def _sphere_chord(x, w, t_max, c, r):
    r"""The length of :math:`x + t w`, :math:`0 \le t \le t_{max}`, inside the ball (c, r), in float64 (module
    docstring)."""
    x, w, c = np.asarray(x, np.float64), np.asarray(w, np.float64), np.asarray(c, np.float64)
    rel = x - c
    b = np.einsum("ij,ij->i", w, rel)
    q = np.einsum("ij,ij->i", rel, rel) - r * r
    disc = b * b - q
    root = np.sqrt(np.maximum(disc, 0.0))
    lo, hi = np.maximum(-b - root, 0.0), np.minimum(-b + root, t_max)
    return np.where(disc > 0.0, np.maximum(hi - lo, 0.0), 0.0)


def _boxes_chord(x, w, t_max, boxes):
    """The length of the rays inside a union of disjoint axis-aligned boxes ``[(lo, hi), ...]`` (slab intervals)."""
    x, w = np.asarray(x, np.float64), np.asarray(w, np.float64)
    total = np.zeros(len(x))
    with np.errstate(divide="ignore", invalid="ignore"):
        for lo, hi in boxes:
            t1 = (np.asarray(lo) - x) / w
            t2 = (np.asarray(hi) - x) / w
            a = np.nanmax(np.minimum(t1, t2), axis=1)
            b = np.nanmin(np.maximum(t1, t2), axis=1)
            total += np.maximum(np.minimum(b, t_max) - np.maximum(a, 0.0), 0.0)
    return total


def _scene(media: dict, floor_y: float = FLOOR_Y, light=LIGHT, integrator=None):
    """The media's shapes (``media``: name -> shape dict with its interior), a diffuse floor at ``floor_y`` and a
    point light (its position ``light``)."""
    d = {"type": "scene", "integrator": integrator or {"type": "raycast"},
         "sensor": {"type": "perspective", "fov": 55.0,
                    "to_world": T4().look_at(origin=EYE.tolist(), target=[0, -0.5, 0], up=[0, 1, 0]),
                    "film": {"type": "hdrfilm", "width": 8, "height": 8}},
         "floor": {"type": "rectangle", "to_world": T4().translate([0, floor_y, 0]).rotate([1, 0, 0], -90).scale(4),
                   "bsdf": {"type": "diffuse", "reflectance": 0.5}},
         "light": {"type": "point", "position": [float(v) for v in light], "intensity": 5.0}, **media}
    return mi.load_dict(d)


def _ball(center, radius, sigma, albedo=0.0):
    return {"type": "sphere", "center": list(center), "radius": radius, "bsdf": {"type": "null"},
            "interior": {"type": "homogeneous", "sigma_t": sigma, "albedo": albedo}}


def _surface_shadows(scene, P, targets, sensor_medium=None, eye=None):
    """The kernel's shadow transmittance from the floor points P (seen from EYE) toward ``targets`` (one per point;
    t_max their distance): ``(x, w, t_max, T)``, x the shadow rays' origins (Mitsuba's ``spawn_ray`` off the
    floor's interaction, as :func:`rcq.march.surfaces.surface_radiance` spawns them)."""
    from rcq.march.surfaces import first_surface

    mi.render(scene, spp=1)
    R = scene.integrator().renderer
    surf = R._surfaces(scene)
    eye = EYE if eye is None else np.asarray(eye, np.float64)
    d = P - eye
    d /= np.linalg.norm(d, axis=1)[:, None]
    ray = mi.Ray3f(mi.Point3f(*(mi.Float(np.full(len(P), v)) for v in eye)), mi.Vector3f(*(mi.Float(c) for c in d.T)))
    si, hit = first_surface(surf, ray, True)
    assert bool(dr.all(hit))
    R.plans(scene)
    shadow = R._surface_media_shadow(scene, si, hit, ray, sensor_medium)
    up = np.tile([0.0, 1.0, 0.0], (len(P), 1))
    # the rays' origins: Mitsuba's spawn offset off the floor, along its normal to the side w leaves on (every
    # direction here leaves upward); a callable ``targets`` is given them (a grazing line is one from its origin)
    x = np.array(si.spawn_ray(mi.Vector3f(*(mi.Float(col) for col in up.T))).o, np.float64).T
    if callable(targets):
        targets = targets(x)
    w = targets - x
    w /= np.linalg.norm(w, axis=1)[:, None]
    wv = mi.Vector3f(*(mi.Float(c) for c in w.T))
    o = si.spawn_ray(wv).o
    assert np.array_equal(np.array(o, np.float64).T, x)
    wv = mi.Vector3f(np.array(wv, np.float64))  # (the float32 direction the kernel walks, in the twin too)
    w = np.array(wv, np.float64).T
    t_max = np.linalg.norm(targets - x, axis=1)
    T = np.array(shadow(o, wv, mi.Float(t_max)), np.float64)
    return x, w, t_max, T


def _grazing(c, b, reach: float = 6.0):
    """The targets, ``reach`` from each origin x, of lines from x passing at the distance b from c (each turned
    from the line x -> c by the angle asin(b / |c - x|), about an axis of its own)."""
    def targets(x):
        out = []
        for k, p in enumerate(x):
            v = (c - p) / np.linalg.norm(c - p)
            e = np.cross(v, [np.cos(k), 0.0, np.sin(k)])
            e /= np.linalg.norm(e)
            s = b / np.linalg.norm(c - p)
            out.append(p + reach * (np.sqrt(1 - s * s) * v + s * e))
        return np.array(out)
    return targets


SIGMA = 2.0


def test_a_floors_shadow_rays_through_a_homogeneous_sphere_match_the_chord_twin():
    r"""A floor under a homogeneous ball (centre 0, radius 1, sigma_t 2): its shadow rays toward the light, on a
    lattice of floor points (through the ball's middle, chords up to 2, T down to e^-4, and past it: T 1), and the
    hard ones: lines passing the centre at b = r (1 -+ 1e-3) and r (1 -+ 1e-5) (chords 2 sqrt(r^2 - b^2) = 0.089
    and 0.0089, or none). The kernel's T is the twin's e^(-sigma l) within 2e-5 on the lattice; grazing within 2e-3
    (float32's ulp of the origin, 6e-8, moves b; l's derivative in b is -2b / sqrt(r^2 - b^2), 450 at 1e-5). Before
    (the code before's light, SURFACE_MEDIA_SHADOWS off): no medium, T 1 everywhere."""
    c = np.zeros(3)
    scene = _scene({"ball": _ball(c, 1.0, SIGMA)})
    g = np.linspace(-1.6, 1.6, 9)
    X, Z = np.meshgrid(g + 0.2, g + 0.1)
    lattice = np.stack([X.ravel(), np.full(X.size, FLOOR_Y), Z.ravel()], axis=1)
    x, w, t_max, T = _surface_shadows(scene, lattice, np.tile(LIGHT, (len(lattice), 1)))
    l = _sphere_chord(x, w, t_max, c, 1.0)
    assert (l > 1.0).sum() >= 4 and (l == 0.0).sum() >= 20  # (through the middle, and past the ball)
    assert np.abs(T - np.exp(-SIGMA * l)).max() <= 2e-5, np.abs(T - np.exp(-SIGMA * l)).max()
    near = lattice[(np.abs(lattice[:, 0]) < 1.2) & (np.abs(lattice[:, 2]) < 1.2)]
    for delta, tol in ((1e-3, 2e-5), (-1e-3, 0.0), (1e-5, 2e-4), (-1e-5, 0.0), (1e-7, 1.5e-3), (-1e-7, 0.0)):
        x, w, t_max, T = _surface_shadows(scene, near, _grazing(c, 1.0 - delta))
        l = _sphere_chord(x, w, t_max, c, 1.0)
        expect = 2 * np.sqrt(max(1 - (1 - delta) ** 2, 0.0))
        # (the case is the one said: float32's line, rounded, moves b by some 1e-7)
        assert ((l > 0.0) & (l < 2.0 * expect)).all() if delta > 0 else (l == 0.0).all(), (delta, l)
        assert np.abs(T - np.exp(-SIGMA * l)).max() <= tol, (delta, np.abs(T - np.exp(-SIGMA * l)).max())
    # the exact tangent b = r (float32's line): 7 of 36 rays (the twin's chord 0 to 6.9e-4) got a chord of up to
    # 0.018 (Mitsuba's float32 sphere test hits them, its exit lost: review152's walk, a scattering sample's shadow
    # rays' too); a bound, not the twin
    x, w, t_max, T = _surface_shadows(scene, near, _grazing(c, 1.0))
    assert (T >= np.exp(-SIGMA * 0.025)).all() and (T <= 1.0).all()


def test_the_warning_goes_and_the_code_before_still_warns():
    """A floor under a ball of fog renders without the review272 warning; with
    ``VolumeRenderer.SURFACE_MEDIA_SHADOWS`` off (the code before) it warns, and the floor's shadow is gone: the floor
    point under the ball's centre is brighter than with the medium's shadow (T = e^-4 there, sigma 2 over the
    diameter)."""
    from rcq.renderer import VolumeRenderer

    def render(on):
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(VolumeRenderer, "SURFACE_MEDIA_SHADOWS", on)
            scene = _scene({"ball": _ball(np.zeros(3), 1.0, SIGMA)}, light=[0.0, 3.0, 0.0])
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                img = np.array(mi.render(scene, spp=4, seed=1))
        return img, [str(m.message) for m in caught if "not attenuated by a medium" in str(m.message)]

    now, said_now = render(True)
    before, said_before = render(False)
    assert not said_now and len(said_before) == 1
    assert (before >= now - 1e-6).all() and (before - now).max() > 0.02, (before - now).max()


def test_a_floor_cutting_the_ball_starts_its_shadow_rays_inside_the_medium():
    r"""The floor plane y = -0.5 cuts the ball (radius 1, sigma_t 2): a floor point inside the circle of radius
    sqrt(3)/2 lies in the medium (its camera ray entered the ball before the floor: :func:`rcq.march.extent.medium_at`
    finds it there), its shadow ray up leaves through the ball (chord from inside, t_- < 0); outside the circle it
    starts outside. Points on the circle itself and 1e-4, 1e-3 either side (the shadow rays starting on the boundary:
    Mitsuba's spawn offset, (1 + max|p|) 8.9e-5 = 1.5e-4 there, puts their origins 8e-5 inside the ball where the
    camera ray's point is on it)
    and a lattice: within 2e-5 of the twin. Without the start's mend (:data:`rcq.march.scatter.MEND_START` off) 5 of
    the 12 points on the circle start outside the ball their rays begin in (T 1, the twin's 0.054 to 0.073)."""
    from rcq.march import scatter

    c = np.zeros(3)
    fy = -0.5
    scene = _scene({"ball": _ball(c, 1.0, SIGMA)}, floor_y=fy)
    rho = np.sqrt(1 - fy * fy)
    ang = np.linspace(0.0, 2 * np.pi, 12, endpoint=False) + 0.1
    ring = [np.stack([(rho + e) * np.cos(ang), np.full(ang.size, fy), (rho + e) * np.sin(ang)], axis=1)
            for e in (-1e-3, -1e-4, 0.0, 1e-4, 1e-3)]
    g = np.linspace(-1.3, 1.3, 7)
    X, Z = np.meshgrid(g, g + 0.05)
    lattice = np.stack([X.ravel(), np.full(X.size, fy), Z.ravel()], axis=1)
    P = np.concatenate(ring + [lattice])
    light = np.array([0.2, 3.0, -0.1])
    x, w, t_max, T = _surface_shadows(scene, P, np.tile(light, (len(P), 1)))
    l = _sphere_chord(x, w, t_max, c, 1.0)
    inside = np.linalg.norm(x - c, axis=1) < 1.0
    assert inside.sum() >= 12 and (~inside).sum() >= 12 and (l[inside] > 0.3).all()
    err = np.abs(T - np.exp(-SIGMA * l))
    assert err.max() <= 2e-5, (err.max(), P[np.argmax(err)])
    with pytest.MonkeyPatch.context() as mp:  # the start as the camera ray's walk gives it
        mp.setattr(scatter, "MEND_START", False)
        x0, w0, t0, T0 = _surface_shadows(scene, P[24:36], np.tile(light, (12, 1)))
    l0 = _sphere_chord(x0, w0, t0, c, 1.0)
    assert (np.abs(T0 - np.exp(-SIGMA * l0)) > 0.5).sum() >= 2


def test_shadow_rays_through_two_media_and_into_a_concave_mesh_twice(tmp_path):
    r"""Two balls side by side, A (centre (-0.9, 0, 0), radius 0.7, sigma_t 2) and B ((0.9, 0, 0), 0.7, sigma_t 1),
    over the floor: shadow rays toward the light above and along a low line (1, 0.35, 0.05) that crosses A, leaves
    it, and enters B: T = e^(-2 l_A - l_B) within 2e-5 of the twin. A concave U mesh (an OBJ: the box
    [-1, 1] x [-0.6, 0.6] x [-0.5, 0.5] less the slot |x| < 0.4, y > -0.1; sigma_t 1.5) and the low line: rays that
    enter the left post, leave into the slot and enter the right post (the twin: the three disjoint boxes' slab
    chords) within 2e-5. Before: no medium, T 1."""
    a, b = np.array([-0.9, 0.0, 0.0]), np.array([0.9, 0.0, 0.0])
    scene = _scene({"a": _ball(a, 0.7, 2.0), "b": _ball(b, 0.7, 1.0)})
    g = np.linspace(-3.6, 1.8, 10)
    X, Z = np.meshgrid(g, np.linspace(-0.6, 0.6, 5))
    P = np.stack([X.ravel(), np.full(X.size, FLOOR_Y), Z.ravel()], axis=1)
    low = np.array([1.0, 0.35, 0.05]) / np.linalg.norm([1.0, 0.35, 0.05])
    for targets in (np.tile(LIGHT, (len(P), 1)), lambda x: x + 12.0 * low):
        x, w, t_max, T = _surface_shadows(scene, P, targets)
        la, lb = _sphere_chord(x, w, t_max, a, 0.7), _sphere_chord(x, w, t_max, b, 0.7)
        err = np.abs(T - np.exp(-2.0 * la - lb))
        assert err.max() <= 2e-5, err.max()
    assert ((la > 0.2) & (lb > 0.2)).sum() >= 4  # (the low line: through both)
    # the concave U
    path = tmp_path / "u.obj"
    _write_u(path)
    boxes = [((-1.0, -0.6, -0.5), (-0.4, 0.6, 0.5)), ((-0.4, -0.6, -0.5), (0.4, -0.1, 0.5)),
             ((0.4, -0.6, -0.5), (1.0, 0.6, 0.5))]
    u = {"type": "obj", "filename": str(path), "face_normals": True, "bsdf": {"type": "null"},
         "interior": {"type": "homogeneous", "sigma_t": 1.5, "albedo": 0.0}}
    scene = _scene({"u": u})
    X, Z = np.meshgrid(np.linspace(-3.95, -2.0, 16), np.linspace(-0.3, 0.3, 4))
    P = np.stack([X.ravel(), np.full(X.size, FLOOR_Y), Z.ravel()], axis=1)
    x, w, t_max, T = _surface_shadows(scene, P, lambda x: x + 12.0 * low)
    parts = [_boxes_chord(x, w, t_max, [bx]) for bx in boxes]
    twice = (parts[0] > 0.05) & (parts[1] == 0.0) & (parts[2] > 0.05)
    assert twice.sum() >= 4, twice.sum()
    err = np.abs(T - np.exp(-1.5 * sum(parts)))
    assert err.max() <= 2e-5, err.max()


def _write_u(path):
    """The U of :func:`test_shadow_rays_through_two_media_and_into_a_concave_mesh_twice` as a closed OBJ mesh, its
    faces wound outward: each face of the 3 x 2 cells (less the slot's) that borders no filled cell, two triangles."""
    xs, ys, zs = [-1.0, -0.4, 0.4, 1.0], [-0.6, -0.1, 0.6], [-0.5, 0.5]
    filled = np.ones((3, 2, 1), bool)
    filled[1, 1, 0] = False
    edges = (xs, ys, zs)
    verts, faces, index = [], [], {}

    def vertex(p):
        if p not in index:
            index[p] = len(verts) + 1
            verts.append(p)
        return index[p]

    def full(i, j, k):
        return 0 <= i < 3 and 0 <= j < 2 and k == 0 and filled[i, j, k]

    for i, j, k in zip(*np.nonzero(filled), strict=True):
        for ax in range(3):
            for side in (0, 1):
                nb = [i, j, k]
                nb[ax] += 1 if side else -1
                if full(*nb):
                    continue
                cell = (i, j, k)
                a1, a2 = [q for q in range(3) if q != ax]
                quad = []
                for du, dv in ((0, 0), (1, 0), (1, 1), (0, 1)):
                    p = [0.0] * 3
                    p[ax] = edges[ax][cell[ax] + side]
                    p[a1] = edges[a1][cell[a1] + du]
                    p[a2] = edges[a2][cell[a2] + dv]
                    quad.append(tuple(p))
                n = np.cross(np.subtract(quad[1], quad[0]), np.subtract(quad[2], quad[0]))
                if (n[ax] > 0) != bool(side):
                    quad = quad[::-1]
                q = [vertex(p) for p in quad]
                faces += [(q[0], q[1], q[2]), (q[0], q[2], q[3])]
    with open(path, "w") as f:
        f.writelines("v %r %r %r\n" % p for p in verts)
        f.writelines("f %d %d %d\n" % t for t in faces)


_XML = """<scene version="3.0.0">
  <integrator type="raycast"/>
  {media}
  {shapes}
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
           "sun": '<emitter type="directional"><vector name="direction" x="-0.3" y="-1" z="-0.25"/>'
                  '<rgb name="irradiance" value="1.5,1.2,1"/></emitter>',
           "sky": '<emitter type="constant"><rgb name="radiance" value="0.5"/></emitter>'}


def _medium_xml(tmp_path, mid, kind, sigma=1.0, albedo=0.5, lo=(-1, -1, -1), hi=(1, 1, 1)):
    """A homogeneous medium (sigma_t ``sigma``) or a 16^3 Gaussian blob's gridvolume over [lo, hi] (scale 3 sigma)."""
    import struct

    if kind == "homogeneous":
        s = f'<float name="sigma_t" value="{sigma}"/>'
    else:
        z, y, x = np.mgrid[0:16, 0:16, 0:16] / 15.0 - 0.5
        a = np.exp(-((x - 0.1) ** 2 + y ** 2 + (z + 0.05) ** 2) / 0.08)
        with open(tmp_path / f"{mid}.vol", "wb") as f:
            f.write(b"VOL" + bytes([3]) + struct.pack("<iiiii", 1, 16, 16, 16, 1) + struct.pack("<6f", *lo, *hi))
            f.write(a.astype("<f4").tobytes())
        s = (f'<volume name="sigma_t" type="gridvolume"><string name="filename" value="{mid}.vol"/>'
             f'<boolean name="use_grid_bbox" value="true"/></volume><float name="scale" value="{3 * sigma}"/>')
    return f'<medium type="{kind}" id="{mid}">{s}<rgb name="albedo" value="{albedo}"/></medium>'


def _compare_xml(tmp_path, shape: str, kind: str, light: str) -> str:
    """A diffuse floor (reflectance 0.5, y = -1.2) under a ball of fog (radius 1, albedo 0.5) or under two balls side
    by side (radius 0.7 at x = -+0.9; sigma_t 1 and 0.7, albedo 0.5 and 0.7), each medium homogeneous or a blob."""
    ref = '<bsdf type="null"/><ref id="{}" name="interior"/>'
    if shape == "sphere":
        media = _medium_xml(tmp_path, "fog", kind)
        shapes = f'<shape type="sphere" id="ball">{ref.format("fog")}</shape>'
    else:
        media = (_medium_xml(tmp_path, "fogA", kind, lo=(-1.6, -0.7, -0.7), hi=(-0.2, 0.7, 0.7))
                 + _medium_xml(tmp_path, "fogB", kind, 0.7, 0.7, lo=(0.2, -0.7, -0.7), hi=(1.6, 0.7, 0.7)))
        shapes = "".join(f'<shape type="sphere" id="{n}"><point name="center" x="{x}" y="0" z="0"/>'
                         f'<float name="radius" value="0.7"/>{ref.format(m)}</shape>'
                         for n, x, m in (("a", -0.9, "fogA"), ("b", 0.9, "fogB")))
    path = tmp_path / f"{shape}_{kind}_{light}.xml"
    path.write_text(_XML.format(media=media, shapes=shapes, light=_LIGHTS[light]))
    return str(path)


# slow tier (session 34): the default run keeps compare's PASS of a floor under a medium in this test's
# [sphere-heterogeneous-sun-now] (the module's case, a gridvolume in a sphere); its FAIL with the code before in
# the slow [sphere-heterogeneous-sun], which runs the whole test, as the other three do; the shadow rays through
# two homogeneous media against their twin in
# tests/test_review283.py::test_shadow_rays_through_two_media_and_into_a_concave_mesh_twice
@pytest.mark.parametrize("shape,kind,light,code_before", [
    pytest.param("sphere", "heterogeneous", "sun", False, id="sphere-heterogeneous-sun-now"),
    *[pytest.param(*c, True, id="-".join(c), marks=pytest.mark.slow)
      for c in (("sphere", "homogeneous", "point"), ("sphere", "heterogeneous", "sun"), ("two", "homogeneous", "sky"),
                ("two", "heterogeneous", "point"))]])
def test_rcq_compare_of_a_floor_under_a_ball_and_under_two_passes_against_volpath(tmp_path, shape, kind, light,
                                                                                   code_before, monkeypatch):
    """``rcq compare --res 16 --quick`` of a floor under a ball of fog, and under two balls side by side (homogeneous
    or a 16^3 blob, albedo 0.5): PASS, no review272 warning (measured max |t| 2.6 to 4.4 over these and the sky,
    a turned cube mesh and a concave OBJ). Before (SURFACE_MEDIA_SHADOWS off, the code before: the floor lit as
    if no medium were there): FAIL (main 60e8d90 on 8 such scenes: max |t| 6.5 to 129)."""
    # (session 37: compare's timed rows by one warm render each, its charts not drawn: the agreements are checked here)
    from tests.test_review41 import cheap_compare

    cheap_compare(monkeypatch)
    from rcq.analysis import compare
    from rcq.renderer import VolumeRenderer

    path = _compare_xml(tmp_path, shape, kind, light)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        r = compare.run_compare(path, str(tmp_path / "out"), res=16, quick=True, progress=lambda s: None)
    assert not [m for m in caught if "not attenuated by a medium" in str(m.message)]
    a = r["agreement"]
    print(shape, kind, light, "now", {k: a[k] for k in ("passed", "max_abs_t", "p_pixel", "p_mean", "pixels")})
    assert "undrawn_shapes" not in r and a["passed"] and a["pixels"] >= 150, a
    if not code_before:  # (the default run's case: the compare of the code before in the slow tier)
        return
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(VolumeRenderer, "SURFACE_MEDIA_SHADOWS", False)
        before = compare.run_compare(path, str(tmp_path / "before"), res=16, quick=True, progress=lambda s: None)
    b = before["agreement"]
    print(shape, kind, light, "before", {k: b[k] for k in ("passed", "max_abs_t", "p_pixel", "p_mean", "pixels")})
    assert not b["passed"], b


def test_the_box_case_is_untouched(one_thread):
    """The box case (a fog cube on its grid's box over the floor, review272's shadow march) renders the same bits
    with the switches of this review off (SURFACE_MEDIA_SHADOWS, MEND_START): its path does not reach them. (Against
    main 60e8d90, out of process, BENCHMARKS.md "review283": the box's image the same bits; a ball of scattering fog
    under a sky with no surface, and two such balls, build the same largest kernel, operation count and hash.)

    review315: on one thread (``one_thread``): the film is Mitsuba's default gaussian (a pixel sums the 4 samples
    of each of the 5 x 5 pixels around it) in ``ImageBlock.put``'s scatter-add, whose order on several threads is
    the order the threads took the kernel's blocks: under ``RCQ_TEST_THREADS=3`` the two images differed in 1 of 4
    runs. One thread, one order: the bits still show the path does not reach the switches."""
    from rcq.march import scatter
    from rcq.renderer import VolumeRenderer

    out = {}
    for on in (True, False):
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(VolumeRenderer, "SURFACE_MEDIA_SHADOWS", on)
            mp.setattr(scatter, "MEND_START", on)
            d = {"fog": {"type": "cube", "bsdf": {"type": "null"},
                         "interior": {"type": "homogeneous", "sigma_t": 0.6, "albedo": 0.5}}}
            out[on] = np.array(mi.render(_scene(d), spp=4, seed=2))
    assert np.array_equal(out[True], out[False]) and out[True].max() > 0.01


def test_shadow_rays_through_nested_media_follow_volpaths_rule():
    r"""A ball of thick fog (centre (0.1, 0, 0), radius 0.5, sigma_t 3) inside a ball of thin fog (centre 0, radius
    1.1, sigma_t 0.5), the inner naming the outer's medium as its ``exterior`` (the nesting the rest of rcq allows:
    review102's rule, the medium after a surface its interior entering and its exterior leaving): a floor's shadow
    rays toward the light cross the outer, the inner and the outer again. Twin: chords l_O and l_I of the two balls
    (the inner inside the outer), :math:`\tau = 0.5\,(l_O - l_I) + 3\,l_I`, within 2e-5. Before: T 1."""
    thin = {"type": "homogeneous", "sigma_t": 0.5, "albedo": 0.0}
    thick = {"type": "homogeneous", "sigma_t": 3.0, "albedo": 0.0}
    media = {"thin": {**thin, "id": "thin"},
             "outer": {"type": "sphere", "radius": 1.1, "bsdf": {"type": "null"},
                       "interior": {"type": "ref", "id": "thin"}},
             "inner": {"type": "sphere", "center": [0.1, 0.0, 0.0], "radius": 0.5, "bsdf": {"type": "null"},
                       "interior": thick, "exterior": {"type": "ref", "id": "thin"}}}
    scene = _scene(media, floor_y=-1.3)
    g = np.linspace(-1.4, 1.4, 8)
    X, Z = np.meshgrid(g, g + 0.05)
    P = np.stack([X.ravel(), np.full(X.size, -1.3), Z.ravel()], axis=1)
    x, w, t_max, T = _surface_shadows(scene, P, np.tile(LIGHT, (len(P), 1)))
    lo, li = _sphere_chord(x, w, t_max, np.zeros(3), 1.1), _sphere_chord(x, w, t_max, np.array([0.1, 0, 0]), 0.5)
    assert (li > 0.3).sum() >= 4 and (lo > li + 0.3).sum() >= 10
    err = np.abs(T - np.exp(-0.5 * (lo - li) - 3.0 * li))
    assert err.max() <= 2e-5, err.max()


def test_a_camera_inside_the_fog_and_a_floor_and_light_inside_it_too():
    r"""A room of fog: a ball of radius 6 (sigma_t 0.2) holds the camera (the sensor's ``medium`` names it), the floor
    and the point light; a ball of thick fog (radius 0.6, sigma_t 2, its exterior the room's medium) hangs in it.
    The shadow rays cross no boundary before the light but the thick ball's: the camera ray's walk from the sensor's
    medium (:func:`rcq.march.extent.medium_at`) starts them in the room's fog (and their first crossing, the hall's
    wall past the light, agrees: :data:`rcq.march.scatter.MEND_START`). Twin: :math:`\tau = 0.2\,(t_{max} - l_I)
    + 2\,l_I` (the room's chord is all of [0, t_max]), within 2e-5; with neither (the walk from -1, no mend) the
    rays that miss the thick ball are off by 1 - e^(-0.2 t_max), over 0.3."""
    import rcq.renderer as renderer
    from rcq.march import scatter

    room = {"type": "homogeneous", "sigma_t": 0.2, "albedo": 0.0, "id": "room"}
    media = {"room": room,
             "hall": {"type": "sphere", "radius": 6.0, "bsdf": {"type": "null"},
                      "interior": {"type": "ref", "id": "room"}},
             "ball": {"type": "sphere", "center": [0.0, 0.3, 0.0], "radius": 0.6, "bsdf": {"type": "null"},
                      "interior": {"type": "homogeneous", "sigma_t": 2.0, "albedo": 0.0},
                      "exterior": {"type": "ref", "id": "room"}}}
    d = {"type": "scene", "integrator": {"type": "raycast"},
         "sensor": {"type": "perspective", "fov": 55.0, "medium": {"type": "ref", "id": "room"},
                    "to_world": T4().look_at(origin=EYE.tolist(), target=[0, -0.5, 0], up=[0, 1, 0]),
                    "film": {"type": "hdrfilm", "width": 8, "height": 8}},
         "floor": {"type": "rectangle", "to_world": T4().translate([0, FLOOR_Y, 0]).rotate([1, 0, 0], -90).scale(4),
                   "bsdf": {"type": "diffuse", "reflectance": 0.5}},
         "light": {"type": "point", "position": LIGHT.tolist(), "intensity": 5.0}, **media}
    scene = mi.load_dict(d)
    g = np.linspace(-1.6, 1.6, 8)
    X, Z = np.meshgrid(g, g + 0.05)
    P = np.stack([X.ravel(), np.full(X.size, FLOOR_Y), Z.ravel()], axis=1)
    camera_medium = scene.sensors()[0].get_medium()
    x, w, t_max, T = _surface_shadows(scene, P, np.tile(LIGHT, (len(P), 1)), camera_medium)
    li = _sphere_chord(x, w, t_max, np.array([0.0, 0.3, 0.0]), 0.6)
    assert (li > 0.3).sum() >= 4 and (li == 0.0).sum() >= 20
    err = np.abs(T - np.exp(-0.2 * (t_max - li) - 2.0 * li))
    assert err.max() <= 2e-5, err.max()
    with pytest.MonkeyPatch.context() as mp:  # the camera's medium not known: every walk from -1, not mended
        mp.setattr(scatter, "MEND_START", False)
        walk = renderer.medium_at
        mp.setattr(renderer, "medium_at", lambda scene, table, o, d, t, a, start, ref=None:
                   walk(scene, table, o, d, t, a, -1, ref))
        x0, w0, t0, T0 = _surface_shadows(scene, P, np.tile(LIGHT, (len(P), 1)), camera_medium)
    miss = li == 0.0
    assert (np.abs(T0 - np.exp(-0.2 * t0))[miss] > 0.3).all()



def test_tf_modes_keep_review272s_light_unshadowed_by_the_volume(one_thread):
    """In a TF mode a floor under a ball is lit as review272 documents (the way VTK lights its geometry): its shadow
    rays are not attenuated by the volume (a TF's opacity is no extinction), so the walk of this review is not
    taken: the same bits with SURFACE_MEDIA_SHADOWS on and off, and no warning either way.

    review315: on one thread (``one_thread``): the film is Mitsuba's default gaussian (a pixel sums the 2 samples
    of each of the 5 x 5 pixels around it) in ``ImageBlock.put``'s scatter-add, whose order on several threads is
    the order the threads took the kernel's blocks: under ``RCQ_TEST_THREADS=3`` the two images differed in 1 of 4
    runs. One thread, one order: the bits still show the path does not reach the switches."""
    from rcq.renderer import VolumeRenderer

    out = []
    for on in (True, False):
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(VolumeRenderer, "SURFACE_MEDIA_SHADOWS", on)
            scene = _scene({"ball": _ball(np.zeros(3), 1.0, SIGMA)},
                           integrator={"type": "raycast", "tf": "linear", "tf_points": "0 0 0 0 0; 3 1 0.6 0.2 0.9"})
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                out.append(np.array(mi.render(scene, spp=2, seed=4)))
            assert not [m for m in caught if "not attenuated by a medium" in str(m.message)]
    assert np.array_equal(out[0], out[1]) and out[0].max() > 0.01
