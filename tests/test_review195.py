"""review195: three loose ends of session 22's user checks.

1. A warning said many times: ``rcq.analysis.study.run_study`` of a scene whose medium has ``scale`` 2 under a TF
   said "the medium's scale (2) ... has no effect with a transfer function" 4 times from Python (each
   ``warnings.catch_warnings()`` that quiets a render's option checks resets Python's once-per-place registries);
   review189 had fixed it at the CLI alone. Now ``rcq.errors.warnings_once`` says each text once per call of
   study, sweep, compare, fit and precision, and once per command at the CLI (one mechanism for both).
2. ``rcq scene SCAN`` wrote the scan where it lies while ``rcq render SCAN`` centres it (the README's rule: the
   image is the same wherever the scan lies): ``mi.load_file`` of the scene of a scan 0.38 m from the origin
   rendered up to 6.5e-6 off ``rcq render``'s image in 188 to 195 of its 1024 values (16 x 16 x 4). Now both
   centre it (the offset in the XML's comment), and the images are the same bits.
3. ``rcq study SCAN`` studied ``rcq scene``'s defaults alone (``--preset``, ``--raycast`` ...: exit 2,
   "unrecognized arguments"). Now it takes the flags ``rcq render SCAN`` takes, written into the studied scene,
   and they reach every render of the study; given to a study of no scan they are refused by name.
"""

from __future__ import annotations

import os
import warnings

import numpy as np
import pytest

from rcq.errors import warnings_once
from tests.test_review180 import _user_scene, small  # noqa: F401 (small: a fixture)


def _scaled_scene(folder) -> str:
    """review180's hand-written blob scene (a linear TF) with ``<float name="scale" value="2"/>`` in its medium."""
    path = _user_scene(str(folder))
    text = open(path, encoding="utf-8").read()
    text = text.replace('<medium type="heterogeneous" name="interior">',
                        '<medium type="heterogeneous" name="interior"><float name="scale" value="2"/>')
    assert 'value="2"' in text
    open(path, "w", encoding="utf-8").write(text)
    return path


def test_a_python_study_says_a_repeated_warning_once(tmp_path, small, monkeypatch):  # noqa: F811
    """``rcq.analysis.study.run_study(DIR, quick=True, scene=blob.xml, res=16)`` from Python, its warnings
    recorded under Python's default filter (once per place). Before: the scale line 4 times (the study's
    scene check, the samples section's reference and timed renders, the interpolation section's), measured
    with these cut-down settings; now once, and still said (the check could pass by saying nothing).

    Session 35: the study's scene check and its samples section alone (its interpolation and bits sections left
    out): with warnings_once made a pass-through the line comes twice there (checked: this test fails), once
    now."""
    from rcq.analysis import plots
    from rcq.analysis import study as st

    monkeypatch.setattr(st, "SCENE_SECTIONS", ("samples",))
    # (session 35: the section's charts not drawn, matplotlib's, the bits section's 2.4 of 3.8 s in test_review312;
    # what is checked is the warnings)
    for name in ("error_vs_bits_plot", "image_strip", "rate_error_plot"):
        monkeypatch.setattr(plots, name, lambda *a, **k: None)

    path = _scaled_scene(tmp_path)
    with warnings.catch_warnings(record=True) as said:
        warnings.simplefilter("default")
        st.run_study(str(tmp_path / "out"), quick=True, scene=path, res=16, progress=lambda *_: None)
    scale = [str(w.message) for w in said if "scale (2)" in str(w.message)]
    assert len(scale) == 1, scale


def test_warnings_once_drops_repeats_only_and_keeps_the_filters():
    """The helper alone. Within one block: texts a, b, a, b, c (and a of another category) under "always" are
    shown as a, b, c, a-as-DeprecationWarning: a repeat of a shown text is dropped, a different text or category
    is not. An "ignore" filter still hides (nothing shown, and the text is not marked as said: shown later when
    the filter is lifted); an "error" filter still raises. As a decorator the record is one call's: a second
    call says the same text again."""
    with warnings.catch_warnings(record=True) as said:
        warnings.simplefilter("always")
        with warnings_once():
            for m in ("a", "b", "a", "b", "c"):
                warnings.warn(m, UserWarning, stacklevel=1)
            warnings.warn("a", DeprecationWarning, stacklevel=1)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                warnings.warn("d", UserWarning, stacklevel=1)
            warnings.warn("d", UserWarning, stacklevel=1)
            with warnings.catch_warnings():
                warnings.simplefilter("error")
                with pytest.raises(UserWarning):
                    warnings.warn("e", UserWarning, stacklevel=1)
    assert [(str(w.message), w.category) for w in said] == [
        ("a", UserWarning), ("b", UserWarning), ("c", UserWarning), ("a", DeprecationWarning), ("d", UserWarning)]

    @warnings_once()
    def run():
        for _ in range(3):
            with warnings.catch_warnings():  # as a study's render does: Python's registries reset
                warnings.simplefilter("default")
                warnings.warn("x", UserWarning, stacklevel=1)

    with warnings.catch_warnings(record=True) as said:
        warnings.simplefilter("always")
        run()
        run()
    assert [str(w.message) for w in said] == ["x", "x"]


def test_warnings_once_gives_back_the_showwarning_there_was():
    """After the block (and after an error in it) ``warnings.showwarning`` is the one before it."""
    before = warnings.showwarning
    with pytest.raises(ZeroDivisionError):
        with warnings_once():
            assert warnings.showwarning is not before
            raise ZeroDivisionError
    assert warnings.showwarning is before


def _off_centre_scan(folder, ext) -> str:
    """A 16 x 14 x 12 int16 ramp (0 to 1000; 1000 (0.6 x/15 + 0.3 y/13 + 0.1 z/11)) written by SimpleITK as a
    .nrrd or .mhd with anisotropic 0.7 x 0.9 x 2.5 mm voxels and its space origin at (-120.3, 341.7, 95.2) mm (LPS):
    its box's centre (115.05, -347.55, 108.95) mm RAS, 0.38 m from the origin, not far enough for rcq's float32
    warning (about 12 m at these voxels)."""
    import SimpleITK as sitk

    z, y, x = np.mgrid[0:12, 0:14, 0:16]
    data = (1000 * (0.6 * x / 15 + 0.3 * y / 13 + 0.1 * z / 11)).astype(np.int16)  # [z, y, x]
    img = sitk.GetImageFromArray(data)
    img.SetSpacing((0.7, 0.9, 2.5))
    img.SetOrigin((-120.3, 341.7, 95.2))
    path = os.path.join(str(folder), "ct" + ext)
    sitk.WriteImage(img, path)
    return path


@pytest.mark.parametrize("ext", [".nrrd", ".mhd"])
def test_the_scene_of_a_scan_off_the_origin_renders_rcq_renders_image(tmp_path, monkeypatch, capsys, ext):
    """``rcq render ct.nrrd --res 16 -o r.exr`` and ``rcq scene ct.nrrd --res 16 -o s/ct.xml``, then
    ``mi.render(mi.load_file("s/ct.xml"))``. Before: the scene placed the box where the header puts it and its
    image was up to 6.5e-6 off render's in 188 to 195 of its 1024 values (16 x 16 pixels, 4 channels; both
    formats); now every channel (RGB and the opacity AOV) the same bits, the scene's grid centred on the origin
    (its ``to_world`` maps the unit cube's centre to 0), the offset to the scanner's coordinates in the XML's
    comment, and no warning (0.38 m is near enough for float32)."""
    import xml.etree.ElementTree as ET

    import mitsuba as mi

    from rcq import cli
    from rcq.io.images import read_exr

    monkeypatch.chdir(tmp_path)
    scan = _off_centre_scan(tmp_path, ext)
    assert cli.main(["render", scan, "--res", "16", "-o", "r.exr", "-q"]) == 0
    assert cli.main(["scene", scan, "--res", "16", "-o", "s/ct.xml", "-q"]) == 0
    assert "warning" not in capsys.readouterr().err
    mine = read_exr("r.exr")
    loaded = np.array(mi.render(mi.load_file("s/ct.xml")))
    assert loaded.shape == mine.shape == (16, 16, 4)
    assert mine[..., 3].max() > 0.1  # (the volume is in view)
    np.testing.assert_array_equal(loaded, mine)
    text = open("s/ct.xml", encoding="utf-8").read()
    assert "the scanner's coordinates are these plus (115.05, -347.55, 108.95) mm" in text
    (grid,) = [v for v in ET.parse("s/ct.xml").getroot().iter("volume") if v.get("name") == "sigma_t"]
    to_world = np.array([float(v) for v in grid.find("transform/matrix").get("value").split()]).reshape(4, 4)
    np.testing.assert_allclose(to_world @ [0.5, 0.5, 0.5, 1.0], [0, 0, 0, 1], atol=1e-9)  # the box's centre


def _recorded_options(monkeypatch) -> list:
    """The raycast options of every integrator the study renders with (:meth:`Study._raycast`, the one place its
    sections' and reference's integrators are made), and the sample counts of the scene they render."""
    from rcq.analysis import study as st

    seen, made, spp = [], st.Study._raycast, set()

    def recording(self, **changes):
        integrator = made(self, **changes)
        seen.append(integrator.renderer.options)
        spp.add(self.user_scene()[0].sensors()[0].sampler().sample_count())
        return integrator

    monkeypatch.setattr(st.Study, "_raycast", recording)
    return seen, spp


def _bits_renders_uncut(seen):
    """Take out of ``seen`` the bits section's front-to-back renders, which review306 renders at termination 0 on
    purpose (the float image and each fixed-point buffer alike: the section asks the buffer's precision, not the
    cut's), after checking that they are exactly those: front to back, every fixed-point one among them, one float."""
    cut = [o for o in seen if o.termination == 0.0]
    assert cut and all(o.compositing == "front_to_back" for o in cut), [(o.compositing, o.termination) for o in cut]
    assert any(o.accumulation_bits > 0 for o in cut) and sum(o.accumulation_bits == 0 for o in cut) <= 1
    assert all(o.termination == 0.0 for o in seen if o.accumulation_bits > 0 and o.compositing == "front_to_back")
    seen[:] = [o for o in seen if o.termination != 0.0]


def test_a_scans_study_takes_render_scans_flags(tmp_path, monkeypatch, capsys, small):  # noqa: F811
    """``rcq study ct.nrrd -o st --quick --res 16 --preset window:400,500 --raycast shading=none --raycast
    termination=0.5 --spp 2`` (a radiology window in place of the auto preset, mr-generic with Phong shading, an
    early termination at transmittance 0.5, 2 samples a pixel). Before: exit 2, "unrecognized arguments:
    --preset window:400,500 ...". Now exit 0; the studied scene (st/scene/scan.xml) holds them, and every one of
    the study's renders (15 integrators with these cut-down settings: the reference, each order and rate, each
    interpolation, each number of bits) has shading 'none', termination 0.5 and the window's TF (points at 300
    and 700, its level 500 -+ width/2), and its scene 2 samples a pixel, where the study without the flags
    renders Phong shading, termination 1e-3 and 1 sample. The progress line names the preset and the options
    taken. (review306: the bits section's front-to-back renders at termination 0, checked and set aside.)"""
    import xml.etree.ElementTree as ET

    from rcq import cli
    from tests.conftest import no_figures

    no_figures(monkeypatch)  # (session 37: the studies' figures, empty files; their options are what is read)
    monkeypatch.chdir(tmp_path)
    scan = _off_centre_scan(tmp_path, ".nrrd")
    seen, spp = _recorded_options(monkeypatch)
    flags = ["--preset", "window:400,500", "--raycast", "shading=none", "--raycast", "termination=0.5", "--spp", "2"]
    assert cli.main(["study", scan, "-o", "st", "--quick", "--res", "16", *flags]) == 0, capsys.readouterr().err
    out = capsys.readouterr().out
    assert "--raycast shading=none, termination=0.5" in out and "window" in out, out
    (node,) = ET.parse("st/scene/scan.xml").getroot().iter("integrator")
    props = {c.get("name"): c.get("value") for c in node}
    assert props["shading"] == "none" and props["termination"] == "0.5", props
    _bits_renders_uncut(seen)
    assert len(seen) >= 5, len(seen)
    for o in seen:
        assert o.shading == "none" and o.termination == 0.5, (o.shading, o.termination)
        xs = [row[0] for row in o.tf.points]
        assert min(xs) == pytest.approx(300.0) and max(xs) == pytest.approx(700.0), xs
    assert spp == {2}, spp

    seen.clear()
    spp.clear()
    assert cli.main(["study", scan, "-o", "plain", "--quick", "--res", "16"]) == 0
    _bits_renders_uncut(seen)
    assert seen and all(o.shading == "phong" and o.termination == 1e-3 for o in seen)
    assert spp == {1}, spp


@pytest.mark.parametrize("args, why", [
    (["study", "-o", "rep", "--preset", "ct-bone"], "the report's study renders its bundled scenes"),
    (["study", "SCENE", "-o", "out", "--raycast", "shading=none", "--spacing", "1"], "is no scan: the study of an XML"),
])
def test_a_scans_study_flags_are_refused_for_a_study_of_no_scan(tmp_path, monkeypatch, capsys, args, why):
    """``rcq study -o rep --preset ct-bone`` (the report's study) and ``rcq study blob.xml -o out --raycast
    shading=none --spacing 1`` (an XML scene): exit 2, naming the flags given and why (the report's scenes keep
    their own settings; an XML scene's study takes its integrator's options from the XML), and no folder made."""
    from rcq import cli

    monkeypatch.chdir(tmp_path)
    args = [_user_scene(str(tmp_path)) if a == "SCENE" else a for a in args]
    assert cli.main(args) == 2
    err = capsys.readouterr().err
    named = [a for a in args if a.startswith("--")]
    assert all(a in err for a in named) and "flags of a scan's study" in err and why in err, err
    assert not (tmp_path / args[args.index("-o") + 1]).exists()


def test_the_scan_flags_list_has_the_parsers_defaults():
    """The study's ``scan_flags`` (what counts as "given"; review221: from the parser, once a dict of its own)
    holds each flag's default as the study's parser has it, and every scan flag of ``rcq render`` but --res (the
    study's own) is among them, with --raycast and --spp: a flag added to the scan flags and not to the list would
    be taken silently by an XML scene's study."""
    from rcq import cli

    parser = cli.build_parser()
    study = parser.parse_args(["study", "-o", "x"])
    assert {k: getattr(study, k) for k in study.scan_flags} == study.scan_flags
    sub = next(a for a in parser._actions if a.dest == "command")
    scan_group = next(g for g in sub.choices["render"]._action_groups if g.title == "scans")
    names = {a.dest for a in scan_group._group_actions} - {"res"}
    assert names | {"raycast", "spp"} == set(study.scan_flags), names
