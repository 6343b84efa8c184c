"""Scenes for the environment's single scattering and the shadow exits (tests only)."""

import mitsuba as mi
import numpy as np

from tests.conftest import scene_path

#: the grid fills [-1, 1]^3 (data/absorb.vol: smooth blobs, nonzero inside)
GRID_TO_WORLD = mi.ScalarTransform4f().translate([-1, -1, -1]).scale(2)


def envmap_exr(path, seed=3, w=32, h=16):
    """A small non-uniform environment map: a bright warm patch in the upper sky over a dim
    gradient (so that importance sampling matters), written as an RGB EXR."""
    rng = np.random.default_rng(seed)
    v, u = np.mgrid[0:h, 0:w]
    img = np.empty((h, w, 3), np.float32)
    base = 0.05 + 0.1 * (1 - v / (h - 1))[..., None] * np.array([0.6, 0.8, 1.0])
    img[:] = base
    patch = ((u - 9) ** 2 + (v - 4) ** 2) < 10
    img[patch] = np.array([4.0, 3.2, 2.2], np.float32)
    img += rng.uniform(0, 0.02, img.shape).astype(np.float32)
    mi.util.write_bitmap(str(path), mi.Bitmap(img), write_async=False)
    return str(path)


def scene(integrator, *, env=("constant", 0.2), shape="cube", directional=True, res=16, albedo=0.8, g=0.3,
          scale=6.0, spp=1, grid_to_world=None, data=None, mesh=None, point=None):
    """The scatter.xml blobs (``scale``, HG ``g``, ``albedo``) in ``shape`` (``cube``: the grid's box;
    ``sphere``: radius 0.8 inside the grid; ``mesh``: the obj file ``mesh``), lit by an optional
    directional light, a point light at ``point`` and ``env``: None, ("constant", radiance) or
    ("envmap", filename). ``data`` (Z, Y, X) replaces the blobs, ``grid_to_world`` the grid's placement."""
    d = {
        "type": "scene",
        "integrator": integrator,
        "sensor": {
            "type": "perspective", "fov": 40,
            "to_world": mi.ScalarTransform4f().look_at(origin=[0.9, 1.1, 3.4], target=[0, 0, 0], up=[0, 1, 0]),
            "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}},
            "sampler": {"type": "independent", "sample_count": spp},
        },
    }
    medium = {
        "type": "heterogeneous", "albedo": albedo, "scale": scale,
        "phase": {"type": "hg", "g": g} if g else {"type": "isotropic"},
        "sigma_t": {"type": "gridvolume", "filename": scene_path("data/absorb.vol"),
                    "to_world": GRID_TO_WORLD if grid_to_world is None else grid_to_world},
    }
    if data is not None:
        medium["sigma_t"] = {"type": "gridvolume", "data": mi.TensorXf(np.asarray(data, np.float32)[..., None]),
                             "to_world": medium["sigma_t"]["to_world"]}
    if shape == "cube":
        d["medium_shape"] = {"type": "cube", "bsdf": {"type": "null"}, "interior": medium}
    elif shape == "sphere":
        d["medium_shape"] = {"type": "sphere", "radius": 0.8, "bsdf": {"type": "null"}, "interior": medium}
    elif shape == "mesh":
        d["medium_shape"] = {"type": "obj", "filename": mesh, "bsdf": {"type": "null"}, "interior": medium}
    else:
        raise ValueError(shape)
    if point is not None:
        d["lamp"] = {"type": "point", "position": list(point), "intensity": {"type": "rgb", "value": [4.0, 4.0, 4.0]}}
    if directional:
        d["sun"] = {"type": "directional", "direction": [-0.5, -1, -0.3],
                    "irradiance": {"type": "rgb", "value": [3.0, 2.8, 2.5]}}
    if env is not None:
        kind, value = env
        if kind == "constant":
            d["env"] = {"type": "constant", "radiance": {"type": "rgb", "value": value}}
        else:
            d["env"] = {"type": "envmap", "filename": value}
    return d
