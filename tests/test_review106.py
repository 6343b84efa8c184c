"""review106: what a user pays besides the march, on every command.

Each test runs rcq's CLI in a child Python (``cwd`` outside the checkout, so that the installed rcq runs) and
reads, after the command, which modules it imported: a module that the command does not use costs its import
on every run. Timings are in BENCHMARKS.md ("review106"), not here.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np

#: review319: the three commands' tests share one child (each child's start, Mitsuba's import and its kernels:
#: 19 to 28 s a test, loaded): the commands run in turn, the modules read after each; a command's own check
#: (nothing imported that it does not use) also says the next starts from what the one before left, so each
#: command is checked as in a child of its own. The volpath render asks the dense-medium estimate after it.
CHAIN = r"""
import json, sys
import rcq.cli
out = []
for step in json.loads(sys.argv[1]):
    code = rcq.cli.main(step)
    extra = {}
    if step[:2] == ["render", "absorb"]:
        import mitsuba as mi, rcq.scenes
        from rcq.analysis.collisions import render_estimate
        est = render_estimate(mi.load_file(rcq.scenes.path("absorb.xml"), scale="1e7", res="8"), 1)
        extra["per_path"] = est["per_path"]
    out.append({"code": code, **extra, **{m: m in sys.modules for m in ("scipy.stats", "matplotlib")}})
print(json.dumps(out))
"""


def _chain(steps, cwd):
    proc = subprocess.run([sys.executable, "-c", CHAIN, json.dumps(steps)], capture_output=True, text=True, cwd=cwd,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_rcq_render_of_a_raycast_scene_imports_neither_scipy_stats_nor_matplotlib(tmp_path):
    """A user runs ``rcq render demo -o x.exr``. Before review106, cmd_render imported
    rcq.analysis.collisions for volpath's dense-medium warning, which imports rcq.analysis.stats, which
    imported scipy.stats at module level: 1.0 to 1.4 s of a 1.9 s command whose render takes 0.2 s
    (BENCHMARKS.md, review106). Raycast never runs a statistical test; scipy.stats is now imported by the
    two functions that use it (the agreement test of ``rcq compare``). Its PNG was written by matplotlib's
    ``imsave``, whose import took 0.3 to 0.4 s more; Pillow writes the same chunks now (the next test) and
    matplotlib is not imported. The image is what it was (BENCHMARKS.md: the same EXR bit for bit before and
    after, the PNGs pixel for pixel).

    The same child then runs the volpath render and the sweep of the two tests after the next (their
    docstrings; review319: one child for the three)."""
    out = tmp_path / "x.exr"
    render, volpath, sweep = _chain([
        ["render", "demo", "-o", str(out), "-D", "res=8", "--spp", "1"],
        ["render", "absorb", "-D", "integrator=volpath", "-o", str(tmp_path / "v.exr"), "-D", "res=8", "--spp", "1"],
        ["sweep", "iso", "-D", "res=8", "--spp", "1", "--param", "samples_per_voxel=1,2", "-o",
         str(tmp_path / "sw"), "-q"]], tmp_path)
    assert render["code"] == 0
    assert render["scipy.stats"] is False, "rcq render imported scipy.stats (1 s), which it does not use"
    assert render["matplotlib"] is False, "rcq render imported matplotlib (0.3-0.4 s) to write its PNG"
    assert out.is_file() and (tmp_path / "x.png").is_file()
    _volpath_checked(volpath, tmp_path)
    _sweep_checked(sweep, tmp_path)


def _chunks(data):
    """A PNG's chunks as (type, payload), read by the PNG specification's layout: 8 signature bytes, then
    length (4 bytes, big-endian), type (4), payload, CRC (4)."""
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    out, i = [], 8
    while i < len(data):
        n = int.from_bytes(data[i:i + 4], "big")
        out.append((data[i + 4:i + 8], data[i + 8:i + 8 + n]))
        i += 12 + n
    return out


def test_the_png_writer_writes_what_matplotlib_wrote(tmp_path):
    """write_png's PNG against matplotlib's ``imsave`` of the same 8-bit picture (what write_png called before
    review106): the header, the 100 dpi and the compressed pixels are the same bytes, and only matplotlib's
    ``Software`` text is not written. Hard cases: one pixel; black, white and the sRGB knee's neighbours
    (linear 0.0031308 is 8-bit 10.3: 10); an odd width (a row's length not a multiple of 4 bytes); a
    difference image passed as 8 bits, which is RGB, not colour-mapped."""
    import matplotlib.image as mpimg

    from rcq.io.images import srgb8, write_png

    rng = np.random.default_rng(106)
    cases = [np.zeros((1, 1, 3), np.float32), np.ones((2, 3, 3), np.float32),
             np.full((3, 5, 3), 0.0031308, np.float32), rng.random((17, 7, 3)).astype(np.float32)]
    for img in cases:
        write_png(str(tmp_path / "new.png"), img)
        mpimg.imsave(str(tmp_path / "old.png"), srgb8(img), format="png")
        new, old = (_chunks((tmp_path / n).read_bytes()) for n in ("new.png", "old.png"))
        assert [t for t, _ in old if t == b"tEXt"] == [b"tEXt"]
        assert new == [c for c in old if c[0] != b"tEXt"], img.shape
        assert np.array_equal(mpimg.imread(str(tmp_path / "new.png")), mpimg.imread(str(tmp_path / "old.png")))
    assert srgb8(cases[2])[0, 0, 0] == 10
    diff = np.round(rng.random((4, 9, 3)) * 255).astype(np.uint8)
    write_png(str(tmp_path / "new.png"), diff, already_8bit=True)
    mpimg.imsave(str(tmp_path / "old.png"), diff, format="png")
    new, old = (_chunks((tmp_path / n).read_bytes()) for n in ("new.png", "old.png"))
    assert new == [c for c in old if c[0] != b"tEXt"]
    back = np.round(mpimg.imread(str(tmp_path / "new.png")) * 255).astype(np.uint8)  # floats k / 255 back
    assert np.array_equal(back[..., :3], diff) and np.all(back[..., 3] == 255)


def _volpath_checked(got, tmp_path):
    """``rcq render absorb -D integrator=volpath``: the dense-medium estimate that made render import
    rcq.analysis.collisions still runs, without scipy.stats. The child renders (volpath, 8x8, 1 spp), then
    asks the same estimate about the scene at scale 1e7, where README says volpath makes some 1e4 null
    collisions a path (over 1000: the refusal's threshold); scipy.stats is still not imported after both.
    Before review106 the render alone imported it (1.0 to 1.4 s)."""
    assert got["code"] == 0 and (tmp_path / "v.exr").is_file()
    assert got["per_path"] > 1000
    assert got["scipy.stats"] is False


def _sweep_checked(got, tmp_path):
    """``rcq sweep iso --param samples_per_voxel=1,2``: the sweep's validation imports rcq.analysis.compare
    (for the medium's pixels) and so, before review106, scipy.stats (1.1 s of a 5.3 s sweep of eight 128²
    renders, cProfile). Now it is not imported; the sweep's table is written as before."""
    assert got["code"] == 0
    assert got["scipy.stats"] is False
    records = json.loads((tmp_path / "sw" / "results.json").read_text())["records"]
    assert [r["config"]["samples_per_voxel"] for r in records] == ["1", "2"]


def test_the_agreement_test_still_gives_its_p_values():
    """The lazily imported scipy.stats is still what the agreement test uses: two stacks of 4 batches whose
    pixels differ by exactly 1 with within-pixel spread 0.5 (batches 0, 0, 1, 1 against 1, 1, 2, 2: means
    0.5 and 1.5, each sample variance 1/3, se^2 = 1/3/4 * 2 = 1/6, t = -1/sqrt(1/6) = -2.449 on Welch's 6
    degrees of freedom for every pixel) fail; identical stacks pass. Student's t survival at 2.449 with 6
    degrees of freedom is 0.02494 (tables), so one pixel's two-sided p is 0.0499 and 16 pixels' Sidak
    p_pixel = 1 - (1 - 0.0499)^16 = 0.559: the sum of t^2 (p 4e-8) and the tiles' test (p 0.002) fail it.
    (review291: the per-pixel test takes at most the larger estimate's side's B - 1 = 3 degrees of freedom, the
    sides' estimates equal here: Student's t survival at 2.449 with 3 is 0.04586, the Sidak p 1 - (1 -
    0.09172)^16 = 0.785; the sum of t^2 and the tiles keep Welch's 6.)"""
    from rcq.analysis.stats import agreement

    a = np.broadcast_to(np.array([0, 0, 1, 1], float)[:, None, None], (4, 4, 4)).copy()
    b = a + 1.0
    res, t = agreement(a, b)
    assert not res.passed
    assert np.allclose(t, -np.sqrt(6.0), atol=1e-12)
    assert abs(res.p_pixel - (1 - (1 - 2 * 0.045861) ** 16)) < 2e-3
    same, _ = agreement(a, a.copy())
    assert same.passed


def test_the_parser_reads_the_versions_only_for_version(monkeypatch, capsys):
    """Every rcq command builds its parser first. Before review106 the parser's ``--version`` text was made
    then, three ``importlib.metadata.version`` reads of the installed distributions (0.04 to 0.05 s of every
    command, ``rcq --help`` included, BENCHMARKS.md). Now none are read while the parser is built, and
    ``rcq --version`` reads rcq's, mitsuba's and drjit's, printing the line test_review18 checks."""
    from importlib import metadata

    import pytest

    import rcq.cli

    asked = []
    real = metadata.version
    monkeypatch.setattr(metadata, "version", lambda name: asked.append(name) or real(name))
    parser = rcq.cli.build_parser()
    assert asked == []
    with pytest.raises(SystemExit) as stop:
        parser.parse_args(["--version"])
    assert stop.value.code == 0
    assert sorted(asked) == ["drjit", "mitsuba", "rcq"]
    assert capsys.readouterr().out == f"rcq {real('rcq')} (mitsuba {real('mitsuba')}, drjit {real('drjit')})\n"
