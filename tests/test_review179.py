"""review179: a volume engineer's own scans (NRRD, NIfTI, MetaImage, DICOM, .npy, .vol, raw) rendered with
``rcq render`` and from ``rcq.scan``, with presets and ``--raycast`` options.

Each test names what a user does, what happened before the fix and what happens now.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

import rcq.scan as rs
from rcq.errors import OptionError


def _nrrd(path, hu_zyx: np.ndarray, dirs, origin, space="left-posterior-superior", extra: str = "") -> str:
    """A NRRD as a scanner's converter writes one: attached header, big-endian signed int16 HU, ``space
    directions`` (one vector an index axis, in the space's frame) and ``space origin``."""
    z, y, x = hu_zyx.shape
    vec = " ".join("(" + ",".join(repr(float(v)) for v in d) + ")" for d in dirs)
    head = (f"NRRD0004\ntype: short\ndimension: 3\nspace: {space}\nsizes: {x} {y} {z}\nspace directions: {vec}\n"
            "kinds: domain domain domain\nendian: big\nencoding: raw\nspace origin: ("
            + ",".join(repr(float(v)) for v in origin) + ")\n" + extra)
    with open(path, "wb") as fh:
        fh.write(head.encode() + b"\n" + hu_zyx.astype(">i2").tobytes())
    return str(path)


def _marker_ct(tmp_path) -> str:
    """An oblique, anisotropic CT: air (-1024 HU) with a 2^3 block of bone (1500 HU), 12 x 10 x 8 voxels."""
    hu = np.full((8, 10, 12), -1024, np.int16)
    hu[3:5, 5:7, 3:5] = 1500
    c, s = math.cos(0.4), math.sin(0.4)
    return _nrrd(tmp_path / "ct.nrrd", hu, [(0.8 * c, 0.8 * s, 0), (-0.8 * s, 0.8 * c, 0), (0, 0, 1.6)],
                 (100.0, -50.0, 20.0))


def test_back_to_front_compositing_of_a_scan_renders_its_colour(tmp_path):
    """A user renders their CT back to front, ``rcq render ct.nrrd -o ct.png --raycast
    compositing=back_to_front`` (in Python ``rcq.scan.render_scan(prep, raycast={"compositing":
    "back_to_front"})``). Before: the CLI refused it, "opacity_aov needs compositing='front_to_back' (back to
    front keeps no A)", an option the user never set (the scene rcq makes for a scan sets opacity_aov=true),
    and Python raised Dr.Jit's RuntimeError "error while performing a custom differentiable operation. (see
    above)". Now the scan's colour is rendered back to front: over the black background the same colour as
    front to back (the compositing orders sum the same terms, in float32: within 1e-5 of a colour whose
    largest value here is above 0.1), three channels (no opacity)."""
    prep = rs.prepare(_marker_ct(tmp_path), preset="ct-bone", res=24, view="left")
    front = np.asarray(rs.render_scan(prep, raycast={"termination": 0}))
    back = np.asarray(rs.render_scan(prep, raycast={"compositing": "back_to_front"}))
    assert front.shape == (24, 24, 4) and back.shape == (24, 24, 3), (front.shape, back.shape)
    assert front[..., :3].max() > 0.1, front.max()  # the bone block is in the picture
    np.testing.assert_allclose(back, front[..., :3], atol=1e-5)


def test_alpha_of_a_back_to_front_scan_is_refused_naming_both(tmp_path):
    """``rcq render ct.nrrd -o ct.png --alpha --raycast compositing=back_to_front``: an alpha channel is the
    volume's opacity, which back-to-front compositing does not keep. Before: refused as "opacity_aov needs
    compositing='front_to_back'" (an option the user never set); now the refusal names --alpha and the
    compositing, and what to change, before rendering."""
    prep = rs.prepare(_marker_ct(tmp_path), preset="ct-bone", res=8)
    with pytest.raises(OptionError, match=r"--alpha .*compositing='back_to_front' keeps no opacity"):
        rs.render_scan(prep, str(tmp_path / "a.png"), alpha=True, raycast={"compositing": "back_to_front"})
    assert not (tmp_path / "a.png").exists()


def test_opacity_aov_with_back_to_front_is_refused_when_set():
    """From Python, ``scene.integrator().set_options(opacity_aov=True, compositing="back_to_front")`` (or an XML
    scene with both): before, accepted, and the render failed inside the kernel (from ``mi.render`` as Dr.Jit's
    "error while performing a custom differentiable operation. (see above)"); now ``set_options`` refuses it,
    naming both options and the two ways out. Each alone is still taken."""
    import mitsuba as mi

    import rcq.scenes

    scene = mi.load_file(rcq.scenes.path("demo.xml"), res="8")
    integ = scene.integrator()
    with pytest.raises(OptionError, match=r"opacity_aov=true .*compositing='back_to_front' does not keep.*"
                                          r"compositing='front_to_back'.*opacity_aov=false"):
        integ.set_options(opacity_aov=True, compositing="back_to_front")
    integ.set_options(compositing="back_to_front", opacity_aov=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert np.asarray(mi.render(scene, spp=1)).shape == (8, 8, 3)


def _minc1(path, stored: np.ndarray, dims, starts, steps, image_range, valid_range) -> str:
    """A MINC 1 file (netCDF classic) as MINC's tools write one: one ``*space`` dimension variable an axis (its
    ``start``, the first voxel centre's coordinate, ``step`` and ``direction_cosines``; world frame RAS+ mm),
    ``image`` stored as signed shorts in the file's dimension order (``dims``, slowest first), rescaled by
    ``image-min`` and ``image-max`` over ``valid_range``: real = (v - vmin) / (vmax - vmin) (imax - imin) + imin."""
    from scipy.io import netcdf_file

    f = netcdf_file(str(path), "w", version=1)
    for name, n in zip(dims, stored.shape, strict=True):
        f.createDimension(name, n)
    axes = {"xspace": (1.0, 0.0, 0.0), "yspace": (0.0, 1.0, 0.0), "zspace": (0.0, 0.0, 1.0)}
    for k, name in enumerate(("xspace", "yspace", "zspace")):
        v = f.createVariable(name, "d", ())
        v.varid, v.vartype, v.spacing, v.alignment, v.units = ("MINC standard variable", "dimension____",
                                                               "regular__", "centre", "mm")
        v.step, v.start, v.direction_cosines = float(steps[k]), float(starts[k]), np.array(axes[name])
    if "time" in dims:
        t = f.createVariable("time", "d", ())
        t.varid, t.vartype, t.spacing = "MINC standard variable", "dimension____", "regular__"
        t.step, t.start = 1.0, 0.0
    img = f.createVariable("image", "h", tuple(dims))
    img.signtype, img.valid_range, img.complete = "signed__", np.array(valid_range, dtype=float), "true_"
    img[:] = stored
    for name, value in (("image-min", image_range[0]), ("image-max", image_range[1])):
        f.createVariable(name, "d", ())[...] = value
    f.close()
    return str(path)


def test_a_minc_file_is_read_placed_and_rescaled(tmp_path):
    """A neuroimaging user's MINC 1 file (BrainWeb's phantoms and the MNI templates come as .mnc):
    ``rcq render brain.mnc -o b.png`` or ``rcq.scan.prepare("brain.mnc")``. Before: not a scan at all
    (``rcq render`` said "scene file 'brain.mnc' is not valid XML: not well-formed (invalid token): line 1,
    column 3"; ``read_scan`` wanted raw voxels' --shape and --dtype). Now it is read by nibabel, placed by its
    axes and rescaled by image-min and image-max. The hand computation: 8 x 6 x 4 voxels stored (z, y, x), a
    marker stored as 500 at x, y, z = (5, 3, 2); real value (500 - 0) / (1000 - 0) (2000 - 0) + 0 = 1000; its
    centre at start + step * index per axis: x -10 + 1.5 * 5 = -2.5, y 20 - 1.0 * 3 = 17, z 5 + 2.0 * 2 = 9 mm
    (RAS+, MINC's world frame). The render has the marker in it (the only voxel above 0)."""
    from rcq.io.readers import is_scan, read_scan

    stored = np.zeros((4, 6, 8), np.int16)
    stored[2, 3, 5] = 500
    path = _minc1(tmp_path / "brain.mnc", stored, ("zspace", "yspace", "xspace"), (-10, 20, 5), (1.5, -1.0, 2.0),
                  (0.0, 2000.0), (0, 1000))
    assert is_scan(path)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # nothing to say about a plain file
        scan = read_scan(path)
    assert scan.format == "mnc"
    assert scan.value_range() == (0.0, 1000.0)
    at = np.argwhere(scan.data == 1000.0)
    assert len(at) == 1
    ijk = np.r_[at[0][::-1], 1.0]  # data is (Z, Y, X) in the scan's own index axes
    np.testing.assert_allclose((scan.affine @ ijk)[:3], [-2.5, 17.0, 9.0], atol=1e-9)
    np.testing.assert_allclose(sorted(scan.spacing), [1.0, 1.5, 2.0])
    prep = rs.prepare(path, preset="window:1000,500", res=16)
    assert np.asarray(rs.render_scan(prep))[..., :3].max() > 0


def test_a_4d_minc_file_is_refused_naming_its_axes(tmp_path):
    """A 4D MINC file (time, z, y, x): nibabel gives its axes in the file's order, time first, with an affine of
    three of them, so --volume K as a NIfTI's last axis would have sliced x. Refused, naming its sizes in that
    order and MINC's tool to extract one volume; ``volume`` on a 3D MINC file is refused too."""
    from rcq.errors import SceneError
    from rcq.io.readers import read_scan

    path = _minc1(tmp_path / "fmri.mnc", np.zeros((3, 4, 5, 6), np.int16), ("time", "zspace", "yspace", "xspace"),
                  (0, 0, 0), (1, 1, 1), (0.0, 1.0), (0, 1))
    for volume in (None, 1):
        with pytest.raises(SceneError, match=r"4D MINC file \(sizes \(3, 4, 5, 6\).*time first.*mincreshape"):
            read_scan(path, volume=volume)
    flat = _minc1(tmp_path / "t1.mnc", np.zeros((4, 5, 6), np.int16), ("zspace", "yspace", "xspace"), (0, 0, 0),
                  (1, 1, 1), (0.0, 1.0), (0, 1))
    with pytest.raises(SceneError, match="is 3D: 'volume'"):
        read_scan(flat, volume=0)


def test_a_minc2_file_without_h5py_names_what_reads_it(tmp_path):
    """A MINC 2 file is HDF5, which nibabel reads through h5py (not one of rcq's dependencies). Before: "scene
    file 'brain.mnc' is not valid XML ...; it is an HDF5 file: ... save the volume as .npy" (its placement lost).
    Now: it is named a MINC 2 file, with pip install h5py and MINC's conversions."""
    pytest.importorskip("nibabel")
    try:
        import h5py  # noqa: F401
        pytest.skip("h5py installed: nibabel reads MINC 2")
    except ImportError:
        pass
    from rcq.errors import SceneError
    from rcq.io.readers import read_scan

    path = tmp_path / "brain.mnc"
    path.write_bytes(b"\x89HDF\r\n\x1a\n" + bytes(504))
    with pytest.raises(SceneError, match=r"MINC 2 file \(HDF5\).*pip install h5py.*mincconvert brain\.mnc.*mnc2nii"):
        read_scan(str(path))


def test_a_nrrd_with_a_space_dimension_and_no_space_is_said_to_be_read_as_lps(tmp_path):
    """A NRRD whose header gives ``space dimension: 3`` (NRRD's world space without a name), ``space directions``
    and ``space origin: (1,2,3)``, as some converters write it. ITK's reader takes its world axes as LPS:
    the origin lands at RAS (-1, -2, 3), its x and y turned round against a file meant as RAS. Before: silently
    (a named space without patient axes, ``scanner-xyz``, was said); now the same warning, naming the header's
    space dimension and the patient space to write. The placement is ITK's, unchanged: voxel (i, j, k) at RAS
    (-(1 + i), -(2 + j), 3 + 2 k)."""
    from rcq.io.readers import read_scan

    hu = np.arange(24, dtype=np.int16).reshape(2, 3, 4)
    path = _nrrd(tmp_path / "sd.nrrd", hu, [(1, 0, 0), (0, 1, 0), (0, 0, 2)], (1, 2, 3), space="x")
    text = open(path, "rb").read().replace(b"space: x\n", b"space dimension: 3\n")
    open(path, "wb").write(text)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        scan = read_scan(path)
    said = [str(w.message) for w in caught]
    assert len(said) == 1 and "space dimension: 3" in said[0] and "left-posterior-superior (LPS)" in said[0] \
        and "space: right-anterior-superior" in said[0], said
    np.testing.assert_allclose((scan.affine @ [3, 2, 1, 1.0])[:3], [-4.0, -4.0, 5.0])
    np.testing.assert_array_equal(scan.data, hu)


def test_the_readmes_python_example_for_a_scan_runs(tmp_path, monkeypatch):
    """The task's "from Python (``rcq.scan`` API as the README shows)": the README's "Your own data" showed three
    commands and no Python; a user had to read ``rcq/scan/render.py`` to find ``prepare``, ``render_scan``,
    ``render_orbit`` and ``write``. Now it holds a block; this runs it as written, in a folder with a small
    ``ct.nii.gz`` (16 x 12 x 10 HU, 0.7 x 0.7 x 1.5 mm), its image size made 16 pixels and its turntable 4 frames
    (not 72): it writes the image, the turntable and the scene, and returns RGB and opacity."""
    import re
    from pathlib import Path

    import nibabel as nib

    text = (Path(__file__).resolve().parents[1] / "README.md").read_text(encoding="utf-8")
    block = re.search(r"The same from Python \(`rcq\.scan`\):\n\n```python\n(.*?)```", text, re.S)
    assert block, "the README's Python example for a scan"
    code = block.group(1).replace("res=384", "res=16")
    assert code.count('"out/turn.mp4", 72)') == 1
    code = code.replace('"out/turn.mp4", 72)', '"out/turn.mp4", 4)')
    hu = np.full((16, 12, 10), -1000, np.int16)
    hu[4:12, 3:9, 2:8] = 700
    monkeypatch.chdir(tmp_path)
    nib.save(nib.Nifti1Image(hu, np.diag([0.7, 0.7, 1.5, 1.0])), "ct.nii.gz")
    (tmp_path / "out").mkdir()
    space: dict = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        exec(compile(code, "README.md", "exec"), space)  # noqa: S102 - the README's own code
    assert space["img"].shape == (16, 16, 4) and space["img"][..., 3].max() > 0
    for made in ("out/ct.png", "out/turn.mp4", "mine/ct.xml", "mine/data/ct.vol"):
        assert (tmp_path / made).stat().st_size > 0, made


def test_a_folder_holding_a_scan_or_a_zarr_store_is_named(tmp_path):
    """A user gives a folder: a BIDS subject's ``anat/`` (``sub-01_T1w.nii.gz`` and its ``.json`` sidecar), or an
    (OME-)Zarr store, a folder too. rcq reads a folder as a DICOM series; before, both were refused with "folder
    'anat' holds no DICOM series" alone. Now the refusal names the scan file in it (and the command with that
    file), or says it is a Zarr store, which rcq does not read, and how to save one of its arrays as .npy. An
    empty folder is said as before."""
    import nibabel as nib

    from rcq.errors import SceneError
    from rcq.io.readers import read_scan

    anat = tmp_path / "anat"
    anat.mkdir()
    nib.save(nib.Nifti1Image(np.zeros((4, 4, 4), np.int16), np.eye(4)), str(anat / "sub-01_T1w.nii.gz"))
    (anat / "sub-01_T1w.json").write_text('{"RepetitionTime": 2.3}')
    with pytest.raises(SceneError, match=r"holds no DICOM series; it holds sub-01_T1w\.nii\.gz, a scan rcq reads: "
                                         r"give the file, not its folder \(rcq render .*anat/sub-01_T1w\.nii\.gz"):
        read_scan(str(anat))
    store = tmp_path / "cells.zarr"
    store.mkdir()
    (store / ".zgroup").write_text('{"zarr_format": 2}')
    with pytest.raises(SceneError, match=r"it is a Zarr store \(\.zgroup\), which rcq does not read: save one "
                                         r"3D array of it as \.npy .*zarr\.open\('cells\.zarr', mode='r'\)"
                                         r"\['0'\]\[0, 0\]"):
        read_scan(str(store))
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(SceneError, match=r"holds no DICOM series$"):
        read_scan(str(empty))


@pytest.mark.parametrize("name, fmt", [("ct.nii.gz", "it is not a NIfTI file"), ("ct.nii", "it is not a NIfTI file"),
                                       ("ct.nrrd", "it is not a NRRD file"), ("ct.mha", "it is not a MetaImage file"),
                                       ("ct.npy", "is not a NumPy .npy file"), ("ct.dcm", "not a DICOM file"),
                                       ("ct.mnc", "nibabel could not read it as MINC 1")])
@pytest.mark.parametrize("content", ["empty", "html", "gzip html"])
def test_an_empty_file_or_a_saved_web_page_is_said(tmp_path, name, fmt, content):
    """A failed download under the scan's name: ``wget`` of a link behind a sign-in saves the sign-in page as
    ``ct.nii.gz`` (the server may gzip it), an interrupted copy leaves 0 bytes. ``rcq render ct.nii.gz``.
    Before: "could not be read: sitk::ERROR: Unable to determine ImageIO reader for 'ct.nii.gz'" (NIfTI, NRRD,
    MetaImage), "not a DICOM file that GDCM can read" and the others without a word on what the file holds. Now
    the refusal names the format the file is not and says it is empty, or a web page, and to get the file
    again. A file of other bytes (not a download's leftover) is refused as before, without that line."""
    import gzip

    from rcq.errors import SceneError
    from rcq.io.readers import read_scan

    page = b"<!DOCTYPE html>\n<html><head><title>Sign in</title></head><body>Sign in</body></html>\n"
    path = tmp_path / name
    path.write_bytes({"empty": b"", "html": page, "gzip html": gzip.compress(page)}[content])
    said = "it is empty (0 bytes)" if content == "empty" else "it is an HTML page"
    with pytest.raises(SceneError) as caught:
        read_scan(str(path))
    msg = str(caught.value)
    assert fmt in msg and said in msg and ("get the file again" in msg.lower() or "download the file" in msg), msg
    assert "Unable to determine ImageIO reader" not in msg, msg
    path.write_bytes(bytes(range(7, 200)))
    with pytest.raises(SceneError) as caught:
        read_scan(str(path))
    assert "it is empty" not in str(caught.value) and "HTML" not in str(caught.value)


def test_a_raw_file_of_another_layout_gets_the_layouts_its_size_fits(tmp_path):
    """A scanner's raw export: 64 bytes of header, then 8 x 10 x 12 big-endian float32 voxels (3904 bytes).
    ``rcq render ct.raw --shape 8,10,12 --dtype float32 --byte-order big``. Before: "shape 8x10x12 of float32
    needs 3840 bytes after an offset of 0, but the file has 3904" (the numbers alone). Now the refusal adds the
    layouts the size fits: a 64-byte header (--offset 64; 3904 - 3840); with --offset 64 but --shape 8,10,13
    (4160 bytes), 12 slices of 8 x 10 (3840 / 320); as int16 (1920 bytes: the header guess left out, half the
    file), 24 slices or 4-byte voxels. --offset 64 reads it, the marker at x, y, z = (5, 4, 3)."""
    from rcq.errors import SceneError
    from rcq.io.readers import read_scan

    vox = np.zeros((12, 10, 8), ">f4")
    vox[3, 4, 5] = 1.0
    path = tmp_path / "ct.raw"
    path.write_bytes(b"H" * 64 + vox.tobytes())
    raw = {"shape": (8, 10, 12), "dtype": "float32", "byte_order": "big"}
    with pytest.raises(SceneError, match=r"needs 3840 bytes after an offset of 0, but the file has 3904: a header "
                                         r"of 64 bytes before the voxels \(--offset 64; Python: offset=\.\.\.\)\?$"):
        read_scan(str(path), **raw)
    with pytest.raises(SceneError, match=r"needs 4160 bytes after an offset of 64, but the file has 3904 "
                                         r"\(3840 after the offset\): 12 "
                                         r"slices of 8x10 \(--shape 8,10,12\)\?$"):
        read_scan(str(path), **dict(raw, shape=(8, 10, 13)), offset=64)
    with pytest.raises(SceneError, match=r"needs 1920 bytes after an offset of 64, but the file has 3904 "
                                         r"\(3840 after the offset\): 24 slices of 8x10 \(--shape 8,10,24\); "
                                         r"or voxels of 4 bytes \(--dtype float32"):
        read_scan(str(path), **dict(raw, dtype="int16"), offset=64)
    scan = read_scan(str(path), **raw, offset=64)
    assert [tuple(int(v) for v in a[::-1]) for a in np.argwhere(scan.data == 1.0)] == [(5, 4, 3)]


def test_the_render_line_says_a_tf_given_by_raycast(tmp_path, capsys):
    """``rcq render ct.nrrd -o ct.png --raycast tf=window --raycast tf_lo=200 --raycast tf_hi=2000``: the image is
    the window's (the preset's TF replaced), and the line said "rendered ct.nrrd (ct-bone, azimuth 0, ...)", the
    preset alone. Now it says the TF came from --raycast, over the preset (whose shading and unit stay); without
    a TF option the line is as before. So too ``--preset ct-bone@data`` (or ``@LO,HI``): the line said "(ct-bone,
    ...)", whose TF the image no longer shows (rescaled onto the scan's range); now "(ct-bone@data, ...)"."""
    from rcq import cli

    path = _marker_ct(tmp_path)
    out = str(tmp_path / "ct.png")
    common = ["render", path, "-o", out, "--res", "8", "-q", "--preset", "ct-bone"]
    assert cli.main(common + ["--raycast", "tf=window", "--raycast", "tf_lo=200", "--raycast", "tf_hi=2000"]) == 0
    assert "(the TF of --raycast tf=window over preset ct-bone, azimuth 0" in capsys.readouterr().out
    assert cli.main(common + ["--raycast", "tf_points=0 0 0 0 0; 1500 1 1 1 1"]) == 0
    assert "(the TF of --raycast tf_points over preset ct-bone, azimuth 0" in capsys.readouterr().out
    assert cli.main(common) == 0
    assert f"rendered {path} (ct-bone, azimuth 0" in capsys.readouterr().out
    # --preset ct-bone@data: the preset stretched over the scan's range, [-1024, 1500] (said "(ct-bone, ...)")
    for suffix in ("@data", "@-500,500"):
        assert cli.main(common[:-1] + ["ct-bone" + suffix]) == 0
        assert f"rendered {path} (ct-bone{suffix}, azimuth 0" in capsys.readouterr().out


def test_coverage_of_a_back_to_front_scene_is_measured():
    """``rcq.analysis.convergence.coverage`` (``rcq study``'s share of pixels the volume covers) turns the opacity
    AOV on; on a scene composited back to front it failed inside the kernel before ("opacity_aov needs
    compositing='front_to_back'"), and since set_options refuses the pair it would fail there. Now it measures
    front to back (the same opacity) and puts the scene's own options back: the same mask as the front-to-back
    scene's, 69 of the demo's 256 pixels at 16 x 16."""
    import mitsuba as mi

    import rcq.scenes
    from rcq.analysis.convergence import coverage

    scene = mi.load_file(rcq.scenes.path("demo.xml"), res="16")
    front = coverage(scene, 2.0)
    scene.integrator().set_options(compositing="back_to_front")
    back = coverage(scene, 2.0)
    assert 0 < int(front.sum()) < front.size
    np.testing.assert_array_equal(back, front)
    assert scene.integrator().renderer.options.compositing == "back_to_front"
    assert not scene.integrator().renderer.options.opacity_aov


def test_a_philips_par_rec_pair_nibabel_cannot_read_is_named(tmp_path, capsys):
    """A user's Philips MR export, ``scan.PAR`` (a text header) and ``scan.REC`` (the voxels): ``rcq render
    scan.PAR -o s.png`` (or the .REC). Before: "scene file 'scan.PAR' is not valid XML: not well-formed (invalid
    token): line 1, column 1" and nothing more; then (review179) named a PAR/REC pair rcq did not read. Since
    review198 rcq reads PAR/REC through nibabel (test_review198); a header nibabel cannot read (this one holds no
    image lines) is refused as PAR/REC, with nibabel's reason, for either file of the pair. A ``.rec`` without a
    PAR beside it is an MRC tomogram's name (IMOD's): refused as MRC, saying nothing of PAR/REC."""
    from rcq import cli

    (tmp_path / "scan.PAR").write_text("# === DATA DESCRIPTION FILE ========\n#\n# Dataset name: scan\n")
    (tmp_path / "scan.REC").write_bytes(bytes(range(256)))
    for given in ("scan.PAR", "scan.REC"):
        assert cli.main(["render", str(tmp_path / given), "-o", str(tmp_path / "s.png")]) == 2
        err = capsys.readouterr().err
        assert f"scan {str(tmp_path / 'scan.PAR')!r} could not be read as PAR/REC (nibabel: " in err, err
    (tmp_path / "other.rec").write_bytes(bytes(range(256)))
    assert cli.main(["render", str(tmp_path / "other.rec"), "-o", str(tmp_path / "s.png")]) == 2
    err = capsys.readouterr().err
    assert "PAR/REC" not in err and "could not be read as MRC" in err, err


def test_a_raw_file_whose_name_gives_its_layout_is_told_it(tmp_path):
    """The Open SciVis Datasets (and many pipelines) name raw volumes by their layout: ``bonsai_4x5x6_uint8.raw``.
    ``rcq render bonsai_4x5x6_uint8.raw -o b.png``. Before: "raw voxels ... need their layout, and its shape and
    dtype are missing: give the shape (X, Y, Z) and the dtype (e.g. --shape 256,256,128 --dtype int16)", an
    example unrelated to the file. Now the refusal gives the flags its name says, --shape 4,5,6 --dtype uint8,
    which read it (x fastest: the file's value at byte x + 4 y + 20 z is voxel x, y, z); a name without a layout
    keeps the example."""
    from rcq.errors import SceneError
    from rcq.io.readers import read_scan

    path = tmp_path / "bonsai_4x5x6_uint8.raw"
    path.write_bytes(bytes(range(120)))
    with pytest.raises(SceneError, match=r"its name says 4x5x6 uint8: --shape 4,5,6 --dtype uint8 \(Python: "
                                         r"shape=\(4,5,6\), dtype='uint8'\)$"):
        read_scan(str(path))
    scan = read_scan(str(path), shape=(4, 5, 6), dtype="uint8")
    assert scan.data[3, 2, 1] == 1 + 4 * 2 + 20 * 3
    plain = tmp_path / "scan.raw"
    plain.write_bytes(bytes(120))
    with pytest.raises(SceneError, match=r"\(e\.g\. --shape 256,256,128 --dtype int16\)$"):
        read_scan(str(plain))


@pytest.mark.parametrize("name", ["tomo.st", "tomo.ali", "brain.am"])
def test_an_mrc_or_amira_file_is_named(tmp_path, capsys, name):
    """An electron tomogram (MRC: ``.mrc``, IMOD's ``.rec``; the word "MAP " at byte 208 of its 1024-byte header)
    or an Amira/Avizo ``.am`` (its first line ``# AmiraMesh BINARY-LITTLE-ENDIAN 2.1``): ``rcq render tomo.mrc -o
    t.png``. Before: "scene file 'tomo.mrc' is not valid XML: not well-formed (invalid token): line 1, column 0"
    alone. Now the format is named, and how to get a volume rcq reads (Amira's saved as MetaImage or NIfTI; since
    review198 rcq reads MRC named .mrc, .map or .rec: an MRC under IMOD's other names, a tilt series' ``.st``, an
    aligned stack's ``.ali``, is told to be named ``.mrc``)."""
    import struct

    from rcq import cli

    if name.endswith(".am"):
        body = b"# AmiraMesh BINARY-LITTLE-ENDIAN 2.1\n\ndefine Lattice 4 5 6\n\n@1\n" + bytes(120)
        said = "it is an AmiraMesh file (Amira, Avizo), which rcq does not read: save the volume from Amira"
    else:
        head = bytearray(1024)
        struct.pack_into("<4i", head, 0, 4, 5, 6, 2)  # nx, ny, nz, mode 2 (float32)
        head[208:212] = b"MAP "
        body = bytes(head) + bytes(480)
        said = ("it is an MRC file (electron microscopy, tomography): rcq reads MRC maps named .mrc, .map or .rec: "
                "name it 'tomo.mrc' (rcq render tomo.mrc)")
    (tmp_path / name).write_bytes(body)
    assert cli.main(["render", str(tmp_path / name), "-o", str(tmp_path / "t.png")]) == 2
    err = capsys.readouterr().err
    assert said in err, err
