"""The gridvolume's ``raw``: it only switches off the colour conversion of 3-channel data in spectral
variants (``src/volumes/grid.cpp``: ``is_spectral_v<Spectrum> && channel_count == 3 && !m_raw``), so
a one-channel ``sigma_t`` reads the same with it on or off, and rcq renders both alike."""

import mitsuba as mi
import numpy as np
import pytest

from tests.conftest import grid_scene


@pytest.mark.parametrize("integrator", [{"type": "raycast", "termination": 0.0},
                                        {"type": "raycast", "tf": "window", "tf_lo": 0.3, "tf_hi": 0.7}],
                         ids=["physical", "window"])
def test_raw_changes_nothing_for_one_channel(rng, integrator):
    data = rng.uniform(0, 1, (6, 5, 7)).astype(np.float32)
    images, grids = [], []
    for raw in (False, True):
        d = grid_scene(data, integrator=dict(integrator), env=[1, 1, 1], scale=2.0,
                       to_world=mi.ScalarTransform4f().rotate([0, 0, 1], 20))
        d["cube"]["interior"]["sigma_t"]["raw"] = raw
        scene = mi.load_dict(d)
        grids.append(scene.integrator().renderer.grid(scene))
        images.append(np.array(mi.render(scene, spp=1, seed=3)))
    np.testing.assert_array_equal(grids[0].data, grids[1].data)
    np.testing.assert_array_equal(grids[0].to_local, grids[1].to_local)
    assert np.array_equal(images[0], images[1]) and float(np.abs(images[0]).max()) > 0.0
