"""review94: ``rcq compare``'s estimate of volpath's null collisions before it renders: ``old`` (every pixel
centre's camera ray, :func:`rcq.analysis.collisions.expected_null_collisions`, as compare ran it before) against
``new`` (:func:`rcq.analysis.collisions.sampled_null_collisions` with compare's thresholds 100 and 1000: a
stratified sample of at most 4096 rays), alternated in one process, on absorb.xml (and at scale 1000: a NOTE's
250 a path), scatter.xml and a user's scene (a sphere holding a 48^3 grid whose box is rotated 30 degrees), at
each resolution given. Prints each one's seconds, their ratio, and the means over the medium's pixels, film
sums and peaks of both.

    PYTHONPATH=. python benchmarks/review94_collision_estimate.py [--variant llvm_ad_rgb] [res ...]
"""

import sys
import time

import numpy as np
from common import variant_from_argv

import rcq

rcq.set_variant(variant_from_argv())
import mitsuba as mi  # noqa: E402

import rcq.scenes  # noqa: E402
from rcq.analysis.collisions import expected_null_collisions, sampled_null_collisions  # noqa: E402
from rcq.analysis.compare import NULL_COLLISIONS_REFUSED, NULL_COLLISIONS_SLOW, medium_pixels  # noqa: E402
from rcq.io.scene import load_scene_with  # noqa: E402

T = mi.ScalarTransform4f
TH = (NULL_COLLISIONS_SLOW, NULL_COLLISIONS_REFUSED)


def user(res, scale=50.0):
    """A sphere of null BSDF holding a 48^3 grid (a Gaussian blob on 10 % noise), its box rotated."""
    rng = np.random.default_rng(1)
    z, y, x = np.mgrid[0:48, 0:48, 0:48] / 47.0
    g = np.exp(-((x - .5) ** 2 + (y - .5) ** 2 + (z - .5) ** 2) / 0.05) + 0.1 * rng.random((48, 48, 48))
    return mi.load_dict({
        "type": "scene", "integrator": {"type": "raycast"},
        "sensor": {"type": "perspective", "fov": 35,
                   "to_world": T().look_at(origin=[0.5, 1.0, 3.5], target=[0, 0, 0], up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}}},
        "emitter": {"type": "constant"},
        "ball": {"type": "sphere", "bsdf": {"type": "null"}, "interior": {
            "type": "heterogeneous", "scale": scale, "albedo": 0.6,
            "sigma_t": {"type": "gridvolume", "data": mi.TensorXf(g.astype(np.float32)[..., None]), "accel": False,
                        "to_world": T().rotate([1, 1, 0], 30).translate([-1, -1, -1]).scale(2)}}}})


for res in [int(a) for a in sys.argv[1:] if a.isdigit()] or [128, 256]:
    for name in ["absorb.xml", "scatter.xml", "user", "absorb.xml scale=1000"]:
        file, _, scale = name.partition(" scale=")
        sc = user(res) if name == "user" else load_scene_with(rcq.scenes.path(file), {"res": str(res),
                                                                                      "scale": scale or "6"})
        grids = mi.load_dict({"type": "raycast"}).renderer.grids(sc)
        mask = medium_pixels(sc)
        for rep in range(1 if res >= 512 else 2):
            t = time.perf_counter()
            n = expected_null_collisions(sc, grids)
            t_old = time.perf_counter() - t
            t = time.perf_counter()
            e = sampled_null_collisions(sc, grids, mask, TH)
            t_new = time.perf_counter() - t
            m_old = float(n[mask].mean())
            print(f"{name} {res}^2 rep{rep}: old {t_old:.2f} s new {t_new:.3f} s ratio {t_old / t_new:.1f}x | mean "
                  f"old {m_old:.5g} new {e['mean']:.5g} (se {e['se']:.2g}, {100 * (e['mean'] / m_old - 1):+.2f} %) "
                  f"sum old {n.sum():.5g} new {e['sum']:.5g} ({100 * (e['sum'] / n.sum() - 1):+.2f} %) peak "
                  f"{n.max():.4g}/{e['peak']:.4g} rays {e['followed']} of {e['of']}{' exact' if e['exact'] else ''}",
                  flush=True)
