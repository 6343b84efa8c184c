r"""A user's review (sixth): one's own Mitsuba scenes, scans and command lines.

Each test reproduces a bug found by bringing scenes written the way other Mitsuba users write them
(the medium in a sphere, a cube that is not the grid's box, odd films and cameras), one's own scans and
the CLI on them; its docstring says what the user did and what went wrong before the fix.
"""

from __future__ import annotations

import os

import mitsuba as mi
import numpy as np
import pytest
from mitsuba import ScalarTransform4f as T

from tests.conftest import no_figures

SIGMA, SCALE, RADIUS = 0.8, 1.5, 0.9


def _sphere_scene(integrator: str, grid_to_world=None):
    """A constant 2x2x2 grid (every value SIGMA, so the trilinear lookup is SIGMA everywhere, beyond the
    box too: clamped) in a sphere of radius RADIUS at the origin, under a unit sky, grid box [-1, 1]^3
    (or ``grid_to_world``)."""
    to_world = grid_to_world if grid_to_world is not None else T().translate(-1).scale(2)
    return mi.load_dict({
        "type": "scene", "integrator": {"type": integrator},
        "sensor": {"type": "perspective", "film": {"type": "hdrfilm", "width": 4, "height": 4},
                   "to_world": T().look_at(origin=[0, 0, 4], target=[0, 0, 0], up=[0, 1, 0])},
        "sky": {"type": "constant", "radiance": {"type": "rgb", "value": 1.0}},
        "ball": {"type": "sphere", "radius": RADIUS, "bsdf": {"type": "null"},
                 "interior": {"type": "heterogeneous", "albedo": 0.0, "scale": SCALE, "sigma_t": {
                     "type": "gridvolume", "to_world": to_world,
                     "data": mi.TensorXf(np.full((2, 2, 2, 1), SIGMA, np.float32))}}}})


def _sample(scene, o, d, medium=None):
    """The integrator's radiance for the rays o + t d (N, 3) as Mitsuba's render calls it."""
    integrator = scene.integrator()
    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(0, len(o))
    ray = mi.Ray3f(mi.Point3f(*[mi.Float(o[:, k].astype(np.float32)) for k in range(3)]),
                   mi.Vector3f(*[mi.Float(d[:, k].astype(np.float32)) for k in range(3)]))
    L, _, _ = integrator.sample(scene, sampler, ray, medium, True)
    return np.array(mi.Color3f(L), dtype=np.float64).T


def test_rcq_exact_integrates_inside_the_sphere_not_over_the_grids_box():
    """The user put the medium in a ``sphere`` (as Mitsuba's volume tutorials do) and ran ``rcq compare``
    on it: the "reference (raycast f=64) against exact float64" line said RMSE 0.215, because
    ``rcq_exact`` integrated over the grid's whole box [-1, 1]^3 whatever the shape (on a random grid in a
    sphere, a rotated cube or a cube larger than the grid: 0.08 to 0.10 mean off volpath, raycast 0.005).
    Now it integrates over the medium's pieces as volpath has them (inside the shape, the camera inside
    when the sensor's medium is this one). Analytic: the grid is constant, so a ray at distance b from the
    centre crosses the chord 2 sqrt(R^2 - b^2), T = exp(-scale sigma chord); from the centre, the radius R.
    Rays through the box but outside the sphere see the sky (T = 1). Before: a ray at b = 0 gave
    exp(-1.5 * 0.8 * 2) (the box's 2, not the chord's 1.8) and b = 0.95 gave 0.09 instead of 1."""
    scene = _sphere_scene("rcq_exact")
    b = np.array([0.0, 0.3, 0.6, 0.85, 0.95, 1.2])
    o = np.stack([b, np.zeros_like(b), np.full_like(b, 5.0)], axis=1)
    d = np.tile([0.0, 0.0, -1.0], (len(b), 1))
    chord = 2 * np.sqrt(np.maximum(RADIUS**2 - b**2, 0.0))
    expected = np.exp(-SCALE * SIGMA * chord)
    got = _sample(scene, o, d)
    assert np.abs(got - got[:, :1]).max() == 0.0
    # Mitsuba's ray offsets at each interface (about 9e-5 (1 + |p|) along the normal, more along a grazing
    # ray; rcq.analysis.offsets) shorten the chord by up to 4e-4 here: chords within 1e-3
    assert np.abs(np.log(got[:, 0]) / (-SCALE * SIGMA) - chord).max() < 1e-3, (got[:, 0], expected)
    # the camera inside the ball (the sensor's medium is the ball's): every ray crosses R
    medium = scene.shapes()[0].interior_medium()
    dirs = np.random.default_rng(2).normal(size=(16, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    inside = _sample(scene, np.zeros((16, 3)), dirs, medium=medium)
    assert np.abs(np.log(inside) / (-SCALE * SIGMA) - RADIUS).max() < 1e-3
    # and raycast, checked the same way, agrees with it (the same pieces; a constant's quadrature is exact)
    assert np.abs(_sample(_sphere_scene("raycast"), o, d) - got).max() < 1e-5


def _levels():
    """A scan's few-level segmentation (0 outside, then 1, 2, 3 towards the centre), 20 x 24 x 10."""
    x, y, z = np.mgrid[-1:1:20j, -1:1:24j, -1:1:10j]
    return np.clip(np.round((0.8 - (x * x + y * y + z * z)) * 4), 0, 3)


def test_a_data_relative_preset_does_not_depend_on_the_datas_units():
    """The user rendered a few-level map in SI units (values k * 1e-9, as an ADC map in m^2/s is stored)
    with the default data-relative preset (``mr-generic``, percentiles of the voxels above the minimum):
    the whole grid's box came out opaque (24^2 render, opacity 0.27 against 0.067 for the same map in
    units of 1, 1e3 ... 1e15; 1e-6 gave 0.031). Percentiles that tie (few levels) are nudged apart by
    1e-6 of the data's span, but the span was floored at 1: at 1e-9 the nudges pushed the opacity ramp
    below the background's 0, where every voxel took opacity. Now the nudges scale with the data (the
    foreground's range, a mask's step, 1 only for a constant volume): the resolved TF of the map times s
    is s times that of the map (to float32 rounding), for s from 1e-9 to 1e9, and stays within the data."""
    from rcq.scan import presets

    base = _levels()
    ref, _ = presets.resolve(presets.load("mr-generic"), base.astype(np.float32))
    for s in (1e-9, 1e-6, 1e-3, 1e3, 1e9):
        tf, _ = presets.resolve(presets.load("mr-generic"), (base * s).astype(np.float32))
        assert tf.points[:, 0].min() >= 0.0, s  # the background (0) takes no opacity
        np.testing.assert_allclose(tf.points[:, 0] / s, ref.points[:, 0], rtol=1e-6, err_msg=str(s))
        np.testing.assert_allclose(tf.points[:, 1:], ref.points[:, 1:], atol=1e-6)


def _blob_scene(s: float, integrator: dict):
    """A smooth blob (values s * exp(-4 r^2), 12^3 in [-1, 1]^3) under a directional light, raycast
    ``integrator`` options; orthographic camera, 12^2 pixels, pixel centres only (box filter, spp 1 at
    the same seed)."""
    x, y, z = np.mgrid[-1:1:12j, -1:1:12j, -1:1:12j]
    data = (s * np.exp(-4 * (x * x + 1.3 * y * y + 0.7 * z * z))).astype(np.float32)[..., None]
    return mi.load_dict({
        "type": "scene", "integrator": {"type": "raycast", "termination": 0.0, **integrator},
        "sensor": {"type": "orthographic", "film": {"type": "hdrfilm", "width": 12, "height": 12,
                                                     "rfilter": {"type": "box"}},
                   "to_world": T().look_at(origin=[1, 2, 4], target=[0, 0, 0], up=[0, 1, 0]).scale(1.2)},
        "sun": {"type": "directional", "direction": [-1, -1, -0.5], "irradiance": {"type": "rgb", "value": 1.0}},
        "cube": {"type": "cube", "bsdf": {"type": "null"},
                 "interior": {"type": "heterogeneous", "albedo": 0.0, "sigma_t": {
                     "type": "gridvolume", "to_world": T().translate(-1).scale(2), "data": mi.TensorXf(data)}}}})


def test_phong_and_levoy_see_the_same_gradients_in_any_units():
    """The user shaded a simulation's density in SI units (values about 1e25, an electron density in
    m^-3) with ``shading="phong"`` and a TF whose points are in those units: the image was ambient light
    alone (the same data in units of 1: lit), because the normal g / sqrt(|g|^2) squared gradients of
    1e25 per mm, which overflow float32 (and data of 1e-25 underflow to no normal); Levoy's TF took
    |g| = inf and gave its opacity to every voxel. Now the gradient is scaled by its largest component
    first: the images of the data times s (with TF values times s) are those of the data, for s = 1e-25
    and 1e25 (to 1e-4 relative: float32 rounds the scaled values differently), Phong and Levoy alike."""
    pts = [(0.05, 0, 0, 0, 0), (0.4, 0.9, 0.6, 0.3, 0.3), (1.0, 1, 1, 1, 0.8)]

    def image(s, kind):
        if kind == "phong":
            opts = {"tf": "linear", "shading": "phong",
                    "tf_points": "; ".join(" ".join(f"{v * s if i == 0 else v:.9g}" for i, v in enumerate(p))
                                           for p in pts)}
        else:
            opts = {"tf": "levoy", "tf_iso": 0.5 * s, "tf_radius": 1.5, "tf_alpha": 0.6}
        return np.array(mi.render(_blob_scene(s, opts), spp=1, seed=0), dtype=np.float64)

    for kind in ("phong", "levoy"):
        ref = image(1.0, kind)
        assert ref.max() > 0.2, kind
        for s in (1e-25, 1e25):
            got = image(s, kind)
            assert np.abs(got - ref).max() < 1e-4 * ref.max(), (kind, s, np.abs(got - ref).max())


def test_a_sweep_into_a_folder_holding_the_users_results_csv_is_refused(tmp_path, capsys):
    """The user ran ``rcq sweep`` into a folder of their own that held a ``results.csv`` (their own
    table) and notes: the sweep claimed the folder and wrote its own ``results.csv`` over the user's
    (only a folder with ``.exr`` or ``.json`` files counted as someone's). Now a folder without a sweep's
    manifest that holds a file the sweep would write whatever its parameters (``results.csv``,
    ``contact_sheet.png``, ``reference.png``) is refused before anything is written; the user's files
    stay, and ``--fresh`` is what replaces it. A folder with other files (notes) is still used."""
    import rcq.scenes
    from rcq.cli import main

    scene = rcq.scenes.path("iso.xml")
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "results.csv").write_text("my,own\n1,2\n", encoding="utf-8")
    (mine / "notes.txt").write_text("keep", encoding="utf-8")
    args = ["sweep", scene, "--param", "samples_per_voxel=1,2", "-D", "res=8", "-q", "-o", str(mine)]
    assert main(args) == 2
    assert "sweep: " in capsys.readouterr().err
    assert (mine / "results.csv").read_text(encoding="utf-8") == "my,own\n1,2\n"
    assert sorted(p.name for p in mine.iterdir()) == ["notes.txt", "results.csv"]
    notes = tmp_path / "notes"
    notes.mkdir()
    (notes / "notes.txt").write_text("keep", encoding="utf-8")
    assert main(args[:-1] + [str(notes)]) == 0
    assert (notes / "notes.txt").read_text(encoding="utf-8") == "keep" and (notes / "results.csv").is_file()


def test_render_with_one_thread_loads_a_scene_with_an_envmap(tmp_path):
    """The user rendered their scene lit by an ``envmap`` (an EXR sky) with ``rcq render scene.xml -t 1``
    (one render thread, as Mitsuba's ``-t 1``): rcq hung for ever at 0 % CPU while Mitsuba loaded the
    EXR (its OpenEXR thread pool with one thread waits on itself; a Dask worker given cores/N = 1
    threads did the same). Now scenes load with at least 2 threads and render with the count given.
    Run in a subprocess with a timeout (before the fix: TimeoutExpired)."""
    import subprocess
    import sys

    import rcq.scenes
    from rcq.io.images import write_exr

    write_exr(str(tmp_path / "sky.exr"), np.random.default_rng(3).uniform(0.2, 2, (8, 16, 3)).astype(np.float32))
    with open(rcq.scenes.path("absorb.xml"), encoding="utf-8") as fh:
        text = fh.read()
    sky = '<emitter type="envmap"><string name="filename" value="sky.exr"/></emitter>'
    start = text.index('<emitter type="constant">')
    text = text[:start] + sky + text[text.index("</emitter>", start) + len("</emitter>"):]
    data = os.path.join(os.path.dirname(rcq.scenes.path("absorb.xml")), "data", "absorb.vol")
    (tmp_path / "scene.xml").write_text(text.replace("data/absorb.vol", data), encoding="utf-8")
    # the thread count during the render (cli.main restores the caller's after the command)
    code = ("import sys, drjit as dr, rcq.io.scene as s; r = s.render; "
            "s.render = lambda *a, **k: (print('threads', dr.thread_count()), r(*a, **k))[1]; "
            "from rcq.cli import main; sys.exit(main(sys.argv[1:]))")
    proc = subprocess.run([sys.executable, "-c", code, "render", str(tmp_path / "scene.xml"), "-t", "1",
                           "-D", "res=8", "-o", str(tmp_path / "out.exr")],
                          capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "threads 1" in proc.stdout  # the render kept the one thread asked for
    assert (tmp_path / "out.exr").is_file()


def _homogeneous_ball(sigma_t):
    return mi.load_dict({
        "type": "scene", "integrator": {"type": "raycast"},
        "sensor": {"type": "perspective", "film": {"type": "hdrfilm", "width": 6, "height": 6},
                   "to_world": T().look_at(origin=[0, 0, 4], target=[0, 0, 0], up=[0, 1, 0])},
        "sky": {"type": "constant", "radiance": {"type": "rgb", "value": 1.0}},
        "ball": {"type": "sphere", "radius": RADIUS, "bsdf": {"type": "null"},
                 "interior": {"type": "homogeneous", "albedo": 0.0, "scale": SCALE, "sigma_t": sigma_t}}})


def test_a_homogeneous_medium_with_an_rgb_sigma_t_renders_or_is_refused_by_name(tmp_path, capsys, one_thread,
                                                                                 monkeypatch):
    """The user wrote the homogeneous medium as Mitsuba's examples often do, ``<rgb name="sigma_t"
    value="0.8"/>`` (and a ``scale``): ``rcq render`` said ``rcq: error: float() argument must be a string
    or a real number, not 'Float'`` (the renderer keyed a one-value sigma_t by ``float(t[0])``, which an
    rgb's first channel is not). Now a grey rgb is its one value (the image of ``sigma_t=0.8``, bit for
    bit), and one whose channels differ is refused naming 'sigma_t' and why, as a spectral extinction."""
    # review266: physical mode renders a coloured sigma_t one march per channel; its refusal, checked here,
    # is the code with that switch off
    monkeypatch.setattr("rcq.renderer.BY_CHANNEL", False)
    from rcq.cli import main

    grey = np.array(mi.render(_homogeneous_ball({"type": "rgb", "value": [0.8, 0.8, 0.8]}), spp=4, seed=1))
    plain = np.array(mi.render(_homogeneous_ball(0.8), spp=4, seed=1))
    assert np.array_equal(grey, plain) and plain.min() < 0.9
    scene = tmp_path / "ball.xml"
    scene.write_text(
        '<scene version="3.0.0"><integrator type="raycast"/>'
        '<sensor type="perspective"><transform name="to_world"><lookat origin="0,0,4" target="0,0,0" up="0,1,0"/>'
        '</transform><film type="hdrfilm"><integer name="width" value="4"/><integer name="height" value="4"/>'
        '</film></sensor><emitter type="constant"/><shape type="sphere"><bsdf type="null"/>'
        '<medium type="homogeneous" name="interior"><float name="albedo" value="0"/>'
        '<rgb name="sigma_t" value="0.8, 0.5, 0.2"/></medium></shape></scene>', encoding="utf-8")
    assert main(["render", str(scene), "-o", str(tmp_path / "x.exr"), "-q"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("rcq: error: a homogeneous medium needs one finite 'sigma_t' value"), err
    assert not (tmp_path / "x.exr").exists()


def test_a_scan_that_is_not_one_real_channel_is_refused_by_name(tmp_path, capsys):
    """The user rendered their own arrays with ``rcq render``: a complex MR image saved with NumPy
    (``.npy``, or raw with ``--dtype complex64``) rendered without a word (its imaginary part dropped by
    the float32 cast); a Mitsuba ``.vol`` of 3 channels rendered its first channel silently (a scene's
    multi-channel sigma_t is refused); an empty array said ``rcq: error: zero-size array to reduction
    operation minimum which has no identity``, and an object array NumPy's own message, neither naming the
    file. Now each is refused naming the scan and what rcq renders (one real channel), exit 2, nothing
    written; a boolean mask still renders."""
    import struct

    from rcq.cli import main

    ball = np.fromfunction(lambda x, y, z: (x - 3) ** 2 + (y - 3) ** 2 + (z - 3) ** 2 < 6, (7, 7, 7))
    np.save(tmp_path / "complex.npy", ball.astype(np.complex64) * (1 + 2j))
    np.save(tmp_path / "empty.npy", np.ones((4, 4, 0), np.float32))
    np.save(tmp_path / "objects.npy", np.array([[[1]]], dtype=object), allow_pickle=True)
    np.save(tmp_path / "mask.npy", ball)
    (ball.astype(np.complex64)).tofile(tmp_path / "complex.raw")
    with open(tmp_path / "rgb.vol", "wb") as fh:  # Mitsuba's .vol: VOL, version 3, float32, X Y Z C, bbox
        fh.write(b"VOL" + bytes([3]) + struct.pack("<i", 1) + struct.pack("<4i", 7, 7, 7, 3)
                 + struct.pack("<6f", 0, 0, 0, 1, 1, 1)
                 + (np.ones((7, 7, 7, 3)) * [1, 0.5, 1]).astype(np.float32).tobytes())  # channels differ
    cases = {"complex.npy": "holds complex values", "empty.npy": "holds no voxels",
             "objects.npy": "could not be read as a NumPy array", "rgb.vol": "a volume file of 3 channels",
             "complex.raw": "holds complex values"}
    for name, says in cases.items():
        extra = ["--shape", "7,7,7", "--dtype", "complex64"] if name.endswith(".raw") else []
        out = tmp_path / f"{name}.png"
        assert main(["render", str(tmp_path / name), "-o", str(out), "--res", "8", "-q", *extra]) == 2, name
        err = capsys.readouterr().err
        assert err.startswith(f"rcq: error: scan '{tmp_path / name}'") and says in err, err
        assert not out.exists()
    assert main(["render", str(tmp_path / "mask.npy"), "-o", str(tmp_path / "mask.png"), "--res", "8", "-q"]) == 0


def test_compare_on_two_volumes_gets_its_exact_reference(tmp_path):
    """The user ran ``rcq compare`` on their scene of two absorbing volumes (two spheres, each with its
    own medium; raycast renders several volumes): after all the agreement and speed renders it failed
    with ``rcq: error: the scene has 2 media ('', ''); this reader takes exactly one``, writing no
    compare.json, because ``rcq_exact`` read one medium only. Now rcq_exact walks the media by volpath's
    rule and integrates each piece on its own grid. Analytic: two constant grids (sigma 0.8 and 2.0,
    scale 1.5) in spheres of radius 0.9 at x = 0 and 0.3 at x = 1.5; a ray along z at height b crosses
    the chords 2 sqrt(r^2 - (x - x_c)^2 - b^2) of each; and the scene file's exact render is raycast's at
    f = 64 (compare's reference step)."""

    def ball(centre, radius, sigma):
        return {"type": "sphere", "center": centre, "radius": radius, "bsdf": {"type": "null"},
                "interior": {"type": "heterogeneous", "albedo": 0.0, "scale": SCALE, "sigma_t": {
                    "type": "gridvolume", "to_world": T().translate([c - radius for c in centre]).scale(2 * radius),
                    "data": mi.TensorXf(np.full((2, 2, 2, 1), sigma, np.float32))}}}

    scene = mi.load_dict({
        "type": "scene", "integrator": {"type": "rcq_exact"},
        "sensor": {"type": "perspective", "film": {"type": "hdrfilm", "width": 4, "height": 4},
                   "to_world": T().look_at(origin=[0.7, 0, 5], target=[0.7, 0, 0], up=[0, 1, 0])},
        "sky": {"type": "constant", "radiance": {"type": "rgb", "value": 1.0}},
        "big": ball([0.0, 0.0, 0.0], RADIUS, SIGMA), "small": ball([1.5, 0.0, 0.0], 0.3, 2.0)})
    x = np.array([0.0, 0.5, 1.4, 1.5, 1.6, 1.05])
    b = np.array([0.0, 0.2, 0.1, 0.0, 0.2, 0.0])
    o = np.stack([x, b, np.full_like(x, 5.0)], axis=1)
    d = np.tile([0.0, 0.0, -1.0], (len(x), 1))

    def chord(xc, r):
        return 2 * np.sqrt(np.maximum(r**2 - (x - xc) ** 2 - b**2, 0.0))

    tau = SCALE * (SIGMA * chord(0.0, RADIUS) + 2.0 * chord(1.5, 0.3))
    got = _sample(scene, o, d)[:, 0]
    assert np.abs(-np.log(got) - tau).max() < 2e-3 * SCALE * 2.0, (got, np.exp(-tau))  # the offsets, as above
    assert got[3] < 0.3 and got[0] < 0.2 and got[5] > 0.9  # both media seen, the gap between them clear
    from rcq.io.volfile import write_vol

    write_vol(str(tmp_path / "g.vol"), np.random.default_rng(4).uniform(0.2, 1, (5, 6, 7)).astype(np.float32))

    def xml_ball(centre, radius):
        lo = ", ".join(f"{c - radius:g}" for c in centre)
        return (f'<shape type="sphere"><point name="center" value="{", ".join(map(str, centre))}"/>'
                f'<float name="radius" value="{radius}"/><bsdf type="null"/><medium type="heterogeneous" '
                'name="interior"><float name="albedo" value="0"/><float name="scale" value="3"/>'
                '<volume type="gridvolume" name="sigma_t"><string name="filename" value="g.vol"/>'
                f'<transform name="to_world"><scale value="{2 * radius}"/><translate value="{lo}"/></transform>'
                '</volume></medium></shape>')

    (tmp_path / "two.xml").write_text(
        '<scene version="3.0.0"><default name="res" value="8"/><integrator type="raycast"/>'
        '<sensor type="perspective"><transform name="to_world"><lookat origin="0.7, 0.3, 4" target="0.7, 0, 0" '
        'up="0, 1, 0"/></transform><film type="hdrfilm"><integer name="width" value="$res"/>'
        '<integer name="height" value="$res"/></film></sensor><emitter type="constant"/>'
        + xml_ball([0, 0, 0], RADIUS) + xml_ball([1.5, 0, 0], 0.3) + "</scene>", encoding="utf-8")
    # (session 37: the scene file's renders compare's reference step makes, raycast at f = 64 against rcq_exact,
    # here without the rest of run_compare, 6.0 s cold; compare recording reference_vs_exact is
    # tests/test_review24.py::test_compare_checks_the_scenes_own_raycast_options's; with rcq_exact reading one
    # medium this raised as before)
    from rcq.io.images import colour

    scene = mi.load_file(str(tmp_path / "two.xml"))
    ref = colour(np.array(mi.render(scene, integrator=mi.load_dict({"type": "raycast", "samples_per_voxel": 64.0}),
                                    spp=4, seed=0), np.float64))
    exact = colour(np.array(mi.render(scene, integrator=mi.load_dict({"type": "rcq_exact"}), spp=4, seed=0),
                            np.float64))
    assert ref.shape == exact.shape == (8, 8, 3) and exact.min() < 0.9  # (a medium in view)
    assert np.sqrt(np.mean((ref - exact) ** 2)) < 1e-4  # raycast at f = 64 against the exact integral


# slow tier (session 34): the default run keeps compare's finish without the exact reference in
# tests/test_review6.py::test_compare_on_a_nearest_or_repeating_grid_finishes_without_the_exact_reference[nearest]
# (the same branch of run_compare: a grid whose filter is not trilinear or whose wrap is not clamp; the wrap's half
# of that test, [repeat], is in the slow tier alone)
@pytest.mark.parametrize("prop", ['<string name="filter_type" value="nearest"/>',
                                  pytest.param('<string name="wrap_mode" value="repeat"/>', marks=pytest.mark.slow)],
                         ids=["nearest", "repeat"])
def test_compare_on_a_nearest_or_repeating_grid_finishes_without_the_exact_reference(tmp_path, prop, monkeypatch):
    """The user ran ``rcq compare`` on their scene whose gridvolume has ``filter_type="nearest"`` (or
    ``wrap_mode="repeat"``), both of which raycast renders as volpath does: after the agreement check
    (PASS) and the speed sweep it failed with ``rcq: error: rcq_exact integrates a clamped trilinear
    gridvolume ...``, leaving only t_image.png. Now compare says the exact reference is not made and why,
    and writes its results (the agreement with volpath, the rows) as for any scene."""
    no_figures(monkeypatch)  # (session 37) figures laid out, written empty: this test reads none
    from rcq.analysis.compare import run_compare
    from rcq.io.volfile import write_vol

    write_vol(str(tmp_path / "g.vol"), np.random.default_rng(5).uniform(0.2, 1, (4, 5, 6)).astype(np.float32))
    if True:  # (session 34: one grid a parametrisation)
        (tmp_path / "s.xml").write_text(
            '<scene version="3.0.0"><integrator type="raycast"/><sensor type="perspective">'
            '<transform name="to_world"><lookat origin="0.5, 1, 3.5" target="0, 0, 0" up="0, 1, 0"/></transform>'
            '<film type="hdrfilm"><integer name="width" value="8"/><integer name="height" value="8"/></film>'
            '</sensor><emitter type="constant"/><shape type="sphere"><bsdf type="null"/>'
            '<medium type="heterogeneous" name="interior"><float name="albedo" value="0"/>'
            '<float name="scale" value="2"/><volume type="gridvolume" name="sigma_t">'
            f'<string name="filename" value="g.vol"/>{prop}<transform name="to_world"><scale value="1.4"/>'
            '<translate value="-0.7, -0.7, -0.7"/></transform></volume></medium></shape></scene>',
            encoding="utf-8")
        lines = []
        out = tmp_path / prop.split('"')[1]
        result = run_compare(str(tmp_path / "s.xml"), str(out), res=8, quick=True, progress=lines.append)
        assert result["reference_vs_exact"] is None and result["agreement"]["passed"], prop
        assert any("exact float64: not made" in line for line in lines)
        assert (out / "compare.json").is_file() and (out / "compare.csv").is_file()


def test_fit_takes_targets_of_the_films_crop_window(tmp_path, capsys):
    """The user's scene renders a crop window of its film (``crop_width``/``crop_height``, as Mitsuba's
    hdrfilm allows): ``rcq render`` wrote the 9x7 crop as the target, and ``rcq fit`` on the same scene
    refused it, ``fit: target.exr is 9x7 pixels but the film is 16x16`` (the film's whole size), though
    ``mi.render`` returns the crop and the fit compares it. Now the target must be the size of the image
    the sensor renders (its crop window), and the refusal of a wrong size names the crop."""
    import rcq.scenes
    from rcq.cli import main

    demo = rcq.scenes.path("demo.xml")
    with open(demo, encoding="utf-8") as fh:
        text = fh.read()
    text = text.replace('<integer name="height" value="$res"/>', '<integer name="height" value="$res"/>'
                        '<integer name="crop_offset_x" value="2"/><integer name="crop_offset_y" value="3"/>'
                        '<integer name="crop_width" value="9"/><integer name="crop_height" value="7"/>')
    text = text.replace("data/demo.vol", os.path.join(os.path.dirname(demo), "data", "demo.vol"))
    assert "crop_width" in text
    scene = tmp_path / "crop.xml"
    scene.write_text(text, encoding="utf-8")
    target = tmp_path / "target.exr"
    assert main(["render", str(scene), "-D", "res=16", "-o", str(target), "-q"]) == 0
    assert main(["fit", str(scene), str(target), "-D", "res=16", "-o", str(tmp_path / "fit"), "--iterations", "1",
                 "-q"]) == 0, capsys.readouterr().err
    assert (tmp_path / "fit" / "tf.json").is_file()
    from rcq.io.images import write_exr

    write_exr(str(tmp_path / "whole.exr"), np.full((16, 16, 3), 0.5, np.float32))  # the whole film: not rendered
    assert main(["fit", str(scene), str(tmp_path / "whole.exr"), "-D", "res=16", "-o", str(tmp_path / "fit2"),
                 "-q"]) == 2
    assert "is 16x16 pixels but the film (its crop window) is 9x7" in capsys.readouterr().err


def test_an_output_under_a_file_is_named_as_such(tmp_path, capsys):
    """The user gave ``-o results/x.exr`` (and ``rcq sweep -o results``) where ``results`` was a file of
    theirs: rcq said ``rcq: error: File exists: '.../results'``, the operating system's words for making a
    folder, which reads as if rcq refused to overwrite something. Now the line says that the output
    folder cannot be made because a file is in the way, and to give -o another path; the file stays."""
    import rcq.scenes
    from rcq.cli import main

    blocker = tmp_path / "results"
    blocker.write_text("mine", encoding="utf-8")
    iso = rcq.scenes.path("iso.xml")
    for args in (["render", iso, "-D", "res=8", "-o", str(blocker / "x.exr")],
                 ["render", iso, "-D", "res=8", "-o", str(blocker / "deeper" / "x.exr")],
                 ["sweep", iso, "--param", "samples_per_voxel=1", "-D", "res=8", "-o", str(blocker)]):
        assert main([*args, "-q"]) == 2
        err = capsys.readouterr().err
        assert "rcq: error: cannot make the output folder" in err and "give -o another path" in err, err
    assert blocker.read_text(encoding="utf-8") == "mine"


def test_a_resumed_sweep_sees_a_change_in_the_data_of_an_included_file(tmp_path):
    """The user kept the volume's shape in ``part.xml`` (``<include filename="part.xml"/>`` in the main
    scene, as Mitsuba scenes are often split), swept it, replaced the grid that ``part.xml`` names, and
    ran the sweep again: it said "done before, kept" and kept the images of the old data, because the
    record of what made a render held the included file's bytes but not the files *it* names. Now the
    files an included XML names are followed (resolved as Mitsuba does) and the stored image is rendered
    again, saying which file changed; unchanged, it is kept."""
    import rcq.scenes
    from rcq.analysis.sweep import run_sweep
    from rcq.io.volfile import write_vol

    with open(rcq.scenes.path("absorb.xml"), encoding="utf-8") as fh:
        text = fh.read()
    start, end = text.index("<shape"), text.index("</shape>") + len("</shape>")
    (tmp_path / "part.xml").write_text('<scene version="3.0.0">' + text[start:end].replace("data/absorb.vol", "g.vol")
                                       + "</scene>", encoding="utf-8")
    (tmp_path / "main.xml").write_text(text[:start] + '<include filename="part.xml"/>' + text[end:],
                                       encoding="utf-8")
    rng = np.random.default_rng(6)
    write_vol(str(tmp_path / "g.vol"), rng.uniform(0.1, 1, (4, 5, 6)).astype(np.float32))
    lines = []

    def sweep():
        lines.clear()
        run_sweep(str(tmp_path / "main.xml"), [("samples_per_voxel", ["1"])], str(tmp_path / "out"),
                  defines={"res": "8"}, progress=lines.append)
        return np.array(mi.Bitmap(str(tmp_path / "out" / "samples_per_voxel-1.exr")))

    first = sweep()
    assert np.array_equal(sweep(), first) and any("done before, kept" in line for line in lines)
    write_vol(str(tmp_path / "g.vol"), rng.uniform(2, 3, (4, 5, 6)).astype(np.float32))  # much denser
    again = sweep()
    assert any("re-rendered" in line and "g.vol" in line for line in lines), lines
    assert again[..., :3].mean() < first[..., :3].mean() - 0.02  # the new, denser data (scale 6: both dark)


def test_a_define_used_only_in_an_included_file_is_accepted(tmp_path, capsys):
    """The user's ``part.xml`` (included by the main scene) writes the medium's scale as ``$density``, and
    they rendered ``rcq render main.xml -D density=2``, which Mitsuba's ``load_file`` accepts: rcq refused
    it, ``scene 'main.xml' has no default 'density' (Mitsuba: found unused parameters)``, having looked for
    ``$density`` in the main file only. Now included files count; a name used nowhere is still refused."""
    import rcq.scenes
    from rcq.cli import main

    with open(rcq.scenes.path("absorb.xml"), encoding="utf-8") as fh:
        text = fh.read()
    start, end = text.index("<shape"), text.index("</shape>") + len("</shape>")
    data = os.path.join(os.path.dirname(rcq.scenes.path("absorb.xml")), "data", "absorb.vol")
    part = text[start:end].replace("data/absorb.vol", data).replace('value="$scale"', 'value="$density"')
    (tmp_path / "part.xml").write_text('<scene version="3.0.0">' + part + "</scene>", encoding="utf-8")
    (tmp_path / "main.xml").write_text(text[:start] + '<include filename="part.xml"/>' + text[end:],
                                       encoding="utf-8")
    out = tmp_path / "x.exr"
    assert main(["render", str(tmp_path / "main.xml"), "-D", "density=2", "-D", "res=8", "-o", str(out), "-q"]) == 0, \
        capsys.readouterr().err
    assert out.is_file()
    assert main(["render", str(tmp_path / "main.xml"), "-D", "densty=2", "-o", str(out), "-q"]) == 2
    assert "has no default 'densty'" in capsys.readouterr().err


def test_the_grid_of_an_included_file_is_checked_before_loading(tmp_path, capsys):
    """The user's included ``part.xml`` names a ``.vol`` whose copy was cut short: the main scene's own
    grids are checked before Mitsuba reads them (header against size, memory), but an included file's
    were not, and Mitsuba's reader said ``"part.vol": read 0 out of 4 bytes`` (a header claiming a huge
    grid would be allocated first). Now an included file's grids are checked as the scene's are."""
    import struct

    from rcq.cli import main

    with open(tmp_path / "g.vol", "wb") as fh:  # says 40^3, holds 10 values
        fh.write(b"VOL" + bytes([3]) + struct.pack("<i", 1) + struct.pack("<4i", 40, 40, 40, 1)
                 + struct.pack("<6f", 0, 0, 0, 1, 1, 1) + np.ones(10, np.float32).tobytes())
    (tmp_path / "part.xml").write_text(
        '<scene version="3.0.0"><shape type="cube"><bsdf type="null"/><medium type="heterogeneous" '
        'name="interior"><float name="albedo" value="0"/><volume type="gridvolume" name="sigma_t">'
        '<string name="filename" value="g.vol"/></volume></medium></shape></scene>', encoding="utf-8")
    (tmp_path / "main.xml").write_text(
        '<scene version="3.0.0"><integrator type="raycast"/><sensor type="perspective"><transform '
        'name="to_world"><lookat origin="0.5, 0.5, 3" target="0.5, 0.5, 0.5" up="0, 1, 0"/></transform>'
        '<film type="hdrfilm"><integer name="width" value="4"/><integer name="height" value="4"/></film></sensor>'
        '<emitter type="constant"/><include filename="part.xml"/></scene>', encoding="utf-8")
    assert main(["render", str(tmp_path / "main.xml"), "-o", str(tmp_path / "x.exr"), "-q"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"rcq: error: volume file '{tmp_path / 'g.vol'}': header says 40x40x40x1"), err


def test_raycast_options_reach_a_scans_render(tmp_path, capsys):
    """The user rendered their CT scan with ``rcq render ct.nii.gz --raycast order=pre`` (and
    ``data_format=uint8``, ``samples_per_voxel=3``): the images were bit for bit the default ones, and even
    ``--raycast nosuch=1`` rendered without a word; ``-D f=2`` was dropped as silently. The scan path never
    read ``--raycast`` (nor ``-D``). Now the options reach the scan's integrator (validated as for an XML
    scene: an unknown one is refused naming it) and ``-D`` on a scan is refused, saying what to use."""
    import nibabel as nib

    from rcq.cli import main

    x, y, z = np.mgrid[-1:1:20j, -1:1:20j, -1:1:20j]
    ct = (-1000 + 2600 * np.exp(-3 * (x * x + 1.2 * y * y + 0.8 * z * z))).astype(np.int16)
    scan = str(tmp_path / "ct.nii.gz")
    nib.save(nib.Nifti1Image(ct, np.diag([0.8, 0.8, 1.2, 1.0])), scan)

    def image(*extra):
        out = tmp_path / f"img{len(list(tmp_path.iterdir()))}.exr"
        assert main(["render", scan, "-o", str(out), "--res", "16", "-q", *extra]) == 0, capsys.readouterr().err
        return np.array(mi.Bitmap(str(out)))

    base = image()
    assert base[..., :3].max() > 0.1
    for opt in ("order=pre", "data_format=uint8", "samples_per_voxel=3"):
        assert not np.array_equal(image("--raycast", opt), base), opt
    assert main(["render", scan, "-o", str(tmp_path / "n.exr"), "--res", "16", "-q", "--raycast", "nosuch=1"]) == 2
    assert "unknown option(s) 'nosuch'" in capsys.readouterr().err
    assert main(["render", scan, "-o", str(tmp_path / "d.exr"), "--res", "16", "-q", "-D", "f=2"]) == 2
    assert "-D fills an XML scene's <default>s; for a scan use" in capsys.readouterr().err
    assert not (tmp_path / "n.exr").exists() and not (tmp_path / "d.exr").exists()


def test_scan_only_flags_on_an_xml_scene_are_refused_not_ignored(tmp_path, capsys):
    """The user rendered their XML scene with ``rcq render scene.xml --samples-per-voxel 8`` (a flag
    ``rcq render --help`` lists), or ``--background 1``, ``--dtype``, ``--byte-order``, ``--offset``,
    ``--fps``: the scene rendered at its own rate and background without a word (only --preset, --view,
    --azimuth, --elevation, --res, --spacing, --shape and --orbit were refused). Now every scan-only flag
    is refused on an XML scene, naming it and pointing to ``--raycast`` for the rate; nothing is written."""
    import rcq.scenes
    from rcq.cli import main

    iso = rcq.scenes.path("iso.xml")
    for flag in (["--samples-per-voxel", "8"], ["--background", "1"], ["--dtype", "int16"],
                 ["--byte-order", "big"], ["--offset", "16"], ["--fps", "3"]):
        out = tmp_path / "x.exr"
        assert main(["render", iso, "-D", "res=8", "-o", str(out), "-q", *flag]) == 2, flag
        err = capsys.readouterr().err
        assert f"rcq: error: {flag[0]} applies to a scan file" in err and "--raycast samples_per_voxel=8" in err, err
        assert not out.exists()
    assert main(["render", iso, "-D", "res=8", "-o", str(tmp_path / "ok.exr"), "-q", "--raycast",
                 "samples_per_voxel=8"]) == 0


def test_raw_only_flags_on_a_scan_with_its_own_layout_are_refused(tmp_path, capsys):
    """The user gave ``--dtype int8 --shape 3,3,3`` (or ``--offset``) with a NIfTI or ``.npy`` scan,
    thinking they reinterpret it, and ``--fps 5`` without ``--orbit``: all were ignored and the scan
    rendered as it is (``--spacing`` alone was refused). Now the raw-only flags are refused on formats that
    carry their own layout, naming them, and ``--fps`` without ``--orbit`` is refused; a raw file takes them."""
    from rcq.cli import main

    ball = np.fromfunction(lambda x, y, z: 9.0 * ((x - 3) ** 2 + (y - 3) ** 2 + (z - 3) ** 2 < 6), (7, 7, 7))
    np.save(tmp_path / "b.npy", ball.astype(np.float32))
    ball.astype(np.float32).tofile(tmp_path / "b.raw")
    for extra in (["--dtype", "int8"], ["--shape", "3,3,3"], ["--offset", "4"], ["--byte-order", "big"]):
        assert main(["render", str(tmp_path / "b.npy"), "-o", str(tmp_path / "x.png"), "--res", "8", "-q",
                     *extra]) == 2, extra
        assert "carries its own voxel layout" in capsys.readouterr().err
    assert main(["render", str(tmp_path / "b.npy"), "-o", str(tmp_path / "x.png"), "--res", "8", "-q",
                 "--fps", "5"]) == 2
    assert "--fps is the frame rate of an --orbit movie" in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists()
    assert main(["render", str(tmp_path / "b.raw"), "--shape", "7,7,7", "--dtype", "float32", "-o",
                 str(tmp_path / "r.png"), "--res", "8", "-q"]) == 0


def test_a_scan_given_to_sweep_or_compare_says_to_write_its_scene(tmp_path, capsys):
    """The user ran ``rcq sweep ct.nii.gz --param samples_per_voxel=1,2`` (``rcq render`` takes the scan
    directly, so why not the others): rcq said ``scene file 'ct.nii.gz' is not valid XML: not well-formed
    (invalid token)``. Now sweep, compare, precision and fit say that it is a scan and how to get its
    scene (``rcq scene``), exit 2."""
    from rcq.cli import main

    scan = tmp_path / "b.npy"
    np.save(scan, np.ones((4, 4, 4), np.float32))
    for cmd in (["sweep", str(scan), "--param", "samples_per_voxel=1,2", "-o", str(tmp_path / "s")],
                ["compare", str(scan), "-o", str(tmp_path / "c"), "--quick"],
                ["precision", str(scan), "-o", str(tmp_path / "p"), "--quick"],
                ["fit", str(scan), str(tmp_path / "t.exr"), "-o", str(tmp_path / "f")]):
        assert main([*cmd, "-q"]) == 2, cmd
        err = capsys.readouterr().err
        assert f"is a scan, not an XML scene: write its scene first (rcq scene {scan}" in err, err


def test_alpha_with_a_turntable_is_refused_not_ignored(tmp_path, capsys):
    """The user asked for ``rcq render ct.nii.gz -o turn.gif --orbit 2 --alpha``, hoping for frames with
    the volume's opacity as transparency: the movie was written opaque, the flag ignored. Now the
    combination is refused (MP4 and GIF frames carry no alpha here), nothing written."""
    from rcq.cli import main

    np.save(tmp_path / "b.npy", np.ones((4, 4, 4), np.float32))
    out = tmp_path / "turn.gif"
    assert main(["render", str(tmp_path / "b.npy"), "-o", str(out), "--orbit", "2", "--alpha", "--res", "8",
                 "-q"]) == 2
    assert "--alpha writes one PNG" in capsys.readouterr().err and not out.exists()


def _cube_scene(integrator: str, half: float):
    """A random 5x6x7 grid on [-0.75, 0.75]^3 in a cube of half-size ``half`` (0.75: the grid's box)."""
    data = np.random.default_rng(8).uniform(0.2, 1, (5, 6, 7, 1)).astype(np.float32)
    return mi.load_dict({
        "type": "scene", "integrator": {"type": integrator},
        "sensor": {"type": "perspective", "film": {"type": "hdrfilm", "width": 8, "height": 8},
                   "to_world": T().look_at(origin=[0.5, 1.2, 3.4], target=[0, 0, 0], up=[0, 1, 0])},
        "sky": {"type": "constant", "radiance": {"type": "rgb", "value": 1.0}},
        "cube": {"type": "cube", "to_world": T().scale(half), "bsdf": {"type": "null"},
                 "interior": {"type": "heterogeneous", "albedo": 0.0, "scale": 3.0, "sigma_t": {
                     "type": "gridvolume", "to_world": T().translate(-0.75).scale(1.5), "data": mi.TensorXf(data)}}}})


def test_a_medium_shape_moved_by_params_update_is_rendered_where_it_now_is(one_thread):
    """The user animated their scene the Mitsuba way: ``params = mi.traverse(scene)``, the medium's cube
    shrunk by ``params["cube.vertex_positions"] = 0.5 * ...``, ``params.update()``. volpath renders the
    smaller cube (image mean 0.525 -> 0.755); raycast and rcq_exact kept rendering the old one (0.526 both
    times): whether the shape is the grid's box (then a box test replaces ray tracing) was decided once,
    and only data, scale and albedo changes were seen. Now the shapes' boxes are part of what is checked
    each render: the updated scene renders the image of a scene loaded with the small cube, bit for bit
    (raycast and rcq_exact), and a homogeneous ball moved by its ``to_world`` is re-placed too."""
    for integrator in ("raycast", "rcq_exact"):
        scene = _cube_scene(integrator, 0.75)
        before = np.array(mi.render(scene, spp=4, seed=1))
        params = mi.traverse(scene)
        params["cube.vertex_positions"] = mi.Float(np.array(params["cube.vertex_positions"]) * 0.5)
        params.update()
        moved = np.array(mi.render(scene, spp=4, seed=1))
        fresh = np.array(mi.render(_cube_scene(integrator, 0.375), spp=4, seed=1))
        assert np.array_equal(moved, fresh), integrator
        assert moved.mean() > before.mean() + 0.1, integrator
    ball = _homogeneous_ball(0.8)
    params = mi.traverse(ball)
    mi.render(ball, spp=4, seed=1)
    params["ball.to_world"] = T().translate([0.4, 0.0, 0.0]).scale(RADIUS)
    params.update()
    moved = np.array(mi.render(ball, spp=4, seed=1))
    fresh = _homogeneous_ball(0.8)
    p = mi.traverse(fresh)
    p["ball.to_world"] = T().translate([0.4, 0.0, 0.0]).scale(RADIUS)
    p.update()
    assert np.array_equal(moved, np.array(mi.render(fresh, spp=4, seed=1)))


def test_rcq_exact_sees_the_data_and_scale_changed_by_params_update(one_thread):
    """``rcq_exact`` read its grids once: after ``params["cube.interior_medium.sigma_t.data"]`` tripled
    and ``params.update()`` it rendered the old image (mean 0.478 before and after; the scale set to 0.1
    too). Now the media's data arrays and scales are part of what it checks each render: the updated
    scene renders what a scene loaded with the new values renders, bit for bit, and each change moves the
    image (more density: darker; a tenth of the scale: brighter)."""
    scene = _cube_scene("rcq_exact", 0.75)
    before = np.array(mi.render(scene, spp=4, seed=1))
    params = mi.traverse(scene)
    data = np.array(params["cube.interior_medium.sigma_t.data"])
    params["cube.interior_medium.sigma_t.data"] = mi.TensorXf(data * 3)
    params.update()
    denser = np.array(mi.render(scene, spp=4, seed=1))
    params["cube.interior_medium.scale"] = 0.1
    params.update()
    thinner = np.array(mi.render(scene, spp=4, seed=1))
    fresh = _cube_scene("rcq_exact", 0.75)
    p = mi.traverse(fresh)
    p["cube.interior_medium.sigma_t.data"] = mi.TensorXf(data * 3)
    p.update()
    assert np.array_equal(denser, np.array(mi.render(fresh, spp=4, seed=1)))
    p["cube.interior_medium.scale"] = 0.1
    p.update()
    assert np.array_equal(thinner, np.array(mi.render(fresh, spp=4, seed=1)))
    assert denser.mean() < before.mean() - 0.05 and thinner.mean() > before.mean() + 0.2
