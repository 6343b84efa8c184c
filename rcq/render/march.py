r"""One recorded loop per ray: step, resample, classify, composite.

The ray :math:`x(t) = o + t\,d` (world units, :math:`|d| = 1`) is clipped
to the grid's box in the unit-cube frame of the ``gridvolume``. The interval
:math:`[t_0, t_1]` is cut into :math:`n = \lceil (t_1-t_0)/\Delta t\rceil`
segments of length :math:`\Delta t = h/f` (the last one shorter), and each
segment is sampled at its midpoint. A segment of length :math:`\ell` has the
optical depth

* physical mode: :math:`\tau = \sigma_t(x)\,s\,\ell` (``scale`` s);
* TF mode: :math:`\tau = -\ln(1-\alpha(v))\,\ell/h`, i.e. the opacity
  :math:`\alpha` of one voxel length h corrected for the step.

Only the work the options call for is traced: no colour in physical mode,
no termination test when termination is off, no background lookup without
an environment emitter.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from ..optics import compositors
from ..optics.opacity import neg_log1m
from .classify import make_classifier
from .options import RaycastOptions
from .preintegrate import table_for
from .scatter import make_source
from .skip import occupied_interval, skipper_for
from .volume import Grid


def unit_box_interval(a, b):
    """Slab test of the ray ``a + t b`` against the unit cube [0, 1]^3.

    Returns ``(hit, t_near, t_far)``. An axis with ``b_i == 0`` admits every
    t when ``0 <= a_i <= 1`` and none otherwise (Mitsuba 3.9.1's
    ``BoundingBox3f.ray_intersect`` reports hits there for the y and z axes).
    """
    t_near = mi.Float(-dr.inf)
    t_far = mi.Float(dr.inf)
    for i in range(3):
        ai, bi = a[i], b[i]
        flat = bi == 0.0
        inv = dr.rcp(dr.select(flat, 1.0, bi))
        t_a, t_b = -ai * inv, (1.0 - ai) * inv
        inside = (ai >= 0.0) & (ai <= 1.0)
        lo = dr.select(flat, dr.select(inside, -dr.inf, dr.inf), dr.minimum(t_a, t_b))
        hi = dr.select(flat, dr.select(inside, dr.inf, -dr.inf), dr.maximum(t_a, t_b))
        t_near = dr.maximum(t_near, lo)
        t_far = dr.minimum(t_far, hi)
    return t_near <= t_far, t_near, t_far


def _local_ray(grid: Grid, o, d):
    """Ray origin and direction in the unit-cube frame, and its box interval."""
    M = mi.Transform4f(grid.to_local.astype(np.float32).tolist())
    a = M @ mi.Point3f(o)
    b = M @ mi.Vector3f(d)
    hit, t_near, t_far = unit_box_interval(a, b)
    return a, b, hit, t_near, t_far


@dr.syntax
def march(grid: Grid, opts: RaycastOptions, o, d, maxt, active, lights=(), view=(0.0, 0.0, 1.0),
          background=None, scatter=None, jitter=None):
    """Composite along rays ``o + t d``; returns ``(C or None, T or None, steps)``.

    Front to back, ``C`` is the composited emission (None in physical mode)
    and ``T`` the transmittance; back to front, ``C`` starts from
    ``background`` (``mi.Color3f``) and includes it, and ``T`` is None.
    ``scatter`` = ``(albedo, g)`` adds single scattering of ``lights`` in
    physical mode (:mod:`rcq.render.scatter`).

    ``lights`` (:class:`~rcq.optics.shade.Light`) shade the samples when
    ``opts.shading`` asks for it; ``view`` is the direction towards the
    camera used when shading voxels for ``order="pre"``.

    ``steps`` (``mi.Float``) is the number of samples each ray took.

    ``jitter`` (``mi.Float`` in (0, 1], per ray) shortens the first segment
    to ``jitter * dt``, shifting every later sample by the same amount: the
    fixed sample pattern that draws wood-grain rings becomes noise that
    several samples per pixel average out. None: the first segment is whole.
    """
    a, b, hit, t_near, t_far = _local_ray(grid, o, d)
    t0 = dr.maximum(t_near, 0.0)
    t1 = dr.minimum(t_far, maxt)
    active = mi.Bool(active) & hit & (t1 > t0)

    h = grid.voxel_length
    dt = dr.opaque(mi.Float, h / opts.samples_per_voxel)
    inv_dt = dr.opaque(mi.Float, opts.samples_per_voxel / h)
    # Without opacity correction every sample weighs as a whole voxel length.
    corrected = opts.opacity_correction
    inv_h = dr.opaque(mi.Float, 1.0 / h)
    sigma_scale = dr.opaque(mi.Float, grid.scale)
    offset = mi.Float(0.0) if jitter is None else (1.0 - mi.Float(jitter)) * dt
    n = dr.select(active, dr.ceil((t1 - t0 + offset) / dt), 0.0)
    preintegrated = opts.order == "preintegrated"

    tex = grid.texture
    # Only plain callables and Dr.Jit values may be read inside the loop:
    # dataclasses there would become (checked) loop state.
    classify = None if preintegrated else make_classifier(grid, opts, lights, view, V=-mi.Vector3f(d))
    lookup = table = None
    if preintegrated:
        table = table_for(grid, opts.tf, opts.samples_per_voxel, opts.preintegration_table, grid.classified)
        lookup = table.lookup
    source = None
    if classify is None and scatter is not None:
        f_shadow = min(opts.shadow_samples_per_voxel, opts.samples_per_voxel)
        source = make_source(grid, lights, scatter[0], scatter[1], dr.opaque(mi.Float, h / f_shadow), d)
    with_color = classify is not None or source is not None or lookup is not None
    comp = compositors.make(opts.compositing, opts.accumulation_bits, opts.rounding, opts.termination,
                            with_color)
    reverse = comp.reverse
    acc = comp.init(dr.width(t0), background)
    stop = comp.alive(acc) is not None

    skipper = None
    if opts.empty_space_skipping:
        skipper = skipper_for(grid, opts, lights, view, grid.skip_cache, table)
        if skipper.fraction == 0.0:
            skipper = None  # nothing to skip: keep the kernel free of the lookups

    skip_step = None
    # Segments to visit, j_lo <= j < j_hi (all of them without skipping).
    j_lo, j_hi = mi.Float(0.0), n
    if skipper is not None:
        # Pre-integrated segments carry their end value: no jumps in the loop.
        skip_step = None if preintegrated else skipper.for_ray(a, b, leaving=not reverse)
        # Before the loop, a walk over the blocks (no samples) finds where
        # each ray's first non-empty block begins and its last one ends:
        # leading and trailing empty space, and rays that meet none, cost no
        # samples. Segment j spans [t0 - offset + j dt, + dt]; those that end
        # before t_first or start after t_last lie in empty blocks, with the
        # same rounding margin as the jumps below.
        t_first, t_last = occupied_interval(skipper, a, b, t0, t1, active)
        x_first = (t_first - t0 + offset) * inv_dt
        x_last = (t_last - t0 + offset) * inv_dt
        j_lo = dr.select(t_first < dr.inf, dr.maximum(dr.floor(x_first - 1.0 - dr.fma(dr.abs(x_first), 1e-6, 0.01)),
                                                      0.0), n)
        j_hi = dr.select(t_first < dr.inf, dr.minimum(dr.floor(x_last + dr.fma(dr.abs(x_last), 1e-6, 0.01)) + 1.0,
                                                      n), 0.0)
        active &= j_lo < j_hi

    # Pre-integration reads the data at segment ends; the end shared with the
    # previous segment is carried (the front end front to back, the back end
    # back to front).
    # The first segment visited is j_lo front to back (its front end) or
    # j_hi - 1 back to front (its back end).
    v_carried = mi.Float(0.0)
    if preintegrated:
        if reverse:
            t_start = dr.select(j_hi >= n, t1, dr.minimum(dr.fma(j_hi, dt, t0) - offset, t1))
        else:
            t_start = dr.maximum(dr.fma(j_lo, dt, t0) - offset, t0)
        v_carried = tex.eval(a + b * t_start)[0]

    # i counts the visit order: j = i front to back, j = n - 1 - i back to front.
    i = (n - j_hi) if reverse else mi.Float(j_lo)
    i_end = (n - j_lo) if reverse else j_hi
    taken = mi.Float(0.0)
    while active:
        j = n - 1.0 - i if reverse else i  # segment index: back to front walks them in reverse
        s = dr.maximum(dr.fma(j, dt, t0) - offset, t0)
        e = dr.select(j + 1.0 >= n, t1, dr.minimum(dr.fma(j + 1.0, dt, t0) - offset, t1))
        length = e - s
        p = a + b * (0.5 * (s + e))
        if lookup is not None:
            v_new = tex.eval(a + b * (s if reverse else e))[0]
            v_front = v_new if reverse else v_carried
            v_back = v_carried if reverse else v_new
            v_carried = v_new
            color, alpha = lookup(v_front, v_back)
            # A segment shorter than the step (first with jitter, last) takes
            # the entry of its end values with its optical depth scaled by
            # its length: exact for a constant value.
            tau = neg_log1m(alpha) * (length / dt)
        elif classify is not None:
            color, alpha = classify(p, dr.fma(mi.Vector3f(d), 0.5 * (s + e), mi.Point3f(o)))
            tau = neg_log1m(alpha) * ((length * inv_h) if corrected else 1.0)
        else:
            tau = dr.maximum(tex.eval(p)[0], 0.0) * sigma_scale * (length if corrected else h)
            color = None
            if source is not None:
                color = source(dr.fma(mi.Vector3f(d), 0.5 * (s + e), mi.Point3f(o)))
        acc = comp.step(acc, tau, color)
        taken += 1.0
        if skip_step is not None:
            # In an empty block: go on at the first segment whose sample lies
            # beyond the block (every sample before it adds exactly nothing).
            # x: the block's exit in units of segments, from the first
            # segment's start. Rounding may misplace it by ~1e-7 x; it is
            # moved back (forwards: towards the current sample) by more than
            # that, so no segment past the exit is ever jumped over. At worst
            # one more sample lands in the empty block and jumps again.
            empty, t_cross = skip_step(p)
            x = (t_cross - t0 + offset) * inv_dt
            margin = dr.fma(dr.abs(x), 1e-6, 0.01)
            if reverse:
                j_next = dr.minimum(dr.floor(x - 0.5 + margin), j - 1.0)
                i_next = n - 1.0 - j_next
            else:
                i_next = dr.maximum(dr.ceil(x - 0.5 - margin), j + 1.0)
            i = dr.select(empty & dr.isfinite(t_cross), dr.maximum(i_next, i + 1.0), i + 1.0)
        else:
            i += 1.0
        active &= i < i_end
        if stop:
            active &= comp.alive(acc)
    C, T = comp.finish(acc)
    return C, T, taken
