"""review173: each scene's walk kernel holds only the lost crossings (review161) its shapes can need.

review161 gave every walk in a shaped medium its lost crossings: the convex solids' exits (a sphere's, a capped
cylinder's float64 exit, ``far``, carried from hit to hit), a second entry of the shape entered last (a lost exit)
and a second exit of the shape left last (a lost re-entry, a gap shorter than the spawn offset: a U mesh's arms).
review169 measured what that cost scenes that cannot need all of it: a sphere with a TF 1222 -> 1284 ops in its
largest kernel. Now :func:`rcq.march.extent.exact_hits` says, from the scene's medium-transition shapes, which the
walks trace (:class:`rcq.march.extent.Refiners`): ``far`` only where a sphere or a capped cylinder is among them
(a mesh's hit has none: it was -inf at every hit), the lost re-entry only where some shape can be crossed twice the
same way along a line (anything but a sphere, a cylinder and a disk: a line meets their quadric or plane once each
way). ``rcq.march.extent.LOST_BY_SCENE = False`` is the code before (every walk carries all of it).

Numbers measured on llvm_ad_rgb (the largest kernel's ops of an 8 x 8 render; benchmarks/review173_kernel_ops.py).
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from rcq.march import extent

T = mi.ScalarTransform4f
TF = {"tf": "linear", "tf_points": "0 1 1 1 0.3; 1 1 1 1 0.3"}
TURN = T().rotate([1, 2, 3], 30.0).scale(0.9)  # (a cube mesh that is not the grid's box: the walk, not the box test)
TUBE = T().rotate([1, 0, 0], 60.0) @ T().translate([0, 0, -0.8]) @ T().scale([0.7, 0.7, 1.6])
CAPPED = [{"type": "cylinder", "to_world": TUBE},
          {"type": "disk", "to_world": TUBE @ T().translate([0, 0, 1])},
          {"type": "disk", "to_world": TUBE, "flip_normals": True}]
SPHERE = [{"type": "sphere"}]
CUBE = [{"type": "cube", "to_world": TURN}]


def _scene(shapes, integ=None, size=8):
    """A grid of 0.5 in [-1, 1]^3 held by ``shapes`` (null BSDFs, the grid their interior), a sky of 1, a camera 4
    away."""
    g = mi.VolumeGrid(np.full((8, 8, 8, 1), 0.5, np.float32))
    d = {"type": "scene", "integrator": {"type": "raycast", **(TF if integ is None else integ)},
         "sky": {"type": "constant"},
         "fog": {"type": "heterogeneous", "id": "fog", "sigma_t": {
             "type": "gridvolume", "grid": g, "to_world": T().translate([-1, -1, -1]).scale(2)}},
         "sensor": {"type": "perspective", "to_world": T().look_at(origin=[0, 0, 4], target=[0, 0, 0], up=[0, 1, 0]),
                    "sampler": {"type": "independent", "sample_count": 1},
                    "film": {"type": "hdrfilm", "width": size, "height": size, "rfilter": {"type": "box"}}}}
    for i, sh in enumerate(shapes):
        d[f"s{i}"] = {"bsdf": {"type": "null"}, "interior": {"type": "ref", "id": "fog"}, **sh}
    return mi.load_dict(d)


@pytest.mark.parametrize("shapes, exits, gaps", [
    (SPHERE, True, False),
    ([{"type": "sphere", "radius": 0.5, "center": [-0.4, 0, 0]},
      {"type": "sphere", "radius": 0.5, "center": [0.5, 0.1, 0]}], True, False),
    (CAPPED, True, False),
    (CUBE, False, True),
    (SPHERE + CUBE, True, True),
], ids=["sphere", "two spheres", "capped cylinder", "turned cube mesh", "sphere and mesh"])
def test_the_scene_s_shapes_decide_which_lost_crossings_its_walk_traces(shapes, exits, gaps, monkeypatch):
    """A user renders a medium held by spheres, a capped cylinder or a mesh. Before, every walk traced all of
    review161's lost crossings (exact_hits gave a plain list: nothing to decide from). Now its table says: convex
    exits where a sphere or a capped cylinder is there (a mesh-only scene: none, its ``far`` was -inf at every hit),
    lost re-entries where a shape other than a sphere, a cylinder or a disk is (a mesh: a U's arms), and with
    LOST_BY_SCENE off (the benchmarks' before) both, whatever the shapes."""
    sc = _scene(shapes)
    table = extent.exact_hits(sc)
    assert isinstance(table, extent.Refiners)
    assert (table.exits, table.gaps) == (exits, gaps)
    assert len(table) == (1 if shapes is CAPPED else len(shapes))  # (the rows themselves as before: one per solid)
    monkeypatch.setattr(extent, "LOST_BY_SCENE", False)
    before = extent.exact_hits(sc)
    assert (before.exits, before.gaps) == (True, True)
    assert [k for _, k, _ in before] == [k for _, k, _ in table]


def _largest_kernel(scene):
    """The image of one render of ``scene`` and the ops of the largest kernel it launched (Dr.Jit's history)."""
    was = dr.flag(dr.JitFlag.KernelHistory)
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history()  # (clears it)
        img = np.array(mi.render(scene, spp=1, seed=0))
        ks = [k for k in dr.kernel_history() if k.get("type") == dr.KernelType.JIT]
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, was)
    return img, max(k.get("operation_count", 0) for k in ks)


# slow tier (session 35): [sphere physical]; the default run keeps the sphere's smaller walk kernel, the same bits,
# in [sphere tf]
@pytest.mark.parametrize("shapes, integ", [(SPHERE, None), pytest.param(SPHERE, {}, marks=pytest.mark.slow),
                                           (CAPPED, None), (CUBE, None)],
                         ids=["sphere tf", "sphere physical", "capped cylinder tf", "turned cube mesh tf"])
def test_a_smaller_walk_kernel_renders_the_same_bits(shapes, integ, monkeypatch, one_thread):
    """A user renders (8 x 8, spp 1, a sky of 1) a sphere with a TF: its largest kernel had 1289 ops with every
    lost crossing, now 1272 (the lost re-entry left out); a physical sphere 2048 -> 2014; a capped cylinder with a
    TF 1467 -> 1448; a turned cube mesh with a TF 1541 -> 1533 (no ``far`` carried). The images are the same bits
    (this render here; review161's and review152's test scenes' walks, renders and shadow rays compared bit for
    bit in the review173 section of BENCHMARKS.md)."""
    monkeypatch.setattr(extent, "LOST_BY_SCENE", False)
    img0, ops0 = _largest_kernel(_scene(shapes, integ))
    monkeypatch.setattr(extent, "LOST_BY_SCENE", True)
    img1, ops1 = _largest_kernel(_scene(shapes, integ))
    assert ops1 < ops0, (ops0, ops1)
    assert img0.tobytes() == img1.tobytes()
    assert np.isfinite(img1).all() and img1.max() > 0.0  # (the medium is drawn: not two empty images)
