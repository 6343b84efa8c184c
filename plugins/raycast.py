"""The ``raycast`` integrator plugin: XML properties in, typed options out.

No numerics live here; see :mod:`rcq.renderer`.
"""

from __future__ import annotations

import mitsuba as mi

from rcq.errors import OptionError
from rcq.optics import transfer
from rcq.optics.shade import Phong
from rcq.options import RaycastOptions
from rcq.renderer import VolumeRenderer

DOC = r"""
Emission-absorption ray casting through a scene's grid volume (rcq).

Bad input is rejected with an error that names the option or file: unknown
options, wrong values, NaN/Inf in the grid (negative values in physical mode
are clamped, with a warning), malformed TFs, multi-channel grids, scenes
without one heterogeneous medium. A fully opaque voxel stays opaque at any
rate; the camera may sit inside the volume. See the README's "Limits".

The scene's volume is declared as for ``volpath``: a shape with a ``null``
BSDF whose ``interior`` is a ``heterogeneous`` medium with a ``gridvolume``
``sigma_t``. Switching the integrator's type between ``raycast`` and
``volpath`` renders the same scene both ways. Other shapes are not drawn;
the environment emitter is seen through the volume.

.. pluginparameters::

 * - order
   - |string|
   - Classification order: ``post`` resamples the data, then classifies;
     ``pre`` classifies every voxel (RGBA grid, 16 bytes per voxel, rebuilt
     when the TF changes), then resamples colour and opacity; ``preintegrated``
     looks each segment up in a table of the TF integrated between its front
     and back values (Engel et al. 2001), self-attenuation included
     (Default: ``post``)
 * - interpolation
   - |string|
   - With ``order="pre"``: ``trilinear`` (colour and opacity interpolated) or
     ``goss`` (opacity-weighted colour, normalised; opacity trilinear)
     (Default: ``trilinear``)
 * - samples_per_voxel
   - |float|
   - f, uniform samples per voxel length h (the smallest voxel edge), from
     0.5 to 64 (Default: 2)
 * - termination
   - |float|
   - Early ray termination below this remaining transmittance, in [0, 1);
     0 switches it off (Default: 0.001)
 * - tf
   - |string|
   - Transfer function: ``none`` (physical mode: opacity from sigma_t and
     the medium's scale, no emission), ``linear`` (uses ``tf_points``),
     ``window`` (uses ``tf_lo``, ``tf_hi``, ``tf_color``, ``tf_alpha``,
     ``tf_outside_color``), ``levoy`` (uses ``tf_iso``, ``tf_radius``,
     ``tf_color``, ``tf_alpha``), or the name of a JSON file (relative to the
     scene file) (Default: ``none``)
 * - shading
   - |string|
   - ``none`` (no gradient or lighting work in the kernel) or ``phong``:
     two-sided Blinn-Phong with normals from the data gradient (central
     differences; at the sample for ``post``, at the voxel for ``pre``), lit
     by the scene's ``directional`` and ``point`` emitters (Default: ``none``)
 * - ambient, diffuse, specular, shininess
   - |float|
   - Blinn-Phong coefficients (Default: 0.2, 0.7, 0.3, 32)
 * - tf_iso, tf_radius
   - |float|
   - A ``levoy`` TF (2D: value and gradient magnitude, Levoy 1988): opacity
     ``tf_alpha`` at the iso-value, falling to 0 at ``tf_radius`` voxels from
     the iso-surface (Default radius: 1)
 * - compositing
   - |string|
   - ``front_to_back`` (C and A, early termination) or ``back_to_front``
     (C only, starting from the background) (Default: ``front_to_back``)
 * - accumulation_bits
   - |int|
   - 0: float32 (fog-safe, compensated); 1 to 32: fixed-point accumulation
     buffer with that many fractional bits, exact products, every written
     value and every sample's colour and corrected opacity rounded
     (Default: 0)
 * - rounding
   - |string|
   - Fixed-point rounding: ``nearest`` (half up) or ``truncate`` (Default:
     ``nearest``)
 * - storage_bits
   - |int|
   - 0: float; 6 to 16: the pre-classified RGBA grid stores k / (2^M - 1)
     per channel (``order="pre"`` only) (Default: 0)
 * - alpha_encoding
   - |string|
   - ``linear`` or ``sqrt`` (store sqrt(alpha) in ``storage_bits`` bits,
     use its square) (Default: ``linear``)
 * - preintegration_table
   - |int|
   - N of the N x N pre-integration table, 16 to 4096, or 0: about 12
     entries across the TF's narrowest feature, 256 to 4096 (Default: 0)
 * - empty_space_skipping
   - |bool|
   - Skip 8^3-voxel blocks where no sample can have opacity (a block walk
     before the march drops each ray's leading and trailing empty space and
     its longest gap); the image is bit for bit the same (Default: true)
 * - data_format
   - |string|
   - ``float32``, ``float16`` or ``uint8``: storage of the data grid; float16
     halves its memory and rounds values to 11 significant bits, uint8
     quarters it with 256 levels over the data's range (Default: ``float32``)
 * - jitter
   - |bool|
   - Shift each pixel sample's samples by a random fraction of the step (from
     the sampler): wood-grain banding becomes noise (Default: false)
 * - shadow_samples_per_voxel
   - |float|
   - Rate of the shadow march that single scattering (physical mode, albedo
     > 0, directional/point lights) does from every sample towards each
     light; capped at ``samples_per_voxel`` (Default: 2)
 * - opacity_correction
   - |bool|
   - false: every sample gets the opacity of a whole voxel length whatever
     the step (the error section 3.3 corrects; for demonstrations)
     (Default: true)
 * - opacity_aov
   - |bool|
   - Also write the volume's opacity 1 - T as an image channel after R, G, B
     (Default: false)
 * - tf_points
   - |string|
   - ``"v r g b a; v r g b a; ..."``: control points of a linear TF, values
     strictly increasing, colours and opacities (per voxel length) in [0, 1]
 * - tf_lo, tf_hi
   - |float|
   - The window ``[lo, hi]`` of a ``window`` TF
 * - tf_color, tf_outside_color
   - |rgb| or |string|
   - Colour inside the window (Default: 1 1 1) and outside it, where the
     opacity is 0 (Default: 0 0 0)
 * - tf_alpha
   - |float|
   - Opacity per voxel length inside the window (Default: 1)
"""

KNOWN = {
    "order", "interpolation", "samples_per_voxel", "termination",
    "tf", "tf_points", "tf_lo", "tf_hi", "tf_color", "tf_alpha", "tf_outside_color", "tf_iso", "tf_radius",
    "shading", "ambient", "diffuse", "specular", "shininess",
    "compositing", "accumulation_bits", "rounding", "storage_bits", "alpha_encoding",
    "opacity_aov", "opacity_correction", "shadow_samples_per_voxel", "preintegration_table", "jitter",
    "empty_space_skipping", "data_format",
}


def _color(props, name, default):
    if name not in props:
        return default
    value = props.get(name)
    if isinstance(value, str):
        try:
            return [float(x) for x in value.replace(",", " ").split()]
        except ValueError:
            raise OptionError(f"raycast: '{name}' must be three numbers (got {value!r})") from None
    try:
        return [float(x) for x in value]
    except TypeError:
        return [float(value)] * 3


def _float(props, name, default=None):
    if name not in props:
        if default is None:
            raise OptionError(f"raycast: this TF needs '{name}'")
        return default
    value = props.get(name)
    try:
        return float(value)
    except (TypeError, ValueError):
        raise OptionError(f"raycast: '{name}' must be a number (got {value!r})") from None


def transfer_function_from_props(props):
    """Build the TF named by the ``tf*`` properties (None: physical mode)."""
    kind = str(props.get("tf", "none"))
    if kind == "none":
        for key in ("tf_points", "tf_lo", "tf_hi"):
            if key in props:
                raise OptionError(
                    f"raycast: '{key}' is given but 'tf' is 'none'; set tf='linear' or 'window'"
                )
        return None
    if kind == "linear":
        if "tf_points" not in props:
            raise OptionError("raycast: tf='linear' needs 'tf_points' (\"v r g b a; ...\")")
        return transfer.LinearTF(transfer.parse_points(props.get("tf_points")))
    if kind == "window":
        return transfer.WindowTF(
            _float(props, "tf_lo"),
            _float(props, "tf_hi"),
            color=_color(props, "tf_color", [1.0, 1.0, 1.0]),
            alpha=_float(props, "tf_alpha", 1.0),
            outside_color=_color(props, "tf_outside_color", [0.0, 0.0, 0.0]),
        )
    if kind == "levoy":
        return transfer.LevoyTF(
            _float(props, "tf_iso"),
            radius=_float(props, "tf_radius", 1.0),
            color=_color(props, "tf_color", [1.0, 1.0, 1.0]),
            alpha=_float(props, "tf_alpha", 1.0),
        )
    if kind.endswith(".json"):
        return transfer.load(str(mi.file_resolver().resolve(kind)))
    raise OptionError(
        f"raycast: 'tf' must be one of 'none', 'linear', 'window', 'levoy' or a .json file (got {kind!r})"
    )


def options_from_props(props) -> RaycastOptions:
    unknown = sorted(set(props.keys()) - KNOWN)
    if unknown:
        raise OptionError(
            f"raycast: unknown option(s) {', '.join(map(repr, unknown))}; known: {', '.join(sorted(KNOWN))}"
        )
    return RaycastOptions(
        order=props.get("order", "post"),
        interpolation=props.get("interpolation", "trilinear"),
        samples_per_voxel=props.get("samples_per_voxel", 2.0),
        termination=props.get("termination", 1e-3),
        tf=transfer_function_from_props(props),
        shading=props.get("shading", "none"),
        opacity_aov=props.get("opacity_aov", False),
        opacity_correction=props.get("opacity_correction", True),
        shadow_samples_per_voxel=props.get("shadow_samples_per_voxel", 2.0),
        preintegration_table=props.get("preintegration_table", 0),
        jitter=props.get("jitter", False),
        empty_space_skipping=props.get("empty_space_skipping", True),
        data_format=props.get("data_format", "float32"),
        compositing=props.get("compositing", "front_to_back"),
        accumulation_bits=props.get("accumulation_bits", 0),
        rounding=props.get("rounding", "nearest"),
        storage_bits=props.get("storage_bits", 0),
        alpha_encoding=props.get("alpha_encoding", "linear"),
        phong=Phong(
            ambient=_float(props, "ambient", 0.2),
            diffuse=_float(props, "diffuse", 0.7),
            specular=_float(props, "specular", 0.3),
            shininess=_float(props, "shininess", 32.0),
        ),
    )


_CLASSES: dict = {}


def integrator_class():
    """The integrator class for the current variant (one per variant)."""
    variant = mi.variant()
    if variant not in _CLASSES:

        class RaycastIntegrator(mi.SamplingIntegrator):
            __doc__ = DOC

            def __init__(self, props):
                super().__init__(props)
                self.renderer = VolumeRenderer(options_from_props(props))

            @property
            def options(self) -> RaycastOptions:
                return self.renderer.options

            def set_options(self, **changes) -> None:
                """Change options from Python, e.g. ``set_options(samples_per_voxel=8)``."""
                self.renderer.set_options(**changes)

            def sample(self, scene, sampler, ray, medium=None, active=True):
                L, aovs = self.renderer.sample(scene, ray, active, sampler)
                return L, mi.Bool(active), aovs

            def aov_names(self):
                return self.renderer.aov_names()

            def to_string(self):
                return f"RaycastIntegrator[{self.renderer.options}]"

        _CLASSES[variant] = RaycastIntegrator
    return _CLASSES[variant]


def create(props):
    return integrator_class()(props)
