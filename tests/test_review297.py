"""review297: review295's findings 2-4 (a false flat-TF warning on a fog, ...)."""
import numpy as np

from rcq.optics import transfer
from rcq.scan import check

#: scenes/fog.xml's TF (fog 0.004): transparent at 0, a grey-blue fog of opacity 0.004 from 1 to 100, an opaque
#: orange block from 101 to 200
FOG = "0 0 0 0 0; 1 0.4 0.4 0.45 0.004; 100 0.4 0.4 0.45 0.004; 101 1 0.6 0.2 1; 200 1 0.6 0.2 1"


def _noise(lo, hi, seed=1):
    d = np.random.default_rng(seed).uniform(lo, hi, (16, 16, 16)).astype(np.float32)
    d[0, 0, 0], d[-1, -1, -1] = lo, hi  # the exact ends: the range is [lo, hi] itself
    return d


def _flat(said):
    return [w for w in said if "nearly constant over the data's range" in w]


def test_a_fog_constant_on_purpose_gets_no_flat_warning(monkeypatch):
    """``rcq render fog.xml -D res=16`` with fog.xml's grid replaced by noise in [1, 100] (review295) printed "the
    transfer function is nearly constant over the data's range ... give a preset or TF whose range spans the
    data's" while the TF's points span [0, 200]: over [1, 100] fog.xml's TF is constant (opacity 0.004, colour
    (0.4, 0.4, 0.45)) between its own points 1 and 100, a fog on purpose. Likewise a one-point TF (constant
    everywhere) on any data. Now: the data's range widened out to the enclosing points ([1, 100] here: the points
    1 and 100 themselves; [0, 100] for the one-point TF at 0, no point above 100: that side stays) is flat too:
    no warning. Before (FLAT_BY_DESIGN False): warned, both."""
    fog = transfer.LinearTF(transfer.parse_points(FOG))
    one = transfer.LinearTF(transfer.parse_points("0 0.5 0.5 0.5 0.1"))
    d = _noise(1.0, 100.0)
    assert check._enclosing_points(fog, 1.0, 100.0) == (1.0, 100.0)
    assert check._enclosing_points(one, 1.0, 100.0) == (0.0, 100.0)
    assert _flat(check.tf_warnings(d, fog)) == [] and _flat(check.tf_warnings(d, one)) == []
    monkeypatch.setattr(check, "FLAT_BY_DESIGN", False)
    assert len(_flat(check.tf_warnings(d, fog))) == 1 and len(_flat(check.tf_warnings(d, one))) == 1


def test_the_enclosing_points_at_hard_inputs():
    """A data range strictly between points widens to them ([10, 20] in a TF of points 0, 50, 100: [0, 50]); on
    points exactly, it stays ([0, 50]); beyond every point on a side, that side stays ([150, 160]: the last point
    100 below, nothing above: [100, 160]); a window's ends count as its points."""
    lin = transfer.LinearTF(np.array([[0, 0, 0, 0, 0], [50, .5, .5, .5, .5], [100, 1, 1, 1, 1]], np.float64))
    assert check._enclosing_points(lin, 10.0, 20.0) == (0.0, 50.0)
    assert check._enclosing_points(lin, 0.0, 50.0) == (0.0, 50.0)
    assert check._enclosing_points(lin, 150.0, 160.0) == (100.0, 160.0)
    assert check._enclosing_points(lin, -5.0, -1.0) == (-5.0, 0.0)
    w = transfer.WindowTF(lo=-1.0, hi=2.0, alpha=0.5, color=(1.0, 1.0, 1.0), outside_color=(0.0, 0.0, 0.0))
    assert check._enclosing_points(w, 0.0, 1.0) == (-1.0, 2.0)


def test_a_ramp_narrower_than_the_data_still_warns():
    """review292's case in small, not constant by design: a TF ramping from opacity 0.5 at 0 to 0.6 at 1000
    (colour grey) on data in [500, 500.01]: over the data the opacity moves by 1e-6, flat (bound
    1e-6 / (0.5 * ln 2) ~ 3e-6 < 1/255); out to its points [0, 1000] it moves by 0.1: not flat, so the warning
    stands, with and without the widening (review292's ct-bone case: tests/test_review292.py)."""
    tf = transfer.LinearTF(np.array([[0, .5, .5, .5, .5], [1000, .5, .5, .5, .6]], np.float64))
    d = _noise(500.0, 500.01)
    assert check._enclosing_points(tf, 500.0, float(d.max())) == (0.0, 1000.0)
    assert len(_flat(check.tf_warnings(d, tf))) == 1


def test_alpha_on_a_nested_raycast_gives_advice_that_works(tmp_path, capsys):
    """``rcq render s.xml --alpha`` of a raycast nested in an aov without opacity_aov (review295) said "set raycast's
    opacity_aov=true (--raycast opacity_aov=true)"; doing that is refused (review294: the aov fixed its channels at
    load), whose advice, opacity_aov in the scene, met review287's "render without --alpha": a loop. Now the nested
    message comes whenever the raycast is nested: set opacity_aov in the scene file's nested raycast, and render
    without --alpha (its opacity is the aov's channel main.opacity, not a fourth channel) or with raycast as the
    scene's integrator. Followed here: both render, main.opacity in the first's EXR, an RGBA PNG in the second's."""
    import mitsuba as mi

    from rcq.cli import main
    from tests.test_review294 import S_XML

    scene = tmp_path / "s.xml"
    scene.write_text(S_XML)
    assert main(["render", str(scene), "--alpha", "-o", str(tmp_path / "a.png")]) == 2
    err = capsys.readouterr().err
    assert "the scene's raycast is nested in its aov" in err and "--raycast opacity_aov=true" not in err, err
    assert '<boolean name="opacity_aov" value="true"/>' in err and "render without --alpha" in err, err
    # the advice, followed: opacity_aov in the scene, no --alpha: the opacity in channel main.opacity
    assert main(["render", str(scene), "-D", "opac=true", "-o", str(tmp_path / "b.exr")]) == 0
    names = [f.name for f in mi.Bitmap(str(tmp_path / "b.exr")).struct_()]
    assert "main.opacity" in names, names
    # or raycast as the scene's integrator, opacity_aov=true: --alpha writes an RGBA image
    top = S_XML.replace('<string name="aovs" value="dd.y:depth,nn:sh_normal"/>', "")
    top = top.replace('<integrator type="aov">', "").replace("</integrator>\n    </integrator>", "</integrator>")
    (tmp_path / "t.xml").write_text(top)
    assert main(["render", str(tmp_path / "t.xml"), "-D", "opac=true", "--alpha", "-o", str(tmp_path / "t.png")]) == 0
    assert mi.Bitmap(str(tmp_path / "t.png")).pixel_format() == mi.Bitmap.PixelFormat.RGBA


def test_the_tf_points_one_pass_warns_of_termination_only_where_a_ray_terminates(monkeypatch):
    """review288's termination warning came before the TF points' one pass (no render state of its own), so a
    thin TF (review281's opacities x 1e-4: no ray's transmittance nears termination's 1e-3, each ray's optical
    depth under 1e-4 per voxel over at most ~60 voxels) warned that rays stop where none did (review295). Now the
    one pass's own final transmittance decides, after it: thin, no warning; review281's TF (the bone's opacity
    0.9) still warns, once. Before (switch off): the thin TF warned."""
    import mitsuba as mi

    from rcq.renderer import VolumeRenderer
    from tests.test_review288 import TF_POINTS, _alpha_gradient, _tf_scene, _weights

    res = 16
    W = _weights(res)
    thin = TF_POINTS.copy()
    thin[:, 4] *= 1e-4
    cut = "a gradient with termination=0.001"
    _, said = _alpha_gradient(_tf_scene(thin, res=res), W)
    assert not any(cut in m for m in said), said
    _, said = _alpha_gradient(_tf_scene(res=res), W)
    assert sum(cut in m for m in said) == 1, said
    # the pass's own transmittance, checked: the thin TF's image transmits nearly all (opacity AOV 1 - T tiny)
    scene = _tf_scene(thin, res=res, opacity_aov=True)
    img = np.array(mi.render(scene, seed=0))
    assert float(img[..., -1].max()) < 0.1, float(img[..., -1].max())
    monkeypatch.setattr(VolumeRenderer, "termination_after_one_pass", False)
    _, said = _alpha_gradient(_tf_scene(thin, res=res), W)
    assert any(cut in m for m in said), said
