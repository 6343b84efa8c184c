"""What the ``raycast`` plugin does with a camera ray.

:class:`VolumeRenderer` owns the options and the per-scene state (the grid
texture), and turns a camera ray into radiance: the composited emission plus
the environment seen through the volume.
"""

from __future__ import annotations

import warnings

import drjit as dr
import mitsuba as mi

from rcq.errors import OptionError, SceneError
from rcq.march.lights import scene_lights, view_direction
from rcq.march.march import march
from rcq.options import RaycastOptions
from rcq.volume.grid import Grid, find_grid


def _to_color(spec):
    """The variant's spectrum -> ``mi.Color3f`` (mono: grey)."""
    if dr.size_v(mi.Spectrum) == 1 or mi.is_monochromatic:
        v = spec[0] if dr.size_v(spec) != 1 else spec
        return mi.Color3f(v, v, v)
    return mi.Color3f(spec)


def _to_spectrum(color):
    """``mi.Color3f`` -> the variant's spectrum type (RGB or mono)."""
    if dr.size_v(mi.Spectrum) == 1 or mi.is_monochromatic:
        return mi.Spectrum(mi.luminance(color))
    return mi.Spectrum(color)


class VolumeRenderer:
    """Ray-casts one scene volume with a fixed set of options."""

    def __init__(self, options: RaycastOptions):
        self.options = options
        self._grid: Grid | None = None
        self._grid_key = None
        #: When True, each render keeps the per-ray sample counts in
        #: ``last_steps`` (evaluated with the image, in the same kernel).
        self.count_samples = False
        self.last_steps = None

    def set_options(self, **changes) -> None:
        self.options = self.options.with_(**changes)

    def grid(self, scene) -> Grid:
        """The scene's grid, rebuilt when the scene or its data changed."""
        params = mi.traverse(scene)
        data_keys = [k for k in params.keys() if k.endswith("sigma_t.data")]
        key = (id(scene), tuple(params[k].array.index for k in data_keys))
        if self._grid is None or key != self._grid_key:
            self._grid = find_grid(scene, self.options.data_format)
            self._grid_key = key
            g = self._grid
            if self.options.physical and float(g.data.min()) < 0.0:
                warnings.warn(
                    f"raycast: the sigma_t grid holds negative values (min {float(g.data.min()):.3g}); physical "
                    "mode clamps extinction at 0 (as volpath's majorant-based tracking cannot use them either)",
                    stacklevel=2,
                )
            if self.options.physical and g.albedo != 0.0:
                if g.albedo is None:
                    warnings.warn("raycast: the medium's albedo is not a constant; physical mode renders "
                                  "absorption only (no scattering)", stacklevel=2)
                elif not scene_lights(scene):
                    warnings.warn(
                        f"raycast: albedo {g.albedo} but no 'directional' or 'point' emitter: physical mode "
                        "scatters only those lights' light (not the environment's), so none is added",
                        stacklevel=2,
                    )
        if self._grid.texture_format != self.options.data_format:
            self._grid.make_texture(self.options.data_format)
        return self._grid

    def scattering(self, scene):
        """(albedo, g) when single scattering is to be added, else None."""
        g = self._grid
        if not self.options.physical or not g.albedo or g.albedo is None:
            return None
        if not scene_lights(scene):
            return None
        if g.phase_g is None:
            raise SceneError(
                f"raycast: single scattering knows the 'isotropic' and 'hg' phase functions, not {g.phase_name}"
            )
        return (float(g.albedo), float(g.phase_g))

    def check(self, scene) -> None:
        """Raise the scene's problems (SceneError) before anything is traced."""
        self.grid(scene)
        self.scattering(scene)
        if self.options.shading != "none" and not scene_lights(scene):
            raise SceneError(
                f"raycast: shading={self.options.shading!r} needs a 'directional' or 'point' "
                "emitter in the scene (the environment does not light the shading model)"
            )

    def sample(self, scene, ray, active=True, sampler=None):
        grid = self.grid(scene)
        lights, view = (), (0.0, 0.0, 1.0)
        scatter = self.scattering(scene)
        if scatter is not None:
            lights = scene_lights(scene)
        if self.options.shading != "none":
            lights = scene_lights(scene)
            if not lights:
                raise SceneError(
                    f"raycast: shading={self.options.shading!r} needs a 'directional' or 'point' "
                    "emitter in the scene (the environment does not light the shading model)"
                )
            view = view_direction(scene)
        env = scene.environment()
        L_env = None
        if env is not None:
            si = dr.zeros(mi.SurfaceInteraction3f, dr.width(ray.d))
            si.wi = -ray.d
            si.t = dr.inf
            L_env = env.eval(si, active)
        back_to_front = self.options.compositing == "back_to_front"
        bg = _to_color(L_env) if (back_to_front and L_env is not None) else None
        jitter = None
        if self.options.jitter and sampler is not None:
            jitter = 1.0 - sampler.next_1d(active)  # in (0, 1]
        C, T, steps = march(grid, self.options, ray.o, ray.d, ray.maxt, active, lights, view, background=bg,
                            scatter=scatter, jitter=jitter)
        if self.count_samples:
            self.last_steps = steps
            dr.schedule(steps)
        L = dr.zeros(mi.Spectrum, dr.width(ray.d)) if C is None else _to_spectrum(C)
        if L_env is not None and not back_to_front:
            L = L + T * L_env
        aovs = []
        if self.options.opacity_aov:
            if T is None:
                raise OptionError("raycast: opacity_aov needs compositing='front_to_back' (back to front keeps no A)")
            aovs = [1.0 - T]
        return L, aovs

    def aov_names(self) -> list[str]:
        return ["opacity"] if self.options.opacity_aov else []
