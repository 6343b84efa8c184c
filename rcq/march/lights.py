"""The scene's delta lights (``directional``, ``point``, ``spot``) for shading and scattering, and its area lights
for scattering (:func:`area_lights`)."""

from __future__ import annotations

import dataclasses
import math

import drjit as dr
import mitsuba as mi
import numpy as np

from rcq.errors import SceneError
from rcq.optics.shade import Light


def _rgb(value) -> tuple:
    arr = np.array(value, dtype=np.float64).ravel()
    if arr.size == 1:
        arr = np.repeat(arr, 3)
    return tuple(float(v) for v in arr[:3])


def scene_lights(scene, purpose: str = "shading", attached: bool = False) -> list[Light]:
    """Lights for Blinn-Phong shading (or, ``purpose="scattering"``, physical mode's single scattering);
    environment emitters are not lights here. ``attached`` (review290, a gradient plan): each light whose colour
    has gradients enabled holds its attached value (:attr:`Light.ad`, :func:`light_inputs`).

    Raises SceneError for other emitters (``area``, ...), which neither knows; the message says what to
    change for ``purpose``.
    """
    env = scene.environment()
    lights = []
    for emitter in scene.emitters():
        if env is not None and emitter.ptr == env.ptr:
            continue
        name = emitter.class_name()
        params = mi.traverse(emitter)
        if name == "DirectionalEmitter":
            m = np.array(params["to_world"].matrix, dtype=np.float64).reshape(4, 4)
            direction = m[:3, 2] / np.linalg.norm(m[:3, 2])
            vec = tuple(float(v) for v in direction)
            lights.append(Light("directional", vec, _rgb(_one_value(emitter, params, "irradiance", purpose))))
        elif name == "PointLight":
            pos = np.array(params["position"], dtype=np.float64).ravel()
            lights.append(Light("point", tuple(float(v) for v in pos[:3]),
                                _rgb(_one_value(emitter, params, "intensity", purpose))))
        elif name == "SpotLight":  # shading takes it as single scattering does: Light.at gives its falloff
            lights.append(_spot(emitter, params, purpose))
        elif name in ("ConstantBackgroundEmitter", "EnvironmentMapEmitter"):
            continue
        elif name == "AreaLight" and purpose == "scattering" and AREA_SCATTERING:
            continue  # sampled on its shape at each march sample (area_lights, rcq.march.scatter.area_draw)
        else:
            said = _emitter_said(emitter)
            if purpose == "scattering":
                kinds = "'directional', 'point', 'spot' and 'area'" if AREA_SCATTERING else \
                    "'directional', 'point' and 'spot'"
                raise SceneError(
                    f"single scattering (physical mode, albedo > 0) knows {kinds} emitters "
                    f"and the environment, not {said}; remove it{_AREA_FIX if name == 'AreaLight' else ''} or give "
                    "the medium albedo 0 (absorption only)"
                )
            raise SceneError(
                f"shading knows 'directional', 'point' and 'spot' emitters, not {said}; "
                f"remove it{_AREA_FIX if name == 'AreaLight' else ''} or use shading='none'"
            )
        if attached:
            key = LIGHT_KEYS[name]
            with dr.resume_grad():
                if key in params and dr.grad_enabled(params[key]):
                    lights[-1] = dataclasses.replace(lights[-1], ad=params[key])
    return lights


#: (review290) the colour key of each delta light that single scattering differentiates (its traversed name)
LIGHT_KEYS = {"DirectionalEmitter": "irradiance.value", "PointLight": "intensity.value", "SpotLight": "intensity.value"}


def light_inputs(scene) -> dict:
    """The delta lights' colours with gradients enabled (review290): ``{"<emitter id>.<key>": attached value}``, in
    the scene's order (:data:`LIGHT_KEYS`)."""
    out = {}
    env = scene.environment()
    with dr.resume_grad():
        for i, emitter in enumerate(scene.emitters()):
            key = LIGHT_KEYS.get(emitter.class_name())
            if key is None or (env is not None and emitter.ptr == env.ptr):
                continue
            params = mi.traverse(emitter)
            if key in params and dr.grad_enabled(params[key]):
                out[f"{emitter.id() or f'emitter{i}'}.{key}"] = params[key]
    return out


def _one_value(emitter, params, name: str, purpose: str):
    """The RGB value of a light's ``name`` (``intensity``, ``irradiance``); SceneError where it has none, naming the
    light and what to write (review237: a ``point`` light of ``<spectrum type="blackbody">`` intensity, in an RGB
    variant, raised a bare ``KeyError: 'intensity.value'``; its traversal holds ``intensity.temperature``)."""
    key = f"{name}.value"
    if key in params:
        return params[key]
    what, fix = (("shading", "use shading='none'") if purpose == "shading" else
                 ("single scattering", "give the medium albedo 0 (absorption only)"))
    kind = {"DirectionalEmitter": "directional", "PointLight": "point"}.get(emitter.class_name(), emitter.class_name())
    held = sorted(k for k in params.keys() if k.startswith(f"{name}."))
    who = repr(emitter.id()) if emitter.id() else f"the {kind} light"  # (the fallback unquoted)
    raise SceneError(f"{what} takes a {kind} light's {name} as one RGB value; {who} "
                     f"has none ({', '.join(held) or f'its {name} is of another kind'}: a spectrum of its own, as a "
                     f"blackbody's, which Mitsuba's RGB variants do not render either): give it <rgb name=\"{name}\" "
                     f"value=\"...\"/> or {fix}")


#: (review249) area emitters (``<emitter type="area">`` on a shape) in physical mode's single scattering: a point
#: of each drawn on its shape at every march sample (Mitsuba's own ``sample_direction``), with a shadow march up to
#: it (:func:`rcq.march.scatter.area_draw`). False: refused, as before (the message saying what stands in for one)
AREA_SCATTERING = True


def area_lights(scene) -> tuple:
    """The scene's area emitters that single scattering samples (:data:`AREA_SCATTERING`; empty where off)."""
    if not AREA_SCATTERING:
        return ()
    return tuple(e for e in scene.emitters() if e.class_name() == "AreaLight")


#: Mitsuba's plugin names (``<emitter type="...">``) of its emitters' classes that are no light here
_PLUGIN_NAMES = {"AreaLight": "area", "ProjectiveLight": "projector", "DirectionalArea": "directionalarea"}
_AREA_FIX = " (a 'point' light at its place, a 'spot' aimed as it faces, or a 'directional' for a far one)"


def _emitter_said(emitter) -> str:
    """An emitter by its XML name and where it is: review237, an area light on a ``rectangle`` was refused as
    "not AreaLight", a class name no scene file holds, without the shape it lights."""
    name = emitter.class_name()
    plugin = _PLUGIN_NAMES.get(name)
    said = f"<emitter type=\"{plugin}\">" if plugin else name
    shape = emitter.get_shape() if hasattr(emitter, "get_shape") else None
    if shape is not None:  # (a shape without an id: its kind, not "shape ''")
        return f"the {said} of shape {shape.id()!r}" if shape.id() else f"the {said} of a {shape.class_name().lower()}"
    return f"{said} {emitter.id()!r}" if emitter.id() else said


#: sensors whose rays have no one direction: several cameras, a hemisphere of directions
MANY_VIEWS = {"BatchSensor": "a batch of several cameras", "IrradianceMeter": "a hemisphere of directions"}


def view_direction(scene, sensor=0) -> tuple:
    """Unit direction from the volume towards the camera (minus its forward axis, from the sensor's
    ``world_transform()``: a ``radiancemeter``, which traverses no ``to_world``, has its direction there);
    ``sensor``: the scene's sensor index or a sensor object (the one being rendered). SceneError for a
    sensor of :data:`MANY_VIEWS`, which has no one direction."""
    sensor = scene.sensors()[sensor] if isinstance(sensor, int) else sensor
    many = MANY_VIEWS.get(sensor.class_name())
    if many is not None:
        raise SceneError(
            f"order='pre' with shading shades each voxel once, for one view direction (the rendered "
            f"sensor's), and that sensor, {sensor.class_name()}, is {many}, with none: use order='post' (each "
            "sample shaded for its own ray), or render a camera")
    m = np.array(sensor.world_transform().matrix, dtype=np.float64).reshape(4, 4)
    forward = m[:3, 2] / np.linalg.norm(m[:3, 2])
    return tuple(float(-c) for c in forward)


def _spot(emitter, params, purpose: str = "scattering") -> Light:
    """A ``spot`` emitter as a :class:`Light` (its falloff as Mitsuba 3.9.1's ``src/emitters/spot.cpp``
    computes it); one with a projected ``texture`` is refused (the message says what to change for
    ``purpose``)."""
    textured = [k for k in params.keys() if k.startswith("texture.") and k != "texture.value"]
    if textured or "intensity.value" not in params:
        what, fix = (("shading", "use shading='none'") if purpose == "shading" else
                     ("single scattering", "give the medium albedo 0 (absorption only)"))
        raise SceneError(f"{what} takes a spot light of one intensity and no projected texture; "
                         f"{emitter.id() or 'the spot light'!r} has "
                         f"{'a texture' if textured else 'a spectral intensity'}: remove it or {fix}")
    m = np.array(params["to_world"].matrix, dtype=np.float64).reshape(4, 4)
    inv = np.linalg.inv(m[:3, :3])
    cut, beam = (float(np.radians(float(np.ravel(params[k])[0]))) for k in ("cutoff_angle", "beam_width"))
    with np.errstate(divide="ignore"):
        inv_tw = float(np.float32(1.0) / np.float32(cut - beam))
    spot = tuple(float(v) for v in inv.ravel()) + (math.cos(cut), cut, math.cos(beam), inv_tw)
    return Light("spot", tuple(float(v) for v in m[:3, 3]), _rgb(params["intensity.value"]), spot)
