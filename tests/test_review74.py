"""Review 74: sweeps of options that change nothing, what a sweep records as its integrator, one-voxel-thick
scans turned, memory estimates, equal-channel grids in spectral variants, resumed sweeps."""

import json

import numpy as np
import pytest

from tests.conftest import scene_path


def _sweep(args, capsys):
    from rcq import cli

    rc = cli.main(args)
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def test_sweep_of_a_volpath_only_default_under_integrator_raycast_is_refused(tmp_path, capsys):
    """``rcq sweep scatter --integrator raycast --param max_depth=2,-1 -D res=8 -o DIR``.

    Before: exit 0, two raycast images equal bit for bit (max_depth is read only by scatter.xml's
    ``<integrator>``, volpath's, which --integrator raycast replaces), ``mean_abs_diff`` 0.0, not a word.
    Now: exit 2 before anything is written, naming max_depth, the replaced integrator (volpath) and the two
    ways out; the same sweep without --integrator raycast (volpath reads max_depth) is not refused."""
    out = tmp_path / "sw"
    base = ["sweep", "scatter", "--param", "max_depth=2,-1", "-D", "res=8", "-D", "spp=1", "-o", str(out)]
    rc, _, err = _sweep(base + ["--integrator", "raycast"], capsys)
    assert rc == 2, err
    assert "'max_depth'" in err and "<integrator> (volpath's settings)" in err, err
    assert "without --integrator raycast" in err, err
    assert not out.exists()
    from rcq.analysis import sweep

    info = {}  # volpath's own sweep of it: checked (no render), not refused
    sweep.validate(scene_path("scatter.xml"), [("max_depth", ["2", "-1"])], {"res": "8", "spp": "1"}, None, info=info)
    assert info["rendered_with"] == {"volpath"} and info["overridden"] is False


def test_integrator_only_defaults_reads_the_xml():
    """The defaults a replacing integrator does not read: scatter.xml's max_depth (used only as a property of
    ``<integrator>``); not its ``integrator`` (the integrator's type: it chooses which renders), nor g, albedo,
    res (read by the medium and the film); absorb.xml has none."""
    from rcq.io.scene import integrator_only_defaults

    assert integrator_only_defaults(scene_path("scatter.xml")) == ["max_depth"]
    assert integrator_only_defaults(scene_path("absorb.xml")) == []


def test_sweep_of_an_option_unused_in_every_combination_is_refused(tmp_path, capsys):
    """``rcq sweep demo --param ambient=0.1,0.5 -o DIR`` (demo's shading is none), and ``--param
    rounding=nearest,truncate`` (float32 accumulation), and on scatter with --integrator raycast ``--param
    termination=0,0.5 --param compositing=back_to_front`` (no early termination back to front).

    Before: exit 0, every image equal bit for bit to its neighbour (mean_abs_diff 0.0), without a word.
    Now: exit 2 before anything is written, naming the option and the setting that leaves it unused.
    Where one combination uses it (``--param shading=none,phong`` beside it) the sweep runs."""
    out = tmp_path / "sw"
    small = ["-D", "res=8", "-D", "spp=1", "-o", str(out)]
    rc, _, err = _sweep(["sweep", "demo", "--param", "ambient=0.1,0.5", *small], capsys)
    assert rc == 2 and "'ambient' changes nothing here: shading='none'" in err, err
    rc, _, err = _sweep(["sweep", "demo", "--param", "rounding=nearest,truncate", *small], capsys)
    assert rc == 2 and "'rounding' changes nothing here: accumulation_bits=0" in err, err
    rc, _, err = _sweep(["sweep", "scatter", "--integrator", "raycast", "--param", "termination=0,0.5",
                         "--param", "compositing=back_to_front", *small], capsys)
    assert rc == 2 and "'termination' changes nothing here: compositing='back_to_front'" in err, err
    assert not out.exists()
    rc, said, err = _sweep(["sweep", "demo", "--param", "ambient=0.1,0.9", "--param", "shading=none,phong", "-q",
                            *small], capsys)
    assert rc == 0, err
    table = json.loads((out / "results.json").read_text(encoding="utf-8"))
    assert "no_effect" not in table  # with phong, ambient changes the image


@pytest.mark.parametrize("name,extra,a,b", [
    ("ambient", {}, 0.1, 0.9), ("rounding", {}, "nearest", "truncate"),
    ("termination", {"compositing": "back_to_front"}, 0.0, 0.5), ("preintegration_table", {}, 16, 4096),
    ("shadow_samples_per_voxel", {}, 0.5, 8.0), ("env_samples", {}, 0, 16)])
def test_each_unused_rule_holds_bit_for_bit(name, extra, a, b):
    """What :meth:`RaycastOptions.unused` says changes nothing does not: demo at 12x12 rendered with the two
    values (extreme ones of the option's range) gives equal images bit for bit (measured: max difference 0.0
    for each of the six rules); a control (in the ambient case), ambient 0.1 against 0.9 with shading='phong',
    differs."""
    from rcq.io.scene import load_scene_with, render

    scene = load_scene_with(scene_path("demo.xml"), {"res": "12", "spp": "1"})
    r = scene.integrator().renderer
    base = r.options
    imgs = []
    for v in (a, b):
        r.options = base.with_(**extra, **{name: v})
        assert r.options.unused(name)
        imgs.append(render(scene, spp=1))
    assert np.array_equal(imgs[0], imgs[1])
    if name != "ambient":
        return  # (session 36) the control once, in [ambient-...]: the same two renders in each case before
    lit = []
    for v in (0.1, 0.9):
        r.options = base.with_(shading="phong", ambient=v)
        assert r.options.unused("ambient") is None
        lit.append(render(scene, spp=1))
    assert not np.array_equal(lit[0], lit[1])


# slow tier (session 36): 1.2 s cold; the default run keeps the note and results.json's no_effect of a parameter whose
# images are all equal, end to end at 4^2, in tests/test_review125.py::test_sweep_quiet_still_says_its_findings, and
# no parameter named where its images differ in ::test_no_effect_groups_by_the_other_parameters
@pytest.mark.slow
def test_sweep_says_a_parameter_whose_images_are_all_equal(tmp_path, capsys):
    """``rcq sweep scatter --integrator raycast --param env_samples=1,4 -D res=8 -o DIR``: scatter.xml has a
    directional light and no environment, so env_samples (directions to the environment) changes nothing;
    rcq cannot tell from the options alone.

    Before: exit 0, the two images equal bit for bit, mean_abs_diff 0.0, not a word. Now the sweep says
    "note: --param env_samples: its 2 values gave the same image, bit for bit" and results.json holds it
    under ``no_effect``; a sweep of samples_per_voxel=1,4 (images differ) has no note."""
    out = tmp_path / "sw"
    small = ["-D", "res=8", "-D", "spp=1", "-o", str(out), "--integrator", "raycast"]
    rc, said, err = _sweep(["sweep", "scatter", "--param", "env_samples=1,4", *small], capsys)
    assert rc == 0, err
    assert "note: --param env_samples: its 2 values gave the same image, bit for bit" in said, said
    table = json.loads((out / "results.json").read_text(encoding="utf-8"))
    assert list(table["no_effect"]) == ["env_samples"]
    assert table["records"][1]["mean_abs_diff"] == 0.0
    rc, said, err = _sweep(["sweep", "scatter", "--param", "samples_per_voxel=1,4", "--fresh", *small], capsys)
    assert rc == 0, err
    assert "note:" not in said and "no_effect" not in json.loads((out / "results.json").read_text("utf-8"))


def test_no_effect_groups_by_the_other_parameters():
    """:func:`rcq.analysis.sweep.no_effect` on made-up digests: a with values 1, 2 and b with x, y. Where a's
    images are equal within each b (a: no effect) but differ between b's values, a alone is named; where a
    differs in one of b's rows only, neither; a one-value parameter is never named (nothing to compare);
    ``empty_space_skipping`` is said to be meant so."""
    from rcq.analysis.sweep import no_effect

    params = [("a", ["1", "2"]), ("b", ["x", "y"])]
    same_a = {("1", "x"): "P", ("2", "x"): "P", ("1", "y"): "Q", ("2", "y"): "Q"}
    assert list(no_effect(params, same_a)) == ["a"]
    one_row = {("1", "x"): "P", ("2", "x"): "P", ("1", "y"): "Q", ("2", "y"): "R"}
    assert no_effect(params, one_row) == {}
    assert no_effect([("a", ["1"]), ("b", ["x", "y"])], {("1", "x"): "P", ("1", "y"): "Q"}) == {}
    esk = no_effect([("empty_space_skipping", ["true", "false"])], {("true",): "P", ("false",): "P"})
    assert "meant to be the same" in esk["empty_space_skipping"]
    gaps = no_effect([("skip_gaps", ["1", "4"])], {("1",): "P", ("4",): "P"})
    assert "meant to be the same" in gaps["skip_gaps"]


def test_results_json_names_the_integrator_that_rendered(tmp_path, capsys):
    """``rcq sweep absorb --param samples_per_voxel=1,2 -o DIR`` (its integrator raycast), then the same with
    ``--integrator raycast``, then scatter (volpath) with and without it.

    Before: results.json had no "integrator" for absorb without the flag, and for scatter without it (volpath
    rendered); with the flag it said "raycast" both on absorb, whose raycast it replaced nothing of, and on
    scatter, whose volpath it replaced. Now "integrator" is what rendered, "integrator_overridden" whether
    --integrator put it in the scene's integrator's place, and "scene_integrator" that one where it did. (One value
    a sweep since session 35: what results.json says of the integrator is the sweep's, not a value's.)"""
    out = tmp_path / "sw"
    for scene, param, flag, want in [
            ("absorb", "samples_per_voxel=1", [], ("raycast", False, None)),
            ("absorb", "samples_per_voxel=1", ["--integrator", "raycast"], ("raycast", False, None)),
            ("scatter", "g=0.1", [], ("volpath", False, None)),
            ("scatter", "g=0.1", ["--integrator", "raycast"], ("raycast", True, "volpath"))]:
        rc, _, err = _sweep(["sweep", scene, "--param", param, "-D", "res=8", "-D", "spp=1", "-o", str(out),
                             "--fresh", "-q", *flag], capsys)
        assert rc == 0, err
        table = json.loads((out / "results.json").read_text(encoding="utf-8"))
        got = (table.get("integrator"), table.get("integrator_overridden"), table.get("scene_integrator"))
        assert got == want, (scene, flag, got)


def test_opacity_correction_off_on_a_doubled_scan_samples_at_the_scans_own_step(tmp_path, capsys):
    r"""A rotated 1 x 1 x 12 NIfTI (1.5 x 2 x 2.5 mm voxels, values 10 to 100; review69 writes its two
    one-voxel axes as two voxels, the written grid's h 0.75 mm, half the scan's 1.5), ``rcq render line.nii
    --raycast opacity_correction=false --raycast opacity_unit_distance=0 --res 32``.

    Before: the samples were the written grid's h/f = 0.75 mm apart, twice as many as on the scan's own
    grid, each with a whole voxel's TF opacity: mean alpha 0.01661 and mean RGB 0.00417, where the same box
    as 2 x 2 x 12 equal voxels sampled 1.5 mm apart (samples_per_voxel 0.5 of its 0.75 mm) gives 0.01290
    and 0.00329: 29 % more opaque, 27 % brighter. ``--raycast opacity_correction=false`` alone was refused
    over an opacity_unit_distance the user never set. Now both render with the samples 1.5 mm apart:
    0.01299 and 0.00332 (0.7 % from the twin; pixels differ by up to 0.0056 where a ray's sample count
    differs by one, the two placements' float32 rounding apart). samples_per_voxel=0.5 (0.25 of the
    written grid's h, below raycast's 0.5) is refused naming 1."""
    import warnings

    import nibabel as nib
    import OpenEXR

    from rcq import cli
    from tests.test_review69 import _affine

    d = np.linspace(10, 100, 12).reshape(1, 1, 12).astype(np.float32)
    twin = np.ascontiguousarray(np.broadcast_to(d, (2, 2, 12)))
    nib.Nifti1Image(d, _affine((1, 1, 12))).to_filename(tmp_path / "line.nii")
    nib.Nifti1Image(twin, _affine((2, 2, 12), (1, 1, 12))).to_filename(tmp_path / "twin.nii")

    def render(name, *extra):
        out = tmp_path / f"{name}{len(extra)}.exr"
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            rc = cli.main(["render", str(tmp_path / f"{name}.nii"), "-o", str(out), "--res", "32", "-q",
                           "--preset", "mr-generic", "--raycast", "opacity_correction=false", *extra])
        assert rc == 0, capsys.readouterr().err
        return np.array(next(iter(OpenEXR.File(str(out)).channels().values())).pixels)

    ref = render("twin", "--raycast", "samples_per_voxel=0.5")  # 1.5 mm apart on the 0.75 mm grid
    half = render("twin", "--raycast", "samples_per_voxel=1")  # 0.75 mm apart: what "before" rendered
    assert half[..., 3].mean() > 1.2 * ref[..., 3].mean()  # the 29 % the fix removes is there to see
    for extra in (("--raycast", "opacity_unit_distance=0"), ()):
        img = render("line", *extra)
        assert abs(img[..., 3].mean() / ref[..., 3].mean() - 1) < 0.02, (extra, img[..., 3].mean())
        assert abs(img[..., :3].mean() / ref[..., :3].mean() - 1) < 0.02
    rc = cli.main(["render", str(tmp_path / "line.nii"), "-o", str(tmp_path / "x.exr"), "--res", "16", "-q",
                   "--raycast", "opacity_correction=false", "--raycast", "samples_per_voxel=0.5"])
    err = capsys.readouterr().err
    assert rc != 0 and "samples_per_voxel=0.5" in err and "give samples_per_voxel=1 or more" in err, err


def test_written_step_ratio():
    """h of the written grid over the scan's own (rcq.scan.scene.written_step_ratio): a rotated 1 x 1 x 12 of
    1.5 x 2 x 2.5 mm voxels doubles x and y: h 0.75 against 1.5, 0.5; of 1.5 x 2 x 1 mm voxels, the
    smallest edge (z, 1 mm) not doubled: h min(0.75, 1, 1) = 0.75 against 1, 0.75; the same axis-aligned
    (not doubled): 1; a rotated 1 x 1 x 1 of 1.5 x 2 x 2.5 mm: all halved, 0.5."""
    from rcq.io.readers import Scan
    from tests.test_review69 import _ROT

    def scan(shape_xyz, spacing, rot):
        return Scan(np.zeros(shape_xyz[::-1], np.float32), np.array(spacing, float), np.zeros(3), rot)

    from rcq.scan.scene import written_step_ratio

    assert written_step_ratio(scan((1, 1, 12), (1.5, 2, 2.5), _ROT)) == pytest.approx(0.5)
    assert written_step_ratio(scan((1, 1, 12), (1.5, 2, 1.0), _ROT)) == pytest.approx(0.75)
    assert written_step_ratio(scan((1, 1, 12), (1.5, 2, 2.5), np.eye(3))) == 1.0
    assert written_step_ratio(scan((1, 1, 1), (1.5, 2, 2.5), _ROT)) == pytest.approx(0.5)


_MEMORY_CHILD = r"""
import os, sys
def rss():
    return int(open("/proc/self/statm").read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
def hwm():  # this process's own peak (ru_maxrss keeps pytest's across fork and exec: 31 bytes per voxel here)
    return next(int(l.split()[1]) * 1024 for l in open("/proc/self/status") if l.startswith("VmHWM:"))
import rcq, drjit as dr
rcq.set_variant("llvm_ad_rgb")
from rcq.io.scene import load_scene, render
base = rss()
scene = load_scene(sys.argv[1])
dr.sync_thread()
loaded = rss()
render(scene, spp=1)
print(base, loaded, hwm())
"""


# slow tier (session 34): the default run keeps GRID_BYTES and RENDER_BYTES against a measured peak in
# tests/test_review74.py::test_memory_estimates_match_a_256_cubed_grids_peak[pre] (they are in pre's estimate too:
# GRID_BYTES at review74's 12 would put it 120 MiB, 24 %, above pre's 504)
@pytest.mark.parametrize("order", [pytest.param("post", marks=pytest.mark.slow), "pre"])
def test_memory_estimates_match_a_256_cubed_grids_peak(tmp_path, order):
    """A user renders a 256^3 float32 ``.vol`` (a scene XML, 64x64, linear TF) in order post and pre, each in
    a fresh process; measured: the resident memory before loading, after Mitsuba loads the scene, and the
    peak after the first frame (VmHWM).

    Before: the check before loading counted BYTES_PER_VOXEL = 16 (Mitsuba's grid and a host copy review70
    removed): 256 MiB where post's peak is 154 MiB over the memory before (+66 %); the grid's check counted
    GRID_BYTES = 12 for what rcq adds: 192 MiB where it adds 84 MiB (+129 %), and pre's PRE_BYTES = 32 more
    per padded voxel, 741 MiB in all where pre adds 486 MiB (+52 %): grids that fitted were refused. Now 8.5
    bytes per voxel, 4.5 and 24, each with RENDER_BYTES (20 MiB, a first render's own): 156, 92 and 504 MiB,
    within 10 % of the measures (20 % asserted; benchmarks/memory_estimates.py: 384^3 too, BENCHMARKS.md)."""
    import subprocess
    import sys

    from rcq.io import volfile
    from rcq.volume import grid as G

    n = 256
    z, y, x = np.mgrid[0:n, 0:n, 0:n].astype(np.float32) / (n - 1) - 0.5
    volfile.write_vol(str(tmp_path / "g.vol"), np.exp(-(x * x + y * y + z * z) / 0.08).astype(np.float32))
    del x, y, z
    (tmp_path / "g.xml").write_text(f"""<scene version="3.0.0">
    <integrator type="raycast"><string name="tf" value="linear"/><string name="order" value="{order}"/>
        <string name="tf_points" value="0 0 0 0 0; 0.5 0.9 0.6 0.3 0.1; 1 1 1 1 0.7"/></integrator>
    <sensor type="perspective"><float name="fov" value="40"/>
        <transform name="to_world"><lookat origin="2.5, 1.8, 4" target="0, 0, 0" up="0, 1, 0"/></transform>
        <film type="hdrfilm"><integer name="width" value="64"/><integer name="height" value="64"/></film></sensor>
    <shape type="cube"><bsdf type="null"/><medium type="heterogeneous" name="interior">
        <volume type="gridvolume" name="sigma_t"><string name="filename" value="g.vol"/></volume></medium></shape>
</scene>""", encoding="utf-8")
    # Twice, the second measured: the first fills Dr.Jit's kernel cache. A process that compiles the march's
    # kernels also holds LLVM's memory for the build (about 30 MiB more at its peak: 124 and 128 MiB against 96
    # estimated in a fresh clone's cold cache, this session's early run), which the estimate does not model.
    for _ in range(2):
        out = subprocess.run([sys.executable, "-c", _MEMORY_CHILD, str(tmp_path / "g.xml")], capture_output=True,
                             text=True, timeout=600, cwd=str(tmp_path))
        assert out.returncode == 0, out.stderr[-2000:]
    base, loaded, peak = (int(v) for v in out.stdout.split()[-3:])
    voxels, padded = n ** 3, (n + 6) ** 3
    rcq_adds = G.GRID_BYTES * voxels + volfile.RENDER_BYTES + (G.PRE_BYTES * padded if order == "pre" else 0)
    assert abs(rcq_adds / (peak - loaded) - 1) < 0.2, (rcq_adds, peak - loaded)
    if order == "post":  # the check before loading: the least any order needs
        total = volfile.BYTES_PER_VOXEL * voxels + volfile.RENDER_BYTES
        assert abs(total / (peak - base) - 1) < 0.2, (total, peak - base)


_SPECTRAL_CONSTANTS_CHILD = r"""
import json
import numpy as np
import rcq
rcq.set_variant("llvm_ad_spectral")
import mitsuba as mi
T = mi.ScalarTransform4f
def scene(sigma_t, albedo, light):
    return mi.load_dict({"type": "scene", "integrator": {"type": "raycast", "samples_per_voxel": 4.0}, "light": light,
        "cube": {"type": "cube", "bsdf": {"type": "null"},
                 "interior": {"type": "homogeneous", "albedo": albedo, "sigma_t": sigma_t}},
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[0.9, 1.1, 3.4], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 12, "height": 12, "rfilter": {"type": "box"}}}})
env = {"type": "constant", "radiance": 0.5}
sun = {"type": "directional", "direction": [-0.3, -1.0, -0.2], "irradiance": 3.0}
grey = lambda v: {"type": "rgb", "value": [v, v, v]}
cases = {"float": (0.7, 0.0, env), "rgb": (grey(0.7), 0.0, env),
         "coloured": ({"type": "rgb", "value": [0.9, 0.5, 0.2]}, 0.0, env),
         "albedo_float": (0.7, 0.6, sun), "albedo_rgb": (0.7, grey(0.6), sun)}
out = {}
for name, (st, alb, light) in cases.items():
    try:
        out[name] = np.array(mi.render(scene(st, alb, light), spp=1)).tolist()
    except Exception as e:
        while e.__cause__ or e.__context__:
            e = e.__cause__ or e.__context__
        out[name] = type(e).__name__ + ": " + str(e)
print(json.dumps(out))
"""


def test_rgb_constants_of_a_medium_in_a_spectral_variant(spectral_children):
    """In ``llvm_ad_spectral`` a homogeneous medium's ``<rgb>`` is an SRGBReflectanceSpectrum holding the sRGB
    model's coefficients, not the colour (src/spectra/srgb.cpp): grey 0.7 is (0, 0, 0.436), 0.6 is (0, 0,
    0.204). Users render a cube of sigma_t <rgb value="0.7"/> in an environment, one of a colour (0.9, 0.5,
    0.2), and one of albedo <rgb value="0.6"/> under a sun.

    Before: the grey sigma_t was refused, "needs one finite 'sigma_t' value (got [0.0, 0.0, 0.436436]) ...
    <float name="sigma_t" value="0.145479"/> (their mean ...), or an <rgb> of equal values", advising a wrong
    extinction and what the user had written; the grey albedo was read as (0, 0, 0.204), its first channel 0:
    no scattering, a black image (mean 0) without a word, where a <float> albedo is refused (single scattering
    is RGB's). Now the grey sigma_t renders as <float value="0.7"/> does (the same image within 1e-6: srgb(c)
    in float64 against Mitsuba's float32 0.7), the grey albedo is refused as the float one, and the colour is
    refused naming the spectral variant and a <float>."""
    assert spectral_children["returncode"] == 0, spectral_children["stderr"]
    out = spectral_children["constants"]
    assert isinstance(out["rgb"], list), out["rgb"]
    np.testing.assert_allclose(np.array(out["rgb"]), np.array(out["float"]), rtol=0, atol=1e-6)
    assert out["albedo_float"].startswith("OptionError") and "is spectral" in out["albedo_float"]
    assert out["albedo_rgb"] == out["albedo_float"], out["albedo_rgb"]
    # (the wording of review76's constant_values, merged with this review: the spectrum's range and mean)
    assert out["coloured"].startswith("SceneError") and "spectral variant" in out["coloured"] \
        and '<float name="sigma_t"' in out["coloured"], out["coloured"]
    assert "'llvm_ad_spectral'" in out["coloured"] and '<float name="sigma_t"' in out["coloured"]


_SPECTRAL_CHILD = r"""
import json, sys
import numpy as np
import rcq
rcq.set_variant("llvm_ad_spectral")
import mitsuba as mi
folder = sys.argv[1]
def scene(vol):
    T = mi.ScalarTransform4f
    return mi.load_dict({"type": "scene", "integrator": {"type": "raycast", "samples_per_voxel": 4.0},
        "env": {"type": "constant", "radiance": 0.5},
        "cube": {"type": "cube", "bsdf": {"type": "null"}, "interior": {"type": "heterogeneous", "scale": 4.0,
            "albedo": 0.0, "sigma_t": {"type": "gridvolume", "filename": f"{folder}/{vol}.vol", "accel": False,
                                       "to_world": T().translate([-1, -1, -1]).scale(2)}}},
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[0.9, 1.1, 3.4], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 12, "height": 12, "rfilter": {"type": "box"}}}})
out = {}
for vol in ("one", "three", "three_zeros", "coloured"):
    try:
        out[vol] = np.array(mi.render(scene(vol), spp=1)).tolist()
    except Exception as e:
        while e.__cause__ or e.__context__:
            e = e.__cause__ or e.__context__
        out[vol] = type(e).__name__ + ": " + str(e)
print(json.dumps(out))
"""


@pytest.fixture(scope="module")
def spectral_children(tmp_path_factory):
    """The two spectral checks' children (:data:`_SPECTRAL_CHILD`, :data:`_SPECTRAL_CONSTANTS_CHILD`) in one
    interpreter of ``llvm_ad_spectral`` (session 35: one start of Python and Mitsuba for both tests, in place of
    one each), in a folder that is not the checkout (the rcq under test is the installed one): their outputs."""
    import json
    import subprocess
    import sys

    import mitsuba as mi

    from rcq.io.volfile import write_vol

    if "llvm_ad_spectral" not in mi.variants():
        pytest.skip("this Mitsuba build has no llvm_ad_spectral")
    folder = tmp_path_factory.mktemp("spectral")
    n = 8
    z, y, x = np.mgrid[0:n, 0:n, 0:n] / (n - 1.0) - 0.5
    blob = np.exp(-(x ** 2 + y ** 2 + z ** 2) / 0.08).astype(np.float32)[..., None]
    zeros = np.where(blob < 0.3, np.float32(0), blob)
    write_vol(str(folder / "one.vol"), blob)
    write_vol(str(folder / "three.vol"), np.repeat(blob, 3, axis=-1))
    write_vol(str(folder / "three_zeros.vol"), np.repeat(zeros, 3, axis=-1))
    write_vol(str(folder / "coloured.vol"), np.repeat(blob, 3, axis=-1) * np.float32([1.0, 0.5, 0.2]))
    run = subprocess.run([sys.executable, "-c", _SPECTRAL_CHILD + _SPECTRAL_CONSTANTS_CHILD, str(folder)],
                         capture_output=True, text=True, timeout=600, cwd=str(folder))
    lines = run.stdout.strip().splitlines()
    return {"returncode": run.returncode, "stderr": run.stderr[-3000:],
            "vol": json.loads(lines[-2]) if run.returncode == 0 else None,
            "constants": json.loads(lines[-1]) if run.returncode == 0 else None}


def test_an_equal_channel_vol_in_a_spectral_variant(spectral_children):
    """A user renders, in ``llvm_ad_spectral`` (mitsuba's wheel has it), an 8^3 blob (values 8.5e-5 to 0.83)
    written as a .vol of 3 equal channels, beside the same as one channel; and the blob with its voxels below
    0.3 set to 0, and a coloured one (channels x 1, 0.5, 0.2).

    Mitsuba upsamples a 3-channel .vol into spectra at loading: 4 channels, the sRGB model's coefficients of
    rgb / (2 max(rgb)) and the scale 2 max(rgb) (src/volumes/grid.cpp); a grey voxel's coefficients are 0
    (a flat 0.5), a voxel of 0 reads (0, 0, -8192). Before: each 3-channel grid was refused as "the 'sigma_t'
    grid has 4 channels ... and these differ. Select one channel when writing the .vol file", channels the
    file did not have (where llvm_ad_rgb renders it), and the placement probe's eval_1 would have thrown
    ("conversion into spectra was requested"). Now the equal-channel grid renders as its field (scale / 2):
    its image equals the one-channel grid's (mean 0.396); the one with zeros (Mitsuba's own lookup there is
    the product of two interpolations, half the grey field halfway to a 0 voxel) and the coloured one are
    refused naming the spectral variant and to write one channel."""
    assert spectral_children["returncode"] == 0, spectral_children["stderr"]
    out = spectral_children["vol"]
    assert isinstance(out["one"], list) and isinstance(out["three"], list), out["three"]
    one, three = np.array(out["one"]), np.array(out["three"])
    assert 0.3 < one[..., :3].mean() < 0.45
    np.testing.assert_allclose(three, one, rtol=0, atol=1e-6)
    assert out["three_zeros"].startswith("SceneError") and "are 0 (or below 5e-9)" in out["three_zeros"]
    assert "'llvm_ad_spectral'" in out["three_zeros"] and "with one channel" in out["three_zeros"]
    assert out["coloured"].startswith("SceneError") and "3 channels differ" in out["coloured"], out["coloured"]
    assert "'llvm_ad_spectral'" in out["coloured"] and "has 4 channels" not in out["coloured"]


def test_spectral_grey_decodes_mitsubas_upsampling(monkeypatch):
    """rcq.volume.grid._spectral_grey on 4-channel data as Mitsuba writes it in a spectral variant (monkeypatched
    variant; no render): coefficients 0 and scale 2v give v exactly (0.8258629 from 1.6517258); a third
    coefficient of -5.96e-8 (Mitsuba's rounding of 0.5) gives the scale times 0.5 - 1.5e-8; one of -8192 (a
    voxel of 0) is refused, and a first coefficient of 1e-3 (a colour) too; in an RGB variant, or with 1 or 3
    channels, None (the data is not upsampled)."""
    import mitsuba as mi

    from rcq.errors import SceneError
    from rcq.volume import grid as G

    grey = np.zeros((1, 1, 2, 4), np.float32)
    grey[..., 3] = [1.6517258, 0.5]
    assert G._spectral_grey(grey, "sigma_t") is None  # llvm_ad_rgb: a user's 4-channel grid, not upsampled
    monkeypatch.setattr(mi, "variant", lambda: "llvm_ad_spectral")
    got = G._spectral_grey(grey, "sigma_t")
    assert got.shape == (1, 1, 2, 1) and got.dtype == np.float32
    assert got.ravel().tolist() == [np.float32(0.8258629), 0.25]
    near = grey.copy()
    near[..., 2] = -5.960465e-08
    assert abs(float(G._spectral_grey(near, "sigma_t")[0, 0, 0, 0]) / 0.8258629 - (1 - 2.98e-8)) < 1e-7
    black = grey.copy()
    black[0, 0, 1, 2] = -8192.0
    with pytest.raises(SceneError, match="1 of its 2 voxels are 0"):
        G._spectral_grey(black, "sigma_t")
    colour = grey.copy()
    colour[0, 0, 0, 0] = 1e-3
    with pytest.raises(SceneError, match="'albedo' grid's 3 channels differ"):
        G._spectral_grey(colour, "albedo")
    assert G._spectral_grey(grey[..., :3], "sigma_t") is None and G._spectral_grey(grey[..., :1], "x") is None


def test_a_sweep_whose_manifest_was_lost_resumes_on_its_own_scene(tmp_path, capsys):
    """``rcq sweep demo --param order=post,pre -D res=8 -o DIR``, then ``DIR/sweep.json`` removed (a user's
    clean-up, a copy that left it out), then the same sweep again, and iso's into the folder.

    Before: the rerun was refused, "'DIR' holds a sweep of (an unrecorded scene), not of .../demo.xml; ... pass
    --fresh to replace it": the only way on rendered everything again, though every record's key names demo.xml
    and its content. Now the records' keys are read: the rerun keeps both images ("done before, kept"), and
    iso's sweep is refused naming the scene the records are of (demo.xml, its content's digest)."""
    out = tmp_path / "sw"
    base = ["sweep", "demo", "--param", "order=post,pre", "-D", "res=8", "-D", "spp=1", "-o", str(out)]
    rc, _, err = _sweep(base + ["-q"], capsys)
    assert rc == 0, err
    (out / "sweep.json").unlink()
    rc, said, err = _sweep(base, capsys)
    assert rc == 0, err
    assert said.count("done before, kept") == 2 and "has no sweep.json, but its records are of demo.xml" in said
    (out / "sweep.json").unlink()
    rc, _, err = _sweep(["sweep", "iso", "--param", "order=post,pre", "-D", "res=8", "-o", str(out)], capsys)
    assert rc == 2 and "its records name demo.xml (content " in err and "iso.xml's content is" in err, err


def test_cli_out_of_range_values_name_where_they_came_from(tmp_path, capsys):
    """``rcq render demo -D res=-4``, ``rcq sweep demo --param samples_per_voxel=0.1,1`` and ``--reference
    samples_per_voxel=100``.

    Before: Mitsuba's "Property "height": value -4 is out of bounds, must be in the range [0, 4294967295]" (a
    range whose 0 rcq refuses too), and "raycast: 'samples_per_voxel' must lie in [0.5, 64] (got 0.1)" for
    both sweeps, the flag that gave it left out. Now "the film's 'width' is -4 (-D res=-4): an image needs a
    positive number of pixels along each side", and "sweep: --param samples_per_voxel=0.1: ..." and "sweep:
    --reference samples_per_voxel=100: ..."."""
    rc, _, err = _sweep(["render", "demo", "-o", str(tmp_path / "x.exr"), "-D", "res=-4"], capsys)
    assert rc == 2 and "the film's 'width' is -4 (-D res=-4): an image needs a positive number" in err, err
    out = str(tmp_path / "sw")
    rc, _, err = _sweep(["sweep", "demo", "--param", "samples_per_voxel=0.1,1", "-D", "res=8", "-o", out], capsys)
    assert rc == 2 and "sweep: --param samples_per_voxel=0.1: 'samples_per_voxel' must lie in [0.5, 64]" in err, err
    rc, _, err = _sweep(["sweep", "demo", "--param", "samples_per_voxel=1,2", "--reference", "samples_per_voxel=100",
                         "-D", "res=8", "-o", out], capsys)
    assert rc == 2 and "sweep: --reference samples_per_voxel=100: 'samples_per_voxel' must lie" in err, err


def test_an_image_cut_short_before_its_record_is_set_aside_with_its_sweep(tmp_path, capsys):
    """``rcq sweep demo --param samples_per_voxel=1,4 --param order=post,pre -D res=8 -o DIR`` cut short while
    writing samples_per_voxel-4_order-pre (its EXR and PNG written, its record, written last, not: here the
    record and the tables removed), the folder also holding the user's demo.exr and notes.png; then ``--param
    order=pre,post --param samples_per_voxel=1`` into it.

    Before: the record-less samples_per_voxel-4_order-pre.exr, .png and its difference stayed beside the new
    sweep's images (only combinations with records went to earlier/), to be taken for this sweep's. Now they
    go to earlier/ with the other combination's, the line counts them, and the user's files stay."""
    out = tmp_path / "sw"
    rc, _, err = _sweep(["sweep", "demo", "--param", "samples_per_voxel=1,4", "--param", "order=post,pre", "-D",
                         "res=8", "-D", "spp=1", "-o", str(out), "-q"], capsys)
    assert rc == 0, err
    for n in ("results.json", "results.csv", "contact_sheet.png", "samples_per_voxel-4_order-pre.json"):
        (out / n).unlink()
    (out / "demo.exr").write_bytes(b"mine")
    (out / "notes.png").write_bytes(b"mine")
    rc, said, err = _sweep(["sweep", "demo", "--param", "order=pre,post", "--param", "samples_per_voxel=1", "-D",
                            "res=8", "-D", "spp=1", "-o", str(out)], capsys)
    assert rc == 0, err
    assert "3 image files of renders cut short before their records" in said, said
    left = sorted(p.name for p in out.iterdir())
    assert not [n for n in left if "samples_per_voxel-4" in n], left
    assert "demo.exr" in left and "notes.png" in left
    earlier = sorted(p.name for p in (out / "earlier").iterdir())
    assert {"samples_per_voxel-4_order-pre.exr", "samples_per_voxel-4_order-pre.png",
            "diff_samples_per_voxel-4_order-pre.png", "samples_per_voxel-4_order-post.json"} <= set(earlier), earlier


def test_a_scans_res_of_zero_names_the_flag(tmp_path, capsys):
    """``rcq render scan.nii --res 0 -o x.png``. Before: "'res' and 'spp' must be positive (got 0, 1)" (prepare's
    arguments, spp never given). Now argparse's "argument --res: must be a positive integer (got '0')", as
    rcq compare's --res, and --res 16 renders."""
    import nibabel as nib

    nib.Nifti1Image(np.linspace(0, 100, 512, dtype=np.float32).reshape(8, 8, 8), np.eye(4)).to_filename(
        tmp_path / "s.nii")
    rc, _, err = _sweep(["render", str(tmp_path / "s.nii"), "-o", str(tmp_path / "x.png"), "--res", "0"], capsys)
    assert rc == 2 and "argument --res: must be a positive integer (got '0')" in err, err
    rc, _, err = _sweep(["render", str(tmp_path / "s.nii"), "-o", str(tmp_path / "x.png"), "--res", "16", "-q"],
                        capsys)
    assert rc == 0, err


def test_bits_says_an_infinite_rate_is_not_finite(capsys):
    """``rcq bits --epsilon 0.01 --samples-per-voxel inf``. Before: "bits: 'samples_per_voxel' must be > 0 (got
    inf)", of a value that is > 0. Now "must be a finite number > 0 (got inf)"."""
    rc, _, err = _sweep(["bits", "--epsilon", "0.01", "--samples-per-voxel", "inf"], capsys)
    assert rc == 2 and "'samples_per_voxel' must be a finite number > 0 (got inf)" in err, err
