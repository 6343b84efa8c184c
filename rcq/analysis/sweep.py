"""Render a grid of settings and measure what each costs and changes.

``rcq sweep SCENE.xml --param samples_per_voxel=0.5,1,2 --param order=pre,post``
renders every combination and writes, into the output folder:

* ``<config>.exr`` and ``<config>.png`` for each combination;
* ``diff_<config>.png``: the absolute difference to the previous value of the
  first parameter (the other parameters equal), scaled so that 1/255 is
  visible;
* ``results.json`` and ``results.csv``: per combination the render time
  (first render, with compilation, and a second, warm one), and the maximum
  and mean absolute difference to the previous value of the first parameter;
* with ``--reference name=value ...``: ``reference.exr`` and every record's
  RMSE and maximum error against it;
* ``contact_sheet.png``: all images, one row per combination of the other
  parameters, one column per value of the first, differences beneath.

A parameter is a ``raycast`` option (``samples_per_voxel``, ``order``,
``interpolation``, ``shading``, ``termination``) or else one of the scene's
``<default>`` names. A finished combination (its EXR and its ``.json``
record present) is not rendered again: an interrupted sweep resumes.
"""

from __future__ import annotations

import csv
import itertools
import json
import os
import time
from dataclasses import dataclass, field

import numpy as np

from rcq.errors import OptionError
from rcq.io import images as io
from rcq.io.scene import load_scene, render
from rcq.options import BY_NAME

OPTION_NAMES = set(BY_NAME)


def _convert(value: str):
    try:
        x = float(value)
    except ValueError:
        return value
    return x


def parse_param(text: str) -> tuple[str, list]:
    """``"name=v1,v2,..."`` -> ``(name, [v1, v2, ...])``."""
    if "=" not in text:
        raise OptionError(f"sweep: --param expects name=v1,v2,... (got {text!r})")
    name, values = text.split("=", 1)
    vals = [v.strip() for v in values.split(",") if v.strip()]
    if not name.strip() or not vals:
        raise OptionError(f"sweep: --param {text!r} names no values")
    return name.strip(), vals


@dataclass
class SweepResult:
    params: list[tuple[str, list]]
    records: list[dict] = field(default_factory=list)

    def to_json(self) -> dict:
        return {"params": [[n, v] for n, v in self.params], "records": self.records}


def config_name(config: dict) -> str:
    return "_".join(f"{k}-{v}" for k, v in config.items()).replace("/", "-").replace(" ", "")


def _render_config(scene_path: str, defines: dict, config: dict, spp, seed: int):
    scene_defs = dict(defines)
    opts = {}
    for k, v in config.items():
        if k in OPTION_NAMES:
            opts[k] = _convert(v)
        else:
            scene_defs[k] = v
    scene = load_scene(scene_path, **scene_defs)
    renderer = getattr(scene.integrator(), "renderer", None)
    if opts:
        if renderer is None:
            raise OptionError(f"sweep: {sorted(opts)} are raycast options but the scene's integrator is not raycast")
        renderer.set_options(**opts)
    t0 = time.perf_counter()
    img = render(scene, spp=spp, seed=seed)
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    img = render(scene, spp=spp, seed=seed)
    warm = time.perf_counter() - t0
    return img, first, warm


def run_sweep(scene_path: str, params: list[tuple[str, list]], out_dir: str, *, defines=None,
              spp=None, seed: int = 0, reference=None, progress=print) -> SweepResult:
    """Render every combination of ``params``; see the module docstring.

    ``reference`` (dict of option or default -> value, e.g.
    ``{"samples_per_voxel": "64", "order": "post"}``) renders one reference
    image; every record then also gets ``rmse_vs_reference`` and
    ``max_abs_vs_reference``.
    """
    if not params:
        raise OptionError("sweep: give at least one --param name=v1,v2,...")
    os.makedirs(out_dir, exist_ok=True)
    defines = defines or {}
    names = [n for n, _ in params]
    combos = list(itertools.product(*(v for _, v in params)))
    result = SweepResult(params)
    images = {}
    ref_img = None
    if reference:
        ref_img, _, _ = _render_config(scene_path, defines, dict(reference), spp, seed)
        io.write_exr(os.path.join(out_dir, "reference.exr"), ref_img)
        io.write_png(os.path.join(out_dir, "reference.png"), ref_img)
    t_start = time.perf_counter()
    for n, values in enumerate(combos, 1):
        config = dict(zip(names, values, strict=True))
        name = config_name(config)
        exr, rec_path = os.path.join(out_dir, name + ".exr"), os.path.join(out_dir, name + ".json")
        if os.path.isfile(exr) and os.path.isfile(rec_path):
            with open(rec_path) as fh:
                record = json.load(fh)
            img = io.read_exr(exr)
            state = "done before, kept"
        else:
            img, first, warm = _render_config(scene_path, defines, config, spp, seed)
            io.write_exr(exr, img)
            io.write_png(os.path.join(out_dir, name + ".png"), img)
            record = {"config": config, "name": name, "first_s": first, "seconds": warm}
            with io.atomic_path(rec_path, ".json") as tmp, open(tmp, "w") as fh:
                json.dump(record, fh, indent=2)
            state = f"{warm:.3f} s (first {first:.3f} s)"
        images[values] = img
        if ref_img is not None:
            d = np.abs(img[..., :3].astype(np.float64) - ref_img[..., :3])
            record["rmse_vs_reference"] = float(np.sqrt(np.mean(d * d)))
            record["max_abs_vs_reference"] = float(d.max())
            state += f", RMSE vs reference {record['rmse_vs_reference']:.3g}"
        elapsed = time.perf_counter() - t_start
        progress(f"[{n}/{len(combos)}] {name}: {state}; {elapsed:.0f} s elapsed")
        result.records.append(record)
    _add_differences(result, images, combos, out_dir)
    _write_tables(result, out_dir)
    from rcq.analysis.plots import contact_sheet

    contact_sheet(result, images, os.path.join(out_dir, "contact_sheet.png"))
    return result


def _previous(values: tuple, params) -> tuple | None:
    first_vals = params[0][1]
    i = first_vals.index(values[0])
    return None if i == 0 else (first_vals[i - 1],) + tuple(values[1:])


def _add_differences(result: SweepResult, images: dict, combos, out_dir: str) -> None:
    for record, values in zip(result.records, combos, strict=True):
        prev = _previous(values, result.params)
        record["diff_to"] = None
        if prev is None:
            continue
        d = np.abs(images[values][..., :3].astype(np.float64) - images[prev][..., :3])
        record["diff_to"] = config_name(dict(zip([n for n, _ in result.params], prev, strict=True)))
        record["max_abs_diff"] = float(d.max())
        record["mean_abs_diff"] = float(d.mean())
        record["pixels_over_1_255"] = int(np.sum(d.max(axis=-1) > 1 / 255))
        scaled = np.clip(d * 32.0, 0, 1)  # 1/255 -> 1/8 of full scale
        io.write_png(os.path.join(out_dir, "diff_" + record["name"] + ".png"),
                     np.round(scaled * 255).astype(np.uint8), already_8bit=True)


def _write_tables(result: SweepResult, out_dir: str) -> None:
    with io.atomic_path(os.path.join(out_dir, "results.json"), ".json") as tmp, open(tmp, "w") as fh:
        json.dump(result.to_json(), fh, indent=2)
    names = [n for n, _ in result.params]
    cols = names + ["seconds", "first_s", "max_abs_diff", "mean_abs_diff", "pixels_over_1_255", "diff_to",
                    "rmse_vs_reference", "max_abs_vs_reference"]
    with io.atomic_path(os.path.join(out_dir, "results.csv"), ".csv") as tmp, open(tmp, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for r in result.records:
            w.writerow([r["config"][n] for n in names] + [r.get(c) for c in cols[len(names):]])
