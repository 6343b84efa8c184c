r"""A user's review: small leftovers a user meets, each with what the user did, what happened before and what
happens now (review119)."""

from __future__ import annotations

import collections
import json
import os

import mitsuba as mi
import numpy as np
import pytest

T = mi.ScalarTransform4f
NULL = {"type": "null"}
REF = {"type": "ref", "id": "ma"}


def _fog_cube_with_hollows():
    """review102's hollows by inward normals, two at once: the fog 'ma' in the cube [-1, 1]^3 ('cube'), and
    inside it a sphere of radius 0.3 at the origin with flip_normals ('hole') and one of radius 0.2 at
    (0.6, 0.6, 0.6) ('flipped'), both holding 'ma' (hollows: rays entering them take their exterior, none);
    seen from (0, 0, 5) at 16 x 16."""
    z, y, x = np.mgrid[0:8, 0:8, 0:8] / 7
    blob = np.exp(-((x - .5) ** 2 + (y - .5) ** 2 + (z - .5) ** 2) / 0.08).astype(np.float32)
    return {
        "type": "scene", "integrator": {"type": "raycast"},
        "sensor": {"type": "perspective", "fov": 40, "to_world": T().look_at([0, 0, 5], [0, 0, 0], [0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 16, "height": 16, "rfilter": {"type": "box"}}},
        "sky": {"type": "constant"},
        "ma": {"type": "heterogeneous", "albedo": 0.0, "scale": 3.0,
               "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(blob[..., None]),
                           "to_world": T().translate([-1, -1, -1]).scale(2)}},
        "cube": {"type": "cube", "bsdf": NULL, "interior": REF},
        "hole": {"type": "sphere", "radius": 0.3, "flip_normals": True, "bsdf": NULL, "interior": REF},
        "flipped": {"type": "sphere", "radius": 0.2, "center": [0.6, 0.6, 0.6], "flip_normals": True,
                    "bsdf": NULL, "interior": REF},
    }


@pytest.fixture
def probes(monkeypatch):
    """The orientation probes run, counted by shape id: the probe itself (``_probe_inside_out``) where it is
    apart from ``inside_out``; before review119 ``inside_out`` was the probe, every call one."""
    from rcq.volume import grid as G

    name = "_probe_inside_out" if hasattr(G, "_probe_inside_out") else "inside_out"
    probe, counts = getattr(G, name), collections.Counter()

    def counted(scene, shape):
        counts[shape.id()] += 1
        return probe(scene, shape)

    monkeypatch.setattr(G, name, counted)
    return counts


def test_a_load_probes_each_shapes_orientation_once(probes):
    """A user renders review102's kind of scene, a fog cube with two hollows modelled by inward normals (two
    spheres with flip_normals), with raycast. Loading it (the first render's grid read) checked each
    medium shape's orientation (``_check_outward``), the cube's again for each hollow (``hollow_of``) and each
    hollow's again for the nesting warning (``unnested_interiors``): 7 probes, the cube 3 times, each hollow
    twice. Now each shape once, 3 probes. Measured (benchmarks/probe_once.py, BENCHMARKS.md 'review119', 2 LLVM
    cores under load): such a scene, one hollow a clockwise mesh, its probes 38 ms -> 16 ms of a 137 ms ->
    123 ms load; a cube with 27 flipped spheres 82 probes -> 28, 0.80 s -> 0.28 s of a 2.04 s -> 1.38 s load."""
    scene = mi.load_dict(_fog_cube_with_hollows())
    img = np.array(mi.render(scene, spp=1))
    assert dict(probes) == {"cube": 1, "hole": 1, "flipped": 1}, dict(probes)
    assert np.isfinite(img).all() and 0.05 < img[..., 0].mean() < 0.99  # the fog drawn, not refused


def test_the_probes_answers_do_not_outlive_the_load(probes):
    """The answers are kept for one load only: after the render, ``inside_out`` asked of the same shape probes
    again, and the same scene loaded anew is probed anew, once per shape (a guard: so on main as well; a global
    cache would keep a scene's shapes alive and answer for a changed one)."""
    from rcq.volume import grid as G

    d = _fog_cube_with_hollows()
    scene = mi.load_dict(d)
    mi.render(scene, spp=1)
    first = dict(probes)
    hole = [sh for sh in scene.shapes() if sh.id() == "hole"][0]
    assert G.inside_out(scene, hole) is True  # flip_normals: its normals point in
    assert probes["hole"] == first["hole"] + 1, (dict(probes), first)
    if hasattr(G, "_PROBED"):
        assert G._PROBED.get() is None  # no answers kept between loads
    probes.clear()
    mi.render(mi.load_dict(d), spp=1)
    assert dict(probes) == first, (dict(probes), first)


def test_the_studys_sampling_section_says_its_seconds(tmp_path, monkeypatch):
    """A user runs ``rcq study -o DIR --quick`` and reads DIR/index.html: the real scan's images say their
    seconds in their titles and ``seconds`` in their numbers, pre-integration and the error target plot theirs;
    the sampling section (10 renders of the torus, pre and post at f = 0.5 to 8) said none, neither in its
    figure's titles ("pre, f = 4") nor in its numbers (rates and f_max alone). Now each title ends in the frame's
    seconds, as a sweep times it (the median warm render: "pre, f = 4: 0.028 s" at 48²), and the numbers on the
    page hold ``seconds`` and ``first_s`` per order and rate: at quick size, 2 cores under load, 0.024 to
    0.052 s a warm frame, 0.08 to 0.23 s the first (tracing and compiling). (Session 35: at 16 pixels, not the
    quick study's 48, and one warm render a frame, sweep.WARM_MAX 1: the titles and numbers are the same.)"""
    from rcq.analysis import plots, sweep
    from rcq.analysis.study import Study, render_html

    drawn = {}
    strip = plots.image_strip

    def keep(images, titles, path, **kw):
        drawn[path.rsplit("/", 1)[-1]] = list(titles)
        return strip(images, titles, path, **kw)

    monkeypatch.setattr(plots, "image_strip", keep)
    monkeypatch.setattr(sweep, "WARM_MAX", 1)
    # (session 37: at 8 pixels, was 16, for the default run's time, 2.0 s cold: the titles and numbers are the same)
    study = Study(str(tmp_path), quick=True, progress=lambda line: None, res=8)
    study.sampling()
    titles = drawn["sampling.png"]
    assert len(titles) == 10 and all(t.endswith(" s") and ": " in t for t in titles), titles
    numbers = study.results["sections"]["sampling"]["numbers"]
    for key in ("seconds", "first_s"):
        per = numbers[key]
        assert set(per) == {"pre", "post"} and all(len(per[o]) == 5 for o in per), numbers
        assert all(0 < t < 60 for o in per for t in per[o]), numbers
    shown = [float(t.rsplit(": ", 1)[1][:-2]) for t in titles]
    assert shown == [round(t, 3) for o in ("pre", "post") for t in numbers["seconds"][o]], (shown, numbers)
    page = render_html(study.results)
    sampling = page[page.index("<h2 id='sampling'>"):]
    assert "&quot;seconds&quot;" in sampling[:sampling.index("</details>")], sampling[:3000]


def _ct_scene(folder):
    """A small CT in Hounsfield units written as ``rcq scene`` writes one (rcq.scan.scene.write_scene, the
    ``ct-soft-tissue`` preset resolved against it): 16^3 voxels of 1 mm, air (-1024) around a sphere of soft
    tissue (40) holding a core of bone (700); 16 x 16 pixels."""
    from rcq.io.readers import Scan
    from rcq.scan import presets
    from rcq.scan.scene import SceneSettings, write_scene

    z, y, x = np.mgrid[0:16, 0:16, 0:16] - 7.5
    r = np.sqrt(x * x + y * y + z * z)
    data = np.where(r < 3, 700.0, np.where(r < 6.5, 40.0, -1024.0)).astype(np.float32)
    scan = Scan(data, spacing=1.0, origin=np.zeros(3), direction=np.eye(3), source="ct")
    assert presets.looks_like_ct(data)
    tf, _ = presets.resolve(presets.load("ct-soft-tissue"), data)
    path = str(folder / "ct.xml")
    write_scene(scan, path, tf, SceneSettings(res=16))
    return path


@pytest.mark.parametrize("data", ["a CT in HU", "the demo's data"])
def test_rcq_fits_tf_plot_names_the_datas_unit(data, tmp_path, monkeypatch):
    """A user writes the scene of a CT (``rcq scene ct.nii.gz -o ct.xml``: its TF, a preset's, in Hounsfield
    units), renders a target and fits the TF to it (``rcq fit ct.xml target.exr -o fitted``): fitted/tf.png's x
    axis said "data value", as for any scene, though its values (-1024 to 700 here) are HU. Now it says "data
    value (HU)" where the data look like CT (``looks_like_ct``, the test ``--preset auto`` picks a CT preset
    by), and "data value" still for other data (the demo's, 0 to 1), which name no unit."""
    from rcq.analysis import plots
    from rcq.analysis.fit import run_fit
    from rcq.io import images
    from rcq.io.scene import load_scene_with, render

    if data == "a CT in HU":
        path, defines = _ct_scene(tmp_path), {}
    else:
        import rcq.scenes

        path, defines = rcq.scenes.path("demo.xml"), {"res": "16"}
    target = str(tmp_path / "target.exr")
    images.write_exr(target, render(load_scene_with(path, defines))[..., :3])  # colour only (no opacity AOV)
    labels = {}

    def keep(fig, where, *a, **kw):  # (session 35: the figures read, not written: their PNGs are not checked)
        labels[os.path.basename(where)] = fig.axes[-1].get_xlabel()
        plots._plt().close(fig)

    monkeypatch.setattr(plots, "_save", keep)
    run_fit(path, [target], str(tmp_path / "fitted"), defines=defines, iterations=2)
    want = "data value (HU)" if data == "a CT in HU" else "data value"
    assert labels["tf.png"] == want, labels


def test_rcq_compare_imports_matplotlib_only_to_draw(tmp_path):
    """A user asked whether ``rcq compare`` pays matplotlib's import (1.5 to 2.1 s for matplotlib.pyplot on 2
    loaded cores) where it draws nothing. It does not (a guard: so on main as well): the plots module imports
    matplotlib inside ``_plt()``, which only a figure calls, and a compare first imports it at t_image.png,
    after volpath's agreement renders. A compare refused before rendering (absorb.xml at scale 1e7: volpath's
    1e4 null collisions a path) imports neither matplotlib nor scipy (review106's lazy scipy.stats) and says so
    in 3.4 s. (A compare that runs, ``rcq compare absorb --quick --res 16``, first imports it drawing
    t_image.png, 5.3 s into its 11.4 s.)"""
    import subprocess
    import sys

    child = r"""
import json, sys
import rcq.cli
code = rcq.cli.main(json.loads(sys.argv[1]))
print(json.dumps({"code": code, **{m: m in sys.modules for m in ("scipy", "matplotlib")}}))
"""
    proc = subprocess.run([sys.executable, "-c", child, json.dumps(
        ["compare", "absorb", "-o", str(tmp_path / "c"), "-D", "scale=1e7", "--quick"])],
        capture_output=True, text=True, cwd=tmp_path, timeout=300)
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    assert got["code"] == 2 and "null collisions" in proc.stderr, (got, proc.stderr[-2000:])
    assert got["matplotlib"] is False and got["scipy"] is False, got
