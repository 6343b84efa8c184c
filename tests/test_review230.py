"""review230: small user-facing fixes left by the open-world testers.

1. ``rcq sweep SCENE --param samples_per_voxel=0.5 --reference samples_per_voxel=64``: the reference was rendered
   twice (a first render and a warm one, :func:`rcq.analysis.sweep._render_twice`) only to time it, and that time
   is on no chart or table (reference.json alone): 2 x 33 s at 1600x1000, f = 64. Now it is rendered once
   (:data:`rcq.analysis.sweep.REFERENCE_ONCE`); the combinations are timed as before (a first render and at
   least :data:`~rcq.analysis.sweep.WARM_MIN` warm ones where they are fast).
"""

from __future__ import annotations

import json

import pytest

from rcq.analysis import sweep as sw
from tests.conftest import homogeneous_cube_xml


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


@pytest.mark.parametrize("once", [True, False])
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
