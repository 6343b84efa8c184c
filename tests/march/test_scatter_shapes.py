"""Single scattering of delta lights on media that are not the grid's box, against volpath.

volpath's shadow rays (``max_depth = 2``) see the medium only inside its
shape and box, as its camera rays do (:mod:`rcq.march.extent`); raycast's
shadow march must leave where they do (:func:`rcq.march.scatter.
shape_shadow_transmittance`). Each case also shows that the test can fail:
shadow rays clipped to the grid's box (what raycast did before) are
detected. The scenes are the scatter.xml blobs lit by a directional and a
point light; no environment, so only the delta lights' term is compared.
"""

import mitsuba as mi
import numpy as np
import pytest

from rcq.analysis.batches import render_batches
from rcq.analysis.compare import sample_bound
from rcq.analysis.stats import agreement
from rcq.march import scatter
from rcq.scenes import generate
from rcq.volume.grid import find_grid
from tests.march.env_scenes import GRID_TO_WORLD, scene

RES = 16
BATCHES, SPP = 8, 128


def _border_data(n=12, seed=4):
    """Nonzero up to the border (so that a rotated grid's clamped border shows)."""
    rng = np.random.default_rng(seed)
    z, y, x = np.meshgrid(*(np.linspace(0, 1, n),) * 3, indexing="ij")
    return np.clip(0.6 + 0.4 * np.sin(5 * x + 3 * y) * np.cos(4 * z) + 0.1 * rng.uniform(size=(n, n, n)), 0.05, None)


def _cases(tmp_path):
    rotated = mi.ScalarTransform4f().rotate([0, 0, 1], 30).rotate([1, 0, 0], 20).scale([0.8, 0.6, 0.7]) @ GRID_TO_WORLD
    return {
        "sphere": dict(shape="sphere"),
        "torus mesh": dict(shape="mesh", mesh=generate.torus_obj(str(tmp_path / "torus.obj")), scale=12.0),
        "rotated grid in a cube": dict(shape="cube", grid_to_world=rotated, data=_border_data(), scale=1.5),
    }


# slow tier (session 34): the default run keeps shadow rays that walk the medium's shape (and the box-clipped ones
# detected) in tests/march/test_scatter_shapes.py::test_delta_light_scattering_agrees_with_volpath_on_shapes[torus
# mesh] (a mesh with a hole: its shadow rays leave and re-enter it)
@pytest.mark.parametrize("case", [pytest.param("sphere", marks=pytest.mark.slow), "torus mesh",
                                  pytest.param("rotated grid in a cube", marks=pytest.mark.slow)])
def test_delta_light_scattering_agrees_with_volpath_on_shapes(tmp_path, case):
    kw = dict(_cases(tmp_path)[case], env=None, point=(1.5, 1.8, 1.2))
    vp_scene = mi.load_dict(scene({"type": "volpath", "max_depth": 2}, res=RES, **kw))
    vp = render_batches(vp_scene, vp_scene.integrator(), batches=BATCHES, spp=SPP, seed0=500)
    floor = sample_bound(vp_scene, find_grid(vp_scene)) / (BATCHES * SPP)
    rs = mi.load_dict(scene({"type": "raycast", "samples_per_voxel": 4.0, "termination": 0.0}, res=RES, **kw))
    rs.integrator().renderer.grid(rs)
    assert not rs.integrator().renderer._box_path  # the general path: shadow rays walk the shape
    rc = render_batches(rs, rs.integrator(), batches=4, spp=32, seed0=0)
    verdict, _ = agreement(rc, vp, alpha=0.001, floor=floor)
    print(case, verdict, rc.mean(), vp.mean())
    assert verdict.passed, f"{case}: {verdict}"
    assert vp.mean() > 2e-3  # there is scattered light to compare
    # Deliberately wrong: shadow rays clipped to the grid's box, not the shape.
    original = scatter.make_shadow
    try:
        scatter.make_shadow = (lambda grid, dt, exit=None, exact=True, occluders=None:
                               original(grid, dt, None, exact, occluders))
        wrong = render_batches(rs, rs.integrator(), batches=4, spp=32, seed0=0)
    finally:
        scatter.make_shadow = original
    verdict, _ = agreement(wrong, vp, alpha=0.001, floor=floor)
    print(case, "box shadow", verdict, wrong.mean())
    assert not verdict.passed, f"{case}: shadow rays through the grid's box passed too: {verdict}"
