"""Readiness for ``cuda_ad_rgb`` and Python scripting through Mitsuba's API (review 35). Each test's
docstring says what the user did, what happened before and what happens now; all run on ``llvm_ad_rgb``."""

from __future__ import annotations

import re

import numpy as np
import pytest

import rcq
import rcq.scenes


@pytest.fixture(autouse=True)
def _llvm():
    rcq.set_variant("llvm_ad_rgb")


def _gridvolumes(text: str) -> list[str]:
    return re.findall(r'<volume type="gridvolume".*?</volume>', text, flags=re.S)


def test_bundled_and_scan_scenes_read_their_grid_in_float32_on_cuda(tmp_path):
    """``rcq render absorb --variant cuda_ad_rgb`` (or ``rcq compare absorb``, volpath as the reference).

    Before: the bundled XMLs and the scenes ``rcq scene`` writes for scans left ``accel`` out, and Mitsuba's
    gridvolume defaults to ``accel=true``: on CUDA volpath (the reference) read the grid through the
    texture unit, whose trilinear weights have 8 fractional bits, while rcq's lookup is float32.
    Now: each gridvolume says ``<boolean name="accel" value="false"/>``. On LLVM ``accel`` has no effect:
    measured on the eight scenes at 24x24 (raycast, and volpath on absorb and scatter), every image before
    the change equals the one after bit for bit; here absorb's raycast and volpath images with
    ``accel`` true and false are equal."""
    import os

    import mitsuba as mi

    from rcq.scan import scene as scan_scene

    for name in rcq.scenes.names():  # the XMLs as installed (their grids are not needed)
        text = open(os.path.join(os.path.dirname(rcq.scenes.__file__), name)).read()
        vols = _gridvolumes(text)
        assert vols and all('<boolean name="accel" value="false"/>' in v for v in vols), name
    # the scan writer (``rcq scene``): a scene of a small NIfTI scan
    import nibabel as nib

    from rcq.io.readers import read_scan
    from rcq.io.scene import load_scene
    from rcq.optics.transfer import LinearTF

    nii = str(tmp_path / "scan.nii.gz")
    nib.save(nib.Nifti1Image(np.arange(6 * 5 * 4, dtype=np.int16).reshape(6, 5, 4), np.eye(4)), nii)
    xml = str(tmp_path / "scan.xml")
    scan_scene.write_scene(read_scan(nii), xml, LinearTF([[0, 1, 1, 1, 0], [120, 1, 1, 1, 1]]),
                           scan_scene.SceneSettings(res=8))
    vols = _gridvolumes(open(xml).read())
    assert len(vols) == 1 and '<boolean name="accel" value="false"/>' in vols[0]
    assert load_scene(xml).shapes()[0].interior_medium() is not None

    path = rcq.scenes.path("absorb.xml", out_dir=str(tmp_path))
    text = open(path).read()
    accel = tmp_path / "absorb_accel.xml"
    accel.write_text(text.replace('<boolean name="accel" value="false"/>', '<boolean name="accel" value="true"/>'))
    images = []
    for p in (path, str(accel)):
        sc = mi.load_file(p, res="16")
        vp = mi.load_dict({"type": "volpath", "max_depth": 2})
        images.append((np.array(mi.render(sc, spp=1)), np.array(mi.render(sc, integrator=vp, spp=2))))
    assert np.array_equal(images[0][0], images[1][0]) and np.array_equal(images[0][1], images[1][1])
    assert images[0][0].mean() > 0.1

