r"""Review 32: a researcher checks the numbers of rcq's reports (``rcq compare``, ``rcq sweep``, ``rcq fit``)
against an independent computation, on their own scenes and target images. Each test's docstring says what
the user did, what happened before and what happens now, with the numbers."""

from __future__ import annotations

import numpy as np
import pytest

from rcq.analysis import stats


def _absorbing_stacks(rng, *, B=6, spp=64, H=36, W=48, bias=0.0):
    """Batch stacks as ``rcq compare`` makes them for an absorbing medium (albedo 0) in a constant
    environment: volpath's samples are 0 or 1 (a path absorbed or not), so a batch's pixel is
    Binomial(spp, T) / spp; raycast's is T (times 1 + ``bias``) with a small pixel-footprint noise."""
    yy, xx = np.mgrid[0:H, 0:W]
    T = 0.05 + 0.9 * (0.5 + 0.5 * np.sin(xx / 7.0) * np.cos(yy / 5.0))  # transmittance 0.05 .. 0.95
    vp = rng.binomial(spp, T, size=(B, H, W)) / spp
    rc = (T * (1.0 + bias))[None] + 1e-4 * rng.standard_normal((4, H, W))
    return rc, vp


def test_compare_per_pixel_test_holds_its_level_with_few_batches():
    """``rcq compare --quick`` on the user's 48x36 slab (volpath 6 x 64 spp against raycast 4 x 32) said
    ``FAIL: raycast and volpath disagree`` at one pixel (p(pixel, Sidak) = 0.0082), while 8 x 256 spp agreed.

    Cause: the floor's square (a known constant added to each standard error squared) was counted in the
    Welch-Satterthwaite degrees of freedom, so a pixel whose 6 batches happened to lie close together (its
    sample variance far below the true one, the floor dominating) got ~14 degrees of freedom instead of 5:
    the thinnest t tail exactly where the spread was least known. Before: on real renders of such a slab
    (groups drawn from 120 volpath and 40 raycast batches) 17.5 % of agreeing groups failed the per-pixel
    test at level 1 %; on this binomial model 17.3 % at 6 batches, 7.3 % at 8. After (the estimated part's
    degrees of freedom, derived in :mod:`rcq.analysis.stats`): 0.3 % on the renders, 0 % here; a 1 % bias
    of every pixel still fails 100 % of the seeds here (99 % on the renders), a 2 % bias 100 %."""
    fails = {0.0: [], 0.01: [], 0.02: []}
    for bias in fails:
        for seed in range(150 if bias == 0.0 else 40):
            B = 6 if seed % 2 == 0 else 8
            rc, vp = _absorbing_stacks(np.random.default_rng(seed), B=B, bias=bias)
            verdict, _ = stats.agreement(rc, vp, alpha=0.01, floor=1.0 / (B * 64))
            fails[bias].append((verdict.p_pixel <= 0.01, not verdict.passed))
    pixel0, any0 = np.mean(fails[0.0], axis=0)
    assert pixel0 <= 0.02, f"the per-pixel test failed {pixel0:.1%} of agreeing stacks (level 1 %)"
    assert any0 <= 0.05, f"the three tests failed {any0:.1%} of agreeing stacks (each at level 1 %)"
    for bias in (0.01, 0.02):
        caught = np.mean(fails[bias], axis=0)[1]
        assert caught >= 0.95, f"a {bias:.0%} bias passed {1 - caught:.0%} of the seeds"


def test_welch_degrees_of_freedom_ignore_the_floor():
    """The degrees of freedom are the estimated variances' alone: a floor far above the spread leaves
    them at Welch's value (here B - 1 = 5 with one side exact), where before it raised them towards 1e6."""
    rng = np.random.default_rng(3)
    a = np.full((4, 1, 3), 0.5)  # exact side
    b = 0.5 + 1e-4 * rng.standard_normal((6, 1, 3))
    _, dof, _, _ = stats.welch_t(a, b, floor=1e-2)
    assert np.allclose(dof, 5.0), dof
    _, dof0, _, _ = stats.welch_t(a, b, floor=0.0)
    assert np.allclose(dof, dof0)


def _film_scene(tmp_path, pixel_format: str) -> str:
    """The bundled demo with its film's ``pixel_format`` set, written beside the user's files."""
    from pathlib import Path

    from tests.conftest import scene_path

    text = Path(scene_path("demo.xml")).read_text(encoding="utf-8")
    text = text.replace('<rfilter type="box"/>',
                        f'<rfilter type="box"/><string name="pixel_format" value="{pixel_format}"/>')
    text = text.replace('value="data/demo.vol"', f'value="{scene_path("data/demo.vol")}"')
    path = tmp_path / f"demo_{pixel_format}.xml"
    path.write_text(text, encoding="utf-8")
    return str(path)


@pytest.mark.parametrize("pixel_format, channels", [("luminance_alpha", ["A", "Y", "opacity"]),
                                                    ("rgba", ["A", "B", "G", "R", "opacity"]),
                                                    ("luminance", ["Y", "opacity"])])
def test_sweep_names_its_exr_channels_as_the_film_does(tmp_path, capsys, pixel_format, channels):
    """The user sweeps a scene whose film is ``luminance_alpha`` (or ``rgba``, or ``luminance``) with the
    opacity AOV, ``rcq sweep demo_luminance_alpha.xml --param f=1,2 --param opacity_aov=true --reference f=8
    -D res=16 -o sw``, and reads the EXRs with OpenEXR. Before: the luminance_alpha film's Y, A, opacity were
    written as channels R, G, B (a reader saw a colour picture: G the film's alpha, B the opacity), the rgba
    film's R, G, B, A, opacity as R, G, B, C3, C4, the luminance film's Y, opacity as Y, A (the opacity taken
    for an alpha, unmarked); and the sweep's numbers averaged the alpha and opacity in as colour: measured
    on luminance_alpha at 16^2, mean_abs_diff 2.62e-5 (Y, A and opacity averaged) and rmse_vs_reference
    0.544 (the alpha and the opacity taken against the reference's Y) where Y alone gives 5.14e-5 and
    4.75e-5; the PNG coloured. Now the channels carry the film's names, as ``rcq render``'s EXR
    does (Y, A, opacity; R, G, B, A, opacity; Y, opacity), and the numbers are those of the colour alone,
    recomputed here from the EXRs."""
    import json

    import OpenEXR

    from rcq import cli
    from rcq.io import images

    out = tmp_path / "sw"
    argv = ["sweep", _film_scene(tmp_path, pixel_format), "--param", "f=1,2", "--param", "opacity_aov=true",
            "--reference", "f=8", "-D", "res=16", "-o", str(out), "-q"]
    assert cli.main(argv) == 0, capsys.readouterr()
    rec = json.loads((out / "results.json").read_text(encoding="utf-8"))["records"]
    imgs = {}
    for r in rec:
        with OpenEXR.File(str(out / f"{r['name']}.exr")) as f:
            ch = {k: np.asarray(v.pixels, np.float64) for k, v in f.channels().items()}
        flat = {}
        for k, v in ch.items():  # OpenEXR groups R, G, B, A as one RGBA
            flat.update({c: v[..., i] for i, c in enumerate(k)} if v.ndim == 3 else {k: v})
        assert sorted(flat) == channels, (r["name"], sorted(flat))
        imgs[r["name"]] = np.stack([flat[c] for c in (["Y"] if "Y" in flat else ["R", "G", "B"])], axis=-1)
        assert np.all((flat["opacity"] >= 0) & (flat["opacity"] <= 1))
    ref = images.colour(images.read_exr(str(out / "reference.exr"))).astype(np.float64)
    second = rec[1]
    d = np.abs(imgs[second["name"]] - imgs[rec[0]["name"]])
    assert np.isclose(second["mean_abs_diff"], d.mean(), rtol=1e-6), (second["mean_abs_diff"], d.mean())
    assert np.isclose(second["max_abs_diff"], d.max(), rtol=1e-6)
    e = imgs[second["name"]] - ref
    assert np.isclose(second["rmse_vs_reference"], np.sqrt(np.mean(e * e)), rtol=1e-6)
    png = np.asarray(__import__("matplotlib.image", fromlist=["imread"]).imread(str(out / f"{second['name']}.png")))
    if "Y" in channels:  # the PNG of a grey film is grey
        assert np.array_equal(png[..., 0], png[..., 1]) and np.array_equal(png[..., 1], png[..., 2])
