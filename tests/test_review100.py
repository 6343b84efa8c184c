"""review100: code-quality items of the last final read, each with the behaviour a user sees."""

import numpy as np
import pytest

from rcq.errors import SceneError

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
