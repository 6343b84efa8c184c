"""docs/figures/scan_presets.png: the MNI152 template (nilearn's wheel) with two presets, side by side.

    .venv/bin/python docs/figures/scan_presets.py

The same as ``rcq render $MNI -o a.png --preset mr-default --azimuth -40 --elevation 10 --res 256 --spp 4``
and ``--preset mr-t1-brain``, joined into one PNG.
"""

import importlib.util
import os

import numpy as np

import rcq

rcq.set_variant("llvm_ad_rgb")

from rcq.io import images  # noqa: E402
from rcq.scan import prepare, render_scan  # noqa: E402

MNI = os.path.join(os.path.dirname(importlib.util.find_spec("nilearn").origin), "datasets", "data",
                   "mni_icbm152_t1_tal_nlin_sym_09a_converted.nii.gz")
tiles = []
for preset in ("mr-default", "mr-t1-brain"):
    img = render_scan(prepare(MNI, preset=preset, azimuth=-40, elevation=10, res=256, spp=4))
    tiles.append(images.srgb8(img[..., :3]))
out = os.path.join(os.path.dirname(os.path.abspath(__file__)), "scan_presets.png")
images.write_png(out, np.concatenate(tiles, axis=1), already_8bit=True)
print(f"wrote {out}")
