"""review264: review263's findings with a CT scan in Hounsfield units (air -1000, tissue 20-80, bone 700-1500,
metal 3000; 0.7 x 0.7 x 2.5 mm voxels).

1. ``rcq compare mine/ct_phys.xml -o cmp2 --quick`` (tf=none, scale 1e-4, a sky) printed "reference (raycast
   f=64) against exact float64: RMSE 9.19e-05", more than its own f=4 row (8.28e-05): ``rcq_exact``
   (rcq/march/exact.py) took max(sigma_t, 0) at two Gauss points a piece, and a cubic cut at 0 is no cubic;
   it was 5.9e-4 off in optical depth against a 200k-step brute force. Now each piece is cut at its roots:
   5.7e-9 off (the brute force's own 4.7e-9 between 200k and 400k steps), compare's line 2.65e-07.
2. compare's refusal of a volpath too slow (HU read as extinction: "4 hours to 45 hours") ended "a volpath image
   by itself at low spp: rcq render SCENE -D integrator=volpath --spp 4", which failed on the XML that
   ``rcq scene`` writes ("scene 'ct_phys.xml' has no default 'integrator'"): now said only where the scene's
   integrator is ``$integrator``, else what to edit.
3. The README had no recipe for checking one's own scan against volpath (review263 met three refusals in a row:
   the TF, "4 hours to 45 hours" with HU read as extinction, "both images are 0" under rcq scene's black sky),
   and no ``mi.load_dict`` example of a whole volume scene; both added, and run here as written.
"""

import numpy as np
import pytest
from scipy.interpolate import RegularGridInterpolator

import rcq.march.exact as exact
from rcq.volume.grid import Grid


def _grid(data):
    """A grid whose world frame is its unit cube (to_local the identity), scale 1."""
    return Grid(data=np.asarray(data, dtype=np.float32), to_local=np.eye(4), scale=1.0)


def _brute(data, o, d, t0, t1, steps=1 << 17):
    """The midpoint rule for the integral of max(v, 0) along o + t d over [t0, t1], with v the clamped
    trilinear interpolant built by scipy (values at the voxel centres (i + 1/2)/N, the coordinates clipped
    to the first and last centre: gridvolume's clamping), sharing no code with rcq. Its error: h^2 (t1 - t0)
    max|v''| / 24 on the smooth parts plus h^2 max|v'| / 4 at each kink (a centre plane or a root of v), with
    h = (t1 - t0) / steps <= 1.8 / 2^17 = 1.4e-5: under 1e-9 for the O(1) data and <= 4 voxels an axis
    here (|v'| <= 2 N max|data| ~ 16, a few dozen kinks)."""
    data = np.asarray(data, dtype=np.float64)
    Z, Y, X = data.shape
    axes = [(np.arange(n) + 0.5) / n for n in (Z, Y, X)]
    f = RegularGridInterpolator(axes, data, method="linear")
    lo = np.array([a[0] for a in axes])[::-1]
    hi = np.array([a[-1] for a in axes])[::-1]
    out = np.empty(len(o))
    for i in range(len(o)):
        h = (t1[i] - t0[i]) / steps
        t = t0[i] + (np.arange(steps) + 0.5) * h
        p = np.clip(o[i] + t[:, None] * d[i], lo, hi)  # (x, y, z)
        out[i] = np.sum(np.maximum(f(p[:, ::-1]), 0.0)) * h
    return out


def _between(grid, o, d, t0, t1, clip_exact=True, monkeypatch=None):
    monkeypatch.setattr(exact, "CLIP_EXACT", clip_exact)
    return exact.optical_depth_exact_between(grid, o, d, t0, t1)


def _cell_rays(rng, n):
    """Rays whose segment lies inside one cell of a 2^3 grid (between the centre planes 0.25 and 0.75):
    one cubic piece each."""
    a = rng.uniform(0.25, 0.75, (n, 3))
    b = rng.uniform(0.25, 0.75, (n, 3))
    d = b - a
    L = np.linalg.norm(d, axis=1)
    return a, d / L[:, None], np.zeros(n), L


# slow tier (session 36): 1.1 s cold; the default run keeps the cut at the roots against the brute force, and the
# code before off by over 1e-4, on a random grid of both signs in ::test_random_sign_changing_grid_and_nonnegative_bits
@pytest.mark.slow
def test_sign_changing_cells_against_brute_force(rng, monkeypatch):
    """Random corners of both signs in one trilinear cell: the cut at the roots matches the brute force to
    its own error; the two Gauss points of max(v, 0) (the code before) do not (here 1e-3 to 1e-2 off)."""
    data = rng.uniform(-1, 1, (2, 2, 2))
    data[0, 0, 0], data[1, 1, 1] = -1.0, 1.0  # both signs, whatever the draw
    o, d, t0, t1 = _cell_rays(rng, 40)
    grid = _grid(data)
    want = _brute(grid.data, o, d, t0, t1)
    got = _between(grid, o, d, t0, t1, True, monkeypatch)
    before = _between(grid, o, d, t0, t1, False, monkeypatch)
    assert np.abs(got - want).max() < 1e-9
    assert np.abs(before - want).max() > 1e-4  # the test sees the bug it guards


def test_double_root_and_near_double_root(monkeypatch):
    """Corners (2i - 1)(2j - 1) + c along x and y (constant in z): on the diagonal x = y the interpolant is
    sign (2s - 1)^2 + c with s = (x - 0.25)/0.5: a double root at s = 1/2 for c = 0 (v touches 0), two
    roots close together for c = -2^-10 (sign +1) and 2^-10 (sign -1). The integrals of max(v, 0), derived
    per case below; -(2s - 1)^2 is <= 0 everywhere (0 exactly). The segment runs s from 0 to 1, length
    sqrt(2)/2."""
    xy = np.array([[1.0, -1.0], [-1.0, 1.0]])  # (2j - 1)(2i - 1) at (y=j, x=i)
    o = np.array([[0.25, 0.25, 0.5]])
    d = np.array([[1.0, 1.0, 0.0]]) / np.sqrt(2)
    L = np.array([np.sqrt(2) / 2])  # t from 0 to L: s = t / L
    # 1 +- 2^-10 are exact in float32 (1 - 1e-3 is not: 4.6e-9 off the analytic integral)
    for c, sign in ((0.0, 1.0), (0.0, -1.0), (-2.0**-10, 1.0), (-0.25, 1.0), (2.0**-10, -1.0)):
        data = np.broadcast_to(sign * xy + c, (2, 2, 2)).copy()
        got = _between(_grid(data), o, d, np.zeros(1), L, True, monkeypatch)[0]
        # v(s) = sign (2s - 1)^2 + c; with u = 2s - 1 in [-1, 1], ds = du / 2, dt = L ds
        if sign > 0:
            r = np.sqrt(max(-c, 0.0))  # v < 0 for |u| < r
            # int_{r<=|u|<=1} (u^2 + c) du / 2 = (1 - r^3)/3 + c (1 - r)
            want = L[0] * ((1 - r**3) / 3 + c * (1 - r))
        else:
            r = min(np.sqrt(max(c, 0.0)), 1.0)  # v = c - u^2 > 0 for |u| < r
            want = L[0] * (c * r - r**3 / 3)  # int_{|u|<r} (c - u^2) du / 2
        assert abs(got - want) < 1e-9 * max(1.0, L[0]), (c, sign, got, want)
    assert _between(_grid(np.broadcast_to(-xy, (2, 2, 2)).copy()), o, d, np.zeros(1), L, True,
                    monkeypatch)[0] == 0.0  # -(2s - 1)^2: nothing, exactly


def test_all_negative_and_exact_zeros(rng, monkeypatch):
    """All corners negative: 0 exactly. A layer of corners exactly 0 beside negative ones: 0 exactly. Exact
    zeros beside positive corners, with one corner at -1e-30 (a float32 normal number, so that the grid's
    minimum is negative and the cut path runs on pieces that touch 0): within the brute force's error."""
    o, d, t0, t1 = _cell_rays(rng, 30)
    neg = -rng.uniform(0.1, 1, (2, 2, 2))
    assert np.all(_between(_grid(neg), o, d, t0, t1, True, monkeypatch) == 0.0)
    zneg = neg.copy()
    zneg[0] = 0.0  # the z = 0 layer exactly 0
    assert np.all(_between(_grid(zneg), o, d, t0, t1, True, monkeypatch) == 0.0)
    zpos = np.abs(zneg)
    zpos[0, 0, 0] = -1e-30
    g = _grid(zpos)
    assert np.min(g.data) < 0.0
    got = _between(g, o, d, t0, t1, True, monkeypatch)
    assert np.abs(got - _brute(g.data, o, d, t0, t1)).max() < 1e-9


def test_root_on_a_centre_plane(rng, monkeypatch):
    """Layers along x of -1 - y (negative), exactly 0, and positive values: the interpolant is 0 on the plane
    x = 1/2 (the middle centre, a break), <= 0 before it and >= 0 after: each piece touches 0 at an end
    only. Oblique rays across the whole box (the clamped border pieces too) against the brute force."""
    data = np.zeros((3, 3, 3))
    data[:, :, 0] = -1.0 - np.arange(3)[None, :]
    data[:, :, 2] = rng.uniform(0.5, 2.0, (3, 3))
    n = 24
    o = np.c_[np.full(n, -0.5), rng.uniform(0.1, 0.9, (n, 2))]
    tgt = np.c_[np.full(n, 1.5), rng.uniform(0.1, 0.9, (n, 2))]
    d = tgt - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    grid = _grid(data)
    monkeypatch.setattr(exact, "CLIP_EXACT", True)
    got = exact.optical_depth_exact(grid, o, d)
    _, _, t0, t1 = exact._local_interval(grid, o, d, np.inf)
    want = _brute(grid.data, o, d, t0, t1)
    assert np.abs(got - want).max() < 1e-9
    assert want.min() > 0.1


def test_random_sign_changing_grid_and_nonnegative_bits(rng, monkeypatch):
    """A 4 x 3 x 4 grid of values in [-1, 1], rays across its box from every side: within the brute force's
    error; the code before is off by more than 1e-4. The same grid made non-negative gives the same bits
    with the switch on and off (no negative value: the two Gauss points, untouched)."""
    data = rng.uniform(-1, 1, (4, 3, 4))
    n = 30
    o = rng.normal(size=(n, 3))
    o = 0.5 + 1.5 * o / np.linalg.norm(o, axis=1, keepdims=True)
    d = rng.uniform(0.3, 0.7, (n, 3)) - o
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    grid = _grid(data)
    _, _, t0, t1 = exact._local_interval(grid, o, d, np.inf)
    want = _brute(grid.data, o, d, t0, t1)
    monkeypatch.setattr(exact, "CLIP_EXACT", True)
    got = exact.optical_depth_exact(grid, o, d)
    monkeypatch.setattr(exact, "CLIP_EXACT", False)
    before = exact.optical_depth_exact(grid, o, d)
    assert np.abs(got - want).max() < 1e-9
    assert np.abs(before - want).max() > 1e-4
    pos = _grid(np.abs(data))
    monkeypatch.setattr(exact, "CLIP_EXACT", True)
    on = exact.optical_depth_exact(pos, o, d)
    monkeypatch.setattr(exact, "CLIP_EXACT", False)
    assert np.array_equal(on, exact.optical_depth_exact(pos, o, d))


@pytest.mark.parametrize("n", [1, 2])
def test_thin_grids(n, rng, monkeypatch):
    """Grids one or two voxels thick along an axis (pieces that are constant or linear there)."""
    data = rng.uniform(-1, 1, (n, 3, 2))
    o, d = np.array([[-0.3, 0.2, 0.4]] * 8), rng.normal(size=(8, 3)) * 0.2 + np.array([1.0, 0.3, 0.1])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    grid = _grid(data)
    monkeypatch.setattr(exact, "CLIP_EXACT", True)
    got = exact.optical_depth_exact(grid, o, d)
    _, _, t0, t1 = exact._local_interval(grid, o, d, np.inf)
    assert np.abs(got - _brute(grid.data, o, d, t0, t1)).max() < 1e-9


def _ct_scene(tmp_path, scale="1e-4", name="ct.xml"):
    """review263's kind of scene, small: a CT in HU (air -1000 around tissue 40, a bone of 1200 and a metal
    rod of 3000) in 0.7 x 0.7 x 2.5 mm voxels, tf=none, ``scale`` (1e-4: HU as if per mm x 1e-4), a sky of 1,
    its integrator named as ``rcq scene`` writes it (type="raycast")."""
    import mitsuba as mi

    Z, Y, X = 16, 28, 28
    z, y, x = np.meshgrid(*[(np.arange(n) + 0.5) / n - 0.5 for n in (Z, Y, X)], indexing="ij")
    hu = np.full((Z, Y, X), -1000.0)
    hu[(x / 0.4) ** 2 + (y / 0.3) ** 2 + (z / 0.45) ** 2 < 1] = 40.0
    hu[(x - 0.1) ** 2 + y ** 2 + (z / 2) ** 2 < 0.12 ** 2] = 1200.0
    hu[(x + 0.15) ** 2 + (y - 0.05) ** 2 + (z / 2) ** 2 < 0.03 ** 2] = 3000.0
    mi.VolumeGrid(hu[..., None].astype(np.float32)).write(str(tmp_path / "ct.vol"))
    sx, sy, sz = X * 0.7 / 2, Y * 0.7 / 2, Z * 2.5 / 2
    (tmp_path / name).write_text(f'''<scene version="3.0.0">
  <integrator type="raycast"><string name="tf" value="none"/></integrator>
  <sensor type="perspective"><float name="fov" value="30"/>
    <transform name="to_world"><lookat origin="0, 120, 0" target="0, 0, 0" up="0, 0, 1"/></transform>
    <sampler type="independent"><integer name="sample_count" value="1"/></sampler>
    <film type="hdrfilm"><integer name="width" value="24"/><integer name="height" value="24"/>
      <rfilter type="box"/></film>
  </sensor>
  <emitter type="constant"><rgb name="radiance" value="1, 1, 1"/></emitter>
  <shape type="cube"><bsdf type="null"/>
    <transform name="to_world"><scale x="{sx}" y="{sy}" z="{sz}"/></transform>
    <medium type="heterogeneous" name="interior"><float name="albedo" value="0"/>
      <float name="scale" value="{scale}"/>
      <volume type="gridvolume" name="sigma_t"><string name="filename" value="ct.vol"/>
        <transform name="to_world"><scale x="{2 * sx}" y="{2 * sy}" z="{2 * sz}"/>
          <translate x="-{sx}" y="-{sy}" z="-{sz}"/></transform>
      </volume></medium></shape>
</scene>''', encoding="utf-8")
    return tmp_path / name


def test_compare_reference_check_on_a_ct_in_hu(tmp_path, monkeypatch):
    """``rcq compare ct.xml --quick`` on a CT in HU: its line "reference (raycast f=64) against exact
    float64" was 4.46e-05 here, above its own f=4 row (3.82e-05; review263's scan: 9.19e-05 against 8.28e-05);
    with the roots cut 1.84e-07, under a hundredth of the f=4 row. (Those at ``--res 24``; session 34 runs it at
    12, in half the time: 4.19e-05 against 3.59e-05 before, 1.05e-07 after, the same ratios, 1.17 and 0.003.)"""
    import json
    import warnings

    from rcq import cli
    from rcq.analysis import compare
    from tests.conftest import no_figures

    # (session 37) the raycast rows f = 2 and 4 (not 0.5 to 4) and volpath's at 4 and 16 spp, the figures empty
    # files: the f = 4 row and the reference's line are what this test reads
    monkeypatch.setattr(compare, "F_SWEEP", (2.0, 4.0))
    monkeypatch.setattr(compare, "SPP_SWEEP", (4, 16))
    no_figures(monkeypatch)
    scene = _ct_scene(tmp_path)
    res = {}
    for on in (True, False):
        monkeypatch.setattr(exact, "CLIP_EXACT", on)
        out = tmp_path / f"cmp{on}"
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the grid's negative values are said (renderer), and meant here
            assert cli.main(["compare", str(scene), "-o", str(out), "--quick", "--res", "12"]) == 0
        r = json.load(open(out / "compare.json", encoding="utf-8"))
        f4 = [row["rmse"] for row in r["rows"] if row["method"] == "raycast" and row["setting"] == "f=4"]
        res[on] = (r["reference_vs_exact"]["rmse"], f4[0])
    assert res[True][0] < 0.01 * res[True][1]
    assert res[False][0] > 0.5 * res[False][1]  # the code before: comparable to (here above) the f=4 row


def _refusal(argv, capsys):
    from rcq import cli

    assert cli.main(argv) != 0
    cap = capsys.readouterr()
    text = cap.out + cap.err
    assert "null collisions a path" in text, text[-2000:]
    return text[text.index("a volpath image by itself"):]


def test_the_volpath_hint_of_a_scene_without_a_default_integrator(tmp_path, capsys):
    """The CT at scale 1 (HU read as extinction per mm): refused; the hint no longer offers the -D that fails
    there, and what it says to do (a copy whose integrator is volpath, rendered at 4 spp) renders."""
    import re

    from rcq import cli

    dense = _ct_scene(tmp_path, scale="1", name="dense.xml")
    hint = _refusal(["compare", str(dense), "-o", str(tmp_path / "c"), "--quick", "--res", "24"], capsys)
    assert "-D integrator=volpath --spp 4 (one render" not in hint  # before: the whole hint
    assert "type 'raycast'" in hint and '<integrator type="volpath"/>' in hint
    # the user's edit, on the light version of the scene (the dense one would take its hours)
    light = _ct_scene(tmp_path)
    text = light.read_text(encoding="utf-8")
    copy = tmp_path / "ct_volpath.xml"
    copy.write_text(re.sub(r"<integrator .*?</integrator>", '<integrator type="volpath"/>', text, flags=re.S),
                    encoding="utf-8")
    assert cli.main(["render", str(copy), "-o", str(tmp_path / "vp.exr"), "--spp", "4", "-q"]) == 0
    assert (tmp_path / "vp.exr").stat().st_size > 100


def test_the_volpath_hint_of_a_scene_with_one(tmp_path, capsys):
    """absorb.xml (``<integrator type="$integrator">``) at scale 1e6: the -D hint, with the scene's path, and
    it renders as written (at 8x8, 1 spp, scale 6)."""
    from rcq import cli
    from tests.conftest import scene_path

    path = scene_path("absorb.xml")
    hint = _refusal(["compare", path, "-D", "scale=1e6", "-o", str(tmp_path / "c"), "--quick", "--res", "8"],
                    capsys)
    assert f"rcq render {path} -D integrator=volpath --spp 4 (one render; Ctrl-C stops it)" in hint
    assert cli.main(["render", path, "-D", "integrator=volpath", "-D", "res=8", "--spp", "1", "-q", "-o",
                     str(tmp_path / "vp.exr")]) == 0


def _readme():
    import pathlib

    return (pathlib.Path(__file__).resolve().parents[1] / "README.md").read_text(encoding="utf-8")


# slow tier (session 34): the default run keeps rcq compare of a CT in HU (its PASS, the reference far under the
# f=4 row against exact float64) in tests/test_review264.py::test_compare_reference_check_on_a_ct_in_hu; the
# README's commands themselves (four subprocesses, the compare at its own size) run in the slow tier alone
@pytest.mark.slow
def test_the_readmes_recipe_for_a_scan_against_volpath_runs(tmp_path):
    """The README's four commands ("Your scan against volpath"), as written, on a synthetic CT in HU (a
    NIfTI of int16, air -1000 around tissue 40, bone 1200, a metal rod 3000; 0.7 x 0.7 x 2.5 mm): rcq scene,
    the sed that adds the scale, the data made HU + 1000 clipped at 0, rcq compare: a PASS, the reference
    far under the f=4 row against exact float64."""
    import json
    import os
    import re
    import subprocess
    import sys

    import nibabel as nib

    text = _readme()
    block = re.search(r"\*\*Your scan against volpath\*\*[\s\S]*?\n\n((?:    .*\n)+)", text).group(1)
    commands = [line[4:] for line in block.splitlines()]
    assert len(commands) == 4 and commands[0].startswith(".venv/bin/rcq scene ct.nii.gz")
    Z, Y, X = 16, 40, 40
    x, y, z = np.meshgrid(*[(np.arange(n) + 0.5) / n - 0.5 for n in (X, Y, Z)], indexing="ij")  # [x, y, z]
    hu = np.full((X, Y, Z), -1000, dtype=np.int16)
    hu[(x / 0.4) ** 2 + (y / 0.3) ** 2 + (z / 0.45) ** 2 < 1] = 40
    hu[(x - 0.1) ** 2 + y ** 2 + (z / 2) ** 2 < 0.12 ** 2] = 1200
    hu[(x + 0.15) ** 2 + (y - 0.05) ** 2 + (z / 2) ** 2 < 0.03 ** 2] = 3000
    nib.save(nib.Nifti1Image(hu, np.diag([0.7, 0.7, 2.5, 1.0])), str(tmp_path / "ct.nii.gz"))
    bindir = os.path.dirname(sys.executable)
    # (the commands import the rcq this test imported: a checkout's or the installed wheel's, as run.sh tests it; the
    # checkout put on PYTHONPATH beside an installed wheel is refused by rcq/__init__.py, rightly)
    import rcq

    env = dict(os.environ, PYTHONPATH=os.path.dirname(os.path.dirname(os.path.abspath(rcq.__file__))))
    outs = []
    for cmd in commands:
        run = subprocess.run(["bash", "-c", cmd.replace(".venv/bin/", bindir + "/")], cwd=tmp_path, env=env,
                             capture_output=True, text=True, timeout=600)
        outs.append(run.stdout + run.stderr)
        assert run.returncode == 0, (cmd, outs[-1][-3000:])
    assert "PASS: raycast and volpath agree" in outs[-1]
    r = json.load(open(tmp_path / "out" / "cmp" / "compare.json", encoding="utf-8"))
    f4 = [row["rmse"] for row in r["rows"] if row["method"] == "raycast" and row["setting"] == "f=4"][0]
    assert r["reference_vs_exact"]["rmse"] < 0.01 * f4
    import mitsuba as mi

    vol = np.array(mi.VolumeGrid(str(tmp_path / "phys" / "data" / "ct.vol")))
    assert vol.min() == 0.0 and vol.max() == 4000.0  # HU + 1000, air at 0


def test_the_readmes_load_dict_scene_runs():
    """The README's ``mi.load_dict`` volume scene (after its ``mi.load_file`` example, whose imports it
    uses): it renders; the sky (1) where the camera misses the box (fov 40 from 3 units: 1.09 either side of
    the centre at the box, which reaches 0.5), and through the box's centre, sigma_t ~ 0.5 x scale 5 over
    0.6 units, about exp(-1.5) = 0.22. Its TF comment renders too. And the march_ref import it names works."""
    import re

    text = _readme()
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    first = next(b for b in blocks if 'mi.load_file(rcq.scenes.path("demo.xml")' in b)
    mine = next(b for b in blocks if "mi.load_dict({" in b and '"type": "gridvolume"' in b)
    ns = {}
    exec(first, ns)
    exec(mine, ns)
    img = np.asarray(ns["img"])
    assert img.shape == (64, 64, 3)
    assert np.all(img[0, 0] == 1.0) and np.all(img[-1, -1] == 1.0)
    assert 0.1 < img[31:33, 31:33].mean() < 0.4
    comment = re.search(r"# a TF in place of physical mode .*\n#.*", mine).group(0).replace("\n#  ", "")
    tf = re.search(r'"integrator": (\{.*\})', comment).group(1)
    with pytest.warns(UserWarning, match="scale .* has no effect with a transfer function"):  # as it says
        exec(mine.replace('{"type": "raycast", "samples_per_voxel": 2.0}', tf), ns)
    assert np.asarray(ns["img"]).shape == (64, 64, 3)
    assert re.search(r"`from rcq\.march\.march_ref import march_ref`", text)
    from rcq.march.march_ref import march_ref  # noqa: F401 (as the README says)
