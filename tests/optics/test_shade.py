"""Gradients and Blinn-Phong: kernels against float64 twins, analytic cases."""

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from rcq.errors import OptionError
from rcq.optics.shade import Light, Phong, blinn_phong, blinn_phong_ref
from rcq.options import RaycastOptions


def _p3(a):
    return mi.Point3f(*np.asarray(a, dtype=np.float32).T)


def test_blinn_phong_matches_twin(rng):
    n = 4000
    c = rng.uniform(0, 1, (n, 3))
    g = rng.normal(size=(n, 3))
    g[:50] = 0.0  # no normal: ambient only
    V = rng.normal(size=3)
    V /= np.linalg.norm(V)
    x = rng.uniform(-1, 1, (n, 3))
    lights = [Light("directional", (0.3, -1.0, -0.2), (1.0, 0.9, 0.8)),
              Light("point", (2.0, 3.0, 1.0), (5.0, 5.0, 4.0))]
    ph = Phong(0.1, 0.6, 0.4, 20.0)
    got = np.array(blinn_phong(mi.Color3f(*c.T.astype(np.float32)), mi.Vector3f(*g.T.astype(np.float32)),
                               mi.Vector3f(*map(float, V)), _p3(x), lights, ph), dtype=np.float64).T
    ref = blinn_phong_ref(c, g, V, x, lights, ph)
    assert np.isfinite(got).all()
    assert np.abs(got - ref).max() < 2e-5 * np.abs(ref).max()
    np.testing.assert_allclose(got[:50], 0.1 * c[:50], rtol=1e-6)


def test_diffuse_is_lambert_and_two_sided():
    # Normal +x or -x (two-sided: both face a viewer on +x), light from
    # direction (1, 1, 0)/sqrt2 towards the light: n.L = 1/sqrt2.
    c = mi.Color3f(1.0, 0.5, 0.25)
    V = mi.Vector3f(1, 0, 0)
    light = [Light("directional", (-1.0, -1.0, 0.0), (2.0, 2.0, 2.0))]
    for gx in (1.0, -1.0):
        out = blinn_phong(c, mi.Vector3f(gx, 0, 0), V, mi.Point3f(0, 0, 0), light, Phong(0.1, 0.5, 0.0, 32.0))
        expected = np.array([1.0, 0.5, 0.25]) * (0.1 + 0.5 * 2.0 / np.sqrt(2))
        np.testing.assert_allclose(np.array(out).ravel(), expected, rtol=1e-6)


def test_point_light_falls_off_with_distance_squared():
    L, E = Light("point", (0.0, 0.0, 2.0), (4.0, 4.0, 4.0)).at(mi.Point3f(0, 0, 0))
    np.testing.assert_allclose(np.array(L).ravel(), [0, 0, 1], atol=1e-7)
    np.testing.assert_allclose(np.array(E).ravel(), [1, 1, 1], rtol=1e-6)


@pytest.mark.parametrize("kw", [{"ambient": -1.0}, {"diffuse": float("nan")}, {"shininess": 0.5}])
def test_phong_validation(kw):
    with pytest.raises(OptionError, match=next(iter(kw))):
        RaycastOptions(**kw)


def test_no_light_means_ambient_only():
    out = blinn_phong(mi.Color3f(1, 1, 1), mi.Vector3f(0, 0, 1), mi.Vector3f(0, 0, 1),
                      mi.Point3f(0, 0, 0), [], Phong(0.2, 0.7, 0.3, 32.0))
    dr.eval(out)
    np.testing.assert_allclose(np.array(out).ravel(), [0.2, 0.2, 0.2], rtol=1e-6)
