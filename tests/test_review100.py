"""review100: code-quality items of the last final read, each with the behaviour a user sees."""

import numpy as np
import pytest

from rcq.errors import OptionError, SceneError

# ---------------------------------------------------------------------------------------------------------
# 1. one voxel-byte check for NRRD and MetaImage files, cut short or with bytes to spare

_VOX = np.arange(24, dtype=">i2").tobytes()  # 2 x 3 x 4 int16: 48 bytes
_NRRD = "NRRD0004\ntype: short\ndimension: 3\nsizes: 2 3 4\nendian: big\nencoding: raw\nspacings: 1 1 2\n{data}\n"
_MHA = ("ObjectType = Image\nNDims = 3\nBinaryData = True\nBinaryDataByteOrderMSB = True\nDimSize = 2 3 4\n"
        "ElementType = MET_SHORT\nElementDataFile = {data}\n")


@pytest.mark.parametrize("ext", [".nrrd", ".nhdr", ".mha", ".mhd"])
@pytest.mark.parametrize("have", [10, 56])
def test_a_scan_whose_voxels_do_not_fill_its_header_says_both_sizes(tmp_path, ext, have):
    """A user's NRRD or MetaImage, its voxels in the file (.nrrd, .mha) or beside it (.nhdr, .mhd with
    ``vox.raw``), its header describing 2 x 3 x 4 int16 voxels (48 bytes), holds 10 bytes of them (a copy cut
    short) or 56 (8 bytes to spare: a header that lies about the size). ``read_scan``. Before, two checks did
    this, one per direction, and a cut-short NRRD reached ITK, its error ending in NrrdIO's own words
    ("... they could not be read; ... (ITK: [nrrd] _nrrdEncodingRaw_read: fread got only 5 2-sized things, not
    24 (20.8333% of expected))"), a cut-short MetaImage in made-up ones ("(ITK: MetaIO: data not read
    completely, 10 of 48 bytes)"). Now one check, before ITK reads the voxels: the four formats say the same
    line, naming the file the voxels are in, the header's 48 bytes and the bytes there; 48 bytes read."""
    from rcq.io.readers import read_scan

    path = tmp_path / f"scan{ext}"
    detached = ext in (".nhdr", ".mhd")
    data = _VOX + bytes(8) if have > 48 else _VOX[:have]
    head = (_NRRD if ext.startswith((".nrrd", ".nhdr")) else _MHA).format(
        data=("data file: vox.raw\n" if ext == ".nhdr" else "vox.raw") if detached else
        ("" if ext == ".nrrd" else "LOCAL"))
    holder = tmp_path / "vox.raw" if detached else path
    path.write_bytes(head.encode() + (b"" if detached else data))
    if detached:
        holder.write_bytes(data)
    with pytest.raises(SceneError) as exc:
        read_scan(str(path))
    said = "its header describes 2x3x4 voxels (48 bytes)"
    if have < 48:
        assert str(exc.value) == (f"scan {str(path)!r} could not be read: {said} but {str(holder)!r} holds 10 bytes "
                                  "of voxels: the file is truncated, or its data file short")
    else:
        assert str(exc.value) == (f"scan {str(path)!r}: {said}, but {str(holder)!r} holds 56 bytes of voxels: a "
                                  "header that lies about the size (the sizes, the type or the byte skip); fix the "
                                  "header")
    (holder.write_bytes(_VOX) if detached else path.write_bytes(head.encode() + _VOX))
    np.testing.assert_array_equal(read_scan(str(path)).data.ravel(), np.arange(24))


# ---------------------------------------------------------------------------------------------------------
# 2. the traversed TF key refused, named by the column the TF reports, not by its message's words

_PTS = "0 0 0 0 0; 0.5 0.8 0.4 0.3 0.2; 1 1 1 1 0.9"


@pytest.mark.parametrize(("column", "bad", "reason"), [
    (0, float("nan"), "finite"), (0, 2.0, "increasing"), (2, 1.5, "range"), (3, float("inf"), "finite"),
    (4, -0.25, "range"), (4, float("nan"), "finite")])
def test_a_refused_control_point_says_its_row_column_and_reason(column, bad, reason):
    """A linear TF whose second point (row 1) holds ``bad`` in ``column`` (0 the value, 1-3 r g b, 4 alpha):
    LinearTF's refusal carries where it is, row 1, that column, and why ('finite', 'increasing': 2 is not
    below the third point's 1, 'range': outside [0, 1]), besides its words. Before: a plain OptionError, its
    words the only record of which entry was refused."""
    from rcq.optics import transfer

    pts = np.array([[0, 0, 0, 0, 0], [0.5, 0.8, 0.4, 0.3, 0.2], [1, 1, 1, 1, 0.9]], np.float64)
    pts[1, column] = bad
    with pytest.raises(transfer.PointError) as exc:
        transfer.LinearTF(pts)
    e = exc.value
    assert (e.row, e.column, e.reason) == ((2 if reason == "increasing" else 1), column, reason), str(e)


@pytest.mark.parametrize(("key", "column", "reason", "tail"), [
    ("tf_points_color", 2, "range", "dr.clip(opt[key], 0, 1)"),
    ("tf_points_alpha", 4, "finite", "check dr.grad before opt.step()"),
    ("tf_points_value", 0, "increasing", "become equal)"),
])
def test_a_traversed_tf_entry_refused_in_other_words_still_names_its_key(monkeypatch, key, column, reason, tail):
    """``params['integrator.tf_points_color'] = ...; params.update()`` with an entry LinearTF refuses: the error
    names the key assigned (review91). Before, that key was found by matching the TF's words (": alpha must",
    ": r must", "its value must be finite", "must lie in [0, 1]"): a TF that says it otherwise (here
    "transfer function: point 2 refused", as a rewording would) fell through to the bare message, no key
    named. Now it is found by the column and reason the refusal carries, whatever its words."""
    from rcq.optics import transfer
    from rcq.options import RaycastOptions

    opts = RaycastOptions(tf="linear", tf_points=_PTS)
    real = transfer.LinearTF

    def reworded(points):
        if np.array_equal(np.asarray(points), opts.tf.points):
            return real(points)
        raise transfer.PointError("transfer function: point 2 refused", row=1, column=column, reason=reason)

    monkeypatch.setattr(transfer, "LinearTF", reworded)
    new = opts.traversable()[key].copy()
    new[1] = new[1] * 0.5 if key != "tf_points_value" else 0.25
    with pytest.raises(OptionError) as exc:
        opts.with_traversed({key: new})
    said = str(exc.value)
    assert said.startswith(f"transfer function: point 2 refused, assigned through 'integrator.{key}'"), said
    assert said.endswith(tail), said


# ---------------------------------------------------------------------------------------------------------
# 3. --media-only's list of included files that keep shapes: the right file, for the right reason


def _xml(path, body, version="3.0.0"):
    path.write_text(f'<scene version="{version}">\n{body}\n</scene>\n', encoding="utf-8")


def test_media_only_names_no_shape_free_include_and_the_right_file_of_another_version(tmp_path):
    """``rcq compare scene.xml --media-only`` lists the included files whose shapes rcq leaves in
    (``media_only_includes``). A scene a.xml (a sphere of its own) includes b.xml, which holds no shape and
    includes c.xml (a BSDF, no shape); and parts/p.xml (no shape) includes old.xml, ``<scene version="0.6.0">``
    with a rectangle. Before: ``['b.xml' (included within itself), 'parts/p.xml' (included within itself)]``:
    b.xml reaches no shape and includes nothing of itself; p.xml was named for old.xml's shapes, with the wrong
    reason. Now: ``['old.xml' (in 'parts/p.xml': <scene version="0.6.0">, the scene's is 3.0.0)]`` alone (review182:
    0.6.0, was 2.0.0, which Mitsuba reads as 3.0.0 and rcq now inlines)."""
    from rcq.io.scene import media_only_includes

    (tmp_path / "parts").mkdir()
    _xml(tmp_path / "a.xml", '<include filename="b.xml"/>\n<include filename="parts/p.xml"/>\n<shape type="sphere"/>')
    _xml(tmp_path / "b.xml", '<include filename="c.xml"/>')
    _xml(tmp_path / "c.xml", '<bsdf type="diffuse" id="grey"/>')
    _xml(tmp_path / "parts" / "p.xml", '<include filename="old.xml"/>')
    _xml(tmp_path / "parts" / "old.xml", '<shape type="rectangle"/>', version="0.6.0")
    assert media_only_includes(str(tmp_path / "a.xml")) == [
        "'old.xml' (in 'parts/p.xml': <scene version=\"0.6.0\">, the scene's is 3.0.0)"]
    _xml(tmp_path / "parts" / "old.xml", '<bsdf type="diffuse"/>', version="0.6.0")  # no shape there: none named
    assert media_only_includes(str(tmp_path / "a.xml")) == []


def test_media_only_names_a_file_included_within_itself(tmp_path):
    """A genuine self-include: self.xml (a sphere) includes self.xml, as the scene or included by top.xml; and
    loop.xml (a disk) includes back.xml, which includes loop.xml again. Each is named "included within itself"
    (before too, where it was the scene; now with the file it is in where that is not the scene); a shape-free
    file including itself, nothing.xml, reaches no shape and is not named."""
    from rcq.io.scene import media_only_includes

    _xml(tmp_path / "self.xml", '<shape type="sphere"/>\n<include filename="self.xml"/>')
    _xml(tmp_path / "top.xml", '<include filename="self.xml"/>')
    _xml(tmp_path / "loop.xml", '<shape type="disk"/>\n<include filename="back.xml"/>')
    _xml(tmp_path / "back.xml", '<include filename="loop.xml"/>')
    _xml(tmp_path / "nothing.xml", '<include filename="nothing.xml"/>')
    assert media_only_includes(str(tmp_path / "self.xml")) == ["'self.xml' (included within itself)"]
    assert media_only_includes(str(tmp_path / "top.xml")) == ["'self.xml' (in 'self.xml': included within itself)"]
    assert media_only_includes(str(tmp_path / "loop.xml")) == ["'loop.xml' (in 'back.xml': included within itself)"]
    assert media_only_includes(str(tmp_path / "nothing.xml")) == []


# ---------------------------------------------------------------------------------------------------------
# 4. the one slab test of compare's floors (box_chords, point_phase_bound)


def test_slab_chords_at_faces_corners_and_parallel_rays():
    """``slab_chords``, which box_chords (the null-collision counts) and point_phase_bound (the phase floor) now
    share, on the box [-1, 1] x [0, 2] x [0, 4], rays of unit d, hard cases worked by hand: along +x from x = -3
    (y 1, z 2): enters at t 2, leaves at 4; starting inside at the centre along +z: 0 (clipped) to 2; lying in
    the face y = 0 along +x from x = -2: in the y slab for every t (its end included), so 1 to 3; in the plane
    y = 2.5 (outside) along +x: no t (t0 = inf, t1 = -inf); through the corner (-1, 0, 0) along (1, 1, 1)/sqrt 3 from
    (-2, -1, -1): enters at sqrt 3 (all three slabs at once) and leaves where x = 1, at 3 sqrt 3; pointing away,
    from x = 3 along +x: t1 = -2 < t0 = 0. One box per ray (the floor's box widened by each ray's spread) gives
    the same as the box for all."""
    from rcq.analysis.collisions import slab_chords

    s3 = np.sqrt(3.0)
    o = np.array([[-3, 1, 2], [0, 1, 2], [-2, 0, 1], [-2, 2.5, 1], [-2, -1, -1], [3, 1, 2]], np.float64)
    d = np.array([[1, 0, 0], [0, 0, 1], [1, 0, 0], [1, 0, 0], [1 / s3, 1 / s3, 1 / s3], [1, 0, 0]], np.float64)
    lo, hi = np.array([-1.0, 0, 0]), np.array([1.0, 2, 4])
    t0, t1 = slab_chords(o, d, lo, hi)
    np.testing.assert_allclose(t0, [2, 0, 1, np.inf, s3, 0], rtol=1e-15)
    np.testing.assert_allclose(t1[[0, 1, 2, 4, 5]], [4, 2, 3, 3 * s3, -2], rtol=1e-15)
    assert t1[3] == -np.inf and list(t1 >= t0) == [True, True, True, False, True, False]
    w0, w1 = slab_chords(o, d, np.broadcast_to(lo, o.shape), np.broadcast_to(hi, o.shape))
    assert np.array_equal(w0, t0) and np.array_equal(w1, t1)


# ---------------------------------------------------------------------------------------------------------
# 5. the sqrt encoding's root in float64, as documented (and as store_ref takes it)


@pytest.mark.parametrize(("alpha", "code"), [(0.01, 25), (0.49, 179), (0.81, 230)])
def test_sqrt_storage_of_an_opacity_at_a_code_tie_rounds_its_float32_value(alpha, code):
    """A user stores the pre-classified grid in 8 bits with ``alpha_encoding='sqrt'`` (``storage_bits=8``), their
    TF giving opacities 0.01, 0.49 or 0.81, whose roots 0.1, 0.7, 0.9 times 255 are the ties 25.5, 178.5, 229.5.
    The kernel sees float32 opacities, 0.0099999998 (below 0.01), 0.4900000095 and 0.8100000024 (above): their
    roots times 255 are 25.4999997, 178.5000017, 229.5000003, so codes 25, 179, 230, stored as (code/255)^2
    rounded once to float32 (store_ref, the float64 twin, says the same). Before, the root was taken in float32
    (0.1 rounded up to 0.10000000149: 25.50000038, 0.7 down to 0.69999999: 178.49999696, 229.49999392): codes
    26, 178, 229, each one code off, e.g. 0.0104 stored for 0.01 where 0.00961 is the nearest code's."""
    import mitsuba as mi

    from rcq.volume.classify import _store, store_ref

    a32 = np.float32(alpha)
    y = np.sqrt(np.float64(a32)) * 255  # the code position of the float32 opacity's root
    assert np.floor(y + 0.5) == code and abs(y - np.floor(y) - 0.5) < 1e-5  # within float32 rounding of a tie
    c = mi.Color3f(mi.Float(0.25), mi.Float(0.5), mi.Float(1.0))
    _, stored = _store(c, mi.Float(float(a32)), 8, "sqrt")
    got = np.array(stored)
    assert got.dtype == np.float32 and got[0] == np.float32((code / 255) ** 2), (got, code)
    _, ref = store_ref(np.zeros(3), np.array([alpha]), 8, "sqrt")
    assert np.float32(ref[0]) == got[0]
