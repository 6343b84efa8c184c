"""Review 21: users coming from VTK, ParaView and 3D Slicer, with their habits and their files."""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from rcq.errors import OptionError
from rcq.options import RaycastOptions
from tests.conftest import grid_scene

N = 16  # the slab's voxels across: the cube [-1, 1]^3, so h = 2/N and every ray crosses d = 2
ALPHA = 0.3


def _slab_opacity(u: float, f: float = 1.0, **extra) -> np.ndarray:
    """The opacity AOV of rays through a homogeneous slab of TF opacity ALPHA (per ``u``; 0: per voxel)."""
    integ = {"type": "raycast", "tf": "linear", "tf_points": f"0 1 1 1 {ALPHA}; 1 1 1 1 {ALPHA}",
             "samples_per_voxel": f, "opacity_aov": True, "termination": 0.0, **extra}
    if u:
        integ["opacity_unit_distance"] = u
    scene = mi.load_dict(grid_scene(np.full((N, N, N), 0.5, np.float32), integrator=integ))
    return np.asarray(mi.render(scene, spp=1))[..., 3]


@pytest.mark.parametrize("extra", [{}, {"order": "pre"}, {"order": "preintegrated"}, {"jitter": True},
                                   {"error_target": 1e-3}, {"accumulation_bits": 20}])
@pytest.mark.parametrize("u", [0.25, 1.0])
def test_opacity_unit_distance_as_vtk_states_it(u, extra):
    """A VTK/Slicer user sets the TF's opacities per a unit distance (vtkVolumeProperty::
    SetScalarOpacityUnitDistance) that is not the voxel: ``--raycast opacity_unit_distance=1``.

    Before: ``rcq: error: raycast: unknown option(s) 'opacity_unit_distance'`` (opacities per voxel length h
    only: a 16^3 slab 2 units thick of opacity 0.3 gave 1 - 0.7^16 = 0.99668 whatever unit was meant).
    After: 1 - (1 - alpha)^(d/u), the float64 twin's value: 0.510000 at u = 1 and 0.942352 at u = 0.25 in
    post, pre, pre-integrated, jittered, error_target and 20-bit fixed point alike (measured within 1.3e-7 of
    it in float, 5.5e-6 in 20-bit fixed point), at f = 1 and f = 2.5."""
    expect = 1.0 - (1.0 - ALPHA) ** (2.0 / u)
    tol = 1e-5 if "accumulation_bits" in extra else 5e-7
    for f in (1.0, 2.5):
        A = _slab_opacity(u, f, **extra)
        assert np.all(np.abs(A - expect) < tol), (f, float(A.min()), float(A.max()), expect)
    # the unit is a distance: doubling it takes half the optical depth, and is not what h gives
    assert abs(float(np.median(_slab_opacity(0.0, **extra))) - (1 - (1 - ALPHA) ** N)) < tol


def test_opacity_unit_distance_default_and_h_are_the_same_bits():
    """The default (0: h) keeps today's picture bit for bit, and stating u = h gives the same bits."""
    for extra in ({}, {"order": "preintegrated"}, {"accumulation_bits": 12}):
        assert np.array_equal(_slab_opacity(0.0, 2.5, **extra), _slab_opacity(2.0 / N, 2.5, **extra)), extra


def test_opacity_unit_distance_twin_and_gradient():
    """The float64 twin (march_ref) takes the same unit, and the TF opacity's gradient follows it:
    dA/dalpha = (d/u) (1 - alpha)^(d/u - 1) = 1.4 at u = 1 (measured 1.40000 per ray)."""
    from rcq.march.march_ref import march_ref
    from rcq.volume.grid import Grid

    u = 1.0
    opts = RaycastOptions(tf="linear", tf_points=f"0 1 1 1 {ALPHA}; 1 1 1 1 {ALPHA}", opacity_unit_distance=u,
                          termination=0.0)
    to_world = np.diag([2.0, 2.0, 2.0, 1.0])
    to_world[:3, 3] = -1.0
    grid = Grid(data=np.full((N, N, N), 0.5, np.float32), to_local=np.linalg.inv(to_world))
    o = np.array([[0.1, 0.2, 5.0]])
    _, T = march_ref(grid, opts, o, np.array([[0.0, 0.0, -1.0]]))
    assert abs(float(1 - T[0]) - (1 - (1 - ALPHA) ** (2 / u))) < 1e-12

    integ = {"type": "raycast", "tf": "linear", "tf_points": f"0 1 1 1 {ALPHA}; 1 1 1 1 {ALPHA}",
             "opacity_unit_distance": u, "opacity_aov": True, "termination": 0.0}
    scene = mi.load_dict(grid_scene(np.full((N, N, N), 0.5, np.float32), integrator=integ, res=(4, 4)))
    params = mi.traverse(scene)
    key = next(k for k in params.keys() if k.endswith("tf_points_alpha"))
    dr.enable_grad(params[key])
    params.update()
    img = mi.render(scene, params=params, spp=1)
    dr.backward(dr.sum(img[..., 3]) / 16.0)
    g = float(dr.sum(dr.grad(params[key]))[0])
    assert abs(g - (2 / u) * (1 - ALPHA) ** (2 / u - 1)) < 1e-4, g


@pytest.mark.parametrize("opts, said", [
    ({"opacity_unit_distance": -1.0, "tf": "window", "tf_lo": 0.2, "tf_hi": 0.4},
     "'opacity_unit_distance' must be 0 (the voxel length h) or in [1e-06, 1e+06] (got -1.0)"),
    ({"opacity_unit_distance": 1.0}, "physical mode (tf='none') has extinction sigma_t per world unit"),
    ({"opacity_unit_distance": 1.0, "opacity_correction": False, "tf": "window", "tf_lo": 0.2, "tf_hi": 0.4},
     "opacity_correction=false gives every sample its TF opacity whatever its length"),
])
def test_opacity_unit_distance_refused_where_it_means_nothing(opts, said):
    """A negative unit, a unit in physical mode (no TF opacity to scale) and a unit with the correction off
    are refused, naming the option (before: every one 'unknown option')."""
    with pytest.raises(OptionError, match=None) as e:
        RaycastOptions(**opts)
    assert said in str(e.value), str(e.value)
