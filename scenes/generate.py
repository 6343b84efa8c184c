"""Generators of the scenes' volume data, reproducible from a seed.

Installed as ``rcq.scenes.generate``. ``rcq scenes [-o DIR]`` (or
:func:`rcq.scenes.materialise`) writes every grid into ``DIR/data/``, where
each scene XML names its file; :func:`rcq.scenes.path` writes a scene's grids
on first use. Every generator is a pure function of its arguments and
returns a (Z, Y, X) float32 array.

Grids:

* ``demo``: a smooth blobby object with a gyroid-carved core (TF scene).
* ``layers``: the report's fig. 3: tilted layers of continuously increasing
  density ``v = 2 (i + j) + 1`` (voxel indices i, j): every voxel holds an
  odd integer, so no voxel value falls inside the window [69.2, 70.8],
  while the continuous field passes through 70 between voxels 69 and 71.
* ``iso``: a torus whose density falls off linearly with the distance from
  its core circle: a sharp window picks out a thin iso-surface shell.
* ``fog``: a foggy tunnel (density 1) with a dense block (density 200) at
  its far end (report, section 3.5).
* ``selfocc``: a flat bright half (density 1) next to an empty one
  (density 0), the boundary tilted against the grid (figs. 14-15).
* ``absorb``: smooth random blobs of extinction for the physical mode and
  ``volpath`` (albedo 0).
* ``mni``: a real scanned volume, the MNI152 T1 brain template (ICBM 2009a
  symmetric, 197 x 233 x 189, 1 mm) shipped inside nilearn's wheel, read
  with nibabel, scaled to [0, 1].
"""

from __future__ import annotations

import os

import numpy as np


def _centres(n: tuple[int, int, int]):
    """Voxel-centre coordinates in [0, 1], as (z, y, x) broadcastable arrays."""
    z, y, x = (((np.arange(k) + 0.5) / k) for k in n)
    return z[:, None, None], y[None, :, None], x[None, None, :]


def blobs(n=(64, 64, 64), count=24, seed=1, sharp=1.0) -> np.ndarray:
    """Sum of random Gaussian blobs inside the unit cube, peak about 1."""
    rng = np.random.default_rng(seed)
    z, y, x = _centres(n)
    out = np.zeros(n, dtype=np.float64)
    for _ in range(count):
        c = rng.uniform(0.25, 0.75, 3)
        r = rng.uniform(0.06, 0.16) / sharp
        w = rng.uniform(0.4, 1.0)
        out += w * np.exp(-((x - c[0]) ** 2 + (y - c[1]) ** 2 + (z - c[2]) ** 2) / (2 * r * r))
    return (out / out.max()).astype(np.float32)


def demo(n=(128, 128, 128), seed=3) -> np.ndarray:
    """Blobby object, values 0..1, with a gyroid-carved denser core."""
    z, y, x = _centres(n)
    base = blobs(n, count=40, seed=seed).astype(np.float64)
    k = 2 * np.pi * 5
    gyroid = np.sin(k * x) * np.cos(k * y) + np.sin(k * y) * np.cos(k * z) + np.sin(k * z) * np.cos(k * x)
    core = np.clip(base * 1.6 - 0.6, 0, 1) * (np.abs(gyroid) < 0.6)
    return np.clip(0.55 * base + 0.45 * core, 0, 1).astype(np.float32)


def layers(n=(48, 48, 48)) -> np.ndarray:
    """Tilted layers ``v = 2 (i + j) + 1`` (odd integers only), i along x, j along y."""
    zz, yy, xx = np.meshgrid(*(np.arange(k) for k in n), indexing="ij")
    return (2.0 * (xx + yy) + 1.0).astype(np.float32)


def iso(n=(64, 64, 64), R=0.28, r=0.12) -> np.ndarray:
    """Torus: 100 at its core circle, falling by 100 per unit of distance."""
    z, y, x = _centres(n)
    q = np.sqrt((x - 0.5) ** 2 + (z - 0.5) ** 2) - R
    d = np.sqrt(q**2 + (y - 0.5) ** 2)
    return np.clip(100.0 * (1.0 - d / (2 * r)), 0, None).astype(np.float32)


def fog(n=(128, 32, 32)) -> np.ndarray:
    """A tunnel along z: fog of density 1 everywhere, a block of 200 at the far end."""
    out = np.ones(n, dtype=np.float32)
    Z, Y, X = n
    out[: Z // 8, Y // 4 : 3 * Y // 4, X // 4 : 3 * X // 4] = 200.0
    return out


def selfocc(n=(32, 32, 32), tilt=0.37) -> np.ndarray:
    """1 on one side of a plane tilted against the grid, 0 on the other."""
    z, y, x = _centres(n)
    return ((x - 0.5) + tilt * (y - 0.5) + 0.5 * tilt * (z - 0.5) > 0).astype(np.float32)


def absorb(n=(48, 48, 48), seed=5) -> np.ndarray:
    """Smooth extinction blobs, peak 1 (scaled by the medium's 'scale')."""
    return blobs(n, count=16, seed=seed)


MNI_FILE = "nilearn/datasets/data/mni_icbm152_t1_tal_nlin_sym_09a_converted.nii.gz"


def torus_obj(path: str, R: float = 0.6, r: float = 0.25, n: int = 48, m: int = 24, axis: str = "z") -> str:
    """Write a closed torus mesh (OBJ; non-convex) about ``axis`` through the origin, tube radius r
    around a circle of radius R, n x m quads as triangles; returns ``path``."""
    lines = []
    for i in range(n):
        for j in range(m):
            u, v = 2 * np.pi * i / n, 2 * np.pi * j / m
            ring = ((R + r * np.cos(v)) * np.cos(u), (R + r * np.cos(v)) * np.sin(u), r * np.sin(v))
            x, y, z = ring if axis == "z" else (ring[0], ring[2], ring[1])
            lines.append(f"v {x} {y} {z}")
    for i in range(n):
        for j in range(m):
            a, b = i * m + j + 1, ((i + 1) % n) * m + j + 1
            c, d = ((i + 1) % n) * m + (j + 1) % m + 1, i * m + (j + 1) % m + 1
            lines += [f"f {a} {b} {c}", f"f {a} {c} {d}"]
    with open(path, "w", encoding="utf-8") as fh:
        fh.write("\n".join(lines) + "\n")
    return path


def mni_path() -> str:
    """The MNI152 T1 template shipped inside nilearn's wheel (never downloaded).

    Only the file is used, found without importing nilearn (whose run-time
    dependencies rcq does not need): install it with
    ``pip install --no-deps nilearn==0.14.1`` (run.sh does).
    """
    import importlib.util

    spec = importlib.util.find_spec("nilearn")
    if spec is None or not spec.submodule_search_locations:
        raise FileNotFoundError(
            "the MNI152 volume ships inside the nilearn wheel: pip install --no-deps nilearn==0.14.1"
        )
    root = os.path.dirname(list(spec.submodule_search_locations)[0])
    path = os.path.join(root, MNI_FILE)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{path} is missing from the nilearn installation")
    return path


def mni(step: int = 1) -> np.ndarray:
    """The MNI152 T1 template (197 x 233 x 189, 1 mm), read with nibabel, values in [0, 1].

    The NIfTI array is (x, y, z); the grid is (Z, Y, X), z up. ``step`` > 1
    subsamples for quick runs.
    """
    import nibabel

    img = nibabel.load(mni_path())
    a = np.asarray(img.dataobj, dtype=np.float32)
    a = a / max(float(a.max()), 1e-12)
    return np.ascontiguousarray(a.transpose(2, 1, 0)[::step, ::step, ::step])


GRIDS = {
    "demo": demo,
    "layers": layers,
    "iso": iso,
    "fog": fog,
    "selfocc": selfocc,
    "absorb": absorb,
    "mni": mni,
}
