"""Review 81: follow-ups to volpath's dense-medium messages (reviews 73 and 78) and to two hints: the time
said for volpath's null collisions, the hint of a volpath-only option given to raycast on the command line,
and the 4D-volume hint of a DICOM series."""

import numpy as np
import pytest

import rcq.scenes
from rcq.errors import OptionError

# ---------------------------------------------------------------------------------------------------------
# 1. the time said for volpath's null collisions: a measured range, not "at least" at an assumed 2e6 a second


def _fmt(seconds):
    """The twin of ``collisions.duration``: the largest unit of which there are at least two."""
    for unit, size in (("days", 86400.0), ("hours", 3600.0), ("minutes", 60.0)):
        if seconds >= 2 * size:
            return f"{seconds / size:.0f} {unit}"
    return f"{seconds:.0f} s"


def test_render_warning_says_the_measured_range_of_times():
    """``rcq render absorb.xml -D integrator=volpath -D scale=1e7 -D res=32 --spp 64``: the warning said "at
    2 million a second at least 4 minutes" (5.6e8 expected null collisions / 2e6), but volpath's measured
    rate falls with the density (review73: 4.0e6, 1.1e6, 2.7e5 a second at scales 6, 1e3, 1e5; review81 idle:
    3.0e6 at 265 a path down to 5.8e5-6.4e5 at 2.7e3-7e3 a path), so "at least" from 2e6 was no bound at all
    (a compare said "at least 2 s" and took 29 s). Now the warning says the range from the fastest rate
    measured at 100 or more a path (3e6) to the slowest (2.5e5): total / 3e6 to total / 2.5e5, here
    3 minutes to 38 minutes (3 s to 35 s a sample a pixel), and says that it is a range of measured rates."""
    import mitsuba as mi

    from rcq.analysis import collisions
    from rcq.io.scene import load_scene_with

    assert (collisions.RATE_FAST, collisions.RATE_SLOW) == (3e6, 2.5e5)
    dense = load_scene_with(rcq.scenes.path("absorb.xml"), {"scale": "1e7", "res": "32"})
    est = collisions.render_estimate(dense, 64)
    warning = collisions.render_warning(dense, mi.load_dict({"type": "volpath"}), 64)
    total = est["total"]
    assert 4e8 < total < 8e8, est
    said = f"{_fmt(total / 3e6)} to {_fmt(total / 2.5e5)}"
    assert said in warning and said.endswith("minutes"), (said, warning)
    assert f"({_fmt(total / 64 / 3e6)} to {_fmt(total / 64 / 2.5e5)} a sample a pixel)" in warning, warning
    assert "at 0.25 to 3 million a second (the slowest and fastest measured" in warning, warning
    assert "at least" not in warning and "2 million" not in warning, warning
    # the warning waits for a minute at the fast end: est["seconds"] is total / 3e6
    assert est["seconds"] == pytest.approx(total / 3e6, rel=1e-12)
    assert est["seconds_slow"] == pytest.approx(total / 2.5e5, rel=1e-12)


def test_compare_refusal_says_the_measured_range_of_times():
    """``rcq compare absorb.xml -D scale=3e4 --quick --res 8``: refused, saying "at 2 million a second (2 LLVM
    cores) that is at least N s" (and at least M s at --volpath-spp 1). Now it says the range total / 3e6 to
    total / 2.5e5 of the estimate's count in compare's paths, and the same for the 9 paths of --volpath-spp 1;
    with --allow-slow-volpath the NOTE says the same range."""
    import mitsuba as mi

    from rcq.analysis.collisions import expected_null_collisions
    from rcq.analysis.compare import dense_medium_check, volpath_paths
    from rcq.io.scene import load_scene_with

    scene = load_scene_with(rcq.scenes.path("absorb.xml"), {"scale": "3e4", "res": "8"})
    grids = mi.load_dict({"type": "raycast"}).renderer.grids(scene)
    n = expected_null_collisions(scene, grids)
    mask = np.ones(n.shape, bool)
    with pytest.raises(OptionError) as e:
        dense_medium_check(scene, grids, mask, True, lambda s: None)
    msg = str(e.value)
    total = float(n.sum()) * volpath_paths(True)
    one = float(n.sum()) * volpath_paths(True, 1)
    assert f"that is {_fmt(total / 3e6)} to {_fmt(total / 2.5e5)} of kernels" in msg, msg
    assert f"{volpath_paths(True, 1)} paths a pixel, {_fmt(one / 3e6)} to {_fmt(one / 2.5e5)};" in msg, msg
    assert "at least" not in msg and "2 million" not in msg, msg
    notes = []
    out = dense_medium_check(scene, grids, mask, True, notes.append, allow=True)
    assert out["total"] == pytest.approx(total, rel=1e-12)
    assert len(notes) == 1 and f"{_fmt(total / 3e6)} to {_fmt(total / 2.5e5)} of volpath renders" in notes[0], notes


# ---------------------------------------------------------------------------------------------------------
# 2. a volpath-only option given to raycast on the command line


@pytest.mark.parametrize("name", ["rr_depth"])  # (review311: max_depth is raycast's now, checked: below)
def test_a_path_tracer_option_on_the_command_line_is_told_to_drop_the_flag(tmp_path, name, capsys):
    """``rcq render absorb.xml --raycast max_depth=3``: refused (exit 2) with "--raycast max_depth=3:" first
    (review80), but its hint went on "remove it from the raycast integrator, or keep the scene's and render
    with rcq render --integrator raycast", an XML integrator's advice for a flag the user typed. Now it says
    the option is a path tracer's, which raycast has none of, and to drop the flag; the same name in a scene's
    ``<integrator type="raycast">`` keeps the XML hint."""
    from rcq import cli  # (session 36: in process, not a subprocess: the message is the property, not the process)

    rc = cli.main(["render", rcq.scenes.path("absorb.xml"), "-o", str(tmp_path / "x.exr"), "-D", "res=8",
                   "--raycast", f"{name}=3"])
    err = capsys.readouterr().err
    assert rc == 2, (rc, err[-2000:])
    assert f"rcq: error: --raycast {name}=3: {name!r} is a path tracer's option" in err, err
    assert f"drop --raycast {name}=3" in err and "remove it from the raycast integrator" not in err, err
    assert not (tmp_path / "x.exr").exists()
    from rcq.options import RaycastOptions

    with pytest.raises(OptionError, match="remove it from the raycast integrator"):
        RaycastOptions(**{name: 3})


def test_max_depth_on_the_command_line_is_checked_against_the_scene(tmp_path, capsys):
    """review311: ``--raycast max_depth=3`` was refused as a path tracer's option (above). raycast takes it now
    and checks it at the render: absorb.xml absorbs only (albedo 0), where any max_depth from 1 (or -1) is
    volpath's image of it: rendered (exit 0); scatter.xml's medium scatters, where raycast computes max_depth 2:
    ``-D integrator=raycast --raycast max_depth=3`` refused (exit 2), naming max_depth=3, 2 and single scattering,
    nothing written."""
    from rcq import cli  # (session 36: in process, not two subprocesses: exit codes and messages are main's)

    def run(scene, out, *extra):
        rc = cli.main(["render", rcq.scenes.path(scene), "-o", str(out), "-D", "res=8", "-D", "spp=1", *extra,
                       "--raycast", "max_depth=3"])
        return rc, capsys.readouterr().err

    rc, err = run("absorb.xml", tmp_path / "a.exr")
    assert rc == 0 and (tmp_path / "a.exr").is_file(), err[-2000:]
    rc, err = run("scatter.xml", tmp_path / "s.exr", "-D", "integrator=raycast")
    assert rc == 2, (rc, err[-2000:])
    assert "max_depth=3" in err and "max_depth=2" in err and "single scattering" in err
    assert not (tmp_path / "s.exr").exists()


# ---------------------------------------------------------------------------------------------------------
# 3. the 4D-volume hint of a DICOM series


def _multiframe_series(folder, volumes=3):
    """``volumes`` multi-frame DICOM files (4 frames of 5 x 6, int16) of one series, Temporal Position
    Identifier 1 to ``volumes``: ITK's series reader takes them for the volumes of a 4D image, (6, 5, 4, 3).
    Voxel value 100 * volume + its index in the volume."""
    import SimpleITK as sitk

    folder.mkdir()
    uid = "1.2.826.0.1.3680043.2.1125.1.81"
    writer = sitk.ImageFileWriter()
    writer.KeepOriginalImageUIDOn()
    for t in range(volumes):
        img = sitk.GetImageFromArray((np.arange(4 * 5 * 6).reshape(4, 5, 6) + 100 * t).astype(np.int16))
        for tag, value in (("0008|0060", "CT"), ("0020|000d", uid + ".1"), ("0020|000e", uid + ".2"),
                           ("0020|0013", str(t + 1)), ("0008|0018", f"{uid}.3.{t + 1}"), ("0020|0100", str(t + 1))):
            img.SetMetaData(tag, value)
        writer.SetFileName(str(folder / f"t{t}.dcm"))
        writer.Execute(img)
    return str(folder)


def test_the_4d_hint_of_a_dicom_series_runs_and_writes_one_volume(tmp_path, monkeypatch):
    """A DICOM series that ITK reads as 4D (a folder of 3 multi-frame files, one series: (6, 5, 4, 3)) and
    rcq's 4D refusal's "extract one (e.g. ...)". Before: "SimpleITK: sitk.WriteImage(sitk.ReadImage(path)[:, :,
    :, 0], 'one.dicom')": sitk.ReadImage refuses a folder, and a 3D volume written as one '.dicom' file is
    not what a user can feed back. Now the hint reads the series with ITK's series reader and writes the first
    volume as NIfTI ('one.nii.gz'): run as given (path = the folder), it writes a 3D volume of 6 x 5 x 4
    voxels, values 0 to 119 (the first file's), which read_scan reads."""
    import SimpleITK as sitk

    from rcq.io.readers import _one_volume_hint, read_scan

    folder = _multiframe_series(tmp_path / "series")
    hint = _one_volume_hint(folder, "dicom", 4)
    assert "one.dicom" not in hint and "'one.nii.gz'" in hint and hint.startswith("SimpleITK: "), hint
    code = hint[len("SimpleITK: "):].split(", then ")[0]
    monkeypatch.chdir(tmp_path)
    exec(code, {"sitk": sitk, "path": folder})  # noqa: S102 - the hint's code, as a user runs it
    one = read_scan(str(tmp_path / "one.nii.gz"))
    assert one.shape_xyz == (6, 5, 4), one.shape_xyz
    assert (one.data.min(), one.data.max()) == (0, 119)
    # other formats keep their own: a NIfTI's hint is nibabel's, an MHA's writes an MHA
    assert _one_volume_hint(str(tmp_path / "x.mha"), "mha", 4).endswith("[:, :, :, 0], 'one.mha')")
