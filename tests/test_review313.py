"""review313 (from review310, a new user running every command README gives, from a clone):

1. ``.venv/bin/rcq study scan/blob.xml ...`` failed: no such file (test_review180's hand-written scene); the
   Dask example rendered ``scan.nii.gz`` as if it were one; the Dask scheduler line and ``rcq fit``'s three lines ran
   plain ``rcq`` where README says its examples run ``.venv/bin/rcq``. Now no indented command runs plain ``rcq``.
2. README listed ``reference_scene_values``, ``scene_integrator``, ``no_effect``, ``same_settings``, ``skipped``
   and ``sensor`` among results.json's keys as if always there; a plain sweep writes 7 keys: ``scene, params,
   reference, records, integrator, integrator_overridden, columns``. Now README says which, the rest where they
   apply; and that ``columns`` holds only the columns this sweep's records hold (README: "the same words"), and
   which rows are not results.csv columns (``key``, ``key_digest`` unmarked before); ``sweep.json`` unnamed.
3. The gradient example used ``dr``, ``target`` and ``it`` undefined (NameError); the window-TF variant of the
   load_dict example rendered every one of its 64 x 64 pixels 1.0 (the default white ``tf_color`` over the white
   sky): now 78.6 % of them are (the sky around the box) and the box's middle is the window's colour.
4. README cited BENCHMARKS "Many-point TFs" as a section: it is a bold paragraph of "Gradients in one pass, idle".
"""

from __future__ import annotations

import json
import os
import re

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _read(name):
    with open(os.path.join(ROOT, name), encoding="utf-8") as fh:
        return fh.read()


def _python_blocks(text):
    return re.findall(r"```python\n(.*?)```", text, re.S)


def test_no_readme_command_runs_plain_rcq_or_a_file_the_clone_lacks():
    """README, "Use": the examples run ``.venv/bin/rcq``; every indented (code) line that starts a command does,
    and none names scan/blob.xml (a file no clone has) or a bare scan.nii.gz."""
    readme = _read("README.md")
    plain = [line for line in readme.splitlines() if re.match(r"    (rcq|python -m rcq) ", line)]
    assert plain == [], plain
    assert "scan/blob.xml" not in readme
    assert not re.search(r"render scan\.nii\.gz", readme)


def _keys_before_and_after(readme):
    """The results.json paragraph's backticked words up to "(all a plain sweep writes)", and those after."""
    para = next(p for p in readme.split("\n\n") if p.startswith("Beside the records, `results.json` holds"))
    head, sep, tail = para.partition("(all a plain sweep writes)")
    assert sep, para
    return set(re.findall(r"`(\w+)`", head)) - {"results"}, set(re.findall(r"`(\w+)`", tail))


def test_a_plain_sweep_writes_the_keys_and_files_readme_names(tmp_path):
    """A two-value sweep of the bundled iso scene at 8 x 8 pixels, no flags: results.json's keys are those README
    says a plain sweep writes, none of those it says are written where they apply; its ``columns`` are the
    records' keys (no rmse_vs_reference without --reference); each README row that results.csv's header lacks is
    marked "(results.json and the record only)", and no marked row is a csv column; sweep.json holds the two keys
    README names."""
    import csv

    import rcq.scenes
    from rcq.analysis import sweep

    out = tmp_path / "sw"
    sweep.run_sweep(rcq.scenes.path("iso.xml"), [("samples_per_voxel", ["0.5", "1"])], str(out),
                    defines={"res": "8"}, progress=lambda s: None)
    readme = _read("README.md")
    always, where = _keys_before_and_after(readme)
    with open(out / "results.json", encoding="utf-8") as fh:
        table = json.load(fh)
    written = set(table) - {"records"}
    assert written == always, (written, always)
    assert not where & set(table), where & set(table)
    assert {"reference_scene_values", "scene_integrator", "no_effect", "same_settings", "skipped", "sensor"} <= where
    used = {k for r in table["records"] for k in r} | {"config"}
    assert set(table["columns"]) == used and "rmse_vs_reference" not in used, sorted(table["columns"])
    with open(out / "results.csv", newline="", encoding="utf-8") as fh:
        header = set(next(csv.reader(fh)))
    for col in sweep.COLUMNS:
        if col == "config":  # results.csv: one column per swept parameter
            continue
        row = next(line for line in readme.splitlines() if line.startswith(f"| `{col}` |"))
        marked = "(results.json and the record only" in row
        assert marked == (col not in header), (col, marked)
    with open(out / "sweep.json", encoding="utf-8") as fh:
        manifest = json.load(fh)
    assert set(manifest) == {"scene", "scene_sha256"}
    para = next(p for p in readme.split("\n\n") if p.startswith("Every sweep folder also holds `sweep.json`"))
    assert "`scene`" in para and "`scene_sha256`" in para


def test_readme_gradient_example_runs_and_window_tf_is_not_blank():
    """The load_dict example (README's block that builds ``scene`` by mi.load_dict), then the gradient block after
    it, run as written: no NameError, a gradient of the data's shape, finite, not all 0. Then the window-TF
    integrator its comment gives, in place of physical mode: not every pixel 1.0 (before: all 12288 values were;
    the box's middle, opaque at tf_alpha 1 through 24 voxels of uniform(0, 1) data, is the window's colour)."""
    import mitsuba as mi

    import rcq

    rcq.set_variant("llvm_ad_rgb")
    readme = _read("README.md")
    blocks = _python_blocks(readme)
    build = next(b for b in blocks if "mi.load_dict({" in b and '"type": "heterogeneous"' in b)
    grad_block = next(b for b in blocks if "dr.backward(loss)" in b and "sigma_t.data" in b)
    ns = {"mi": mi}
    exec(build, ns)  # noqa: S102 - README's own example
    exec(grad_block, ns)  # noqa: S102
    grad = np.array(ns["grad"])
    assert grad.shape == (32, 24, 16, 1) and np.isfinite(grad).all() and np.abs(grad).max() > 0

    comment = " ".join(line.strip().lstrip("#") for line in build.splitlines() if line.strip().startswith("#"))
    window = json.loads(re.search(r'\{"type": "raycast",\s+"tf": "window"[^{}]*\}', comment).group(0))
    fresh = {"mi": mi}
    exec(build, fresh)  # noqa: S102 - a scene without the gradient's enabled data
    scene = fresh["scene"]
    integ = mi.load_dict(window)
    img = np.array(mi.render(scene, integrator=integ, spp=1))
    assert not (img == 1.0).all()
    colour = np.array(window.get("tf_color", [1, 1, 1]), float)
    assert np.abs(img[32, 32] - colour).max() < 1e-5, (img[32, 32], colour)


def test_readme_cites_benchmarks_sections_that_exist():
    """Each ``BENCHMARKS.md, "NAME"`` (or ``BENCHMARKS.md "NAME"``) README cites is the start of a ``## `` heading
    (a name wrapped over two lines read as one); "Many-point TFs" is a bold paragraph, not a section."""
    readme, bench = _read("README.md"), _read("BENCHMARKS.md")
    heads = [line[3:] for line in bench.splitlines() if line.startswith("## ")]
    cited = {re.sub(r"\s+", " ", n) for n in re.findall(r'BENCHMARKS\.md,? "([^"]+)"', readme)}
    assert len(cited) > 20
    missing = [n for n in sorted(cited)
               if not any(h == n or h.startswith((n + ":", n + " ", n + ",", n + " (")) for h in heads)]
    assert missing == [], missing
    assert "**Many-point TFs**" in bench
