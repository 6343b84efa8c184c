"""Review 56: numerical stability on hard cases (extreme data, scales, opacities), against the twins and
analytic answers."""

import mitsuba as mi
import numpy as np
import pytest

from rcq.errors import SceneError
from tests.conftest import grid_scene

F32_MAX = float(np.finfo(np.float32).max)


def _error_chain(exc):
    """The messages of an exception and of its causes (mi.render wraps the plugin's error)."""
    out = []
    while exc is not None:
        out.append(str(exc))
        exc = exc.__cause__ or exc.__context__
    return " | ".join(out)


def _render(data, scale=1.0, res=4, **opts):
    integrator = {"type": "raycast", "termination": 0.0, **opts}
    scene = mi.load_dict(grid_scene(np.asarray(data, np.float32), scale=scale, integrator=integrator,
                                    res=(res, res)))
    return np.array(mi.render(scene), dtype=np.float64)


def test_extinction_beyond_float32_is_refused_by_name():
    """A user renders a gridvolume whose values reach float32's largest (3.4028235e38, e.g. a mask written
    as "opaque" = FLT_MAX), or values of 1e38 with the medium's ``scale`` 1e30. Mitsuba's own medium returns
    inf there (a product beyond float32; at FLT_MAX its trilinear weights round up: 481 of 2000 lookups of a
    constant 2^3 grid were inf). Before: the render failed with "the grid as reconstructed disagrees with
    Mitsuba's own gridvolume ... (max differences trilinear/clamp inf, ...); please report this scene",
    which blames rcq's placement of the grid. Now: refused naming the largest value, the scale and the
    bound (FLT_MAX / 2); just below it (1e38 at scale 1) the render is finite and opaque (T = 0)."""
    for value, scale in [(F32_MAX, 1.0), (-F32_MAX, 1.0), (1e38, 1e30), (F32_MAX, 1e-30)]:
        with pytest.raises(Exception) as e:
            _render(np.full((2, 2, 2), value), scale)
        msg = _error_chain(e.value)
        assert "please report" not in msg
        assert "'sigma_t' grid's largest magnitude" in msg and "'scale'" in msg and "1.701e+38" in msg
        assert isinstance(e.value.__cause__, SceneError)
    img = _render(np.full((2, 2, 2), 1e38), 1.0, opacity_aov=True)
    assert np.all(np.isfinite(img))
    assert np.all(img[..., -1] == 1.0)  # every pixel crosses the cube: opaque

