"""Classification of samples in either order, with optional shading.

A *classifier* is a plain callable ``classify(p, x, V) -> (colour, alpha)``
of unit-cube points p, world points x and directions V towards the camera,
built once per render outside the recorded loop (only Dr.Jit values and
callables may be read inside it):

* ``post``: resample the data (and its gradient, when the TF or shading
  needs it), classify, shade;
* ``pre``: every voxel classified (and shaded, with the lights and the
  camera's viewing direction fixed) into an RGBA grid by the same kernels,
  then resampled per sample, trilinear or Goss.

The pre-classified grid is built in Dr.Jit (:func:`classified_lookup`; the
renderer caches it) and its float64 twin is :func:`classify_voxels_ref`.
"""

from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import numpy as np

from rcq.errors import OptionError
from rcq.optics.shade import blinn_phong, blinn_phong_ref, gradient_norm, view_vector
from rcq.optics.transfer import LinearTF
from rcq.options import RaycastOptions
from rcq.volume.channels import scatter_channels
from rcq.volume.gradient import gradient, gradient_ref, world_gradient
from rcq.volume.grid import Grid, check_pre_memory
from rcq.volume.lookup import PAD, ChannelLookup

#: (review213) :func:`_store`'s level count 2^M - 1 as an opaque value: one kernel for every ``storage_bits`` M
#: (a sweep of M built one each), the same bits (tests/test_review213.py, M = 1..16). False: a literal (the code
#: before).
OPAQUE_BITS = True

#: (review234) the forward march's read-ahead classifies with the linear TF's control points as kernel literals
#: (:meth:`rcq.optics.transfer.LinearTF.eval`'s ``literal``): the same float32 values in the same operations, the
#: same bits. Opaque, the TF's 5 x 9 selected constants (positions, colours and opacities, slopes) are 45 loop
#: invariants that LLVM keeps in vector registers and, with the loop's other state, spills: the throughput loop
#: reloads them from the stack (404 instructions an iteration, 97 stack references); as literals they are folded
#: into the selects as constant-pool broadcasts (371, 50): the frame 0.85 to 0.94 of the opaque one's time
#: (BENCHMARKS.md, "review234"). Its cost: a kernel per TF, not one per number of points
#: (``tests/march/test_kernel_reuse.py``: a TF edit then compiles the march again), which is why it is off.
#: The user's choice is the option ``kernel_tf`` (``"literal"``: this, for one scene; review247); the switch forces
#: it for every render (benchmarks, tests). False: opaque points unless ``kernel_tf="literal"`` (the code before)
LITERAL_TF = False


def _matrix3(grid: Grid):
    return grid.to_local[:3, :3].tolist()


def check_gradient_range(grid: Grid, opts: RaycastOptions) -> None:
    r"""OptionError where the data's gradient can overflow float32: the central differences
    :math:`(v(u + e_k/N_k) - v(u - e_k/N_k))\,N_k/2` reach the data's span times N_k/2, the world gradient
    the sum of those times the unit-cube matrix; beyond :data:`rcq.volume.grid.F32_HALF_MAX` a component
    is inf and the normal (g / max|g_i|) NaN (values of +-1e38 on a 6^3 grid: NaN pixels)."""
    from rcq.volume.grid import F32_HALF_MAX

    lo, hi = grid.value_range()
    span = hi - lo
    du = span * np.array(grid.resolution, dtype=np.float64) / 2.0
    g = (np.abs(grid.to_local[:3, :3]) * du[:, None]).sum(axis=0)
    bound = max(float(du.max()), float(g.max()) * math.sqrt(3.0))
    if bound > F32_HALF_MAX:
        what = f"shading={opts.shading!r}" if opts.shading != "none" else "a gradient TF (levoy)"
        raise OptionError(
            f"raycast: {what} needs the data's gradient, and values spanning {span:g} over voxels of "
            f"{grid.voxel_length:g} world units give gradients up to about {bound:g}, beyond the "
            f"{F32_HALF_MAX:.4g} float32 holds (the normals would be NaN); rescale the data (and the TF's values)")


def _classify_value(tf, v, g, h):
    """(colour, alpha) of values v with world gradients g (or None)."""
    if getattr(tf, "needs_gradient", False):
        return tf.eval(v, gradient_norm(g) * h)
    return tf.eval(v)


def _shade(opts, color, g, V, x, lights):
    if opts.shading == "phong":
        return blinn_phong(color, g, V, x, lights, opts.phong)
    return color


def post_classifier(grid: Grid, opts: RaycastOptions, lights):
    tex, res, A, h = grid.lookup, grid.resolution, _matrix3(grid), grid.voxel_length
    need_g = opts.needs_gradient
    if need_g:
        check_gradient_range(grid, opts)

    def classify(p, x, V):
        if need_g:
            v, g = gradient(tex, p, res, A, with_value=True)
        else:
            v, g = tex.eval(p)[0], None
        color, alpha = _classify_value(opts.tf, v, g, h)
        return _shade(opts, color, g, V, x, lights), alpha

    if not need_g:
        # the march may look the value up itself (one sample ahead): unshaded, the TF of v is all
        classify.from_value = lambda v: _classify_value(opts.tf, v, None, h)
        if type(opts.tf) is LinearTF and max(abs(x) for x in grid.value_range()) < 1e38:
            # (review177) the same values with less work, for the march's read-ahead: the lookup interpolates
            # finite values below 1e38, so v is finite (no infinity guard in the TF), and the opacity is the
            # TF's clip (rcq.optics.opacity.neg_log1m(alpha, clipped=True) skips its own)
            # (review247) the user's kernel_tf="literal", or this module's switch, compiles the points in
            literal = LITERAL_TF or opts.kernel_tf == "literal"
            classify.from_finite_value = lambda v: opts.tf.eval(v, finite=True, literal=literal)
            classify.alpha_clipped = True
        if hasattr(type(opts.tf), "eval_with_slopes"):  # a linear TF (not one of attached arrays)
            # the replay by cells' explicit adjoint (rcq.march.adjoint.Replay.by_cells): the TF's slopes too
            classify.with_slopes = opts.tf.eval_with_slopes
    return classify


def pre_classifier(rgba_tex, interpolation: str):
    def classify(p, x, V):
        r, g, b, alpha = rgba_tex.eval(p)
        if interpolation == "goss":
            # sum w_i a_i c_i / sum w_i a_i; where every neighbour has a = 0
            # the sample has no opacity and its colour does not matter: 0.
            inv = dr.select(alpha > 0.0, dr.rcp(alpha), 0.0)
            return mi.Color3f(r * inv, g * inv, b * inv), alpha
        return mi.Color3f(r, g, b), alpha

    classify.rgba = rgba_tex  # the classified grid (the TF's explicit adjoint reads it: rcq.march.adjoint_tf)
    return classify


def _voxel_points(grid: Grid, pad: int = 0):
    """Unit-cube and world points of every voxel centre; with ``pad``, of a grid
    padded by ``pad`` voxels on every side, whose padding repeats the border
    voxels (edge clamping, as the lookup reads them)."""
    X, Y, Z = grid.resolution
    PX, PY, PZ = X + 2 * pad, Y + 2 * pad, Z + 2 * pad
    idx = dr.arange(mi.UInt32, PX * PY * PZ)
    coords = []
    for flat, n in ((idx % PX, X), ((idx // PX) % PY, Y), (idx // (PX * PY), Z)):
        v = mi.Float(mi.Int32(flat) - pad)
        coords.append((dr.clip(v, 0.0, n - 1.0) + 0.5) / n)
    u = mi.Point3f(*coords)
    M = mi.Transform4f(grid.to_world.astype(np.float32).tolist())
    return u, M @ u


def _store(color, alpha, bits: int, encoding: str):
    """Round the voxel's colour and opacity to their stored M-bit codes.

    A channel is stored as the code k = round(x (2^M - 1)), k = 0 .. 2^M - 1,
    and read back as k / (2^M - 1) (so 0 and 1 are exact; the smallest
    nonzero value is 1 / (2^M - 1)). With ``sqrt`` encoding the opacity's
    square root is stored and its square used: the smallest nonzero opacity
    becomes 1 / (2^M - 1)^2 (report, section 3.4). Colours above 1 (shading
    by lights brighter than 1, highlights) keep their M fractional bits and
    get the integer bits they need, ceil(log2 of the largest colour), as the
    fixed-point colour buffer's headroom does (``rcq.renderer.colour_bound``):
    clipped at 1 per channel, an orange lit by irradiance 3 turned grey. The
    codes are formed in float64 (x (2^M - 1) exact for a float32 x), so they
    stay exact for colours past 2^(24 - M); so are the opacity's square root
    and the square of its code's value, each channel rounded to float32 once,
    at the end, as :func:`store_ref` has them. (Before, the root and the
    square were taken in float32: a root within half a float32 ulp of a code
    boundary took the code on the other side, e.g. an opacity of 0.01, float32
    0.0099999998, at 8 bits: root code 26, stored (26/255)^2 = 0.01040, where
    its root times 255 is 25.4999997, code 25, (25/255)^2 = 0.00961.)
    """
    F = dr.float64_array_t(mi.Float)
    levels = dr.opaque(F, float(2**bits - 1)) if OPAQUE_BITS else float(2**bits - 1)

    def q(v, top):
        y = dr.clip(F(v), 0.0, top) * levels
        k = dr.floor(y)
        return dr.select(y - k >= 0.5, k + 1.0, k) / levels

    color = mi.Color3f(*(mi.Float(q(color[j], dr.inf)) for j in range(3)))
    alpha = mi.Float(dr.square(q(dr.sqrt(F(alpha)), 1.0)) if encoding == "sqrt" else q(alpha, 1.0))
    return color, alpha


def store_ref(rgb, alpha, bits: int, encoding: str):
    """float64 twin of :func:`_store` (inputs float32-rounded, as the kernel sees them): colours
    unbounded above, opacities at most 1."""
    levels = 2**bits - 1
    q = lambda v, top: np.floor(np.clip(v, 0.0, top) * levels + 0.5) / levels  # noqa: E731
    rgb = q(np.asarray(rgb, dtype=np.float32).astype(np.float64), np.inf)
    a32 = np.asarray(alpha, dtype=np.float32).astype(np.float64)
    alpha = q(np.sqrt(a32), 1.0) ** 2 if encoding == "sqrt" else q(a32, 1.0)
    return rgb, alpha


def classify_voxels(grid: Grid, opts: RaycastOptions, lights, view, pad: int = 0):
    """(Z, Y, X, 4) RGBA of every voxel (opacity-weighted colour for Goss), a tensor.

    With ``pad`` > 0: the flat array of the grid padded by ``pad`` voxels on
    every side (border voxels repeated), for :class:`~rcq.volume.lookup.ChannelLookup`.
    """
    v, g, x = voxel_values(grid, opts, pad)
    color, alpha = _classify_value(opts.tf, v, g, grid.voxel_length)
    V = view_vector(view)
    color = _shade(opts, color, g, V, x, lights)
    if opts.storage_bits:
        color, alpha = _store(color, alpha, opts.storage_bits, opts.alpha_encoding)
    if opts.interpolation == "goss":
        color = color * alpha
    X, Y, Z = (n + 2 * pad for n in grid.resolution)
    flat = dr.zeros(mi.Float, X * Y * Z * 4)
    # one kernel classifies and shades every voxel once for the four channels (review220)
    scatter_channels(flat, (color[0], color[1], color[2], alpha), dr.arange(mi.UInt32, X * Y * Z))
    return flat if pad else mi.TensorXf(flat, shape=(Z, Y, X, 4))


def classify_shade_ref(grid: Grid, opts: RaycastOptions, v, g, V, x, lights):
    """float64: TF (1D, or 2D on the gradient magnitude per voxel length), then shading."""
    if getattr(opts.tf, "needs_gradient", False):
        rgb, alpha = opts.tf.eval_ref(v, np.linalg.norm(g, axis=-1) * grid.voxel_length)
    else:
        rgb, alpha = opts.tf.eval_ref(v)
    if opts.shading == "phong":
        rgb = blinn_phong_ref(rgb, g, V, x, lights, opts.phong)
    return rgb, alpha


def classify_voxels_ref(grid: Grid, opts: RaycastOptions, lights, view) -> np.ndarray:
    """float64 twin of :func:`classify_voxels`."""
    X, Y, Z = grid.resolution
    k, j, i = np.meshgrid(np.arange(Z), np.arange(Y), np.arange(X), indexing="ij")
    u = np.stack([(i + 0.5) / X, (j + 0.5) / Y, (k + 0.5) / Z], axis=-1)
    x = u @ grid.to_world[:3, :3].T + grid.to_world[:3, 3]
    v = grid.stored_data().astype(np.float64)
    g = (gradient_ref(grid.stored_data(), u, grid.to_local[:3, :3], grid.wrap, grid.filter)
         if opts.needs_gradient else None)
    rgb, alpha = classify_shade_ref(grid, opts, v, g, np.asarray(view, dtype=np.float64), x, lights)
    if opts.storage_bits:
        rgb, alpha = store_ref(rgb, alpha, opts.storage_bits, opts.alpha_encoding)
    if opts.interpolation == "goss":
        rgb = rgb * alpha[..., None]
    return np.concatenate([rgb, alpha[..., None]], axis=-1)


def voxel_values(grid: Grid, opts: RaycastOptions, pad: int = 0):
    """``(v, g, x)`` of every voxel as :func:`classify_voxels` reads them (padded by ``pad``): the value
    (the voxel's stored value itself), the world gradient (None where the options need none) and the
    world point."""
    if opts.needs_gradient:
        check_gradient_range(grid, opts)
    u, x = _voxel_points(grid, pad)
    # the voxels' own values (a lookup at the float32 centres can mix in a neighbour: DataLookup.voxels)
    v = grid.lookup.voxels(pad)
    g = None
    if opts.needs_gradient:
        if grid.filter == "trilinear" and grid.wrap == "clamp":
            g = world_gradient(_centre_differences(v, grid.resolution, pad), _matrix3(grid))
        else:
            g = gradient(grid.lookup, u, grid.resolution, _matrix3(grid))
    return v, g, x


def _centre_differences(v, res, pad: int):
    r"""``[dv/du_x, dv/du_y, dv/du_z]`` at every voxel centre (of the grid padded by ``pad``, flat (Z, Y, X)
    order as ``v``, :meth:`DataLookup.voxels`): the trilinear lookup's central differences
    :math:`(v_{i+1} - v_{i-1})\,N/2` at the exact centre, the neighbours clamped into the grid (clamped
    borders), a padding voxel taking its border voxel's. The lookup at the float32 centres :math:`(i + 1/2)/N
    \pm 1/N` can miss the cell's node by an ulp and mix in the next voxel's difference with a weight of about
    1e-7 (review178): where the data are flat (a background of zeros) the normal was that rounding's direction,
    and its derivative 1/|g| up to 6.4e8 (a 12^3 blob, ``order='pre'``, Phong: 116 of its 732 flat voxels had a
    gradient of up to 1e-7, not 0)."""
    X, Y, Z = res
    PX, PY, PZ = X + 2 * pad, Y + 2 * pad, Z + 2 * pad
    idx = dr.arange(mi.UInt32, PX * PY * PZ)
    coords = [idx % PX, (idx // PX) % PY, idx // (PX * PY)]
    # the voxel whose centre each padded voxel is (its coordinate clipped into the grid), in padded coordinates
    own = [dr.minimum(dr.maximum(c, pad), pad + n - 1) for c, n in zip(coords, res, strict=True)]
    strides = (1, PX, PX * PY)
    base = own[0] + own[1] * PX + own[2] * (PX * PY)
    du = []
    for axis, n in enumerate(res):
        c = own[axis]
        plus = dr.select(c < pad + n - 1, base + strides[axis], base)
        minus = dr.select(c > pad, base - strides[axis], base)
        du.append((dr.gather(mi.Float, v, plus) - dr.gather(mi.Float, v, minus)) * (0.5 * n))
    return du


def classified_lookup(grid: Grid, opts: RaycastOptions, lights, view) -> ChannelLookup:
    """The pre-classified grid as a 4-channel lookup, 16 bytes per voxel, padded
    like the data grid (:mod:`rcq.volume.lookup`); refused before classifying where it cannot fit."""
    check_pre_memory(grid.resolution)
    flat = classify_voxels(grid, opts, lights, view, pad=PAD)
    dr.eval(flat)
    return ChannelLookup(flat, grid.resolution, 4, wrap=grid.wrap, filter=grid.filter)


def make_classifier(grid: Grid, opts: RaycastOptions, lights=(), rgba: ChannelLookup | None = None):
    """The classifier for these options (``rgba``: the pre-classified lookup for
    ``order="pre"``), or None in physical mode."""
    if opts.tf is None:
        return None
    if opts.order == "post":
        return post_classifier(grid, opts, lights)
    return pre_classifier(rgba, opts.interpolation)
