"""review257: a user's own scans, written by the field's libraries, rendered by rcq."""

import numpy as np
import pytest


def _raw(tmp_path, header: int):
    """A raw export: `header` bytes of header, then 4 x 3 x 2 big-endian int16 voxels (48 bytes)."""
    vox = np.arange(24, dtype=">i2").reshape(2, 3, 4)  # [z, y, x]
    path = tmp_path / "ct.raw"
    path.write_bytes(b"H" * header + vox.tobytes())
    return str(path), vox


def test_a_raw_file_with_a_header_larger_than_its_voxels_gets_the_offset(tmp_path):
    """A scanner's raw export with a big header: 1000003 bytes of header before 40 x 32 x 24 int16 voxels (61440
    bytes), ``rcq render big.raw --shape 40,32,24 --dtype int16`` (here 48 bytes of voxels after a 1000 byte
    header). Before: "needs 48 bytes after an offset of 0, but the file has 1048" and no guess: the header guess
    was made only for a header smaller than the voxels. Now: "a header of 1000 bytes before the voxels (--offset
    1000 ...)", 1048 - 48 = 1000; and --offset 1000 reads it, the voxel (x, y, z) = (3, 2, 1) being 1*12 + 2*4 + 3
    = 23. A header of 30 bytes (smaller than the voxels) is still said first, as before."""
    from rcq.errors import SceneError
    from rcq.io.readers import read_scan

    path, vox = _raw(tmp_path, 1000)
    raw = {"shape": (4, 3, 2), "dtype": "int16", "byte_order": "big"}
    with pytest.raises(SceneError, match=r"needs 48 bytes after an offset of 0, but the file has 1048: a header of "
                                         r"1000 bytes before the voxels \(--offset 1000; Python: offset=\.\.\.\)\?$"):
        read_scan(path, **raw)
    scan = read_scan(path, **raw, offset=1000)
    assert float(scan.data.reshape(2, 3, 4)[1, 2, 3]) == 23.0
    path, _ = _raw(tmp_path, 30)
    with pytest.raises(SceneError, match=r"the file has 78: a header of 30 bytes before the voxels \(--offset 30;"):
        read_scan(path, **raw)


def test_a_raw_offset_past_the_files_end_is_said_so(tmp_path):
    """``rcq render big.raw --shape 40,32,24 --dtype int16 --offset 5000000`` on a 1061443-byte file said "needs
    61440 bytes after an offset of 5000000, but the file has -3938557" (a negative size). Here a 1048-byte file
    (1000 bytes of header, 48 of voxels) with --offset 5000: now "'offset' (--offset) 5000 lies past the file's end
    (the file has 1048 bytes ...)" with the header its size leaves, 1048 - 48 = 1000. And a given offset short of
    the header (--offset 64) names the file's whole size and what lies after the offset, 1048 - 64 = 984, and the
    whole header's offset, 1000 (before: "the file has 984" and no header guess); 984 = 41 slices of 4 x 3 x 2
    bytes is guessed first."""
    from rcq.errors import SceneError
    from rcq.io.readers import read_scan

    path, _ = _raw(tmp_path, 1000)
    raw = {"shape": (4, 3, 2), "dtype": "int16", "byte_order": "big"}
    with pytest.raises(SceneError, match=r"'offset' \(--offset\) 5000 lies past the file's end \(the file has 1048 "
                                         r"bytes; shape 4x3x2 of int16 needs 48\): a header of 1000 bytes before "
                                         r"the voxels \(--offset 1000\)\?$"):
        read_scan(path, **raw, offset=5000)
    with pytest.raises(SceneError, match=r"needs 48 bytes after an offset of 64, but the file has 1048 \(984 after "
                                         r"the offset\): 41 slices of 4x3 \(--shape 4,3,41\); or a header of 1000 "
                                         r"bytes before the voxels \(--offset 1000;"):
        read_scan(path, **raw, offset=64)
