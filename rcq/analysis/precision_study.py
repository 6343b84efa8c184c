"""The report's section 3 experiments (figs. 10-13, section 3.4) on a fog scene.

``rcq precision scenes/fog.xml -o DIR`` writes into DIR:

* ``fig10_error_vs_bits.png`` / ``fig10.csv``: maximum and mean absolute error,
  in units of the 8-bit output's LSB (1/255 of linear radiance 1), of
  fixed-point accumulation buffers of 8 to 24 bits against the float
  result, front to back and back to front;
* ``fig11_fog_lsb.png``: fog whose opacity is the LSB of 6 to 16 bits (stored
  at that precision);
* ``fig12_13_buffers.png``: renders at buffer sizes 8, 10, 12, 14, 16, 20 with
  fog stored at 12 bits, and their difference images against float;
* ``sqrt_encoding.png`` / ``sqrt.csv``: thin fog stored in 8 bits linear,
  8 bits square-root encoded and 16 bits linear, errors against float;
* ``precision.json``: every number above.

The reference is the float mode: compensated float32, within 1e-6 of the
float64 twin on these sequences (``tests/optics/test_composite_api.py``), far
below the 1/255 unit. The scene must have ``<default>``s named ``fog`` (the
fog opacity per voxel), as ``scenes/fog.xml`` has; bits, storage and order are
set as raycast options.
"""

from __future__ import annotations

import csv
import json
import os
import warnings

import numpy as np

from rcq.errors import SceneError, warnings_once
from rcq.io import images as io
from rcq.io.scene import load_scene, render, scene_parameters

LSB = 1.0 / 255.0


def _render(scene_path, fog, spp=None, **opts):
    scene = load_scene(scene_path, fog=repr(float(fog)))
    scene.integrator().set_options(**opts)
    return io.colour(render(scene, spp=spp)).astype(np.float64)  # a film's alpha left out


def _save_csv(path, header, rows):
    with io.atomic_path(path, ".csv") as tmp, open(tmp, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows(rows)


#: the files a precision run writes into its folder
OUTPUTS = ("fig10.csv", "fig10_error_vs_bits.png", "fig11_fog_lsb.png", "fig12_13_buffers.png", "sqrt.csv",
           "sqrt_encoding.png", "precision.json")


@warnings_once()  # each warning's text once per run (review195)
def run_precision(scene_path: str, out_dir: str, *, quick: bool = False, f: float = 1.0,
                  progress=print, notice=None) -> dict:
    """The figures, tables and ``precision.json`` in ``out_dir``, moved there together at the end
    (:func:`rcq.io.images.staged`): an interrupted run leaves an earlier one's files whole. ``notice``: where
    each figure's result line goes (``fig. 10 (front_to_back): buffer 8..24 bits, max error ...``), a finding
    rather than a step, so ``rcq precision -q`` (which silences ``progress``) still says them, as ``rcq sweep
    -q`` says its notes (review127: -q printed the first-bits line alone); ``progress`` where None."""
    if os.path.isdir(out_dir):  # a folder where a file goes: said before the renders, not after them (review104)
        io.refuse_folders(out_dir, OUTPUTS)
    # the fog rounded to 0 by too few bits is what these figures show: raycast's warning of it (review165) is not
    # said at each of their renders
    with io.staged(out_dir) as put, warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r"raycast: (accumulation|storage)_bits=\d+ \(")
        return _precision(scene_path, put, quick=quick, f=f, progress=progress if notice is None else notice)


def _precision(scene_path: str, put, *, quick: bool, f: float, progress) -> dict:
    from rcq.analysis.plots import error_vs_bits_plot, image_strip

    declared = scene_parameters(scene_path)  # its included files' defaults too, as a -D fills them
    if "fog" not in declared:  # what to do said too (review226: the bits of a scene of one's own)
        raise SceneError(f"precision: scene {os.path.basename(scene_path)!r} has no <default name='fog'> (the fog "
                         f"opacity per voxel it varies), as scenes/fog.xml has; its defaults: "
                         f"{', '.join(declared) or 'none'}. Add one and write $fog as the TF's opacity "
                         f"(scenes/fog.xml's tf_points), or, for the buffer's and storage's bits on this scene as it "
                         f"is, run rcq study "
                         f"{os.path.basename(scene_path)} -o DIR (its bits section) or rcq sweep "
                         f"{os.path.basename(scene_path)} --param accumulation_bits=0,8,12,16 ...")
    if not 0.5 <= f <= 64:
        from rcq.errors import OptionError

        raise OptionError(f"precision: --samples-per-voxel must lie in [0.5, 64] (got {f:g})")
    results: dict = {"scene": os.path.realpath(scene_path), "f": f, "unit": "8-bit LSB (1/255)"}
    # the mean errors are over the whole frame, and again over the medium's pixels alone: elsewhere every
    # setting shows the same background (error 0), which dilutes the frame's mean by the medium's share
    from rcq.analysis.compare import medium_pixels

    mask = medium_pixels(load_scene(scene_path, fog=repr(2.0**-12)))
    results["medium_pixels"] = {"pixels": int(mask.sum()), "of": int(mask.size), "share": float(mask.mean())}
    progress(f"mean errors: over the whole frame and ('medium') over the {int(mask.sum())} of its {mask.size} "
             f"pixels ({100 * mask.mean():.1f} %) that the medium covers")

    def on_medium(d):
        return float(d[mask].mean()) if mask.any() else None

    # Fig. 10: buffer bits against error, fog at the 12-bit LSB.
    fog = 2.0**-12
    # Every bit count, quick or not: the first count within 1 LSB is only known where its neighbours are
    # rendered (a grid of 8, 12, 16, ... says 16 where 13 is), and these renders are the cheap ones.
    buffer_bits = list(range(8, 25))
    rows, curves = [], {}
    for comp in ("front_to_back", "back_to_front"):
        ref = _render(scene_path, fog, samples_per_voxel=f, compositing=comp)
        mx, mean, mean_medium = [], [], []
        for b in buffer_bits:
            img = _render(scene_path, fog, samples_per_voxel=f, compositing=comp, accumulation_bits=b)
            err = np.abs(img - ref) / LSB
            mx.append(float(err.max()))
            mean.append(float(err.mean()))
            mean_medium.append(on_medium(err))
            rows.append([comp, b, mx[-1], mean[-1], mean_medium[-1]])
        curves[comp] = {"bits": buffer_bits, "max": mx, "mean": mean, "mean_medium": mean_medium}
        progress(f"fig. 10 ({comp}): buffer 8..24 bits, max error {mx[0]:.1f} -> {mx[-1]:.3f} LSB")
    _save_csv(put("fig10.csv"), ["compositing", "bits", "max_lsb", "mean_lsb", "mean_lsb_medium"], rows)
    error_vs_bits_plot(curves, put("fig10_error_vs_bits.png"))
    # From which bit count on the maximum error stays within 1 LSB (it is not monotonic: 11 bits can be
    # worse than 10), None where the last is not.
    first_within = {c: next((b for k, b in enumerate(v["bits"]) if all(m <= 1.0 for m in v["max"][k:])), None)
                    for c, v in curves.items()}
    results["fig10"] = {"fog_opacity": fog, "curves": curves, "max_within_1_lsb_from_bits": first_within}

    # Fig. 11: fog at the LSB of M bits, stored at M bits.
    storage = [6, 8, 12, 16] if quick else [6, 8, 10, 12, 14, 16]
    imgs11 = []
    for m in storage:
        imgs11.append(_render(scene_path, 2.0**-m, order="pre", samples_per_voxel=f, storage_bits=m))
    image_strip(imgs11, [f"fog = 2^-{m}, stored in {m} bits" for m in storage],
                put("fig11_fog_lsb.png"))
    results["fig11"] = {"bits": storage, "mean_image": [float(i.mean()) for i in imgs11]}
    progress(f"fig. 11: fog at the LSB of {storage[0]}..{storage[-1]} bits")

    # Figs. 12-13: buffer sizes with fog stored at 12 bits (its LSB).
    fog12 = 1.0 / (2**12 - 1)
    ref = _render(scene_path, fog12, order="pre", samples_per_voxel=f, storage_bits=12)
    sizes = [8, 12, 16] if quick else [8, 10, 12, 14, 16, 20]
    imgs, diffs, stats = [], [], []
    for b in sizes:
        img = _render(scene_path, fog12, order="pre", samples_per_voxel=f, storage_bits=12, accumulation_bits=b)
        d = np.abs(img - ref)
        imgs.append(img)
        diffs.append(d / LSB)  # in 8-bit LSBs, drawn with a colour bar
        stats.append({"bits": b, "max_lsb": float(d.max() / LSB), "mean_lsb": float(d.mean() / LSB),
                      "mean_lsb_medium": on_medium(d / LSB)})
    image_strip(imgs + diffs, [f"buffer {b} bits" for b in sizes] + [f"|diff| against float, {b} bits"
                                                                       for b in sizes],
                put("fig12_13_buffers.png"), columns=len(sizes),
                scales=[None] * len(sizes) + [(8.0, None)] * len(sizes))
    results["fig12_13"] = stats
    progress("figs. 12-13: buffer sizes " + ", ".join(f"{s['bits']}: {s['max_lsb']:.1f}" for s in stats)
             + " LSB max error")

    # Section 3.4: square-root opacity encoding.
    thin = 1e-4
    ref = _render(scene_path, thin, order="pre", samples_per_voxel=f)
    cases = [("linear 8 bits", 8, "linear"), ("sqrt 8 bits", 8, "sqrt"), ("linear 16 bits", 16, "linear")]
    sq_imgs, sq_rows = [ref], []
    for label, m, enc in cases:
        img = _render(scene_path, thin, order="pre", samples_per_voxel=f, storage_bits=m, alpha_encoding=enc)
        d = np.abs(img - ref) / LSB
        sq_imgs.append(img)
        sq_rows.append([label, float(d.max()), float(d.mean()), on_medium(d)])
    _save_csv(put("sqrt.csv"), ["storage", "max_lsb", "mean_lsb", "mean_lsb_medium"], sq_rows)
    image_strip(sq_imgs, ["float storage"] + [r[0] for r in sq_rows], put("sqrt_encoding.png"))
    results["sqrt"] = {"fog_opacity": thin, "rows": sq_rows}
    progress("sqrt encoding: " + ", ".join(f"{r[0]}: {r[2]:.2f}" + ("" if r[3] is None else f" ({r[3]:.2f} medium)")
                                           for r in sq_rows) + " LSB mean error")

    from rcq.analysis.study import finite_json

    notes: dict = {}  # strict JSON, as the study's and the sweep's (review31): a non-finite number as null
    table = finite_json(results, notes)
    if notes:
        table["non_finite"] = notes  # each null that was Infinity or NaN, by path
    with io.atomic_path(put("precision.json"), ".json") as tmp, \
             open(tmp, "w", encoding="utf-8") as fh:
        json.dump(table, fh, indent=2, allow_nan=False)
    return results
