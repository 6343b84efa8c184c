"""review158: ``rcq sweep``'s "no effect" note compared the images by their SHA-256 digests alone, and two renders
of one scene through a film filter wider than a box on several Dr.Jit threads differ by a few float32 ulp
(review149: Mitsuba's ImageBlock::put in ReduceMode.Expand, a copy of the block per thread summed afterwards):
2 of 4 sweeps of a parameter of no effect said nothing. Where a combination's digests differ the images are now
read back two at a time and compared within :data:`rcq.analysis.sweep.ROUNDING_ULP` ulp of each pixel's larger
magnitude (32: 3 times the most measured, 8 ulp at 128x128 and 10 at 256x256 under JitFlag.LaunchBlocking)."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from rcq import io
from rcq.analysis import sweep as sw


def _image(seed: int = 0, shape=(6, 5, 3)) -> np.ndarray:
    """A float32 image of magnitudes 1e-3 to 4 (several binades) and exact zeros in its first row."""
    r = np.random.default_rng(seed)
    img = (10.0 ** r.uniform(-3, 0.6, shape)).astype(np.float32)
    img[0] = 0.0
    return img


def _ulps_by_bits(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Twin of the ulp count for positive float32 values: their bit patterns, as integers, are ordered as the
    values, consecutive floats one apart (IEEE 754), so the difference of the patterns counts the floats between."""
    return np.abs(a.view(np.int32).astype(np.int64) - b.view(np.int32).astype(np.int64))


def _write(folder, images: dict) -> tuple[dict, dict]:
    """Each image written as ``folder/NAME.exr``; the digests as the sweep records them and the paths."""
    import hashlib

    digests, paths = {}, {}
    for values, img in images.items():
        path = os.path.join(folder, "_".join(values) + ".exr")
        io.write_exr(path, img)
        back = io.read_exr(path)
        assert np.array_equal(back, img)  # the EXR keeps float32 bit for bit: the test's ulp are the images'
        digests[values] = (back.shape, hashlib.sha256(np.ascontiguousarray(back).tobytes()).hexdigest())
        paths[values] = path
    return digests, paths


def test_images_one_ulp_apart_are_said_to_have_no_effect(tmp_path):
    """A user sweeps ``--param scale=1,2`` of a scale the TF mode ignores (review41) through a gaussian film on two
    threads: the two images differ in some pixels by an ulp (review149). Before: their digests differ, no note.
    Now: the note says the same image "to float32 rounding (at most 1 ulp apart"; in a second row of another
    parameter b, a pixel 32 ulp apart (the bound, exactly) is still no effect and the note says 32."""
    a = _image(1)
    b = a.copy()
    b[2:4] = np.nextafter(b[2:4], np.float32(np.inf))  # rows 2-3 one float up, the zeros of row 0 kept
    assert _ulps_by_bits(a, b).max() == 1 and not np.array_equal(a, b)
    params = [("scale", ["1", "2"])]
    digests, paths = _write(tmp_path, {("1",): a, ("2",): b})
    assert digests[("1",)] != digests[("2",)]
    note = sw.no_effect(params, digests, images=paths)
    assert list(note) == ["scale"]
    assert note["scale"].startswith("its 2 values gave the same image to float32 rounding (at most 1 ulp apart")
    assert "bit for bit" not in note["scale"]

    c = _image(2)
    d = c.copy()
    d[3, 2, 1] = (c[3, 2, 1].view(np.int32) + 32).view(np.float32)  # 32 floats up, one binade (checked)
    assert _ulps_by_bits(c, d).max() == 32 and np.frexp(c[3, 2, 1])[1] == np.frexp(d[3, 2, 1])[1]
    params = [("scale", ["1", "2"]), ("b", ["x", "y"])]
    digests, paths = _write(tmp_path, {("1", "x"): a, ("2", "x"): b, ("1", "y"): c, ("2", "y"): d})
    note = sw.no_effect(params, digests, images=paths)
    assert list(note) == ["scale"]  # b's rows differ: b has an effect
    assert "(at most 32 ulp apart" in note["scale"] and "in every combination of the others" in note["scale"]


def test_a_real_small_change_is_an_effect(tmp_path):
    """A TF point moved by 1e-6 (tf_lo 0.5 to 0.500001, review158's measurement at 128x128) moves 27 pixels by more
    than 64 ulp, up to 90184: an effect. Here one pixel of an image moved by 33 ulp (one past the bound), then by
    64, and a pixel 0 made the smallest positive float (a zero against a denormal: its spacing at 1.4e-45 makes
    it 1 ulp, within; made 1e-30, far beyond): each an effect, no note, before and after the fix. And the reads
    stop at the first pair beyond the bound: of a parameter's 3 values the third image is not read (a missing
    file would raise)."""
    a = _image(3)
    for ulp in (33, 64):
        b = a.copy()
        b[4, 1, 2] = (a[4, 1, 2].view(np.int32) + ulp).view(np.float32)
        digests, paths = _write(tmp_path, {("1",): a, ("2",): b})
        assert sw.no_effect([("scale", ["1", "2"])], digests, images=paths) == {}
    b = a.copy()
    b[0, 0, 0] = np.float32(1e-30)
    digests, paths = _write(tmp_path, {("1",): a, ("2",): b})
    assert sw.no_effect([("scale", ["1", "2"])], digests, images=paths) == {}
    b[0, 0, 0] = np.nextafter(np.float32(0), np.float32(1))
    digests, paths = _write(tmp_path, {("1",): a, ("2",): b})
    assert list(sw.no_effect([("scale", ["1", "2"])], digests, images=paths)) == ["scale"]

    far = a * np.float32(1.001)
    digests, paths = _write(tmp_path, {("1",): a, ("2",): far})
    digests[("3",)] = ("a third", "digest")
    paths[("3",)] = str(tmp_path / "missing.exr")
    assert sw.no_effect([("scale", ["1", "2", "3"])], digests, images=paths) == {}  # stopped before the third


def test_ulp_apart_hard_cases():
    """:func:`rcq.analysis.sweep._ulp_apart` on exact cases: equal images 0 ulp; NaNs in the same places are
    skipped, in other places refuse; equal infinities are skipped, +inf against a finite refuses; other shapes
    or an integer image refuse; a value against its negative (a sign flip, 2|x| apart) refuses; across a binade
    (1 - 2^-24 against 1: one float apart, the larger's spacing 2^-23) half an ulp of the larger magnitude."""
    a = _image(4)
    assert sw._ulp_apart(a, a.copy()) == 0.0
    n1, n2 = a.copy(), a.copy()
    n1[1, 1, 1] = n2[1, 1, 1] = np.nan
    assert sw._ulp_apart(n1, n2) == 0.0
    n2[1, 1, 2] = np.nan
    assert sw._ulp_apart(n1, n2) is None
    i1, i2 = a.copy(), a.copy()
    i1[2, 2, 2] = i2[2, 2, 2] = np.inf
    assert sw._ulp_apart(i1, i2) == 0.0
    i2[2, 2, 2] = np.float32(3.0e38)
    assert sw._ulp_apart(i1, i2) is None
    assert sw._ulp_apart(a, a[:, :, :2]) is None
    assert sw._ulp_apart(a.astype(np.int32), a.astype(np.int32)) is None
    s = a.copy()
    s[3, 3, 0] = -s[3, 3, 0]
    assert sw._ulp_apart(a, s) is None
    below = np.array([np.nextafter(np.float32(1), np.float32(0))], np.float32)
    assert _ulps_by_bits(below, np.ones(1, np.float32))[0] == 1
    assert sw._ulp_apart(below, np.ones(1, np.float32)) == 0.5


def test_equal_digests_read_no_image_and_say_bit_for_bit(tmp_path):
    """Digests that agree within each combination of the others (the sweep's images equal bit for bit): the note
    reads as before the fix ("gave the same image, bit for bit") and no image is read (the paths given do not
    exist); a row of one image compares nothing; same_settings' note of two TF files of one TF likewise says
    "bit for bit" for equal digests and "to float32 rounding" where the images are 1 ulp apart."""
    missing = {(v,): str(tmp_path / f"none{v}.exr") for v in "123"}
    assert sw.no_effect([("a", ["1", "2", "3"])], {("1",): "P", ("2",): "P", ("3",): "P"}, images=missing) == {
        "a": "its 3 values gave the same image, bit for bit; it has no effect on this scene's renders (an option "
             "the integrator does not use in this mode, or a default the scene does not read where it matters): "
             "sweep another"}
    assert sw.no_effect([("a", ["1", "2"])], {("1",): "P"}, images=missing) == {}
    params = [("a", ["1", "2"]), ("b", ["x", "y"])]  # no images given: b's differing digests are an effect
    same = {("1", "x"): "P", ("2", "x"): "P", ("1", "y"): "Q", ("2", "y"): "Q"}
    assert sw.no_effect(params, same) == {
        "a": "its 2 values gave the same image, bit for bit in every combination of the others; it has no effect on "
             "this scene's renders (an option the integrator does not use in this mode, or a default the scene "
             "does not read where it matters): sweep another"}

    key = {"options": {"tf": "resolved"}, "defines": {}, "files": {}}
    keys = {("a.json",): key, ("b.json",): key}
    params = [("tf", ["a.json", "b.json"])]
    bits = sw.same_settings(params, {("a.json",): "P", ("b.json",): "P"}, keys)
    assert "they gave the same image, bit for bit, as they should" in bits["tf"]
    a = _image(5)
    digests, paths = _write(tmp_path, {("a.json",): a, ("b.json",): np.nextafter(a, np.float32(np.inf))})
    cache: dict = {}
    near = sw.same_settings(params, digests, keys, paths, cache)
    assert "they gave the same image to float32 rounding (at most 1 ulp apart" in near["tf"]
    assert sw.no_effect(params, digests, keys, paths, cache) == {}  # said by same_settings alone
    assert list(cache.values()) == [1.0]  # one pair read, once, for all three calls


SCENE = """<scene version="3.0.0">
    <default name="scale" value="1"/>
    <integrator type="raycast">
        <string name="tf" value="window"/>
        <float name="tf_lo" value="0.5"/>
        <float name="tf_hi" value="2"/>
        <float name="tf_alpha" value="0.3"/>
    </integrator>
    <sensor type="perspective">
        <float name="fov" value="40"/>
        <transform name="to_world"><lookat origin="1, 1.5, 4" target="0, 0, 0" up="0, 1, 0"/></transform>
        <sampler type="independent"><integer name="sample_count" value="4"/></sampler>
        <film type="hdrfilm"><integer name="width" value="128"/><integer name="height" value="128"/></film>
    </sensor>
    <shape type="cube">
        <bsdf type="null"/>
        <medium type="heterogeneous" name="interior">
            <float name="albedo" value="0"/>
            <float name="scale" value="$scale"/>
            <volume type="gridvolume" name="sigma_t">
                <string name="filename" value="g.vol"/>
                <transform name="to_world"><scale value="2"/><translate value="-1, -1, -1"/></transform>
            </volume>
        </medium>
    </shape>
</scene>
"""


# slow tier (session 35): the real sweep's race (4.0 s cold, up to three 6-value sweeps at 128^2); the default run
# keeps images some ulp apart said to have no effect, in the note and the sweep's no_effect, in
# ::test_images_one_ulp_apart_are_said_to_have_no_effect (written images, no render)
@pytest.mark.slow
@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="the race needs two cores")
def test_a_sweep_of_a_scale_of_no_effect_through_a_gaussian_film_is_noted(tmp_path, capsys):
    """``rcq sweep s.xml --param scale=1,2,3,4,5,6`` of a TF-mode medium's scale (which the TF ignores, review41)
    through a 128x128 gaussian film (Mitsuba's default filter) at 4 spp on two threads, with the main thread made
    to help each kernel (JitFlag.LaunchBlocking, as a busy worker makes it: review149). Before: the 6 images'
    digests differ (a few ulp, at most 8 measured) and no note was given (2 of 4 such sweeps without
    LaunchBlocking, review149). Now: "note: --param scale: its 6 values gave the same image to float32 rounding"
    and results.json's no_effect says it. (The test checks the images indeed differ bit-wise, rerunning the
    sweep up to 3 times, so it tests the rounding case and not the bit-for-bit one.)"""
    import drjit as dr
    import mitsuba as mi

    import rcq
    from rcq import cli

    rcq.set_variant("llvm_ad_rgb")
    g = np.linspace(0.0, 1.0, 8**3, dtype=np.float32).reshape(8, 8, 8, 1)
    mi.VolumeGrid(g).write(str(tmp_path / "g.vol"))
    (tmp_path / "s.xml").write_text(SCENE, encoding="utf-8")
    out = tmp_path / "sw"
    n = dr.thread_count()
    dr.set_thread_count(2)
    blocking = dr.flag(dr.JitFlag.LaunchBlocking)  # (RCQ_TEST_LAUNCH_BLOCKING's, kept for the tests after)
    dr.set_flag(dr.JitFlag.LaunchBlocking, True)
    try:
        for _ in range(3):
            rc = cli.main(["sweep", str(tmp_path / "s.xml"), "--param", "scale=1,2,3,4,5,6", "-o", str(out),
                           "--fresh"])
            cap = capsys.readouterr()
            said = cap.out
            assert rc == 0, cap.err
            table = json.loads((out / "results.json").read_text(encoding="utf-8"))
            names = [r["name"] for r in table["records"]]
            if len({io.read_exr(str(out / (nm + ".exr"))).tobytes() for nm in names}) > 1:
                break
        else:
            pytest.skip("3 sweeps of 6 renders each gave one image bit for bit: the rounding case not reached")
    finally:
        dr.set_flag(dr.JitFlag.LaunchBlocking, blocking)
        dr.set_thread_count(n)
    assert "note: --param scale: its 6 values gave the same image to float32 rounding (at most" in said, said
    assert "scale" in table["no_effect"] and "float32 rounding" in table["no_effect"]["scale"]
