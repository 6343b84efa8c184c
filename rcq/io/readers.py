"""Reading scans: the formats volumes come in, with their geometry, in millimetres.

:func:`read_scan` returns a :class:`Scan`: the voxels as a (Z, Y, X) array
(Mitsuba's order, x along the last axis) in the file's own units (integer
CT data stays in Hounsfield units; DICOM rescale slope and intercept and
NIfTI ``scl_slope`` are applied by the reader), and the grid's placement in
a patient frame, **RAS+ millimetres** (+x towards the patient's right, +y
anterior, +z superior), the frame of the NIfTI affine and of nibabel.

Formats, by extension (a folder is a DICOM series):

==================== =========================================================
``.nii``, ``.nii.gz`` NIfTI-1/2 (SimpleITK; its LPS geometry turned to RAS)
``.nrrd``, ``.nhdr``  NRRD (SimpleITK)
``.mha``, ``.mhd``    MetaImage (SimpleITK)
a folder              a DICOM series (SimpleITK's GDCM series reader, slices
                      sorted by position; rescale applied)
``.npy``              NumPy, indexed ``[x, y, z]`` like nibabel's arrays;
                      ``spacing`` (default 1 mm), origin 0, axes along RAS
``.vol``              Mitsuba's grid (channel 0); ``spacing`` as for ``.npy``
anything else         raw: ``shape=(X, Y, Z)``, ``dtype``, ``byte_order``,
                      ``spacing``, ``offset`` (header bytes to skip)
==================== =========================================================

Why SimpleITK: one well-kept reader (ITK) for every medical format listed,
which reads spacing, origin and direction cosines the same way for all of
them (ITK's LPS physical space), so one conversion to RAS serves all.

Geometry: voxel (i, j, k) (x, y, z indices) has its centre at
``origin + direction @ (spacing * (i, j, k))`` in RAS mm (:attr:`Scan.affine`,
the NIfTI affine). Mitsuba's ``gridvolume`` puts voxel centres at
``(i + 0.5) / N`` of its unit cube, so :attr:`Scan.to_world` is
``affine @ [diag(N), -0.5]``.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field

import numpy as np

from rcq.errors import SceneError

#: ITK's physical space is LPS; RAS flips x and y.
LPS_TO_RAS = np.diag([-1.0, -1.0, 1.0])
SITK_EXTENSIONS = (".nii", ".nii.gz", ".nrrd", ".nhdr", ".mha", ".mhd")
RAW_EXTENSIONS = (".raw", ".img", ".bin", ".dat")
SCAN_EXTENSIONS = SITK_EXTENSIONS + (".npy", ".vol") + RAW_EXTENSIONS


@dataclass
class Scan:
    """A scalar volume and its placement in RAS+ millimetres."""

    data: np.ndarray = field(repr=False)  # (Z, Y, X), the file's dtype and units
    spacing: np.ndarray  # (3,) mm along the x, y, z index axes
    origin: np.ndarray  # (3,) RAS mm of voxel (0, 0, 0)'s centre
    direction: np.ndarray  # (3, 3) RAS: column c is the direction of index axis c
    source: str = ""
    format: str = ""

    def __post_init__(self):
        self.spacing = np.asarray(self.spacing, dtype=np.float64).reshape(3)
        self.origin = np.asarray(self.origin, dtype=np.float64).reshape(3)
        self.direction = np.asarray(self.direction, dtype=np.float64).reshape(3, 3)
        if self.data.ndim != 3:
            raise SceneError(f"scan {self.source!r}: expected a 3D scalar volume, got an array of shape "
                             f"{self.data.shape}")
        if self.data.size == 0:
            raise SceneError(f"scan {self.source!r} holds no voxels (shape {self.data.shape})")
        if self.data.dtype.kind == "c":
            raise SceneError(f"scan {self.source!r} holds complex values ({self.data.dtype}); rcq renders real "
                             "data: save a magnitude (numpy.abs) or the real part")
        if self.data.dtype.kind not in "biuf":
            raise SceneError(f"scan {self.source!r}: voxels of type {self.data.dtype} are not numbers; rcq "
                             "renders booleans, integers and floats")
        if not np.all(np.isfinite(self.spacing)) or np.any(self.spacing <= 0):
            raise SceneError(f"scan {self.source!r}: voxel spacing must be positive (got {self.spacing.tolist()})")
        if self.data.dtype.kind in "fc":
            bad = ~np.isfinite(self.data)
            if bad.any():  # else the presets' percentiles become NaN and the error names the TF
                idx = tuple(int(i) for i in np.argwhere(bad)[0][::-1])
                raise SceneError(f"scan {self.source!r} holds {int(bad.sum())} NaN/Inf values (first at voxel "
                                 f"x,y,z={idx}); clean the data before rendering (e.g. numpy.nan_to_num)")

    @property
    def shape_xyz(self) -> tuple[int, int, int]:
        z, y, x = self.data.shape
        return x, y, z

    @property
    def affine(self) -> np.ndarray:
        """4x4 voxel index (i, j, k) -> RAS mm, the NIfTI affine."""
        out = np.eye(4)
        out[:3, :3] = self.direction * self.spacing[None, :]
        out[:3, 3] = self.origin
        return out

    @property
    def to_world(self) -> np.ndarray:
        """4x4 Mitsuba unit cube -> RAS mm (voxel centres at (i + 0.5) / N)."""
        n = np.array(self.shape_xyz, dtype=np.float64)
        cube = np.eye(4)
        cube[:3, :3] = np.diag(n)
        cube[:3, 3] = -0.5
        return self.affine @ cube

    def corners(self) -> np.ndarray:
        """(8, 3) RAS mm corners of the grid's box (voxel edges, not centres)."""
        u = np.array([[x, y, z, 1.0] for x in (0, 1) for y in (0, 1) for z in (0, 1)])
        return (self.to_world @ u.T).T[:, :3]

    @property
    def centre(self) -> np.ndarray:
        return (self.to_world @ np.array([0.5, 0.5, 0.5, 1.0]))[:3]

    def value_range(self) -> tuple[float, float]:
        return float(np.min(self.data)), float(np.max(self.data))


def _from_sitk(img, source: str, fmt: str) -> Scan:
    import SimpleITK as sitk

    if img.GetNumberOfComponentsPerPixel() != 1:
        raise SceneError(f"scan {source!r} has {img.GetNumberOfComponentsPerPixel()} components per voxel; "
                         "rcq renders scalar volumes (convert colour or vector data to one channel first)")
    if img.GetDimension() == 4:
        size = img.GetSize()
        if size[3] != 1:
            raise SceneError(f"scan {source!r} is 4D ({size[3]} volumes of {size[:3]}); rcq renders one "
                             "3D volume: extract one (e.g. nibabel's img.slicer[..., 0])")
        img = img[:, :, :, 0]
    if img.GetDimension() != 3:
        raise SceneError(f"scan {source!r} is {img.GetDimension()}D; rcq renders 3D volumes")
    data = sitk.GetArrayFromImage(img)  # (z, y, x)
    direction_lps = np.array(img.GetDirection(), dtype=np.float64).reshape(3, 3)
    origin_lps = np.array(img.GetOrigin(), dtype=np.float64)
    return Scan(data=data, spacing=np.array(img.GetSpacing()), origin=LPS_TO_RAS @ origin_lps,
                direction=LPS_TO_RAS @ direction_lps, source=source, format=fmt)


def _read_dicom_series(folder: str) -> Scan:
    import SimpleITK as sitk

    reader = sitk.ImageSeriesReader()
    shown = sitk.ProcessObject.GetGlobalWarningDisplay()
    sitk.ProcessObject.SetGlobalWarningDisplay(False)  # ITK's multi-line "WARNING: In ...cxx, line 101" for none
    try:
        series = reader.GetGDCMSeriesIDs(folder)
    finally:
        sitk.ProcessObject.SetGlobalWarningDisplay(shown)
    if not series:
        raise SceneError(f"folder {folder!r} holds no DICOM series")
    if len(series) > 1:
        # the series with most slices, as viewers pick by default
        series = sorted(series, key=lambda s: -len(reader.GetGDCMSeriesFileNames(folder, s)))
    files = reader.GetGDCMSeriesFileNames(folder, series[0])
    reader.SetFileNames(files)
    return _from_sitk(reader.Execute(), folder, "dicom")


def _plain(data: np.ndarray, source: str, fmt: str, spacing) -> Scan:
    sp = np.ones(3) if spacing is None else np.broadcast_to(np.asarray(spacing, dtype=np.float64), (3,))
    return Scan(data=data, spacing=sp, origin=np.zeros(3), direction=np.eye(3), source=source, format=fmt)


def _read_vol(path: str) -> np.ndarray:
    from rcq.io.volfile import HEADER, check_vol

    x, y, z, c = check_vol(path)
    if c != 1:
        raise SceneError(f"scan {path!r}: a volume file of {c} channels; rcq renders one scalar channel "
                         "(write one channel, e.g. its magnitude)")
    arr = np.fromfile(path, dtype="<f4", offset=HEADER.size).reshape(z, y, x, c)
    return arr[..., 0]


def _read_raw(path: str, shape, dtype, byte_order: str, offset: int) -> np.ndarray:
    if shape is None or dtype is None:  # (only raw's extensions come here: the others have readers of their own)
        missing = " and ".join(n for n, v in (("shape", shape), ("dtype", dtype)) if v is None)
        raise SceneError(f"scan {path!r}: raw voxels ({', '.join(RAW_EXTENSIONS)}) need their layout, and its "
                         f"{missing} {'are' if ' and ' in missing else 'is'} missing: give the shape (X, Y, Z) and "
                         "the dtype (e.g. --shape 256,256,128 --dtype int16)")
    if byte_order not in ("little", "big"):
        raise SceneError(f"raw: 'byte_order' must be 'little' or 'big' (got {byte_order!r})")
    try:
        dt = np.dtype(dtype).newbyteorder("<" if byte_order == "little" else ">")
    except TypeError:
        raise SceneError(f"raw: 'dtype' {dtype!r} is not a NumPy dtype (e.g. uint8, int16, float32)") from None
    x, y, z = (int(s) for s in shape)
    if min(x, y, z) < 1 or int(offset) < 0:
        raise SceneError(f"raw: 'shape' must be three positive voxel counts and 'offset' a byte count >= 0 "
                         f"(got shape {x},{y},{z}, offset {offset})")
    need = x * y * z * dt.itemsize
    have = os.path.getsize(path) - offset
    if have != need:
        raise SceneError(f"raw {path!r}: shape {x}x{y}x{z} of {dt.name} needs {need} bytes after an offset of "
                         f"{offset}, but the file has {have}")
    return np.fromfile(path, dtype=dt, offset=offset).reshape(z, y, x).astype(dt.newbyteorder("="))


def _check_data_file(path: str) -> None:
    """A detached header (``.mhd``'s ``ElementDataFile``, ``.nhdr``'s ``data file``) whose data file is missing,
    refused naming it: ITK says only "No such file or directory" (and MetaIO prints a line of its own)."""
    low = path.lower()
    if low.endswith(".mhd"):
        key = re.compile(r"^\s*ElementDataFile\s*=\s*(.+?)\s*$", re.M)
    elif low.endswith(".nhdr"):
        key = re.compile(r"^\s*data ?file\s*:\s*(.+?)\s*$", re.M | re.I)
    else:
        return
    with open(path, "rb") as fh:
        m = key.search(fh.read(1 << 16).decode("latin-1"))
    name = m.group(1) if m else ""
    if not name or name.upper() == "LOCAL" or name.upper().startswith("LIST") or " " in name or "%" in name:
        return  # inline data, or a list or pattern of files: ITK's to read
    data = name if os.path.isabs(name) else os.path.join(os.path.dirname(os.path.abspath(path)), name)
    if not os.path.isfile(data):
        raise SceneError(f"scan {path!r} names its data file {name!r}, which does not exist (looked for "
                         f"{data!r}): put it beside the header or correct the header's file name")


def is_scan(path: str) -> bool:
    """Whether ``path`` looks like a scan rather than a Mitsuba scene (``.xml``)."""
    low = path.lower()
    return os.path.isdir(path) or low.endswith(SCAN_EXTENSIONS)


def read_scan(path: str, *, spacing=None, shape=None, dtype=None, byte_order: str = "little",
              offset: int = 0) -> Scan:
    """Read a scan (see the module docstring for the formats and the frame).

    Args:
        path: a file, or a folder holding a DICOM series.
        spacing: mm per voxel (one number or x, y, z) for formats without
            geometry (``.npy``, ``.vol``, raw); refused for the others, whose
            files carry their own.
        shape, dtype, byte_order, offset: raw files only: (X, Y, Z), a NumPy
            dtype name, ``little`` or ``big``, bytes to skip.
    """
    if not os.path.exists(path):
        raise SceneError(f"scan {path!r} does not exist")
    low = path.lower()
    if os.path.isdir(path) or low.endswith(SITK_EXTENSIONS + (".npy", ".vol")):  # formats with their own layout
        raw_only = [n for n, v in (("shape", shape is not None), ("dtype", dtype is not None),
                                   ("byte_order", byte_order != "little"), ("offset", bool(offset))) if v]
        if raw_only:
            raise SceneError(f"scan {path!r} carries its own voxel layout; {', '.join(map(repr, raw_only))} "
                             "describe raw files")
    if os.path.isdir(path):
        scan = _read_dicom_series(path)
    elif low.endswith(SITK_EXTENSIONS):
        import SimpleITK as sitk

        _check_data_file(path)
        try:
            img = sitk.ReadImage(path)
        except RuntimeError as exc:
            raise SceneError(f"scan {path!r} could not be read: {str(exc).strip().splitlines()[-1]}") from None
        scan = _from_sitk(img, path, next(e for e in SITK_EXTENSIONS if low.endswith(e)).lstrip("."))
    elif low.endswith(".npy"):
        with open(path, "rb") as fh:
            if fh.read(6) != b"\x93NUMPY":  # else NumPy reads any other bytes as a pickle and says to allow it
                raise SceneError(f"scan {path!r} is not a NumPy .npy file (it does not begin with the .npy magic "
                                 "string); write the volume with numpy.save, indexed [x, y, z]")
        try:
            arr = np.load(path, allow_pickle=False)
        except ValueError as exc:  # object arrays (pickles), a file that is not .npy
            raise SceneError(f"scan {path!r} could not be read as a NumPy array: {exc}") from None
        if arr.ndim != 3:
            raise SceneError(f"scan {path!r}: a .npy volume must be 3D, indexed [x, y, z] (got shape {arr.shape})")
        return _plain(np.ascontiguousarray(arr.transpose(2, 1, 0)), path, "npy", spacing)
    elif low.endswith(".vol"):
        return _plain(_read_vol(path), path, "vol", spacing)
    else:
        return _plain(_read_raw(path, shape, dtype, byte_order, offset), path, "raw", spacing)
    if spacing is not None:
        raise SceneError(f"scan {path!r} carries its own voxel spacing; 'spacing' is for .npy, .vol and raw files")
    return scan
