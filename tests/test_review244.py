r"""review244 (the session's second reader): what review237's and review243's messages and counts said wrongly.

1. ``rcq compare/sweep -s N`` on a scene with a sensor inside a shape: review243 counted it in document order, but
   Mitsuba 3.9.1 puts a ``rectangle``'s or ``cube``'s sensor after every other one (a sphere's stays in place):
   ``-s 1`` rendered the rectangle's irradiancemeter where Mitsuba's sensor 1 is the camera after it. Now refused
   (tests/test_review243.py, test 5, rewritten for it).
2. Lights written without an id, as Mitsuba's XML scenes often are: an area light on an unnamed rectangle was named
   "the <emitter type="area"> of shape ''"; a blackbody point light without an id "'the point light' has none"
   (its fallback in quotes). Now "of a rectangle" and "the point light has none".
"""

from __future__ import annotations

import mitsuba as mi
import pytest

from rcq.errors import SceneError

_CAM = ('<sensor type="perspective"><transform name="to_world"><lookat origin="0, 0, 4" target="0, 0, 0" '
        'up="0, 1, 0"/></transform><film type="hdrfilm"><integer name="width" value="4"/>'
        '<integer name="height" value="4"/></film></sensor>')
_FOG = ('<medium type="homogeneous" id="fog"><rgb name="sigma_t" value="1"/><rgb name="albedo" value="0.7"/>'
        '</medium><shape type="sphere"><bsdf type="null"/><ref name="interior" id="fog"/></shape>')


def _cause(info) -> str:
    inner = info.value
    while inner.__cause__ is not None:
        inner = inner.__cause__
    assert isinstance(inner, SceneError), repr(inner)
    return str(inner)


def test_an_area_light_on_an_unnamed_shape_is_named_by_its_kind(monkeypatch):
    """An XML scene with ``<shape type="rectangle"><emitter type="area"/></shape>`` (no id, Mitsuba's own
    examples' way) over a scattering fog: the refusal names "the <emitter type="area"> of a rectangle", not
    "of shape ''" (review237's wording for a shape without an id). (review249: single scattering takes area lights
    now; the refusal checked here is that of ``AREA_SCATTERING`` off.)"""
    from rcq.march import lights

    monkeypatch.setattr(lights, "AREA_SCATTERING", False)
    scene = mi.load_string(f'<scene version="3.0.0"><integrator type="raycast"/>{_CAM}{_FOG}'
                           '<shape type="rectangle"><transform name="to_world"><translate y="3"/></transform>'
                           '<emitter type="area"><rgb name="radiance" value="5"/></emitter></shape></scene>')
    with pytest.raises(RuntimeError) as info:
        mi.render(scene, spp=1)
    said = _cause(info)
    assert 'the <emitter type="area"> of a rectangle' in said, said
    assert "shape ''" not in said, said


def test_a_blackbody_light_without_an_id_is_named_without_quotes():
    """A point light without an id whose intensity is a ``blackbody`` spectrum, under ``llvm_ad_rgb``: the
    refusal says "the point light has none", not "'the point light' has none" (the fallback was quoted)."""
    scene = mi.load_string(f'<scene version="3.0.0"><integrator type="raycast"/>{_CAM}{_FOG}'
                           '<emitter type="point"><point name="position" x="2" y="2" z="2"/>'
                           '<spectrum type="blackbody" name="intensity"><float name="temperature" value="3000"/>'
                           '</spectrum></emitter></scene>')
    with pytest.raises(RuntimeError) as info:
        mi.render(scene, spp=1)
    said = _cause(info)
    assert "as one RGB value; the point light has none" in said, said
    assert "'the point light'" not in said, said
