"""review311: Mitsuba's one-file integrator switch, ``<integrator type="$integrator">`` holding ``max_depth``.

A Mitsuba user writes ``<integrator type="$integrator"><integer name="max_depth" value="2"/></integrator>`` and
switches between volpath and raycast with ``-D integrator=...``. Before: raycast refused ``max_depth`` as an
unknown option ("raycast: unknown option(s) 'max_depth' (...: a path tracer's option ...)"), so the file did not
load with raycast at all. Now raycast takes ``max_depth`` and checks it at the render against the scene: volpath
samples the emitters where depth + 1 < max_depth, so raycast's image (single scattering, a drawn surface's direct
light) is volpath's at max_depth 2 wherever a medium scatters or a surface is drawn lit; with absorption and
emission alone no emitter sample counts, so any max_depth of 1 and above, or -1, gives the same image (0 gives
none). A value that gives raycast's image renders, bit for bit the image of no max_depth (it changes nothing raycast
computes); any other is an OptionError naming max_depth, the value raycast computes (2) and why.
"""

from __future__ import annotations

import mitsuba as mi
import numpy as np
import pytest

import rcq  # noqa: F401  (the variant and the plugins)
from rcq.errors import OptionError
from rcq.options import RaycastOptions

# One file, both integrators: a cube of homogeneous medium (albedo $albedo) under a sun and a sky, with an
# optional diffuse floor under it ($floor: the shape or nothing)
_SWITCH = """<scene version="3.0.0">
  <default name="integrator" value="raycast"/>
  <default name="max_depth" value="2"/>
  <integrator type="$integrator"><integer name="max_depth" value="$max_depth"/>{extra}</integrator>
  <sensor type="perspective"><float name="fov" value="40"/>
    <transform name="to_world"><lookat origin="0.9, 1.1, 3.4" target="0, 0, 0" up="0, 1, 0"/></transform>
    <sampler type="independent"><integer name="sample_count" value="2"/></sampler>
    <film type="hdrfilm"><integer name="width" value="8"/><integer name="height" value="8"/>
      <rfilter type="box"/></film>
  </sensor>
  <emitter type="constant"><rgb name="radiance" value="0.5, 0.5, 0.5"/></emitter>
  <emitter type="directional"><vector name="direction" value="-0.3, -1, -0.5"/>
    <rgb name="irradiance" value="2, 2, 2"/></emitter>
  {floor}
  <shape type="cube"><bsdf type="null"/><transform name="to_world"><scale value="0.6"/></transform>
    <medium type="homogeneous" name="interior"><float name="albedo" value="{albedo}"/>
      <float name="sigma_t" value="1.5"/></medium>
  </shape>
</scene>
"""
_FLOOR = """<shape type="rectangle"><bsdf type="diffuse"/>
    <transform name="to_world"><rotate x="1" angle="-90"/><scale value="3"/><translate y="-0.8"/></transform>
  </shape>"""


def _load(albedo, floor=False, extra="", **defines):
    xml = _SWITCH.format(albedo=albedo, floor=_FLOOR if floor else "", extra=extra)
    return mi.load_string(xml, **{k: str(v) for k, v in defines.items()})


def _render(scene):
    return np.asarray(mi.render(scene, spp=2, seed=3))


def _refused(scene, given, want_text):
    with pytest.raises(Exception) as info:  # (mi.render wraps the integrator's error in Dr.Jit's custom-op error)
        mi.render(scene, spp=1)
    inner = info.value
    while inner.__cause__ is not None or inner.__context__ is not None:
        inner = inner.__cause__ or inner.__context__
    assert isinstance(inner, OptionError), repr(inner)
    text = str(inner)
    assert f"max_depth={given}" in text and want_text in text, text
    return text


def test_the_one_file_switch_renders_with_raycast_and_volpath():
    """The file of a scattering medium (albedo 0.8) at max_depth 2: it loads and renders with both integrators
    (before: raycast's load refused 'max_depth'); raycast's image is the one it renders with no max_depth, bit for
    bit (max_depth changes nothing raycast computes), and not black (the sun's single scattering is in it)."""
    for integrator in ("raycast", "volpath"):
        img = _render(_load(0.8, integrator=integrator))
        assert np.isfinite(img).all() and img.max() > 0.01, integrator
    mine = _render(_load(0.8))
    plain = np.asarray(mi.render(mi.load_string(_SWITCH.replace(
        '<integer name="max_depth" value="$max_depth"/>', "").format(albedo=0.8, floor="", extra="")), spp=2, seed=3))
    assert np.array_equal(mine, plain)
    # Mitsuba's dict and Python's option object take it alike
    assert RaycastOptions(max_depth=2).max_depth == 2
    assert mi.load_dict({"type": "raycast", "max_depth": 2}).renderer.options.max_depth == 2


@pytest.mark.parametrize("depth", [-1, 1, 3, 5])
def test_a_scattering_medium_refuses_every_max_depth_but_2(depth):
    """albedo 0.8: raycast's image is volpath's at max_depth 2 alone. -1 and 5 would add multiple scattering
    (volpath's further vertices sample the emitters at depth + 1 < max_depth: 2 < 3 already), 1 none at all (the
    one vertex, depth 1, samples nothing at 1 < 1): each refused, naming max_depth, 2 and single scattering."""
    text = _refused(_load(0.8, max_depth=depth), depth, "max_depth=2")
    assert "single scattering" in text and "a medium scatters" in text, text


def test_a_lit_surface_takes_2_and_an_absorbing_medium_any_depth_from_1():
    """Albedo 0 (absorption alone): a floor drawn lit (surfaces='lit') takes its direct light at max_depth 2 alone
    (-1 would add the light between the surfaces, 1 none: refused naming the surface); without the floor, or with
    surfaces='none' (not drawn), -1, 1, 2 and 5 all render the image of no max_depth, bit for bit, and 0 (volpath's
    black image) is refused."""
    for depth in (-1, 1, 3):
        text = _refused(_load(0.0, floor=True, max_depth=depth), depth, "max_depth=2")
        assert "surface is drawn lit" in text, text
    assert np.isfinite(_render(_load(0.0, floor=True, max_depth=2))).all()
    ref = _render(_load(0.0, floor=True, max_depth=2, extra='<string name="surfaces" value="none"/>'))
    for depth in (-1, 1, 5):
        assert np.array_equal(_render(_load(0.0, floor=True, max_depth=depth,
                                            extra='<string name="surfaces" value="none"/>')), ref), depth
    ref = _render(_load(0.0, max_depth=1))
    assert ref.max() > 0.01
    for depth in (-1, 2, 5):
        assert np.array_equal(_render(_load(0.0, max_depth=depth)), ref), depth
    text = _refused(_load(0.0, max_depth=0), 0, "1 and above, or -1")
    assert "absorption and emission alone" in text, text


def test_set_options_max_depth_is_checked_at_the_next_render():
    """set_options(max_depth=5) on a scattering scene that rendered at 2: refused at the next render, not at the
    call (the scene is known at the render); set back to 2, it renders again."""
    scene = _load(0.8)
    _render(scene)
    scene.integrator().set_options(max_depth=5)
    _refused(scene, 5, "max_depth=2")
    scene.integrator().set_options(max_depth=2)
    assert np.isfinite(_render(scene)).all()


@pytest.mark.parametrize("value", [-2, 1.5, "two", True])
def test_a_max_depth_that_is_no_depth_is_refused_at_the_load(value):
    """Below -1 (Mitsuba's volpath takes -1 for unlimited, and 0 up), a fraction, a word or a boolean: refused
    when the options are read, naming max_depth."""
    with pytest.raises(OptionError, match="'max_depth' must be"):
        RaycastOptions(max_depth=value)


def test_rr_depth_is_still_a_path_tracers_option():
    """rr_depth (Russian roulette) has no meaning to raycast at any value: still refused with the path tracer's
    hint, as before."""
    with pytest.raises(OptionError, match="'rr_depth': a path tracer's option"):
        RaycastOptions(rr_depth=5)
