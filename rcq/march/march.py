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

Fixed-point compositing codes the segment's opacity to N bits, so it is
handed the opacity itself, :math:`\alpha' = 1 - (1-\alpha)^r`: r = 1/f on a
whole segment (exactly 1 at f = 1, where :math:`\alpha' = \alpha` is coded
as it is), r = :math:`\ell/h` on a first (jittered) or last segment, r = 1
without opacity correction; pre-integrated entries hold whole segments, r =
:math:`\ell/\Delta t`. The correction is computed in float64
(:func:`~rcq.optics.opacity.segment_opacity_f64`; the code it can move is
derived in :mod:`rcq.optics.composite.fixed`).

Only the work the options call for is traced: no colour in physical mode,
no termination test when termination is off, no background lookup without
an environment emitter.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from rcq.march.scatter import make_source
from rcq.march.skip import occupied_interval, skipper_for
from rcq.optics import composite
from rcq.optics.opacity import neg_log1m, segment_opacity_f64
from rcq.options import RaycastOptions
from rcq.volume.classify import make_classifier
from rcq.volume.grid import Grid
from rcq.volume.preintegrate import table_for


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


def _segment_alpha(opts: RaycastOptions, dt, h: float, offset, n, jittered: bool, preintegrated: bool,
                   corrected: bool):
    """``sample_alpha(alpha, j, length)``: segment j's opacity for fixed point (see the module docstring).

    A whole segment is neither the last nor a first one shortened by jitter.
    """
    F64 = dr.float64_array_t(mi.Float)
    if preintegrated:
        r_whole, inv_length = F64(1.0), 1.0 / F64(dt)
    elif corrected:
        r_whole, inv_length = dr.opaque(F64, 1.0 / opts.samples_per_voxel), dr.opaque(F64, 1.0 / h)
    else:
        return lambda alpha, j, length: alpha  # every sample weighs one voxel length: r = 1

    def sample_alpha(alpha, j, length):
        if alpha is None:  # physical mode: only tau
            return None
        whole = j + 1.0 < n
        if jittered:
            whole &= (j > 0.0) | (offset == 0.0)
        r = dr.select(whole, r_whole, F64(length) * inv_length)
        # A branch, not a select: where every lane of a packet has r == 1 (f = 1,
        # whole segments) the float64 log and exp are not evaluated.
        return dr.if_stmt((alpha, r), r != 1.0, lambda a, r: segment_opacity_f64(a, r),
                          lambda a, r: F64(a))

    return sample_alpha


@dr.syntax
def march(grid: Grid, opts: RaycastOptions, o, d, maxt, active, lights=(), view=(0.0, 0.0, 1.0),
          background=None, scatter=None, jitter=None):
    """Composite along rays ``o + t d``; returns ``(C or None, T or None, steps)``.

    Front to back, ``C`` is the composited emission (None in physical mode)
    and ``T`` the transmittance; back to front, ``C`` starts from
    ``background`` (``mi.Color3f``) and includes it, and ``T`` is None.
    ``scatter`` = ``(albedo, g)`` adds single scattering of ``lights`` in
    physical mode (:mod:`rcq.march.scatter`).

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
    comp = composite.make(opts.compositing, opts.accumulation_bits, opts.rounding, opts.termination,
                            with_color)
    reverse = comp.reverse
    acc = comp.init(dr.width(t0), background)
    # Fixed point codes each segment's opacity: the exponent r of its
    # correction, on whole segments and on the others (see the docstring).
    sample_alpha = _segment_alpha(opts, dt, h, offset, n, jitter is not None, lookup is not None,
                                  classify is not None and corrected) if comp.uses_alpha else None
    stop = comp.alive(acc) is not None

    skipper = None
    if opts.empty_space_skipping:
        skipper = skipper_for(grid, opts, lights, view, grid.skip_cache, table)
        if skipper.fraction == 0.0:
            skipper = None  # nothing to skip: keep the kernel free of the lookups

    # Segments to visit, j_lo <= j < j_hi (all of them without skipping),
    # less a gap: the visit order i (j = i front to back, n - 1 - i back to
    # front) jumps from gap_from to gap_to.
    j_lo, j_hi = mi.Float(0.0), n
    gap_from = gap_to = None
    if skipper is not None:
        # Before the loop, a walk over the blocks (no samples) finds where
        # each ray's first non-empty block begins, where its last one ends
        # and its longest gap of empty blocks between: leading and trailing
        # empty space, the gap, and rays that meet nothing cost no samples.
        # Segment j spans [t0 - offset + j dt, + dt]; those wholly outside
        # [t_first, t_last] or inside the gap lie in empty blocks. x: a time
        # in units of segments; rounding may misplace it by ~1e-7 x, and the
        # margin moves every bound by more than that towards visiting more.
        t_first, t_last, g_start, g_end = occupied_interval(skipper, a, b, t0, t1, active)

        def x_of(t):
            x = (t - t0 + offset) * inv_dt
            return x, dr.fma(dr.abs(x), 1e-6, 0.01)

        x, m = x_of(t_first)
        found = t_first < dr.inf
        j_lo = dr.select(found, dr.maximum(dr.floor(x - 1.0 - m), 0.0), n)
        x, m = x_of(t_last)
        j_hi = dr.select(found, dr.minimum(dr.floor(x + m) + 1.0, n), 0.0)
        active &= j_lo < j_hi
        if not preintegrated:  # pre-integrated segments carry their end value: no jumps
            x, m = x_of(g_start)
            k_from = dr.ceil(x + m)  # the first segment that starts in the gap
            x, m = x_of(g_end)
            k_to = dr.floor(x - m)  # segments below it end in the gap
            valid = (g_start < dr.inf) & (k_to > k_from)
            gap_from = dr.select(valid, (n - k_to) if reverse else k_from, -1.0)
            gap_to = dr.select(valid, (n - k_from) if reverse else k_to, -1.0)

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
        alpha = None  # physical mode has only tau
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
        acc = comp.step(acc, tau, color, alpha=sample_alpha(alpha, j, length) if comp.uses_alpha else None)
        taken += 1.0
        i += 1.0
        if gap_from is not None:
            i = dr.select(i == gap_from, gap_to, i)
        active &= i < i_end
        if stop:
            active &= comp.alive(acc)
    C, T = comp.finish(acc)
    return C, T, taken
