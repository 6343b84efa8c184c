"""What made a stored render: a key of everything that defines the image.

A stored render (a sweep's image, a study's section, a comparison) records
:func:`render_key`: the scene file's content and the content of every file it
loads, the ``-D`` values, the film size, spp, seed, variant, the integrator's
resolved options and rcq's version. A resume keeps a stored result only when
its key equals the key of what would be rendered now; :func:`differences`
says which parts changed.
"""

from __future__ import annotations

import hashlib
import json
import os


def file_digest(path: str) -> str:
    """SHA-256 of a file's content ("missing" if it cannot be read)."""
    h = hashlib.sha256()
    try:
        with open(path, "rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                h.update(chunk)
    except OSError:
        return "missing"
    return h.hexdigest()


def integrator_key(integrator) -> str:
    """The integrator's resolved options: raycast's option key, else Mitsuba's description of it."""
    renderer = getattr(integrator, "renderer", None)
    if renderer is not None:
        return renderer.options.key()
    return str(integrator)


def render_key(scene_path: str, scene, defines: dict, *, spp=None, seed: int = 0, integrator=None,
               extra: dict | None = None) -> dict:
    """The key of one render of ``scene`` (loaded from ``scene_path`` with ``defines``)."""
    import mitsuba as mi

    import rcq
    from rcq.io.scene import scene_files

    sensor = scene.sensors()[0]
    size = [int(x) for x in sensor.film().crop_size()]
    folder = os.path.dirname(os.path.abspath(scene_path))
    files = {os.path.relpath(f, folder): file_digest(f) for f in scene_files(scene_path, defines)}
    key = {
        "rcq": rcq.__version__,
        "scene": os.path.basename(scene_path),
        "scene_sha256": file_digest(scene_path),
        "files": files,
        "defines": {k: str(v) for k, v in sorted(defines.items())},
        "film": size,
        "spp": int(spp) if spp else int(sensor.sampler().sample_count()),
        "seed": int(seed),
        "variant": mi.variant(),
        "integrator": integrator_key(integrator if integrator is not None else scene.integrator()),
    }
    if extra:
        key["extra"] = extra
    return json.loads(json.dumps(key, default=str))  # what a JSON round trip gives, to compare equal


def digest(key: dict) -> str:
    return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]


def differences(old: dict | None, new: dict) -> list[str]:
    """The parts of ``new`` that ``old`` lacks or holds otherwise (["no key"] for a record without one)."""
    if not old:
        return ["no key"]
    out = []
    for k in sorted(set(old) | set(new)):
        if old.get(k) != new.get(k):
            if k == "files" and isinstance(old.get(k), dict) and isinstance(new.get(k), dict):
                changed = sorted(f for f in set(old[k]) | set(new[k]) if old[k].get(f) != new[k].get(f))
                out.append("file " + ", ".join(changed))
            else:
                out.append({"scene_sha256": "scene file", "integrator": "integrator options"}.get(k, k))
    return out
