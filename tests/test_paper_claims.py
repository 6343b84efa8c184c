"""The report's claims (sections 2 and 4) as measured properties of our scenes."""

import numpy as np

from rcq.scene import load_scene, render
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
