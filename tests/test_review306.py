"""review306: a researcher's study of a CT phantom of their own (``rcq study phantom.nrrd --quick --preset tf.json
--background 5 -o D``), checked against their own float64 ray caster.

1. The bits section compared each fixed-point buffer against float with the scene's early termination on (0.001,
   the default): where a fixed-point ray's opacity crossed 0.999 a sample before or after the float one's, up to
   0.001 x the light behind (a background of 5: 1.3 LSB) was kept or dropped however many bits there were. Front to
   back answered "16 bits" (12: 1.036 LSB, 16: 0.818; the curve hardly falling); at termination 0 it answers
   "12 bits" (0.678, 0.032), as their caster (0.454, 0.028). Now the section renders front to back at
   termination 0, float and fixed point alike, and says so on the page.
"""

from __future__ import annotations

import os
import struct

import numpy as np
import pytest

from rcq.analysis import study as st

TF_POINTS = "-1000 0 0 0 0; -200 0 0 0 0; 0 0.8 0.4 0.3 0.05; 300 1 0.2 0.2 0.3; 1200 1 1 1 0.9"


def _phantom(folder, background=5.0):
    """The researcher's phantom (their mk.py): 40 x 32 x 24 voxels of 1 x 0.8 x 2 mm, HU: air -1000, an
    ellipsoid of soft tissue (40) in a thin bone shell (1200), a sharp-edged insert (300); the scene rcq study
    writes for it (scene/scan.xml: perspective camera on the anterior axis, a constant background)."""
    nx, ny, nz = 40, 32, 24
    sx, sy, sz = 1.0, 0.8, 2.0
    z, y, x = np.meshgrid(np.arange(nz), np.arange(ny), np.arange(nx), indexing="ij")
    X, Y, Z = (x + 0.5) * sx - nx * sx / 2, (y + 0.5) * sy - ny * sy / 2, (z + 0.5) * sz - nz * sz / 2
    vol = np.full((nz, ny, nx), -1000, np.float32)
    r = np.sqrt((X / 16) ** 2 + (Y / 11) ** 2 + (Z / 20) ** 2)
    vol[r < 1.0] = 40
    vol[(r >= 0.86) & (r < 1.0)] = 1200
    vol[(X > 4) & (np.abs(Y) < 5) & (np.abs(Z) < 12)] = 300
    vol[:, :, :2] = -1000
    with open(os.path.join(folder, "scan.vol"), "wb") as fh:
        fh.write(b"VOL" + bytes([3]) + struct.pack("<i", 1) + struct.pack("<3i", nx, ny, nz) + struct.pack("<i", 1)
                 + struct.pack("<6f", 0, 0, 0, 1, 1, 1) + vol.tobytes())
    xml = f"""<scene version="3.0.0">
    <default name="res" value="48"/>
    <integrator type="raycast"><float name="samples_per_voxel" value="1"/><string name="tf" value="linear"/>
        <string name="tf_points" value="{TF_POINTS}"/><boolean name="opacity_aov" value="true"/></integrator>
    <sensor type="perspective"><float name="fov" value="30"/>
        <float name="near_clip" value="1.1"/><float name="far_clip" value="380"/>
        <transform name="to_world"><lookat origin="0, 110.558757, 0" target="0, 0, 0" up="0, 0, 1"/></transform>
        <sampler type="independent"><integer name="sample_count" value="1"/></sampler>
        <film type="hdrfilm"><integer name="width" value="$res"/><integer name="height" value="$res"/>
            <rfilter type="box"/></film>
    </sensor>
    <emitter type="constant"><rgb name="radiance" value="{background}, {background}, {background}"/></emitter>
    <shape type="cube"><bsdf type="null"/>
        <transform name="to_world"><matrix value="-20 0 0 0 0 -12.8 0 0 0 0 24 0 0 0 0 1"/></transform>
        <medium type="heterogeneous" name="interior"><float name="albedo" value="0"/>
            <volume type="gridvolume" name="sigma_t"><string name="filename" value="scan.vol"/>
                <boolean name="accel" value="false"/>
                <transform name="to_world"><matrix value="-40 0 0 20 0 -25.6 0 12.8 0 0 48 -24 0 0 0 1"/></transform>
            </volume>
        </medium>
    </shape>
</scene>"""
    path = os.path.join(folder, "scan.xml")
    with open(path, "w") as fh:
        fh.write(xml)
    return path


@pytest.fixture(scope="module")
def phantom(tmp_path_factory):
    return _phantom(str(tmp_path_factory.mktemp("phantom")))


def _bits(folder, scene):
    s = st.Study(folder, True, progress=lambda *a, **k: None, scene=scene, res=48)
    s.bits()
    return s


def test_bits_section_measures_the_buffer_not_the_termination(phantom, tmp_path):
    """The phantom before a background of 5, 48 px, the study's quick bits (6, 8, 12, 16): front to back's fewest
    bits within 1 LSB of float is 12 (the researcher's float64 caster: 12 bits 0.454 LSB, 16 bits 0.028), and its
    maximum error falls with the bits as the report's section 3.2 has it: a b-bit buffer's rounding is of the order
    of 2^-b of full scale, so 4 bits more divide it by about 16; asserted: 16 bits' max at most a quarter of 12's
    (before: 0.818 against 1.036, 1.27x; now 0.032 against 0.678). Back to front (no termination) is as before.
    The page says the front-to-back renders are at termination 0, and results.json says it too."""
    s = _bits(str(tmp_path / "study"), phantom)
    sec = s.results["sections"]["bits"]
    nums = sec["numbers"]
    ftb = nums["bits"]["front_to_back"]
    assert ftb["bits"] == [6, 8, 12, 16]
    mx = dict(zip(ftb["bits"], ftb["max"], strict=True))
    assert nums["max_within_1_lsb_from_bits"]["front_to_back"] == 12, mx
    assert mx[16] <= mx[12] / 4, mx
    assert mx[16] < 0.25, mx  # (before: 0.818: the cut's, up to 0.001 x 5 x 255 = 1.3 LSB)
    assert all(a > b for a, b in zip(ftb["max"], ftb["max"][1:], strict=False)), mx
    assert nums["termination"] == {"front_to_back": 0.0, "scene": pytest.approx(1e-3)}
    assert "without early termination (the scene's termination=0.001 off)" in sec["text"], sec["text"]
    b2f = nums["bits"]["back_to_front"]
    assert nums["max_within_1_lsb_from_bits"]["back_to_front"] == 12, b2f
