"""review230: small user-facing fixes left by the open-world testers.

1. ``rcq sweep SCENE --param samples_per_voxel=0.5 --reference samples_per_voxel=64``: the reference was rendered
   twice (a first render and a warm one, :func:`rcq.analysis.sweep._render_twice`) only to time it, and that time
   is on no chart or table (reference.json alone): 2 x 33 s at 1600x1000, f = 64. Now it is rendered once
   (:data:`rcq.analysis.sweep.REFERENCE_ONCE`); the combinations are timed as before (a first render and at
   least :data:`~rcq.analysis.sweep.WARM_MIN` warm ones where they are fast).
2. ``rcq compare``: the volpath rows said "compile 0.000" (the first render's excess over the warm ones, clipped
   at 0): volpath's kernel had been compiled by the agreement's volpath renders before the speed rows. Now a row
   whose first render compiled nothing (every kernel a hit in Dr.Jit's memory cache: ``dr.kernel_history``) has
   ``compile_s`` None and says "earlier", with a line saying where it was compiled.
3. A sweep rerun with other values moves the earlier sweep's tables into ``earlier/``, a folder review223's
   ``--fresh`` fix lets hold the user's own files: ``os.replace`` overwrote a user's ``earlier/results.csv``
   (or results.json) there. Now a file there that no sweep wrote (by its content) is never overwritten: the
   sweep is refused, saying what to move; an earlier sweep's own tables there are replaced as before.
4. ``rcq study -o DIR --scene sphere.xml`` after a study of cylinder.xml into DIR said "redone: file
   cylinder.xml, sphere.xml changed" (read as two files changed); now "redone: the scene changed: sphere.xml
   instead of cylinder.xml" (:func:`rcq.analysis.provenance.said_changes`).
"""

from __future__ import annotations

import json

import drjit as dr
import pytest

from rcq.analysis import compare
from rcq.analysis import sweep as sw
from rcq.errors import OptionError
from rcq.io.scene import load_scene_with
from tests.conftest import homogeneous_cube_xml, scene_path


def _count_renders(monkeypatch):
    """Wrap the sweep's ``render``: the samples_per_voxel of each render's integrator, in order."""
    seen = []
    real = sw.render

    def counting(scene, *a, **kw):
        integ = kw.get("integrator") or scene.integrator()
        seen.append(float(integ.renderer.options.samples_per_voxel))
        return real(scene, *a, **kw)

    monkeypatch.setattr(sw, "render", counting)
    return seen


# slow tier (session 36): [False] (the code before, the count's can-fail); the default run keeps the reference rendered
# once, the swept value timed by its warm renders, in [True]
@pytest.mark.parametrize("once", [True, pytest.param(False, marks=pytest.mark.slow)])
def test_reference_rendered_once(tmp_path, monkeypatch, once):
    """The reference (f = 64) is rendered once; the swept f = 0.5 as ever, a first render and warm ones (1 + 3 at
    least here: each 6x6 render takes well under WARM_BUDGET / WARM_MIN = 1/3 s, so more_warm asks for 3). With
    REFERENCE_ONCE False (the code before) the reference had the same 1 + 3 (or more): the count fails there."""
    monkeypatch.setattr(sw, "REFERENCE_ONCE", once)
    scene = homogeneous_cube_xml(tmp_path / "cube.xml", width=6, height=6)
    seen = _count_renders(monkeypatch)
    lines = []
    sw.run_sweep(scene, [("samples_per_voxel", ["0.5"])], str(tmp_path / "out"),
                 reference={"samples_per_voxel": "64"}, progress=lines.append)
    ref, combo = seen.count(64.0), seen.count(0.5)
    assert combo >= 1 + sw.WARM_MIN, seen  # the combination still timed by its warm renders
    if once:
        assert ref == 1, seen
        with open(tmp_path / "out" / "reference.json") as fh:
            rec = json.load(fh)
        assert rec["seconds"] is None and rec["first_s"] > 0
        said = [ln for ln in lines if ln.startswith("reference ")]
        assert said and "rendered once" in said[0] and "on no chart" in said[0], lines
    else:
        assert ref >= 1 + sw.WARM_MIN, seen


def test_timed_says_a_cached_kernel(tmp_path):
    """compare's ``_timed`` of one scene twice, Dr.Jit's memory cache flushed before the first: the first render
    compiles or loads its kernels from the disk cache (compile_s a float >= 0), the second's first render finds
    every kernel in memory (compile_s None; before, max(first - warm, 0), a number near 0 or 0.000)."""
    scene = load_scene_with(homogeneous_cube_xml(tmp_path / "cube.xml", width=6, height=6), {})
    dr.flush_kernel_cache()
    _, sec, comp = compare._timed(scene, None, 1, 0)
    assert comp is not None and comp >= 0 and sec > 0
    _, sec, comp = compare._timed(scene, None, 1, 0)
    assert comp is None and sec > 0


def test_compiled_here_rule():
    """The rule on ``dr.kernel_history`` entries: one miss is a compile; one loaded from the disk cache (Dr.Jit
    says cache_hit 1 and cache_disk 1) a load in this render, counted so; all memory hits none; no kernel
    counts as compiled (the number as before)."""
    assert compare._compiled_here([{"cache_hit": 1, "cache_disk": 0}, {"cache_hit": 0, "cache_disk": 0}])
    assert compare._compiled_here([{"cache_hit": 1, "cache_disk": 0}, {"cache_hit": 1, "cache_disk": 1}])
    assert not compare._compiled_here([{"cache_hit": 1, "cache_disk": 0}, {"cache_hit": 1, "cache_disk": 0}])
    assert compare._compiled_here([])


def test_compare_volpath_rows_say_earlier(tmp_path, monkeypatch):
    """``rcq compare absorb --quick`` at 4x4: the volpath rows (compiled by the agreement) say "earlier" in the
    table and hold compile_s None in compare.json; the note line names the agreement."""
    # (session 37: compare's timed rows by one warm render each, its charts not drawn: the rows' compile times are
    # checked here, not their warm times)
    from tests.test_review41 import cheap_compare

    cheap_compare(monkeypatch)
    # (session 37: res 4, was 8, for the default run's time, 2.5 s cold: the rows' compile_s are per row, not pixel)
    r = compare.run_compare(scene_path("absorb.xml"), str(tmp_path / "out"), res=4, quick=True,
                            progress=lambda *a, **k: None)
    vp = [row for row in r["rows"] if row["method"] == "volpath"]
    assert vp and all(row["compile_s"] is None for row in vp), vp
    table = compare.format_table(r, notes=False)
    rows = [ln for ln in table.splitlines() if ln.startswith("volpath ")]
    assert rows and all(ln.split()[3] == "earlier" for ln in rows), table
    assert "volpath's by the agreement's volpath renders" in table, table
    with open(tmp_path / "out" / "compare.json") as fh:
        assert all(row["compile_s"] is None for row in json.load(fh)["rows"] if row["method"] == "volpath")


def _sweep(scene, out, values):
    sw.run_sweep(scene, [("samples_per_voxel", values)], str(out), progress=lambda *a, **k: None)


def test_earlier_keeps_a_users_results_csv(tmp_path):
    """Sweep f = 0.5, 1, then (the user's results.csv and results.json put in out/earlier/) f = 0.5 alone:
    the first sweep's tables are to go to earlier/; before, they replaced the user's two files (their bytes
    lost); now the sweep is refused naming both, nothing moved, and the user's bytes are as written."""
    scene = homogeneous_cube_xml(tmp_path / "cube.xml", width=6, height=6)
    out = tmp_path / "out"
    _sweep(scene, out, ["0.5", "1"])
    (out / "earlier").mkdir()
    mine = {"results.csv": "patient,dose\n1,2.5\n", "results.json": '{"patient": 1}'}
    for n, text in mine.items():
        (out / "earlier" / n).write_text(text)
    before = sorted(p.name for p in out.iterdir())
    with pytest.raises(OptionError) as exc:
        _sweep(scene, out, ["0.5"])
    said = str(exc.value)
    assert "results.csv" in said and "results.json" in said and "move or rename them" in said, said
    for n, text in mine.items():
        assert (out / "earlier" / n).read_text() == text
    assert sorted(p.name for p in out.iterdir()) == before  # the first sweep's tables still in out/
    assert sorted(p.name for p in (out / "earlier").iterdir()) == ["results.csv", "results.json"]


def test_earlier_sweeps_tables_replaced_as_before(tmp_path):
    """Three sweeps (f = 0.5, 1; 0.5; 1): the second moves the first's tables into earlier/, the third moves the
    second's over them (a sweep's own, recognised by content: results.json's params and records, results.csv's
    header): no refusal, earlier/results.json now the second sweep's (params [0.5])."""
    scene = homogeneous_cube_xml(tmp_path / "cube.xml", width=6, height=6)
    out = tmp_path / "out"
    _sweep(scene, out, ["0.5", "1"])
    _sweep(scene, out, ["0.5"])
    with open(out / "earlier" / "results.json") as fh:
        assert json.load(fh)["params"] == [["samples_per_voxel", ["0.5", "1"]]]
    _sweep(scene, out, ["1"])
    with open(out / "earlier" / "results.json") as fh:
        assert json.load(fh)["params"] == [["samples_per_voxel", ["0.5"]]]
    assert sw._sweep_files(str(out / "earlier")) >= {"results.json", "results.csv", "contact_sheet.png"}


def _two_scenes(tmp_path, vol_b="a.vol"):
    """cylinder.xml (its medium's grid a.vol) and sphere.xml (its grid ``vol_b``), with both grid files."""
    import struct

    import numpy as np

    for name in ("a.vol", "b.vol"):
        v = np.full((4, 4, 4), 0.5 if name == "a.vol" else 0.25, np.float32)
        with open(tmp_path / name, "wb") as fh:
            fh.write(b"VOL" + bytes([3]) + struct.pack("<i", 1) + struct.pack("<3i", 4, 4, 4) + struct.pack("<i", 1)
                     + struct.pack("<6f", -1, -1, -1, 1, 1, 1) + v.tobytes())
    paths = []
    for name, vol, shape in (("cylinder.xml", "a.vol", "cylinder"), ("sphere.xml", vol_b, "sphere")):
        (tmp_path / name).write_text(f"""<scene version="3.0.0">
    <integrator type="raycast"/>
    <sensor type="perspective"><film type="hdrfilm"><integer name="width" value="4"/>
        <integer name="height" value="4"/></film></sensor>
    <emitter type="constant"/>
    <shape type="{shape}"><bsdf type="null"/>
        <medium type="heterogeneous" name="interior">
            <volume name="sigma_t" type="gridvolume"><string name="filename" value="{vol}"/></volume>
        </medium>
    </shape>
</scene>""")
        paths.append(str(tmp_path / name))
    return paths


def test_study_key_of_another_scene_said_as_such(tmp_path):
    """Study keys (:func:`rcq.analysis.study.scene_section_key`, the scene first in its files) of cylinder.xml
    and sphere.xml reading one a.vol: "the scene changed: sphere.xml instead of cylinder.xml" (before: "file
    cylinder.xml, sphere.xml changed"); with sphere.xml reading b.vol, the volume said too."""
    from rcq.analysis.provenance import differences, said_changes
    from rcq.analysis.study import scene_section_key

    cyl, sph = _two_scenes(tmp_path)
    a, b = (scene_section_key(p, {}, 16, "samples", True) for p in (cyl, sph))
    assert list(a["files"]) == ["cylinder.xml", "a.vol"] and list(b["files"]) == ["sphere.xml", "a.vol"]
    assert ", ".join(differences(a, b)) + " changed" == "file cylinder.xml, sphere.xml changed"  # the words before
    assert said_changes(a, b) == "the scene changed: sphere.xml instead of cylinder.xml"
    (tmp_path / "x").mkdir()
    cyl, sph = _two_scenes(tmp_path / "x", vol_b="b.vol")
    a, b = (scene_section_key(p, {}, 16, "samples", True) for p in (cyl, sph))
    assert said_changes(a, b) == "the scene changed: sphere.xml instead of cylinder.xml; it reads b.vol now, not a.vol"
    b2 = dict(b, res=24)
    assert said_changes(a, b2) == ("the scene changed: sphere.xml instead of cylinder.xml; it reads b.vol now, not "
                                   "a.vol; res changed")


def test_said_changes_as_before_where_no_file_is_another():
    """The same files, one's content changed, or no file at all: the words of :func:`differences` and "changed",
    as ever (review127's "rcq changed", test_study's)."""
    from rcq.analysis.provenance import said_changes

    old = {"rcq": "1", "files": {"s.xml": "x", "a.vol": "1"}, "res": 16}
    assert said_changes(old, dict(old, rcq="2")) == "rcq changed"
    assert said_changes(old, dict(old, files={"s.xml": "x", "a.vol": "2"})) == "file a.vol changed"
    assert said_changes(None, old) == "no key changed"
    assert said_changes(old, dict(old, files={"s.xml": "x"})) == "it no longer reads a.vol"
    assert said_changes(old, dict(old, files={"s.xml": "x", "a.vol": "1", "t.json": "3"})) == \
        "it reads t.json now too"


def test_said_changes_names_a_keys_own_scene():
    """session 25's second reader: for a key that names its scene apart from the files it reads (render_key's
    ``scene``), said_changes took the first added and gone files for the scene: "the scene changed: b.vol
    instead of a.vol" where the scene changed from one XML to another and the data file with it. Now the scene
    is the key's own, and the data files are said as files."""
    from rcq.analysis.provenance import said_changes

    old = {"scene": "/p/cylinder.xml", "files": {"a.vol": "1"}}
    new = {"scene": "/p/sphere.xml", "files": {"b.vol": "2"}}
    said = said_changes(old, new)
    assert said.startswith("the scene changed: sphere.xml instead of cylinder.xml"), said
    assert "it reads b.vol now, not a.vol" in said, said
    study_old, study_new = {"files": {"cylinder.xml": "1", "a.vol": "2"}}, {"files": {"sphere.xml": "3", "a.vol": "2"}}
    assert said_changes(study_old, study_new) == "the scene changed: sphere.xml instead of cylinder.xml"
