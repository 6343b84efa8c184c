"""The report's claims (sections 2 and 4) as measured properties of our scenes."""

import numpy as np

from rcq.io.scene import load_scene, render
from tests.conftest import scene_path


def _img(name, **defaults):
    return render(load_scene(scene_path(name), **{k: str(v) for k, v in defaults.items()}))


def coverage(img):
    """Fraction of the image where the volume is visible at all."""
    return float(np.mean(img.max(axis=-1) > 0))


def test_thin_window_pre_misses_layer_post_shows_it():
    # layers: voxel values are odd integers, so with the window [69.2, 70.8]
    # every voxel classifies to opacity 0: classify->resample renders nothing,
    # whatever f. Resample->classify sees the interpolated 70 between voxels
    # 69 and 71, and its coverage rises with f until the gaps close.
    for f in (1, 4):
        assert np.all(_img("layers.xml", order="pre", f=f, res=64) == 0)
    cov = [coverage(_img("layers.xml", order="post", f=f, res=64)) for f in (0.5, 1, 2, 4)]
    assert cov[0] > 0.02
    assert all(b >= a - 0.005 for a, b in zip(cov, cov[1:], strict=False)), cov
    assert cov[2] > 1.3 * cov[0], cov
    # Halving the window width while doubling f restores the coverage
    # (within 10 %): the layer is half as thick, the samples twice as dense.
    for f in (0.5, 1):
        full = coverage(_img("layers.xml", order="post", f=f, res=64))
        half = coverage(_img("layers.xml", order="post", f=2 * f, lo=69.6, hi=70.4, res=64))
        assert half > 0.9 * full, (f, full, half)
        narrower = coverage(_img("layers.xml", order="post", f=f, lo=69.6, hi=70.4, res=64))
        assert narrower < 0.9 * full  # without the doubled rate it does not


def _band(*imgs, tol=1 / 255):
    """Pixels where any two of the images differ: the boundary band."""
    ref = imgs[0]
    band = np.zeros(ref.shape[:2], bool)
    for other in imgs[1:]:
        band |= np.abs(other - ref).max(axis=-1) > tol
    return band


def test_self_occlusion_trilinear_darkens_goss_matches_post():
    # selfocc: bright opaque voxels next to empty ones classified black.
    # post (reference): every visible sample is white. pre + trilinear mixes
    # the black of the empty voxels into the first visible samples (darker);
    # pre + Goss weights colours by opacity, so the empty voxels drop out.
    kw = dict(res=64, spp=4, f=8)
    post = _img("selfocc.xml", order="post", **kw)
    tri = _img("selfocc.xml", order="pre", **kw, empty="0 0 0")
    load = load_scene(scene_path("selfocc.xml"), order="pre", res="64", spp="4", f="8")
    load.integrator().set_options(interpolation="goss")
    goss = render(load)
    band = _band(post, tri, goss)
    assert band.sum() > 20
    err_tri = np.abs(tri - post)[band].mean()
    err_goss = np.abs(goss - post)[band].mean()
    print(f"band {band.sum()} px: |pre/trilinear - post| {err_tri:.4f}, |pre/goss - post| {err_goss:.4f}")
    assert tri[band].mean() < post[band].mean() - 0.02  # darkening
    assert err_goss < 0.25 * err_tri


def test_self_occlusion_coloured_empty_shifts_colour():
    # Empty voxels classified blue (opacity 0): trilinear shifts the first
    # visible samples towards blue; Goss does not.
    kw = dict(res=64, spp=4, f=8, empty="0 0 1")
    post = _img("selfocc.xml", order="post", **kw)
    tri = _img("selfocc.xml", order="pre", **kw)
    band = _band(post, tri)
    assert band.sum() > 20
    # In the band, blue exceeds red more than in the (white) reference.
    shift_tri = (tri[band][:, 2] - tri[band][:, 0]).mean()
    shift_post = (post[band][:, 2] - post[band][:, 0]).mean()
    assert shift_tri > shift_post + 0.02


def test_pre_sees_the_same_voxels_post_converges_later():
    # Report, section 2.1: classify->resample renders the same voxels at any
    # f >= 1 while its shading sharpens until f_max; resample->classify
    # converges later (the report: f_max 6 and 20).
    #
    # Ours, on the thin-window torus: pre's coverage masks at f = 1, 2, 4, 8
    # agree with f = 16 on all but 6 %, 3.5 %, 1.5 %, 0.6 % of the covered
    # pixels: not exactly equal, because a ray that clips the corner of a
    # visible voxel's trilinear support (2 voxels wide) on a chord shorter
    # than the sample spacing can miss it. post's masks differ by more than
    # 25 % at f = 1 and 2.
    from rcq.analysis.convergence import coverage, f_max

    masks = {}
    for order in ("pre", "post"):
        scene = load_scene(scene_path("iso.xml"), order=order, res="64")
        masks[order] = {f: coverage(scene, f) for f in (1, 2, 4, 16)}
    for order, limits in (("pre", {1: 0.08, 2: 0.05, 4: 0.03}), ("post", None)):
        ref = masks[order][16]
        for f in (1, 2, 4):
            changed = np.sum(masks[order][f] ^ ref) / ref.sum()
            if limits:
                assert changed < limits[f], (order, f, changed)
            elif f <= 2:
                assert changed > 0.25, (order, f, changed)
    fm_pre = f_max(scene_path("iso.xml"), order="pre", shading="phong", res=64)
    fm_post = f_max(scene_path("iso.xml"), order="post", shading="phong", res=64)
    print("f_max pre", fm_pre.f_max, fm_pre.max_change_255, "post", fm_post.f_max, fm_post.max_change_255)
    assert fm_pre.f_max is not None and fm_pre.f_max <= 16
    assert fm_post.f_max is None or fm_post.f_max > fm_pre.f_max


def test_post_flickers_pre_does_not():
    # Report, section 2.2: under a rotation in 10 degree steps, classify->
    # resample keeps showing the same voxels; resample->classify makes a
    # structure thinner than the sample spacing flicker. The layers with the
    # window [68.5, 69.5] (which holds the voxel value 69) are such a
    # structure: 1/(2 sqrt 2) voxel thick, sampled at f = 1. Flicker: the
    # spread over the views of the shown fraction (coverage at f = 1 over
    # coverage at f = 32, same order).
    # (session 35) Four views in 30 degree steps, as the quick study's (rcq.analysis.study's view section), in
    # place of ten in 10 degree steps: 5.7 s in place of 12.4 s warm here (load 9); measured pre 0.0016 (min shown
    # 0.990), post 0.075, where the ten views gave pre 0.0024 (0.989), post 0.062: the same margins to the bounds.
    from rcq.analysis.convergence import flicker

    angles = range(0, 91, 30)
    pre = flicker(scene_path("layers.xml"), order="pre", f=1.0, lo=68.5, hi=69.5, res=64, angles=angles)
    post = flicker(scene_path("layers.xml"), order="post", f=1.0, lo=68.5, hi=69.5, res=64, angles=angles)
    print("flicker pre", pre.flicker, pre.shown_fraction, "post", post.flicker, post.shown_fraction)
    assert pre.flicker < 0.01
    assert post.flicker > 5 * pre.flicker and post.flicker > 0.02
    assert min(pre.shown_fraction) > 0.95  # pre shows (nearly) all it ever shows
