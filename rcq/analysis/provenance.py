"""What made a stored render: a key of everything that defines the image.

A stored render (a sweep's image, a study's section, a comparison) records
:func:`render_key`: the scene file's content and the content of every file it
loads, the ``-D`` values, the film size, spp, seed, variant, the integrator's
resolved options and rcq's version with a digest of its code. A resume keeps a stored result only when
its key equals the key of what would be rendered now; :func:`differences`
says which parts changed.
"""

from __future__ import annotations

import functools
import hashlib
import importlib
import json
import os

#: digests of files by what ``os.stat`` says of them (device, inode, size, mtime, ctime): each file the run's
#: renders load is hashed once (review39: a sweep hashed its data at the start and in every render's key, 1 to
#: 4.5 s a GB each time: 101 hashes in a 100-render sweep). Any write changes the ctime, which no tool
#: can set back, and a replaced file is another inode; a file changed within the last second is not kept
#: (the clock behind the times is coarse).
_DIGESTS: dict = {}

#: how recent a change keeps a file's digest out of :data:`_DIGESTS`
RECENT_NS = 1_000_000_000


def _hash_file(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def file_digest(path: str) -> str:
    """SHA-256 of a file's content ("missing" if it cannot be read); a file unchanged since this process
    hashed it is not read again (:data:`_DIGESTS`)."""
    import stat
    import time

    try:
        st = os.stat(path)
        seen = (st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns)
        if seen in _DIGESTS:
            return _DIGESTS[seen]
        sha = _hash_file(path)
        after = os.stat(path)
    except OSError:
        return "missing"
    if (stat.S_ISREG(st.st_mode) and seen == (after.st_dev, after.st_ino, after.st_size, after.st_mtime_ns,
                                              after.st_ctime_ns)
            and time.time_ns() - max(st.st_mtime_ns, st.st_ctime_ns) > RECENT_NS):
        _DIGESTS[seen] = sha
    return sha


@functools.cache
def code_version() -> str:
    """rcq's version and a digest of its installed source (plugins and bundled scenes included): a
    change of the code without a new version number still tells stored results apart."""
    import rcq

    h = hashlib.sha256()
    root = os.path.dirname(os.path.abspath(rcq.__file__))
    roots = [root] + [os.path.dirname(os.path.abspath(importlib.import_module(m).__file__))
                      for m in ("rcq.plugins", "rcq.scenes")]
    for base in sorted(set(roots)):
        for folder, dirs, files in os.walk(base):
            dirs.sort()
            for name in sorted(files):
                if name.endswith((".py", ".xml", ".json")):
                    path = os.path.join(folder, name)
                    h.update(os.path.relpath(path, base).encode())
                    h.update(file_digest(path).encode())
    return f"{rcq.__version__}+{h.hexdigest()[:12]}"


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

    from rcq.io.scene import scene_files

    sensor = scene.sensors()[0]
    size = [int(x) for x in sensor.film().crop_size()]
    folder = os.path.dirname(os.path.abspath(scene_path))
    files = {os.path.relpath(f, folder): file_digest(f) for f in scene_files(scene_path, defines)}
    key = {
        "rcq": code_version(),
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


def said_changes(old: dict | None, new: dict) -> str:
    """What changed from key ``old`` to ``new``, as a person says it: ``"file a.vol, samples changed"``
    (:func:`differences`, then "changed"), and where the files the key names are others, which ones:
    ``"the scene changed: sphere.xml instead of cylinder.xml"`` (the scene: a key's own ``scene`` where it has
    one, else the first file of each key, a study's), ``"it reads b.vol now, not a.vol"``. Before
    (review230), a study rerun on another scene said "redone: file cylinder.xml, sphere.xml changed", as
    if two files had changed."""
    of, nf = (old or {}).get("files"), (new or {}).get("files")
    if not old or not isinstance(of, dict) or not isinstance(nf, dict):
        return ", ".join(differences(old, new)) + " changed"
    gone, added = [f for f in of if f not in nf], [f for f in nf if f not in of]
    if not gone and not added:
        return ", ".join(differences(old, new)) + " changed"
    both = lambda files: {f: v for f, v in files.items() if f in of and f in nf}  # noqa: E731
    rest = differences(dict(old, files=both(of)), dict(new, files=both(nf)))
    parts = []
    if "scene" in old or "scene" in new:  # a key naming its scene apart from the files it reads (render_key)
        if old.get("scene") != new.get("scene"):
            parts.append(f"the scene changed: {os.path.basename(str(new.get('scene')))} instead of "
                         f"{os.path.basename(str(old.get('scene')))}")
            rest = [r for r in rest if r not in ("scene", "scene file")]
    elif gone and added and next(iter(of)) == gone[0] and next(iter(nf)) == added[0]:  # a study's: the first file
        parts.append(f"the scene changed: {added[0]} instead of {gone[0]}")
        gone, added = gone[1:], added[1:]
        rest = [r for r in rest if r not in ("scene", "scene file")]
    if added and gone:
        parts.append(f"it reads {', '.join(added)} now, not {', '.join(gone)}")
    elif added:
        parts.append(f"it reads {', '.join(added)} now too")
    elif gone:
        parts.append(f"it no longer reads {', '.join(gone)}")
    if rest:
        parts.append(", ".join(rest) + " changed")
    return "; ".join(parts)
