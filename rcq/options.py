"""The typed, validated option set of the ``raycast`` integrator.

Everything the kernel branches on is a plain Python value here, so the
branch is taken while tracing and the compiled kernel holds only the work
the options call for.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from rcq.errors import OptionError
from rcq.optics.composite import COMPOSITINGS, ROUNDINGS
from rcq.optics.shade import Phong
from rcq.optics.transfer import TransferFunction

ORDERS = ("post", "pre", "preintegrated")
INTERPOLATIONS = ("trilinear", "goss")
SHADINGS = ("none", "phong")
ALPHA_ENCODINGS = ("linear", "sqrt")
F_MIN, F_MAX = 0.5, 64.0


def _choice(name: str, value, allowed) -> str:
    if value not in allowed:
        raise OptionError(
            f"raycast: '{name}' must be one of {', '.join(repr(a) for a in allowed)} (got {value!r})"
        )
    return value


def _number(name: str, value, lo: float, hi: float, *, lo_open=False, what="") -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise OptionError(f"raycast: '{name}' must be a number (got {value!r})") from None
    ok = math.isfinite(x) and (x > lo if lo_open else x >= lo) and x <= hi
    if not ok:
        bracket = "(" if lo_open else "["
        raise OptionError(
            f"raycast: '{name}' must lie in {bracket}{lo:g}, {hi:g}]{what} (got {value!r})"
        )
    return x


def _bits(name: str, value, lo: int, hi: int) -> int:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise OptionError(f"raycast: '{name}' must be an integer (got {value!r})") from None
    if x != int(x) or not (x == 0 or lo <= x <= hi):
        raise OptionError(f"raycast: '{name}' must be 0 (float) or an integer from {lo} to {hi} (got {value!r})")
    return int(x)


def _integer(name: str, value, lo: int, hi: int) -> int:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise OptionError(f"raycast: '{name}' must be an integer (got {value!r})") from None
    if x != int(x) or not lo <= x <= hi:
        raise OptionError(f"raycast: '{name}' must be an integer from {lo} to {hi} (got {value!r})")
    return int(x)


@dataclass(frozen=True)
class RaycastOptions:
    """Options of one ray-casting configuration (see the plugin docstring).

    Attributes:
        order: classification order; ``"post"`` resamples the data, then
            classifies; ``"pre"`` classifies every voxel into an RGBA grid,
            then resamples colour and opacity (needs a TF).
        interpolation: with ``order="pre"``: ``"trilinear"`` interpolates
            colour and opacity; ``"goss"`` weights each neighbour's colour by
            its opacity and normalises (opacity itself trilinear).
        samples_per_voxel: f, samples per voxel length (0.5 to 64).
        termination: early ray termination when the remaining transmittance
            drops below this (0 switches it off).
        tf: transfer function, or None for physical mode (opacity from the
            medium's sigma_t and scale, no emission).
        shading: ``"none"`` or ``"phong"`` (Blinn-Phong with gradient
            normals, lit by the scene's directional and point emitters).
        phong: the Blinn-Phong coefficients.
        opacity_aov: also output the volume's opacity 1 - T per pixel (an
            extra image channel after R, G, B).
        preintegration_table: N, the resolution of the N x N pre-integration
            table (``order="preintegrated"``), 16 to 4096, or 0 (auto: a
            power of two with 12 entries across the TF's narrowest feature,
            256 to 4096; see :func:`rcq.volume.preintegrate.auto_resolution`).
        data_format: ``"float32"``, ``"float16"`` or ``"uint8"``: how the
            data grid is stored (float16 halves its memory, rounding values
            to 11 significant bits; uint8 quarters it, with 256 levels over
            the data's range; see :mod:`rcq.volume.lookup`).
        empty_space_skipping: skip blocks of 8^3 voxels where no sample can
            have opacity: a block walk before the march drops each ray's
            leading and trailing empty space and jumps its longest empty
            gap (exactly the same image; ``preintegrated``: leading and
            trailing space only, below the table's zero corner; see
            :mod:`rcq.march.skip`).
        jitter: offset each pixel sample's first sample by a random fraction
            of the step (from the scene's sampler).
        shadow_samples_per_voxel: rate of the shadow march of single
            scattering (capped at f): transmittance towards a light is smooth,
            and the march costs this many samples per voxel for every camera
            sample.
        opacity_correction: False gives every sample the opacity of a whole
            voxel length whatever the step (the error the report's section
            3.3 corrects): for demonstrations and for checking the checks.
        compositing: ``"front_to_back"`` (C and A) or ``"back_to_front"``
            (C only, starting from the background; no early termination).
        accumulation_bits: 0 for float, or N = 1 to 32: the accumulation
            buffer holds N fractional bits, every value written to it is
            rounded (``rounding``), products are exact; the sample's colour and
            corrected opacity enter rounded to N bits.
        rounding: ``"nearest"`` (half up) or ``"truncate"``.
        storage_bits: 0 for float, or M = 6 to 16: the pre-classified RGBA
            grid stores each channel as k / (2^M - 1) (``order="pre"`` only).
        alpha_encoding: ``"linear"`` or ``"sqrt"``: store the square root of
            the opacity in M bits and use its square (report, section 3.4).
    """

    order: str = "post"
    interpolation: str = "trilinear"
    samples_per_voxel: float = 2.0
    termination: float = 1e-3
    tf: TransferFunction | None = None
    shading: str = "none"
    phong: Phong = Phong()
    opacity_aov: bool = False
    opacity_correction: bool = True
    shadow_samples_per_voxel: float = 2.0
    preintegration_table: int = 0
    jitter: bool = False
    empty_space_skipping: bool = True
    data_format: str = "float32"
    compositing: str = "front_to_back"
    accumulation_bits: int = 0
    rounding: str = "nearest"
    storage_bits: int = 0
    alpha_encoding: str = "linear"

    def __post_init__(self):
        _choice("order", self.order, ORDERS)
        _choice("interpolation", self.interpolation, INTERPOLATIONS)
        if self.order == "post" and self.interpolation != "trilinear":
            raise OptionError(
                f"raycast: interpolation={self.interpolation!r} needs order='pre' (with order='post' "
                "the data is interpolated before classification, so there is no colour to weight)"
            )
        _choice("shading", self.shading, SHADINGS)
        _choice("compositing", self.compositing, COMPOSITINGS)
        _choice("rounding", self.rounding, ROUNDINGS)
        _choice("alpha_encoding", self.alpha_encoding, ALPHA_ENCODINGS)
        object.__setattr__(self, "accumulation_bits", _bits("accumulation_bits", self.accumulation_bits, 1, 32))
        object.__setattr__(self, "storage_bits", _bits("storage_bits", self.storage_bits, 6, 16))
        if self.storage_bits and self.order != "pre":
            raise OptionError(
                "raycast: 'storage_bits' quantizes the pre-classified RGBA grid; it needs order='pre' "
                f"(got order={self.order!r}; with 'post' the data itself is float)"
            )
        if self.alpha_encoding == "sqrt" and not self.storage_bits:
            raise OptionError(
                "raycast: alpha_encoding='sqrt' stores sqrt(alpha) in 'storage_bits' bits; "
                "set storage_bits (6 to 16) with order='pre'"
            )
        if not isinstance(self.opacity_correction, bool):
            raise OptionError(f"raycast: 'opacity_correction' must be true or false (got {self.opacity_correction!r})")
        if not isinstance(self.opacity_aov, bool):
            raise OptionError(f"raycast: 'opacity_aov' must be true or false (got {self.opacity_aov!r})")
        if self.shading != "none" and self.tf is None:
            raise OptionError(
                f"raycast: shading={self.shading!r} shades the colours of a transfer function; "
                "physical mode (tf='none') has none"
            )
        if self.order == "preintegrated":
            if self.tf is None:
                raise OptionError("raycast: order='preintegrated' integrates a transfer function; set 'tf'")
            if getattr(self.tf, "needs_gradient", False) or self.shading != "none":
                raise OptionError(
                    "raycast: order='preintegrated' tabulates a 1D TF of the value only: it takes neither "
                    "a 2D TF (levoy) nor shading"
                )
        object.__setattr__(self, "preintegration_table",
                           0 if self.preintegration_table == 0 else
                           _integer("preintegration_table", self.preintegration_table, 16, 4096))
        _choice("data_format", self.data_format, ("float32", "float16", "uint8"))
        if not isinstance(self.empty_space_skipping, bool):
            raise OptionError("raycast: 'empty_space_skipping' must be true or false")
        if not isinstance(self.jitter, bool):
            raise OptionError(f"raycast: 'jitter' must be true or false (got {self.jitter!r})")
        if self.order == "pre" and self.tf is None:
            raise OptionError(
                "raycast: order='pre' classifies voxels with a transfer function; set 'tf' "
                "(physical mode, tf='none', has nothing to pre-classify)"
            )
        object.__setattr__(
            self,
            "samples_per_voxel",
            _number("samples_per_voxel", self.samples_per_voxel, F_MIN, F_MAX),
        )
        object.__setattr__(
            self, "shadow_samples_per_voxel",
            _number("shadow_samples_per_voxel", self.shadow_samples_per_voxel, F_MIN, F_MAX),
        )
        object.__setattr__(
            self, "termination", _number("termination", self.termination, 0.0, 1.0,
                                         what=" (remaining transmittance; 0 = off)")
        )
        if self.termination >= 1.0:
            raise OptionError("raycast: 'termination' must be below 1 (1 would stop every ray at once)")

    @property
    def physical(self) -> bool:
        return self.tf is None

    @property
    def needs_gradient(self) -> bool:
        return self.shading != "none" or bool(getattr(self.tf, "needs_gradient", False))

    def with_(self, **changes) -> "RaycastOptions":
        return replace(self, **changes)
