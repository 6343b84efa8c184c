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
