"""review256: review255's findings on review249 (area lights' gradients), review248 (the coarse-table warning) and
rcq compare's area-light bound."""
from __future__ import annotations

import numpy as np
import pytest

from tests.test_review249 import _BALL, _lamp_scene, _rect


def _lamp_params(lamps, key):
    import mitsuba as mi

    scene = _lamp_scene({"type": "raycast", "samples_per_voxel": 4, "termination": 0.0}, lamps)
    params = mi.traverse(scene)
    return scene, params, type(params[key])(params[key])


@pytest.mark.filterwarnings("ignore::UserWarning")
@pytest.mark.parametrize("key", ["lamp.emitter.radiance.value", "lamp.to_world", "ball.emitter.radiance.value"])
def test_an_area_lights_reverse_gradient_is_refused_not_0(key):
    """A user of review249's area lights (test_review249's lamp scene: the rectangle lamp facing down onto the blob,
    and the sphere lamp beside it, albedo 0.8, physical mode) enabled the gradient of the lamp's radiance and
    called dr.backward on the image's mean. Before: the gradient was 0 silently (central difference along the
    radiance 0.00838 for the rectangle, 0.00184 for the sphere; 'lamp.to_world' 0 too), while a point light's
    'pt.intensity.value' was refused: _refuse_underived took every shape without a medium for undrawn. Now
    reverse mode refuses each of them with an OptionError naming the key and what is differentiable."""
    import drjit as dr
    import mitsuba as mi

    from rcq.errors import OptionError

    scene, params, v0 = _lamp_params(dict(_rect(90), **_BALL), key)
    dr.enable_grad(params[key])
    params.update()
    img = mi.render(scene, params, spp=4, seed=3, seed_grad=4)  # (the primal: either mode may follow)
    with pytest.raises(Exception) as said:
        dr.backward(dr.mean(img, axis=None))
    inner = said.value
    while inner.__cause__ is not None and not isinstance(inner, OptionError):
        inner = inner.__cause__
    assert isinstance(inner, OptionError), repr(said.value)
    text = str(inner)
    assert repr(key) in text and "sigma_t.data" in text and "forward mode" in text, text


@pytest.mark.filterwarnings("ignore::UserWarning")
def test_an_area_lights_forward_derivative_is_kept():
    """Forward mode derives the lamp's radiance through the march (review255: 0.008353 against the central
    difference's 0.008353): the reverse-mode refusal above leaves it. The image is linear in the radiance (the
    only emitter: L = radiance * a transport that does not depend on it), so the derivative along the radiance
    itself equals the image's mean at that radiance, with the same rays (seed 4 both)."""
    import drjit as dr
    import mitsuba as mi

    key = "lamp.emitter.radiance.value"
    scene, params, v0 = _lamp_params(_rect(90), key)
    mean = float(np.array(mi.render(scene, params, spp=4, seed=4), np.float64).mean())
    dr.enable_grad(params[key])
    params.update()
    dr.set_grad(params[key], v0)
    img = mi.render(scene, params, spp=4, seed=3, seed_grad=4)
    dr.forward_to(img)
    fwd = float(np.array(dr.grad(img), np.float64).mean())
    assert mean > 1e-3
    assert fwd == pytest.approx(mean, rel=1e-3), (fwd, mean)


@pytest.mark.filterwarnings("ignore::UserWarning")
def test_a_lamp_without_scattering_stays_undrawn():
    """Albedo 0 (absorption alone): nothing the lamp emits reaches the camera through the medium, the lamp's
    gradient is 0 indeed, and reverse mode does not refuse it (the shape is undrawn, as before)."""
    import drjit as dr
    import mitsuba as mi

    T = mi.ScalarTransform4f
    scene = mi.load_dict({
        "type": "scene", "integrator": {"type": "raycast", "samples_per_voxel": 4}, **_rect(90),
        "cube": {"type": "cube", "bsdf": {"type": "null"},
                 "interior": {"type": "heterogeneous", "albedo": 0.0, "scale": 4.0,
                              "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(np.ones((4, 4, 4, 1), np.float32)),
                                          "to_world": T().translate([-1, -1, -1]).scale(2)}}},
        "sensor": {"type": "perspective", "fov": 40, "to_world": T().look_at(origin=[0, 0, 4], target=[0, 0, 0],
                                                                             up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": 8, "height": 8}},
        "env": {"type": "constant", "radiance": {"type": "rgb", "value": [1, 1, 1]}}})
    params = mi.traverse(scene)
    key = "lamp.emitter.radiance.value"
    dr.enable_grad(params[key])
    params.update()
    dr.backward(dr.mean(mi.render(scene, params, spp=2, seed=1), axis=None))
    assert float(dr.max(dr.abs(dr.grad(params[key])))[0]) == 0.0


def _beside(translate_y: float, angle: float):
    """A 1.2 x 1.2 one-sided ``rectangle`` lamp (radiance 5, 4, 3) turned ``angle`` about x, at x in [1.6, 2.8],
    y = ``translate_y``, beside the cube [-1, 1]^3 of test_review249's blob (review255's beside.xml)."""
    import mitsuba as mi

    T = mi.ScalarTransform4f
    return mi.load_dict({
        "type": "scene", "integrator": {"type": "volpath", "max_depth": 2},
        "lamp": {"type": "rectangle",
                 "to_world": T().translate([2.2, translate_y, 0]).rotate([1, 0, 0], angle).scale(0.6),
                 "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [5, 4, 3]}}}})


@pytest.mark.parametrize("y, angle, expected", [
    (0.4, -90.0, 40.0),  # faces up (+y), its plane at y = 0.4: the box's centre behind it, its top corners before
    (0.4, 90.0, 40.0),  # faces down: the centre before it (the bound before the fix too)
    (3.0, -90.0, 0.0),  # at y = 3 facing up: every point of the box behind it, no light reaches the box
])
def test_area_bound_of_a_lamp_facing_away_from_the_boxs_centre(y, angle, expected):
    """review255: ``rcq compare beside.xml --quick --res 16``, a lamp beside the blob's box facing up (away from
    the box's centre, towards its upper half) said DISAGREE, max|t| 45.8, p 0.675, exit 1: area_bound read the
    lamp's radiance by ``sample_direction`` from the box's centre alone, where a one-sided emitter gives 0, and the
    pixels it lights got a floor of 0. Now the largest over the 8 corners and the centre: compare says PASS.
    Expected (the bound's formula, p_max = 1/(4 pi), isotropic): 2 L_e p_max A / r^2 with L_e = 5 (the largest
    channel), A = 1.2^2 = 1.44, r = 0.6 (the gap in x between the box's x <= 1 and the lamp's x >= 1.6; its y and z
    overlap the box's): 2 * 5 * 1.44 / 0.36 = 40 p_max. At y = 3 facing up no corner lies before its plane: 0."""
    from rcq.analysis.compare import area_bound

    scene = _beside(y, angle)
    p_max = 1.0 / (4.0 * np.pi)
    got = area_bound(scene, [-1.0, -1.0, -1.0], [1.0, 1.0, 1.0], p_max)
    if y == 3.0:  # r = 2 there, but the lamp faces away from every point: 0 exactly
        assert got == 0.0
    else:
        assert got == pytest.approx(expected * p_max, rel=1e-4), got / p_max


class _Range:
    """A grid as _warn_coarse_table reads it: its value range alone."""

    def __init__(self, lo, hi):
        self.r = (lo, hi)

    def value_range(self):
        return self.r


def _coarse_said(points, lo, hi):
    import warnings

    from rcq.options import RaycastOptions
    from rcq.renderer import _warn_coarse_table

    with warnings.catch_warnings(record=True) as said:
        warnings.simplefilter("always")
        _warn_coarse_table(_Range(lo, hi), RaycastOptions(tf="linear", tf_points=points, order="preintegrated"))
    return [str(w.message) for w in said if "order='preintegrated' tabulates" in str(w.message)]


_NEAR_STEP = "0 0 0 0 0; 0.5 0 0 0 0; 0.501 1 1 1 0.8; 1 1 1 1 0.8"
_RAMP = "0 0 0 0 0; 0.5 1 0.5 0.2 0.5; 1 0.2 0.4 1 0.2"  # (test_review248's)


@pytest.mark.parametrize("points, lo, hi, warns", [
    (_NEAR_STEP, 0.0, 1.0, False),  # review255's case: the TF's own span is the data's range
    (_NEAR_STEP, 0.0, 1e4, False),  # a spike too, but the ramp stays too sharp over [0, 1] alone
    (_NEAR_STEP, 0.2, 0.9, False),  # data inside the TF's span: clipped, the same range
    (_RAMP, 0.0, 1e4, True),  # review248's true case: 0.2 entries across [0, 0.5] over [0, 1e4], 4096 over [0, 1]
    (_RAMP, 0.0, 1e3, True),  # 2 entries (review248: 0.096 off)
    (_RAMP, 0.0, 1.0, False),
])
def test_coarse_table_warns_only_where_the_range_is_the_cause(points, lo, hi, warns):
    """review255: a TF with a ramp 0.001 wide (opacity 0 to 0.8 from 0.5 to 0.501) over data of the TF's own range
    [0, 1] was told "the data's values beyond the TF's points stretch the table: use order='post'": 4096 entries
    over [0, 1] give the ramp 4.1, whatever the range, and post rendered test_review248's blob (no spike) 11x
    farther from the converged image (0.0498 against the table's 0.0044 at f = 2). Now the warning comes where the
    table over the TF's own span ([first point, last point] within the data's range) would meet the rule and the
    data's range breaks it; review248's spike (data [0, 1e4] under a ramp over [0, 1]) still warns."""
    said = _coarse_said(points, lo, hi)
    assert bool(said) == warns, said
    if warns:
        assert "order='post'" in said[0] and f"[{lo:g}, {hi:g}]" in said[0]


def test_area_draws_docstring_has_theta_not_a_tab():
    """review255: area_draw's docstring read ``\\cos<TAB>heta_e`` (a ``\\t`` typed into the file as a TAB): the
    source holds no TAB now and the docstring reads ``\\cos\\theta_e``."""
    import inspect

    from rcq.march import scatter

    assert "\t" not in inspect.getsource(scatter)
    assert "\\cos\\theta_e" in scatter.area_draw.__doc__
