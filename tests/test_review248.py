"""review248: the open world, scenes and scripts written the way other Mitsuba users write them (``mi.load_dict``
media from NumPy grids, meshes, cameras inside and behind the medium, variant switches, the command line on a
project folder of spaces and accents), each checked against volpath or a hand-reasoned image.
"""

from __future__ import annotations

import pytest

from rcq import cli

# ---------------------------------------------------------------------------------------------------------
# 1. a swept <default> that fills what is drawn, with a reference that does not set it

SCENE = """<scene version="3.0.0">
    <default name="spp" value="4"/>
    <default name="res" value="8"/>
    <default name="integrator" value="raycast"/>
    <default name="f" value="2"/>
    <default name="lo" value="0.2"/>
    <default name="density" value="2"/>
    <default name="depth" value="3"/>
    <integrator type="$integrator">
        <float name="samples_per_voxel" value="$f"/>
        <float name="tf_lo" value="$lo"/>
        <integer name="max_depth" value="$depth"/>
    </integrator>
    <sensor type="perspective">
        <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm"><integer name="width" value="$res"/><integer name="height" value="$res"/></film>
    </sensor>
    <shape type="cube">
        <bsdf type="null"/>
        <medium type="heterogeneous" name="interior">
            <volume type="gridvolume" name="sigma_t"><string name="filename" value="g.vol"/></volume>
            <float name="scale" value="$density"/>
        </medium>
    </shape>
</scene>
"""


def test_the_defaults_that_fill_what_is_drawn_are_found(tmp_path):
    """:func:`rcq.io.scene.drawn_defaults` on a scene of the defaults a user writes: ``lo`` fills the raycast
    integrator's ``tf_lo`` (the TF: drawn), ``density`` the medium's ``scale`` (drawn); ``f`` fills
    ``samples_per_voxel`` (how exactly), ``spp`` and ``res`` the sampler and the film, ``integrator`` the
    integrator's type (raycast or another: what the sweep compares), ``depth`` a property raycast's options do not
    name (volpath's ``max_depth``, which a raycast scene would refuse; not raycast's picture): none of those."""
    from rcq.analysis.sweep import DRAWN
    from rcq.io.scene import drawn_defaults

    path = tmp_path / "s.xml"
    path.write_text(SCENE, encoding="utf-8")
    assert drawn_defaults(str(path), DRAWN) == {
        "lo": ["the raycast integrator's tf_lo"], "density": ["<medium type=\"heterogeneous\">'s scale"]}


def test_a_swept_default_that_fills_the_tf_is_said_as_its_option_is(tmp_path, capsys, monkeypatch):
    """A user sweeps the bundled iso scene's own ``<default name="lo">`` (it fills the window TF's ``tf_lo``) over
    f with ``--reference f=16``: the one reference renders the scene's lo = 49.5, and every image is measured
    against it. Before: the lo = 45 images' "RMSE vs reference" was 0.163 at f = 1 and 0.164 at f = 4 (not
    falling with f: the distance between two pictures) without a word, where the same sweep written ``--param
    tf_lo=45,49.5`` warns (review165). Now the default is warned of as its option is, naming what it fills; with
    ``--reference lo=45`` it is not, nor is a swept default of how exactly (``f``, ``samples_per_voxel``'s)."""
    # (session 37: each setting timed by one warm render, not sweep.more_warm's 3 or more, for the default
    # run's time: its warnings are checked here, not the times)
    from rcq.analysis import sweep as _sweep_module

    monkeypatch.setattr(_sweep_module, "WARM_MAX", 1)
    base = ["sweep", "iso", "-D", "res=8", "--param", "f=1,2", "-q"]
    capsys.readouterr()
    assert cli.main(base + ["--param", "lo=45,49.5", "--reference", "f=8", "-o", str(tmp_path / "a")]) == 0
    err = capsys.readouterr().err
    assert ("sweep: --param lo=45,49.5 fills the raycast integrator's tf_lo, which changes what is drawn, and "
            "--reference does not set 'lo'") in err, err
    assert "--reference lo=VALUE" in err, err
    assert cli.main(base + ["--param", "lo=45,49.5", "--reference", "f=8", "--reference", "lo=45",
                            "-o", str(tmp_path / "b")]) == 0
    assert "changes what is drawn" not in capsys.readouterr().err
    assert cli.main(base + ["--reference", "f=8", "-o", str(tmp_path / "c")]) == 0
    assert "changes what is drawn" not in capsys.readouterr().err


# ---------------------------------------------------------------------------------------------------------
# 2. the flags of Mitsuba's own command line


def test_mitsubas_own_flags_are_told_what_rcq_takes(capsys):
    """A user who renders with ``mitsuba -m llvm_ad_rgb -a ../data scene.xml`` typed the same flags to rcq. Before:
    ``rcq: error: unrecognized arguments: -m llvm_ad_rgb`` alone (exit 2), and so for ``-a DIR`` (Mitsuba's resource
    search path) and ``-v``. Now the line says what they are and what rcq takes: ``--variant``, a ``<path>`` in the
    scene, nothing for ``-v``; still exit 2 and nothing rendered. Commands that take no ``--variant`` (``bits``)
    get no such hint."""
    cases = {("-m", "llvm_ad_mono"): "; -m is Mitsuba's variant flag (mitsuba -m); rcq's is --variant llvm_ad_mono",
             ("--mode=llvm_ad_mono",): ("; --mode is Mitsuba's variant flag (mitsuba -m); rcq's is --variant "
                                        "llvm_ad_mono"),
             ("-a", "../data"): ("; -a is Mitsuba's resource search path (mitsuba -a); rcq finds a scene's files as "
                                 "Mitsuba does, in its <path> folders, beside it, then in the working folder: add "
                                 '<path value="../data"/> to the scene'),
             ("-v",): "; -v is Mitsuba's verbosity flag (mitsuba -v); rcq says its steps by default (-q: fewer)"}
    for flags, said in cases.items():
        for command in (["render", "demo", "-o", "x.exr"], ["sweep", "demo", "--param", "f=1,2", "-o", "d"]):
            assert cli.main([*command, *flags]) == 2
            err = capsys.readouterr().err
            assert err.startswith(f"rcq: error: unrecognized arguments: {' '.join(flags)}{said} (see "), err
    assert cli.main(["bits", "--epsilon", "0.1", "--samples-per-voxel", "1", "-m", "x"]) == 2
    assert "Mitsuba's" not in capsys.readouterr().err


# ---------------------------------------------------------------------------------------------------------
# 3. order="preintegrated" on data whose range is far wider than the TF's


def _blob_scene(spike, integrator):
    import mitsuba as mi
    import numpy as np

    T = mi.ScalarTransform4f
    z, y, x = np.mgrid[0:12, 0:12, 0:12].astype(np.float64)
    grid = (np.exp(-(((x - 5.5) / 3) ** 2 + ((y - 5.5) / 3) ** 2 + ((z - 5.5) / 3) ** 2)) * 0.95).astype(np.float32)
    if spike is not None:
        grid[0, 0, 0] = spike  # one voxel (a simulation's spike, a scanner's fill value)
    return mi.load_dict({
        "type": "scene", "integrator": dict({"type": "raycast", "termination": 0.0}, **integrator),
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[0.3, 0.4, -3.5], target=[0, 0, 0], up=[0, 1, 0]),
                   "sampler": {"type": "independent", "sample_count": 2},
                   "film": {"type": "hdrfilm", "width": 12, "height": 12, "rfilter": {"type": "box"}}},
        "env": {"type": "constant"},
        "cube": {"type": "cube", "bsdf": {"type": "null"},
                 "interior": {"type": "heterogeneous",
                              "sigma_t": {"type": "gridvolume", "grid": mi.VolumeGrid(grid[..., None]),
                                          "to_world": T().translate([-1, -1, -1]).scale(2)}}}})


def _warned(points, hi):
    """What ``rcq.renderer._warn_coarse_table`` says (its 'tabulates the TF' warnings) of a linear TF ``points``
    in order='preintegrated' over a grid whose values range over [3.96815e-05, hi] (the blob's least value)."""
    import warnings

    from rcq.options import RaycastOptions
    from rcq.renderer import _warn_coarse_table

    class Range:  # what the warning reads of a grid: its values' range
        def value_range(self):
            return (3.96815e-05, hi)

    with warnings.catch_warnings(record=True) as said:
        warnings.simplefilter("always")
        _warn_coarse_table(Range(), RaycastOptions(tf="linear", tf_points=points, order="preintegrated"))
    return [str(w.message) for w in said if "tabulates the TF" in str(w.message)]


# slow tier (session 35): the renders (5.1 s cold: a 4096-entry table, the f = 64 reference); the default run keeps the
# warning's text on the spiked range, and none on the blob's range nor for the narrow step, in
# ::test_a_stretched_table_is_said_by_the_warnings_own_function
@pytest.mark.slow
def test_a_preintegration_table_stretched_by_outliers_is_said():
    """A user renders a 12^3 blob of values in [0, 0.95] holding one voxel of 1e4 (their simulation's spike) with
    ``order="preintegrated"`` and a 3-point linear TF over [0, 1]. The table spans the data's range [0, 1e4]: its
    4096 entries put 0.2 of them across each of the TF's two intervals, and the image was 0.70 off the converged
    one (post-classified at f = 64) at f = 2 and at f = 16 alike (one voxel of 1e3: 0.096), without a word. Now a
    warning names the table's range, the TF's feature and the entries it gets, and order='post' (whose image here is
    within 0.06 of f = 64's at f = 2). Not warned: the blob without the spike (the table's own rule met), and a
    narrow step of little contrast the largest table leaves coarse (4.3 entries across [0, 0.001], opacity 0 to
    0.001: the bundled self-occlusion scene's TF, there 0.0025 off)."""
    import warnings

    import mitsuba as mi
    import numpy as np

    ramp = {"tf": "linear", "tf_points": "0 0 0 0 0; 0.5 1 0.5 0.2 0.5; 1 0.2 0.4 1 0.2"}

    def render(spike, **options):
        with warnings.catch_warnings(record=True) as said:
            warnings.simplefilter("always")
            img = np.array(mi.render(_blob_scene(spike, dict(ramp, **options)), seed=0))
        return img, [str(w.message) for w in said if "tabulates the TF" in str(w.message)]

    converged, _ = render(1e4, samples_per_voxel=64)
    img, said = render(1e4, order="preintegrated")
    assert np.abs(img - converged).max() > 0.3  # the premise: the coarse table's image
    # the range: the spike, and the blob's least value at its other corners, 0.95 exp(-3 (5.5 / 3)^2) = 3.96815e-05;
    # entries across [0, 0.5]: 0.5 * 4096 / 1e4 = 0.2
    assert len(said) == 1 and ("order='preintegrated' tabulates the TF over the data's range [3.96815e-05, 10000], "
                               "4096 entries at most, and the TF's feature from value 0 to 0.5 gets 0.2 of them, "
                               "where the table's rule takes 12") in said[0], said
    assert "use order='post'" in said[0]
    post, _ = render(1e4)
    assert np.abs(post - converged).max() < 0.06
    assert render(None, order="preintegrated")[1] == []
    # the step on the blob's range, read by the warning's own function (a render would build a 4096-entry table
    # for nothing: 20 s on a loaded machine); the ramp on the spiked range through it too, as the render said
    warned = _warned

    assert warned("0 0 0 0 0; 0.001 1 1 1 0.001; 1 1 1 1 1", 0.95) == []
    assert warned(ramp["tf_points"], 1e4) == said


def test_a_stretched_table_is_said_by_the_warnings_own_function():
    """The warning of the test above without its renders (session 35): ``rcq.renderer._warn_coarse_table`` on the
    spiked blob's range [3.96815e-05, 1e4] and the 3-point ramp says the table's range, the feature's 0.2 entries
    (0.5 * 4096 / 1e4) against the rule's 12, and order='post'; on the blob's own range [3.96815e-05, 0.95] it says
    nothing, nor for the narrow step of little contrast. Can fail: a warning that read the TF's range, not the
    data's, would say nothing of the spike."""
    warned = _warned

    ramp = "0 0 0 0 0; 0.5 1 0.5 0.2 0.5; 1 0.2 0.4 1 0.2"
    said = warned(ramp, 1e4)
    assert len(said) == 1 and ("order='preintegrated' tabulates the TF over the data's range [3.96815e-05, 10000], "
                               "4096 entries at most, and the TF's feature from value 0 to 0.5 gets 0.2 of them, "
                               "where the table's rule takes 12") in said[0], said
    assert "use order='post'" in said[0]
    assert warned(ramp, 0.95) == []
    assert warned("0 0 0 0 0; 0.001 1 1 1 0.001; 1 1 1 1 1", 0.95) == []


# ---------------------------------------------------------------------------------------------------------
# 4. data_format="uint8" on data whose range a few outliers stretch


def test_uint8_levels_merged_by_outliers_are_said():
    """A user halves and halves again their grid's memory with ``data_format="uint8"`` (256 levels over the data's
    range) on the 12^3 blob of values in [0, 0.95] that holds one voxel of 1e3: the levels are 3.92 apart, the
    blob's 37 distinct values fall on 2 of them, and the image was 0.84 off float32's under the 3-point TF over
    [0, 1] (0.55 in physical mode), silently. Now a warning names the range, the step and the levels the values fall
    on, and float16 (whose image here is within 1e-3 of float32's). Not said: the blob without the spike (its values
    on 32 levels or more), a 0/1 mask and labels 0 to 10 (each value a level of its own)."""
    import warnings

    import mitsuba as mi
    import numpy as np

    ramp = {"tf": "linear", "tf_points": "0 0 0 0 0; 0.5 1 0.5 0.2 0.5; 1 0.2 0.4 1 0.2"}

    def render(spike, **options):
        with warnings.catch_warnings(record=True) as said:
            warnings.simplefilter("always")
            img = np.array(mi.render(_blob_scene(spike, dict(ramp, **options)), seed=0))
        return img, [str(w.message) for w in said if "data_format='uint8' spreads" in str(w.message)]

    full, _ = render(1e3)
    img, said = render(1e3, data_format="uint8")
    assert np.abs(img - full).max() > 0.5  # the premise: the merged levels' image
    # the step: (1e3 - 3.96815e-05) / 255 = 3.92; the blob's values (below 0.95 < step / 2) all code 0, the spike 255
    assert len(said) == 1 and ("data_format='uint8' spreads its 256 levels over the data's range [3.96815e-05, 1000] "
                               "(steps of 3.92), and the grid's 37 distinct values fall on 2 of them") in said[0], said
    assert "use data_format='float16'" in said[0]
    half, none = render(1e3, data_format="float16")
    assert np.abs(half - full).max() < 1e-3 and none == []
    assert render(None, data_format="uint8")[1] == []

    from rcq.volume.lookup import _warn_merged_levels

    def warned(values):
        lo, hi = float(values.min()), float(values.max())
        step = (hi - lo) / 255.0
        codes = np.clip(np.rint((values - lo) / step), 0, 255).astype(np.uint8)
        with warnings.catch_warnings(record=True) as said:
            warnings.simplefilter("always")
            _warn_merged_levels(values, codes, lo, step)
        return [str(w.message) for w in said]

    rng = np.random.default_rng(248)
    assert warned(rng.integers(0, 2, (8, 8, 8)).astype(np.float32)) == []  # a mask
    assert warned(rng.integers(0, 11, (8, 8, 8)).astype(np.float32)) == []  # labels
    spiked = rng.random((8, 8, 8)).astype(np.float32)
    spiked[0, 0, 0] = 1e3
    assert len(warned(spiked)) == 1  # 511 distinct values on 2 levels
