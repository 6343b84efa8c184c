r"""(review272) Opaque surfaces seen by the camera rays: a floor, a wall, a mesh behind or inside the medium.

Mitsuba's ``volpath`` (``src/integrators/volpath.cpp``, 3.9.1) tells a surface from a medium's boundary by the
BSDF met: at every surface interaction it samples ``bsdf->sample``; a ``null`` BSDF's sample is its null lobe
(``has_flag(bs.sampled_type, BSDFFlags::Null)``: the ray goes on straight, no depth is counted), every other
BSDF ends the path segment there (reflected or refracted). A medium's boundary has a null BSDF (rcq refuses
any other, :func:`rcq.volume.grid._check_null_bsdfs`), so the camera ray's **first surface whose BSDF has no
null lobe** (``mi.BSDFFlags.Null`` not set: ``diffuse``, Mitsuba's default for a shape without ``<bsdf>``, an
area light's rectangle, ``conductor``, ``plastic``, ...; a transmitting one, a ``dielectric``, is left undrawn:
its camera ray would go on refracted) ends the medium's march there (:func:`camera_surfaces`,
:func:`first_surface`): the extent's pieces are clipped at that distance in every mode (the march reads its
pieces alone), and the environment is not seen behind it.

A BSDF with a null lobe beside others (``mask``, a ``thindielectric`` of eta != 1) passes part of the camera
ray: it is not drawn (the warning of :func:`rcq.volume.grid.warn_undrawn_shapes` names it).

**Its radiance** (:func:`surface_radiance`) is what Mitsuba's ``direct`` integrator estimates at that point
(``src/integrators/direct.cpp``): the area emitter's own radiance where the surface emits (hidden with
``hide_emitters``, as volpath hides what the camera sees directly), plus one emitter sample
(``scene.sample_emitter_direction`` without Mitsuba's visibility test, ``bsdf.eval``) and one BSDF sample
(``bsdf.sample``, the emitter it meets: an area light or the environment), weighed by the power heuristic as
``direct`` weighs them. Each shadow ray is stopped by the opaque surfaces (:func:`rcq.march.scatter.shadow_visibility`)
and, in physical mode, attenuated by the media: the single-scattering shadow march of the grid's box where the
medium is its grid's box and alone; elsewhere (review283: a sphere, a mesh, a concave one, several volumes) the
medium where the camera ray meets the surface (:func:`rcq.march.extent.medium_at`, volpath's current medium there)
starts a walk of the shadow ray through every volume (:func:`rcq.march.scatter.media_shadow_transmittance`'s
``start``): it may start outside every medium or inside one, enter, leave and enter again. The
camera ray's transmittance to the surface multiplies it (the compositing's ``T`` times the "environment" term,
which is the surface's radiance where the ray meets one). One sample per camera sample: noisy at low spp, as
``direct``'s is.

In TF mode the surface is lit as a VTK or Slicer scene's opaque geometry is: by the scene's emitters, its
shadow rays stopped by the opaque surfaces but not by the volume (a TF's opacity is no physical extinction:
the volume shows over the surface by the camera ray's compositing alone).
"""

from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import mitsuba as mi

#: (review272) camera rays stop at the scene's first opaque surface and draw its direct light (this module);
#: False: surfaces are not drawn and do not block the volume, the environment seen through them (the code before)
DRAW_SURFACES = True
#: (review296) with ``hide_emitters`` the camera rays pass every area emitter's shape and meet what lies behind it,
#: as volpath's first segment does (``volpath.cpp``: at ``depth == 0`` with ``m_hide_emitters`` a surface interaction
#: whose shape has an emitter is replaced by ``skip_area_emitters``' next one; shadow rays still stop at the lamp:
#: ``sample_emitter``'s walk multiplies ``eval_null_transmission``, 0 for its non-null BSDF); False: the camera rays
#: stop at the lamp and only its own radiance is left out (the code before: alpha 1 where nothing is behind it).
#: A lamp inside a medium is not passed in physical mode: :data:`LAMPS_IN_MEDIA_STOP`.
SKIP_HIDDEN_EMITTERS = True
#: (review303) with ``hide_emitters`` in physical mode a camera ray that meets an area emitter's shape *inside a
#: medium* stops there: the lamp is drawn as the opaque surface it is (its BSDF, lit by the other emitters; without
#: ``<bsdf>`` Mitsuba gives an emitter's shape a black diffuse one; its own radiance left out), the medium's march
#: ends at it; only a lamp met outside every medium is passed (:data:`SKIP_HIDDEN_EMITTERS`). Mitsuba 3.9.1's
#: ``src/integrators/volpath.cpp``: the skip (lines 306-323) runs in the surface branch for the lanes of ``intersect
#: = active_surface && needs_intersection`` (line 301) alone, and its mask requires ``intersect`` (line 313). A ray
#: inside a medium finds its surface in the medium branch (lines 222-225: ``needs_intersection &= !active_medium``),
#: and where it reaches that surface (``escaped_medium``, line 234) it joins ``active_surface`` (line 300) with
#: ``needs_intersection`` false: the lamp is not skipped. Its emission is still hidden (lines 329-330: ``!((depth ==
#: 0u) && m_hide_emitters)``), then ``active_surface &= si.is_valid()`` (line 344) samples its light and its BSDF as
#: any surface's (lines 346-375), the diffuse lobe counting a depth (line 378) and setting ``valid_ray`` (line 384,
#: an rgba film's A of 1). A lamp met outside every medium is skipped with every area emitter behind it up to the
#: next other surface (``skip_area_emitters``, ``src/render/integrator.cpp``:96-123: a walk of ``spawn_ray``s, no
#: depth counted, the current medium kept: a lamp's own interior is never entered), then the next surface is met as
#: usual (a medium's null boundary enters it). ``prbvolpath`` (``src/python/python/ad/integrators/prbvolpath.py``)
#: has the same masks (``needs_intersection &= ~active_medium``, line 166; ``intersect``, line 213, in
#: ``skip_emitters``, line 225). Measured (volpath 1024 spp, a lamp at a fog ball's centre, nothing behind it, the
#: centre 4 x 4 pixels): alpha 1.0, RGB 0.0869; raycast (64 spp) passing it 0.841 and 0.0933, stopping 1.0 and
#: 0.0848. A lamp that is its medium's boundary (a ``sphere`` with an ``area`` emitter, a null BSDF and an
#: ``interior``): volpath's skip passes it whole, the medium never entered (its centre pixels 0 with alpha 0 at 256
#: spp, against 3.005 and 0.659 with the emitters shown); raycast refuses such a shape (:mod:`rcq.volume.grid`: its
#: light). False: every lamp is passed, inside a medium too (review296's code). TF modes pass every lamp (no medium:
#: a TF's volume is no extinction volpath walks; the lamp hidden shows the volume behind it, as a hidden actor in
#: VTK).
LAMPS_IN_MEDIA_STOP = True
#: (review303) only the camera rays that meet a lamp before their first other opaque surface (a search of the lamps
#: alone) walk the scene for it (:func:`first_surface`); False: every ray walks (the same surfaces and bits: a ray
#: that meets no lamp before its surface stops where the search stopped it either way)
LAMP_RAYS_ONLY = True


@dataclass(frozen=True)
class Surfaces:
    """The scene's opaque surfaces the camera rays stop at. ``scene``: the whole scene; ``alone``: a scene of
    those surfaces alone (:func:`rcq.march.scatter._occluder_scene`), or None (the walk through ``scene``);
    ``names``: their labels. ``skip_emitters`` (review296, :data:`SKIP_HIDDEN_EMITTERS`): the camera rays pass the
    area emitters' shapes (``hide_emitters``); ``seen``: then the scene of the other surfaces alone that the camera
    rays search where ``alone`` is not None (None: every surface emits, the camera rays meet none). Shadow rays
    read ``alone`` or ``scene``, the lamps among them. ``lamps_in_media`` (review303, :data:`LAMPS_IN_MEDIA_STOP`):
    a lamp's bounding box meets a medium's shape's, so that a camera ray may meet it inside the medium; ``lamps``:
    then a scene of the lamps alone (where ``alone`` is not None), whose search picks the rays that walk."""

    scene: object
    names: tuple
    alone: object = None
    skip_emitters: bool = False
    seen: object = None
    lamps_in_media: bool = False
    lamps: object = None


def opaque(bsdf) -> bool:
    """Whether a shape with ``bsdf`` is a surface that ends volpath's ray and rcq draws: no null lobe (no BSDF:
    Mitsuba's default diffuse) and no transmitting one (a ``dielectric``, even index-matched, shows what lies
    behind it, which ``direct``'s estimate does not: left undrawn and warned of, as before)."""
    return bsdf is None or not int(bsdf.flags()) & int(mi.BSDFFlags.Null | mi.BSDFFlags.Transmission)


def camera_surfaces(scene, hide_emitters: bool = False) -> Surfaces | None:
    """The scene's opaque surfaces (:func:`opaque`), or None where there are none or :data:`DRAW_SURFACES` is
    off (then the camera rays' march is the one before: the same kernel). ``hide_emitters`` (review296): the camera
    rays pass the area emitters' shapes (:data:`SKIP_HIDDEN_EMITTERS`); a scene without one is as before."""
    from rcq.march.scatter import _occluder_scene

    if not DRAW_SURFACES or scene is None:
        return None
    # (an ``instance`` is left undrawn and warned of, as before: Mitsuba gives it a default diffuse BSDF of its own,
    # and its shapes' BSDFs, a mask among them, are met only through it)
    shapes = [sh for sh in scene.shapes() if sh.class_name() != "Instance" and opaque(sh.bsdf())]
    if not shapes:
        return None
    names = tuple(f"{sh.id()!r} ({sh.class_name()})" if sh.id() else sh.class_name() for sh in shapes)
    alone = _occluder_scene(shapes)
    lamps = [sh.emitter() is not None for sh in shapes]
    if not (hide_emitters and SKIP_HIDDEN_EMITTERS and any(lamps)):
        return Surfaces(scene, names, alone)
    unlit = [sh for sh, lamp in zip(shapes, lamps, strict=True) if not lamp]
    seen = _occluder_scene(unlit, slot="camera") if alone is not None and unlit else None
    boxes = [sh.bbox() for sh in scene.shapes() if sh.interior_medium() is not None]
    near = any(_overlap(sh.bbox(), b) for sh, lamp in zip(shapes, lamps, strict=True) if lamp for b in boxes)
    lit = [sh for sh, lamp in zip(shapes, lamps, strict=True) if lamp]
    only = _occluder_scene(lit, slot="lamps") if alone is not None and near else None
    return Surfaces(scene, names, alone, skip_emitters=True, seen=seen, lamps_in_media=near, lamps=only)


def _overlap(a, b) -> bool:
    """Whether two ``ScalarBoundingBox3f`` meet (their faces touching counts)."""
    return all(a.min[i] <= b.max[i] and b.min[i] <= a.max[i] for i in range(3))


def first_surface(surf: Surfaces, ray, active, media=None):
    """``(si, hit)``: the camera rays' interaction with their first opaque surface (Mitsuba's full
    ``SurfaceInteraction3f``, its ``t`` from the ray's origin) and where there is one. As in volpath the ray's
    ``maxt`` (a sensor's ``far_clip``) ends its first segment only: a surface beyond it counts where another
    surface (a medium's boundary, a null shape) comes before it. ``media`` (review303, physical mode):
    ``(table, start)``, the medium-transition table (:func:`rcq.march.extent.transition_table`) and the index of the
    camera's medium (-1: none): where lamps are passed (``skip_emitters``), one met inside a medium stops the ray
    (:data:`LAMPS_IN_MEDIA_STOP`, :func:`_walk_lamps`); None: every lamp is passed (review296)."""
    active = mi.Bool(active)
    si, hit = _first_surface(surf, ray, active)
    if (media is not None and surf.skip_emitters and LAMPS_IN_MEDIA_STOP
            and (surf.lamps_in_media or int(media[1]) >= 0)):
        walks = active
        if surf.lamps is not None and LAMP_RAYS_ONLY:  # (only the rays that meet a lamp before their surface walk)
            pi = surf.lamps.ray_intersect_preliminary(mi.Ray3f(ray.o, ray.d), True, active)
            walks = active & pi.is_valid() & (~hit | (pi.t < si.t))
        si_l, hit_l = _walk_lamps(surf.scene, media[0], ray, walks, media[1])
        lamp = hit_l & (si_l.shape.emitter() != None)  # noqa: E711 (a pointer array's test)
        # (the walk stops at a lamp only where no other opaque surface comes before it: the search's own surface,
        # met beyond the lamp or not at all, gives way to it; elsewhere the search's interaction as before)
        si[lamp] = si_l
        hit = hit | lamp
    return si, hit


def _first_surface(surf: Surfaces, ray, active):
    """:func:`first_surface` with every lamp passed where ``skip_emitters`` (review296's search)."""
    if surf.alone is not None:
        far = mi.Float(ray.maxt)
        own = surf.seen if surf.skip_emitters and surf.seen is not None else surf.alone
        si = own.ray_intersect(mi.Ray3f(ray.o, ray.d), active)
        hit = active & si.is_valid()
        if surf.skip_emitters and surf.seen is None:  # (review296) every surface emits, all passed: none met
            hit &= False
        beyond = hit & (si.t >= far)  # (past a far_clip: seen where any surface comes before the clip)
        probe = surf.scene.ray_intersect(mi.Ray3f(ray.o, ray.d, far), beyond)
        hit &= ~beyond | probe.is_valid()
        return _with_wavelengths(si, ray), hit
    return _walk_first(surf.scene, ray, active, surf.skip_emitters)


#: (review307) the camera ray's surface interaction carries the ray's wavelengths (a spectral variant's
#: ``ray.wavelengths``), so that the surface's BSDF, its emitter and the emitters its shadow rays meet are evaluated
#: there, as the environment seen directly already is; False: the rays rebuilt without them (the code before: in
#: ``llvm_ad_spectral`` every opaque surface drawn black, review299's floor pixel 0/0/0 for volpath's
#: 0.870/0.195/0.099). RGB and mono variants hold no wavelengths: their kernels are the same either way
SURFACE_WAVELENGTHS = True


def _with_wavelengths(si, ray):
    """``si`` with ``ray``'s wavelengths (:data:`SURFACE_WAVELENGTHS`; spectral variants alone)."""
    if SURFACE_WAVELENGTHS and mi.is_spectral:
        si.wavelengths = ray.wavelengths
    return si


@dr.syntax
def _walk_first(scene, ray, active, skip_emitters=False):
    """:func:`first_surface` by volpath's walk through the whole scene (an ``instance`` among the surfaces): each
    null surface met spawns the next ray (Mitsuba's ``spawn_ray``), the first with the camera ray's ``maxt``;
    ``skip_emitters`` (review296): an area emitter's shape is walked through as a null one is."""
    walked = mi.Float(0.0)
    r = mi.Ray3f(ray.o, ray.d, ray.maxt)
    live = mi.Bool(active)
    hit = mi.Bool(False)
    while dr.hint(live, label="rcq_camera_surface"):
        si = scene.ray_intersect(r, live)
        met = live & si.is_valid()
        stops = met & ~mi.has_flag(si.bsdf().flags(), mi.BSDFFlags.Null)
        if skip_emitters:
            stops &= si.shape.emitter() == None  # noqa: E711 (a pointer array's test)
        hit |= stops
        live = met & ~stops
        walked = dr.select(live, walked + si.t, walked)
        r = dr.select(live, si.spawn_ray(r.d), r)
    # the stopping ray once more for its full interaction (a loop's state holds no SurfaceInteraction)
    si = scene.ray_intersect(r, hit)
    si.t = si.t + walked
    return _with_wavelengths(si, ray), hit


@dr.syntax
def _walk_lamps(scene, table, ray, active, start):
    """(review303) The camera rays' first opaque surface by volpath's walk through the whole scene where lamps
    are hidden (:data:`LAMPS_IN_MEDIA_STOP`): the current medium follows each medium-transition surface crossed
    (:func:`rcq.march.extent.next_medium`, from ``start``); an area emitter's shape met outside every medium is
    passed (``skip_area_emitters``: the medium kept, so that a lamp's own interior is not entered), one met inside
    a medium stops the ray, as every other opaque surface does (:func:`opaque`: no null lobe, no transmission)."""
    from rcq.march.extent import next_medium

    walked = mi.Float(0.0)
    r = mi.Ray3f(ray.o, ray.d, ray.maxt)
    live = mi.Bool(active)
    hit = mi.Bool(False)
    current = dr.zeros(mi.Int32, dr.width(live)) + mi.Int32(start)
    while dr.hint(live, label="rcq_camera_lamps"):
        si = scene.ray_intersect(r, live)
        met = live & si.is_valid()
        lamp = si.shape.emitter() != None  # noqa: E711 (a pointer array's test)
        stops = met & ~mi.has_flag(si.bsdf().flags(), mi.BSDFFlags.Null | mi.BSDFFlags.Transmission)
        stops &= ~lamp | (current >= 0)
        hit |= stops
        live = met & ~stops
        current = dr.select(live & ~lamp, next_medium(table, si, r.d, current), current)
        walked = dr.select(live, walked + si.t, walked)
        r = dr.select(live, si.spawn_ray(r.d), r)
    si = scene.ray_intersect(r, hit)
    si.t = si.t + walked
    return si, hit


def seen_by_camera(surf: Surfaces, sensor, n: int = 32) -> bool:
    """Whether the sensor's rays through an n x n lattice of its film (and its corners) meet one of the surfaces
    (a probe for the gradient's refusal; a surface seen by no ray of it is taken as unseen)."""
    if sensor is None:
        return True
    u = (dr.arange(mi.Float, n + 1)) / n
    x, y = dr.meshgrid(u, u)
    # (sample_ray_differential, as Mitsuba's own sample_rays calls it: an irradiancemeter implements only that one,
    # and its sample_ray raised "Endpoint::sample_ray(): not implemented!" from every gradient: review293)
    rd, _ = sensor.sample_ray_differential(mi.Float(0.0), mi.Float(0.5), mi.Point2f(x, y), mi.Point2f(0.5, 0.5))
    ray = mi.Ray3f(rd.o, rd.d, rd.maxt, rd.time, rd.wavelengths)
    _, hit = first_surface(surf, ray, True)
    return bool(dr.any(hit))


def stop_distance(si, hit):
    """The camera ray's march ends here: the surface's distance, inf where it meets none."""
    return dr.select(hit, si.t, dr.inf)


def _mis(a, b):
    """Mitsuba's ``direct`` integrator's power heuristic (0 where not finite)."""
    a2 = a * a
    w = a2 / (a2 + b * b)
    return dr.select(dr.isfinite(w), w, 0.0)


def surface_radiance(surf: Surfaces, si, hit, ray, sampler, shadow=None, occluders=None, hide_emitters=False):
    r"""The radiance leaving the surface at ``si`` toward the camera, as ``direct`` estimates it (module
    docstring): the emitter's own radiance (unless ``hide_emitters``), one emitter sample and one BSDF sample
    with MIS. ``shadow(x, w, t_max)``: the media's transmittance along a shadow ray (physical mode; None: 1);
    ``occluders`` (:class:`rcq.march.scatter.Occluders` or None): the surfaces that stop shadow rays. 0 where
    ``hit`` is False; without a sampler the emitter's own radiance alone."""
    from rcq.march.scatter import shadow_visibility

    scene = surf.scene
    # (review307) in a polarized variant every value is taken by its intensity (:func:`_intensity`) and the sum
    # returned as a depolarizer (:func:`_as_spectrum`): the variant renders as its unpolarized twin
    L = dr.zeros(mi.UnpolarizedSpectrum if SURFACE_INTENSITY else mi.Spectrum, dr.width(hit))
    if not hide_emitters:
        em = si.emitter(scene, hit)
        L += dr.select(hit, _intensity(em.eval(si, hit)), 0.0)  # (a null emitter's lanes: 0)
    if sampler is None:
        return _as_spectrum(L)
    ctx = mi.BSDFContext()
    bsdf = si.bsdf(ray)
    x = si.p

    def transmitted(w, dist, active):
        """The shadow ray's weight from the surface along w over dist: its occlusion, the media's T."""
        o = si.spawn_ray(w).o
        far = dist - dr.norm(o - x)
        v = mi.Float(1.0) if occluders is None else shadow_visibility(occluders, o, w, far)
        if shadow is not None:
            # (the march takes no mask: a lane left out walks nothing, its point, direction and length made
            # harmless; an invalid interaction's point is inf, and its march never ended)
            o = dr.select(active, o, mi.Point3f(0.0))
            w = dr.select(active, w, mi.Vector3f(0.0, 0.0, 1.0))
            v = v * shadow(o, w, dr.select(active, far, 0.0))
        return dr.select(active, v, 0.0)

    # emitter sampling (direct.cpp: sample_emitter_direction, bsdf.eval_pdf, the MIS weight unless delta)
    ds, em_w = scene.sample_emitter_direction(si, sampler.next_2d(hit), False, hit)
    on = hit & (ds.pdf != 0.0)
    wo = si.to_local(ds.d)
    val, pdf = bsdf.eval_pdf(ctx, si, wo, on)
    em_w, val = _intensity(em_w), _intensity(val)
    mis = dr.select(ds.delta, 1.0, _mis(ds.pdf, pdf))
    L += dr.select(on, em_w * val * mis * transmitted(ds.d, ds.dist, on), 0.0)
    # BSDF sampling: the emitter it meets (an area light's surface, or the environment where it escapes)
    bs, bsdf_w = bsdf.sample(ctx, si, sampler.next_1d(hit), sampler.next_2d(hit), hit)
    bsdf_w = _intensity(bsdf_w)  # (a Mueller matrix's dr.max > 0 was no mask ray_intersect takes: review307)
    on = hit & (bs.pdf > 0.0) & (dr.max(bsdf_w) > 0.0)
    w = si.to_world(bs.wo)
    r2 = si.spawn_ray(w)
    if surf.alone is not None:
        si2 = surf.alone.ray_intersect(r2, on)
    else:
        si2, _ = _walk_first(scene, mi.Ray3f(r2.o, r2.d, dr.inf, r2.time, r2.wavelengths), on)
    met = on & si2.is_valid()
    em2 = dr.select(met, si2.emitter(scene, met), mi.EmitterPtr(scene.environment()))
    lit = on & (em2 != None)  # noqa: E711 (a pointer array's test)
    ds2 = mi.DirectionSample3f(scene, si2, si)
    L_e = _intensity(em2.eval(si2, lit))
    delta = mi.has_flag(bs.sampled_type, mi.BSDFFlags.Delta)
    pdf_em = dr.select(delta, 0.0, scene.pdf_emitter_direction(si, ds2, lit & ~delta))
    dist = dr.select(met, si2.t, dr.inf)
    L += dr.select(lit, bsdf_w * L_e * _mis(bs.pdf, pdf_em) * transmitted(w, dist + dr.norm(r2.o - x), lit), 0.0)
    return _as_spectrum(dr.select(hit, L, 0.0))


#: (review307) in a polarized variant the surface's light is computed on intensities (a Mueller matrix's first
#: element: the unpolarized twin's value, which README promises) and returned as a depolarizer; False: the Mueller
#: matrices as Mitsuba returns them (the code before: ``llvm_ad_mono_polarized`` and ``llvm_ad_spectral_polarized``
#: raised ``ray_intersect(): incompatible function arguments`` with any opaque surface drawn). Unpolarized variants
#: take the same values either way (``mi.unpolarized_spectrum`` returns its argument there)
SURFACE_INTENSITY = True


def _intensity(value):
    """A BSDF's or an emitter's value by its intensity (:data:`SURFACE_INTENSITY`; polarized variants alone)."""
    return mi.unpolarized_spectrum(value) if SURFACE_INTENSITY and mi.is_polarized else value


def _as_spectrum(L):
    """The variant's ``mi.Spectrum`` of an intensity (a depolarizer in a polarized variant)."""
    return mi.depolarizer(L) if SURFACE_INTENSITY and mi.is_polarized else L
