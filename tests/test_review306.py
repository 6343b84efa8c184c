"""review306: a researcher's study of a CT phantom of their own (``rcq study phantom.nrrd --quick --preset tf.json
--background 5 -o D``), checked against their own float64 ray caster.

1. The bits section compared each fixed-point buffer against float with the scene's early termination on (0.001,
   the default): where a fixed-point ray's opacity crossed 0.999 a sample before or after the float one's, up to
   0.001 x the light behind (a background of 5: 1.3 LSB) was kept or dropped however many bits there were. Front to
   back answered "16 bits" (12: 1.036 LSB, 16: 0.818; the curve hardly falling); at termination 0 it answers
   "12 bits" (0.678, 0.032), as their caster (0.454, 0.028). Now the section renders front to back at
   termination 0, float and fixed point alike, and says so on the page (here 0.680 and 0.032 LSB).
5. The samples section judged pre against post at f = 64 alone, which it never approaches (its classification's
   bias): how many samples pre needs was not on the page. Now each order's RMSE against its own f = 64 and the
   fewest f within 1 LSB of it (own_convergence) stand beside it: pre f = 4 (0.60 LSB; 172 LSB from post's).
4. The interpolation section's claim quoted the whole frame's RMSE where the samples section judges over the
   medium's pixels: now the medium's, labelled, the frame's beside it.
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


@pytest.fixture(scope="module")
def samples_study(phantom, tmp_path_factory):
    """The phantom's samples and interpolation sections (quick: f = 0.5 to 8; pre at f = 1 and 4)."""
    s = st.Study(str(tmp_path_factory.mktemp("study")), True, progress=lambda *a, **k: None, scene=phantom, res=48)
    s.samples()
    s.interpolation()
    return s


def test_samples_section_says_each_orders_own_convergence(samples_study):
    """The researcher asked how many samples pre needs: judged against post at f = 64 it never passes (its
    classification's bias: over the medium 170 to 175 LSB at every f before this background of 5), so the page
    could not say. Now each order's RMSE against its own image at f = 64 (own_convergence) and the fewest f within
    1 LSB of it stand beside the error against post: pre within 1 LSB of its own limit by f = 8 (here f = 4, 0.60
    LSB; their float64 caster: converged by f = 8) while 170 LSB from post's; post's own limit is the reference
    itself, so its figures are the section's own; the page and the claim say it."""
    sec = samples_study.results["sections"]["samples"]
    nums = sec["numbers"]
    own = nums["own_convergence"]
    assert set(own) == set(nums["orders"]) == {"post", "pre", "preintegrated"}
    rates = nums["rates"]
    # pre: never within 1 LSB of post's f = 64 over the medium, but within 1 LSB of its own by f = 8
    assert min(nums["rmse_medium"]["pre"]) * 255 > 10, nums["rmse_medium"]["pre"]
    f = own["pre"]["f_within_lsb"]["1"]
    assert f is not None and f <= 8, own["pre"]
    k = rates.index(f)
    assert own["pre"]["rmse_lsb"][k] <= 1.0 and all(e > 1.0 for e in own["pre"]["rmse_lsb"][:k]), own["pre"]
    assert own["pre"]["rmse_lsb"][0] > 10 * own["pre"]["rmse_lsb"][-1], own["pre"]  # it converges, to its own
    # post's own limit is the reference: the same RMSEs as the section's (LSB = 1/255)
    assert own["post"]["rmse_lsb"] == pytest.approx([e * 255 for e in nums["rmse_medium"]["post"]], rel=1e-9)
    said = f"pre: f = {f:g} ({own['pre']['rmse_lsb'][k]:.3g} LSB; against the reference " \
           f"{nums['rmse_medium']['pre'][k] * 255:.3g} LSB)"
    assert said in sec["text"], sec["text"]
    claim, = [c for c in samples_study.results["claims"] if c["report"].startswith("each order's own convergence")]
    assert said in claim["measured"], claim


def test_interpolation_claim_quotes_the_medium_rmse(samples_study):
    """The interpolation section's claim quoted the whole frame's RMSE ("trilinear (RMSE 0.093 at f = 1)") where
    the samples section judges over the medium's pixels (there 0.158): now each row has rmse_medium, over the
    samples section's pixels, the best is chosen by it and the claim names it (and the frame's beside it; this
    phantom: goss at f = 4, 0.594 over the medium, 0.450 over the frame). The
    medium's pixels are fewer than the frame's and hold every error (the background's is 0 with a constant
    background seen unattenuated), so the medium's RMSE is the frame's times sqrt(frame / medium pixels)."""
    nums = samples_study.results["sections"]["interpolation"]["numbers"]
    assert nums["judged_over"] == "medium"
    med = samples_study.results["sections"]["samples"]["numbers"]["medium_pixels"]
    ratio = np.sqrt(med["of"] / med["pixels"])
    for r in nums["rows"]:
        assert r["rmse_medium"] > r["rmse"], r
        assert r["rmse_medium"] <= r["rmse"] * ratio * (1 + 1e-9), (r, ratio)
    best = min(nums["rows"], key=lambda r: (r["rmse_medium"], r["seconds"]))
    claim, = [c for c in samples_study.results["claims"] if c["report"].startswith("the interpolation of")]
    assert claim["measured"] == (f"{best['interpolation']} (RMSE over the medium's pixels {best['rmse_medium']:.3g} "
                                 f"at f = {best['f']:g}; whole frame {best['rmse']:.3g})"), claim
