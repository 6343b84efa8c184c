"""New values in the same gridvolume are rebound to the placement already found (rcq.volume.grid._rebound):
the placement and the check against Mitsuba are not redone, the image is the one a fresh reading gives, bad
values are still refused, and a new resolution, a new box, or a first check that could not tell the filter
apart still get the full reading (each shown by counting the placement's calls)."""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

import rcq.volume.grid as grid_mod
from rcq.errors import SceneError
from tests.conftest import grid_scene

KEY = "cube.interior_medium.sigma_t.data"


@pytest.fixture
def placements(monkeypatch):
    """Counts the full readings (grid_to_local calls)."""
    calls = []
    real = grid_mod.grid_to_local

    def counted(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(grid_mod, "grid_to_local", counted)
    return calls


def _scene(data, **kw):
    to_world = mi.ScalarTransform4f().translate([0.1, -0.2, 0.05]).rotate([0, 0, 1], 20).scale([1.0, 0.8, 1.2])
    return mi.load_dict(grid_scene(data, integrator={"type": "raycast"}, to_world=to_world, res=(16, 16), **kw))


def _render(scene):
    return np.array(mi.render(scene, spp=1))


def test_new_values_are_rebound_and_render_as_a_fresh_reading(placements):
    rng = np.random.default_rng(1)
    scene = _scene(rng.uniform(0, 1, (5, 6, 7)).astype(np.float32))
    R = scene.integrator().renderer
    first = R.grid(scene)
    assert len(placements) == 1 and first.checked_alone
    new = rng.uniform(0, 1, (5, 6, 7)).astype(np.float32)
    params = mi.traverse(scene)
    params[KEY] = mi.TensorXf(new[..., None])
    params.update()
    image = _render(scene)
    g = R.grid(scene)
    assert g is not first and len(placements) == 1  # rebound: no new placement
    assert np.array_equal(g.data, new) and np.array_equal(g.to_local, first.to_local)
    fresh = _render(_scene(new))  # a new scene: read afresh
    assert len(placements) == 2
    assert np.array_equal(image, fresh)


def test_bad_values_are_still_refused(placements):
    scene = _scene(np.ones((5, 6, 7), np.float32) * np.arange(7, dtype=np.float32))
    R = scene.integrator().renderer
    R.grid(scene)
    bad = np.ones((5, 6, 7, 1), np.float32)
    bad[2, 3, 4] = np.nan
    params = mi.traverse(scene)
    params[KEY] = mi.TensorXf(bad)
    params.update()
    with pytest.raises(SceneError, match="NaN/Inf values"):
        R.grid(scene)
    assert len(placements) == 1  # refused by the rebinding itself


def test_a_new_resolution_is_read_afresh(placements):
    rng = np.random.default_rng(2)
    scene = _scene(rng.uniform(0, 1, (5, 6, 7)).astype(np.float32))
    R = scene.integrator().renderer
    R.grid(scene)
    params = mi.traverse(scene)
    params[KEY] = mi.TensorXf(rng.uniform(0, 1, (8, 6, 7, 1)).astype(np.float32))
    params.update()
    g = R.grid(scene)
    assert len(placements) == 2 and g.resolution == (7, 6, 8)


def test_a_new_box_is_read_afresh(placements, monkeypatch):
    """Mitsuba 3.9.1 traverses no gridvolume to_world; a placement that moved shows as a new signature
    (object, resolution, world box): faked here, it forces the full reading."""
    rng = np.random.default_rng(3)
    scene = _scene(rng.uniform(0, 1, (5, 6, 7)).astype(np.float32))
    R = scene.integrator().renderer
    R.grid(scene)
    real = grid_mod._volume_signature
    monkeypatch.setattr(grid_mod, "_volume_signature", lambda params: real(params)[:3] + ((9.0, 9.0, 9.0),))
    params = mi.traverse(scene)
    params[KEY] = mi.TensorXf(rng.uniform(0, 1, (5, 6, 7, 1)).astype(np.float32))
    params.update()
    R.grid(scene)
    assert len(placements) == 2


def test_a_first_check_that_could_not_tell_the_filter_is_redone(placements, monkeypatch):
    """Constant data match every filter and wrap mode: the next data get the full check (here nearest
    filtering, which the constant start could not reveal). Since review209 the first check tells them apart by
    Mitsuba's lookup of a random field (``RESOLVE_BY_TANGENT``, tested in tests/test_review209.py): the redo is
    the path where that cannot run (a spectral variant's upsampled grid), taken here with the switch off."""
    monkeypatch.setattr(grid_mod, "RESOLVE_BY_TANGENT", False)
    d = grid_scene(np.full((5, 6, 7), 0.5, np.float32), integrator={"type": "raycast"}, res=(16, 16))
    d["cube"]["interior"]["sigma_t"]["filter_type"] = "nearest"
    scene = mi.load_dict(d)
    R = scene.integrator().renderer
    assert not R.grid(scene).checked_alone
    params = mi.traverse(scene)
    params[KEY] = mi.TensorXf(np.random.default_rng(4).uniform(0, 1, (5, 6, 7, 1)).astype(np.float32))
    params.update()
    g = R.grid(scene)
    assert len(placements) == 2 and g.filter == "nearest" and g.checked_alone
    dr.eval()


def test_a_constant_start_tells_the_filter_at_once(placements):
    """review209: the constant start's first check finds nearest filtering from Mitsuba's lookup of a random
    field, and the next data are rebound to it (one full reading)."""
    d = grid_scene(np.full((5, 6, 7), 0.5, np.float32), integrator={"type": "raycast"}, res=(16, 16))
    d["cube"]["interior"]["sigma_t"]["filter_type"] = "nearest"
    scene = mi.load_dict(d)
    R = scene.integrator().renderer
    g = R.grid(scene)
    assert g.checked_alone and g.filter == "nearest" and g.wrap == "clamp"
    params = mi.traverse(scene)
    params[KEY] = mi.TensorXf(np.random.default_rng(4).uniform(0, 1, (5, 6, 7, 1)).astype(np.float32))
    params.update()
    g = R.grid(scene)
    assert len(placements) == 1 and g.filter == "nearest" and g.checked_alone
