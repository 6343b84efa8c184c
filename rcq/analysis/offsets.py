r"""volpath's ray offsets at null interfaces: the bias they put in a comparison, predicted.

Where a ray crosses a null-BSDF surface, Mitsuba 3.9.1's ``volpath``
(``src/integrators/volpath.cpp``: the null BSDF's sample, then
``si.spawn_ray(...)``) continues from the offset point of
``Interaction::offset_p`` (``include/mitsuba/render/interaction.h``):

.. math::

    o' = p + \mathrm{sign}(n\cdot d)\,\epsilon(p)\,n, \qquad
    \epsilon(p) = (1 + \max_i |p_i|)\,\epsilon_{ray}, \qquad
    \epsilon_{ray} = 1500 \cdot 2^{-24} \approx 8.94\times10^{-5}

(``math::RayEpsilon<float>`` in ``include/mitsuba/core/math.h``): the new ray
starts :math:`\delta = \epsilon\,n_{in}` beyond the surface, on the side it goes
to (a medium interaction spawns without offset, its normal being zero; the
offset at an exit falls outside the medium). Entering the medium, volpath
therefore marches the line shifted by :math:`\delta`, from depth
:math:`\epsilon`, to where that line leaves. Against the exact ray from the
entry p to its exit q, with :math:`\Delta\tau = \tau_{volpath} - \tau`:

.. math::

    \Delta\tau \approx s\,\sigma_t(q)\,\epsilon\,\frac{n_q\cdot n_p}{n_q\cdot d}
        + \epsilon \int_p^q s\,\nabla\sigma_t\cdot n_{in}\,dt

(:math:`n_p`, :math:`n_q` the outward normals at entry and exit): the exit
moves by the shift, a loss of :math:`\epsilon/|n_q\cdot d|` where the exit face
is parallel to the entry face and nothing where it is perpendicular, and the
shifted line crosses other voxels. volpath's pixel is then
:math:`L\,(e^{-\Delta\tau}-1)` away from the exact one (absorption only; with
scattering this is the order of magnitude). ``raycast`` has no offsets: its
image does not change when the whole scene is scaled, while
:math:`\epsilon` relative to the scene grows as the scene shrinks (the 1 in
:math:`1+\max|p|` dominates below unit size).

Measured (16², 4 × 1024 spp, a cube of half-size S holding a grid, volpath
at S = 0.01 minus at S = 1, same seeds; ``tests/test_volpath_offsets.py``):
an oblique orthographic view of a heterogeneous grid -6.7e-4 (predicted
-6.5e-4: the lateral term wins), of a constant grid +1.2e-4 (predicted
+1.3e-4), an oblique perspective view +8.5e-5 (+9.6e-5); an axis-aligned
orthographic view of a constant grid +1.5e-3 against the exact
transmittance (every exit parallel to its entry). At S = 1 the predicted
bias of these views is 4e-7 to 1.3e-5; measured at S = 1 on the oblique
perspective view (volpath 16 × 32768 spp, raycast 16 × 8192): -3.5e-5 ±
4.5e-5, no residual resolved. At S = 0.001 the offset (9e-5) is a
twentieth of the cube and volpath saw no medium at all there.

:func:`predicted_offset_bias` traces the pixel centres' rays through the
scene as volpath walks them and sums :math:`\Delta\tau` (computed, not
expanded: :func:`offset_optical_depth`) over each ray's entries into the
medium's shape; ``rcq compare`` warns when the bias it
predicts is larger than the standard error its test resolves.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from rcq.analysis.stats import image_mean_floor
from rcq.volume.grid import Grid, trilinear_ref

#: ``math::RayEpsilon<float>``: ``dr::Epsilon<float> * 1500`` (``include/mitsuba/core/math.h``)
RAY_EPSILON = 2.0**-24 * 1500


def offset_epsilon(p) -> np.ndarray:
    """:math:`\\epsilon(p) = (1 + \\max_i|p_i|)\\,\\epsilon_{ray}` for world points p (N, 3)."""
    return (1.0 + np.abs(np.asarray(p, dtype=np.float64)).max(axis=-1)) * RAY_EPSILON


#: points a vectorised pass over a segment's steps looks up at once (:func:`_tau_segment`): 16 Ki, whose
#: lookup's temporaries (128 KiB each) stay in cache (a million at once took 3 times as long a point)
CHUNK_POINTS = 1 << 14


def _sigma_world(grid: Grid, p: np.ndarray) -> np.ndarray:
    """sigma_t * scale at world points p (..., 3) (0 outside the medium's world-axis-aligned box). A stack
    (S, N, 3) gives each (N, 3) slice bit for bit what it gives alone: ``p @ M.T`` of a stack is one matrix
    product a slice (OpenBLAS's result for a row depends on the rows multiplied with it: rows of a (5, 3)
    product differ in the last bit from the same rows' (2, 3) product), the rest is elementwise."""
    M = np.asarray(grid.to_local, dtype=np.float64)
    corners = np.array([[i, j, k, 1.0] for i in (0, 1) for j in (0, 1) for k in (0, 1)]) @ np.linalg.inv(M).T
    lo, hi = corners[:, :3].min(axis=0), corners[:, :3].max(axis=0)
    inside = (p[..., 0] >= lo[0]) & (p[..., 0] <= hi[0])  # np.all over the last axis of 3: 5 times as long
    for i in (1, 2):
        inside &= (p[..., i] >= lo[i]) & (p[..., i] <= hi[i])
    u = p @ M[:3, :3].T + M[:3, 3]
    return np.where(inside, np.maximum(trilinear_ref(grid.stored_data(), u, grid.wrap), 0.0) * grid.scale, 0.0)


def _tau_segment(grid: Grid, a: np.ndarray, b: np.ndarray, steps: int) -> np.ndarray:
    """Optical depth (float64 midpoint rule, ``steps`` points) of the segments a -> b (N, 3)."""
    tau = np.zeros(a.shape[0])
    length = np.linalg.norm(b - a, axis=1)
    if a.shape[0] == 0:
        return tau
    ab = b - a
    # the steps looked up together, a chunk of them at a time (review110: a Python loop over the 512 steps
    # before, 1.0 s of `rcq compare absorb --quick`, 2 segments of 38 rays: per-call overhead); the same points,
    # lookups and sum order as that loop's (a + (b - a) * ((k + 0.5) / steps), tau += sigma, k = 0, 1, ...),
    # so the same bits: tests/test_review110.py
    chunk = max(1, CHUNK_POINTS // a.shape[0])
    for k0 in range(0, steps, chunk):
        t = (np.arange(k0, min(k0 + chunk, steps), dtype=np.float64) + 0.5) / steps
        for sigma in _sigma_world(grid, a + ab * t[:, None, None]):
            tau += sigma
    return tau * length / steps


def offset_optical_depth(scene, grid: Grid, o, d, max_hits: int = 4096, steps: int = 512) -> np.ndarray:
    r"""volpath's optical depth minus the exact one, :math:`\Delta\tau`, for rays ``o + t d`` (N, 3).

    At each entry p into the medium's shape the ray continues from Mitsuba's
    offset point o' (``si.spawn_ray``: the offset of the module docstring) to
    the exit q' that Mitsuba finds from there; the exact ray runs from p to its
    own exit q on the same face, :math:`q = q' - \delta + \kappa d` with
    :math:`\delta = o' - p` and :math:`\kappa = n_q\cdot\delta / n_q\cdot d` (exact
    for a planar exit face, first order for a curved one). :math:`\Delta\tau` is the
    difference of the two segments' optical depths (float64): it holds the
    layer skipped at the entry, the exit moved by the shift (no net loss where
    the exit face is perpendicular to the entry face, a loss of
    :math:`\epsilon/|n\cdot d|` where it is parallel) and the lateral shift.
    Every shape that holds the medium counts (``grid.shapes``; its first alone before, review67: four spheres
    sharing a medium, one behind the other, were predicted one sphere's bias, -4.9e-5 as for one), through
    every surface along the ray (``max_hits`` a guard; 32 before).
    """
    o = np.asarray(o, dtype=np.float64)
    d = np.asarray(d, dtype=np.float64)
    ray = mi.Ray3f(mi.Point3f(*o.T.astype(np.float32)), mi.Vector3f(*d.T.astype(np.float32)))
    ptrs = [mi.ShapePtr(sh) for sh in (getattr(grid, "shapes", None) or [grid.shape])]
    live = np.ones(o.shape[0], bool)
    dtau = np.zeros(o.shape[0])
    for _ in range(max_hits):
        si = scene.ray_intersect(ray, mi.Bool(live))
        valid = np.array(si.is_valid(), bool) & live
        if not valid.any():
            break
        mine = si.shape == ptrs[0]
        for ptr in ptrs[1:]:
            mine |= si.shape == ptr
        ours = valid & np.array(mine, bool)
        n_p = np.array(si.n, dtype=np.float64).T
        entering = ours & (np.sum(n_p * d, axis=1) < 0.0)
        spawned = si.spawn_ray(ray.d)
        if entering.any():
            p = np.array(si.p, dtype=np.float64).T
            o2 = np.array(spawned.o, dtype=np.float64).T
            si2 = scene.ray_intersect(spawned, mi.Bool(entering))
            ok = entering & np.array(si2.is_valid() & (si2.shape == si.shape), bool)  # its exit from that shape
            q2 = np.array(si2.p, dtype=np.float64).T
            n_q = np.array(si2.n, dtype=np.float64).T
            delta = o2 - p
            with np.errstate(divide="ignore", invalid="ignore"):
                kappa = np.sum(n_q * delta, axis=1) / np.sum(n_q * d, axis=1)
            q = q2 - delta + np.nan_to_num(kappa)[:, None] * d
            idx = np.nonzero(ok)[0]
            if idx.size:
                dtau[idx] += (_tau_segment(grid, o2[idx], q2[idx], steps)
                              - _tau_segment(grid, p[idx], q[idx], steps))
        live = valid
        ray = dr.select(mi.Bool(live), spawned, ray)
        dr.eval(ray)  # one kernel a crossing, the same each time (else each re-traces all before it)
    return dtau


def pixel_rays(scene, sensor: int = 0):
    """One ray per pixel, through its centre: ``(o, d)`` (H*W, 3) in the film's row order, and (H, W)."""
    s = scene.sensors()[sensor]
    W, H = (int(v) for v in s.film().crop_size())
    y, x = np.mgrid[0:H, 0:W]
    pos = mi.Point2f(((x.ravel() + 0.5) / W).astype(np.float32), ((y.ravel() + 0.5) / H).astype(np.float32))
    ray, _ = s.sample_ray(0.0, 0.5, pos, mi.Point2f(0.5, 0.5))
    return np.array(ray.o, dtype=np.float64).T, np.array(ray.d, dtype=np.float64).T, (H, W)


def predicted_offset_bias(scene, grid, image: np.ndarray) -> np.ndarray:
    """volpath minus the exact image (H, W), predicted from the offsets: :math:`L\\,(e^{-\\Delta\\tau}-1)`
    with L the exact (``raycast``) image's channel mean; for albedo > 0 the magnitude is an estimate.
    ``grid``: a Grid, or a list of them (every medium of the scene: their shifts add up)."""
    o, d, (H, W) = pixel_rays(scene)
    grids = grid if isinstance(grid, (list, tuple)) else [grid]  # several media: their shifts add up
    dtau = sum(offset_optical_depth(scene, g, o, d) for g in grids).reshape(H, W)
    L = np.asarray(image, dtype=np.float64)
    if L.ndim == 3:
        L = L[..., :3].mean(axis=-1)
    return L * np.expm1(-dtau)


def offset_check(scene, grid, rc: np.ndarray, vp: np.ndarray, floor: float = 0.0) -> dict:
    """The offsets' predicted bias against the resolution of ``rcq compare``'s test.

    ``rc``, ``vp``: the batch stacks (B, H, W, C) of the agreement test. The
    test resolves a per-pixel shift of about one standard error
    :math:`\\sqrt{s_{rc}^2/B_{rc} + s_{vp}^2/B_{vp} + floor^2}` (its t statistic) and
    an image-mean shift of about one standard error of the image mean (with the test's floor of one sample's
    step in it, :func:`rcq.analysis.stats.image_mean_floor`); ``warn``
    is set where the predicted bias reaches either, so that a failure (or a
    pass) there may be volpath's offsets rather than raycast.
    """
    a = np.asarray(rc, dtype=np.float64)
    b = np.asarray(vp, dtype=np.float64)
    if a.ndim == 4:
        a, b = a.mean(axis=-1), b.mean(axis=-1)
    pred = predicted_offset_bias(scene, grid, a.mean(axis=0))
    se_pixel = np.sqrt(a.var(axis=0, ddof=1) / a.shape[0] + b.var(axis=0, ddof=1) / b.shape[0] + floor**2)
    ma, mb = a.reshape(a.shape[0], -1).mean(axis=1), b.reshape(b.shape[0], -1).mean(axis=1)
    # the image mean's floor, as the test's (:func:`rcq.analysis.stats.image_mean_floor`, over the pixels it
    # tests: all but those both sides render the same in every batch). Without it a nearly transparent medium
    # (volpath's batches without a collision: no spread) left the raycast's pixel jitter alone: a 1 cm cube at
    # sigma_t x 1e-6 (tests/test_volpath_offsets.py's oblique view) warned at 1.14 standard errors (se_mean
    # 1.8e-9) of a bias of 2.1e-9, which the test, whose floor there is 1.0e-5, cannot see; and where both
    # sides had no spread at all (se_mean 0) z_mean was 0, so no bias could warn (review73)
    equal = (np.ptp(a, axis=0) == 0) & (np.ptp(b, axis=0) == 0) & (np.abs(a.mean(axis=0) - b.mean(axis=0)) <= 1e-6)
    f_mean = image_mean_floor(floor, ~equal)
    se_mean = float(np.sqrt(ma.var(ddof=1) / ma.size + mb.var(ddof=1) / mb.size + f_mean**2))
    with np.errstate(divide="ignore", invalid="ignore"):
        z_pixel = np.where(se_pixel > 0, np.abs(pred) / se_pixel, 0.0)
    z_mean = abs(float(pred.mean())) / se_mean if se_mean > 0 else 0.0
    return {"predicted_mean": float(pred.mean()), "predicted_max_abs": float(np.abs(pred).max()),
            "se_mean": se_mean, "z_mean": z_mean, "z_pixel_max": float(z_pixel.max(initial=0.0)),
            "warn": bool(z_mean >= 1.0 or z_pixel.max(initial=0.0) >= 1.0)}


def describe(check: dict) -> str:
    """One line for ``rcq compare``'s report."""
    text = (f"volpath's ray offsets at null interfaces (epsilon = (1 + max|p|) * 8.94e-5, rcq.analysis.offsets): "
            f"predicted image-mean bias {check['predicted_mean']:+.2e} ({check['z_mean']:.2f} standard errors of "
            f"the test; at most {check['z_pixel_max']:.2f} in a pixel)")
    if check["warn"]:
        text = ("WARNING: " + text + ": the scene is small enough for volpath's offsets to show at this spp; "
                "a disagreement may be volpath's (scale the scene up, e.g. to unit size)")
    return text
