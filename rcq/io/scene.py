"""Loading and rendering scenes from Python, with clear errors.

``mi.load_file`` and ``mi.render`` wrap errors raised inside plugins into
long ``RuntimeError`` texts; these helpers check first and raise rcq's own
errors (:class:`~rcq.errors.SceneError`, :class:`~rcq.errors.OptionError`).
"""

from __future__ import annotations

import os

import mitsuba as mi
import numpy as np

from rcq.errors import OptionError, SceneError


def _unwrap(exc: Exception) -> Exception:
    text = str(exc)
    for cls in (OptionError, SceneError):
        marker = cls.__name__ + ": "
        if marker in text:
            return cls(text.rsplit(marker, 1)[1].strip().splitlines()[0])
    return exc


def volume_files(path: str, defaults: dict) -> list[str]:
    """The ``.vol`` files a scene names (``<string name="filename">`` inside a
    ``<volume>``), with ``$name`` filled from ``defaults`` and the file's
    ``<default>``s, resolved against the scene's folder."""
    import re
    import xml.etree.ElementTree as ET

    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise SceneError(f"scene file {path!r} is not valid XML: {exc}") from None
    values = {d.get("name"): d.get("value") for d in root.iter("default")}
    values.update({k: str(v) for k, v in defaults.items()})
    out = []
    for vol in root.iter("volume"):
        for s in vol.iter("string"):
            if s.get("name") == "filename":
                name = re.sub(r"\$(\w+)", lambda m: values.get(m.group(1), m.group(0)), s.get("value", ""))
                full = name if os.path.isabs(name) else os.path.join(os.path.dirname(os.path.abspath(path)), name)
                if full.endswith(".vol"):
                    out.append(full)
    return out


def load_scene(path: str, **defaults):
    """``mi.load_file`` with checks first (the file, its ``.vol`` grids) and clean errors."""
    from rcq.io.volfile import check_vol

    if not os.path.isfile(path):
        raise SceneError(f"scene file {path!r} does not exist")
    for vol in volume_files(path, defaults):
        check_vol(vol)
    try:
        return mi.load_file(path, **{k: str(v) for k, v in defaults.items()})
    except RuntimeError as exc:
        ours = _unwrap(exc)
        if ours is exc:
            raise
        raise ours from exc


def render(scene, *, integrator=None, spp=None, seed=0, sensor=0) -> np.ndarray:
    """Render to a float32 (H, W, C) array; raycast scenes are checked first."""
    integ = integrator if integrator is not None else scene.integrator()
    renderer = getattr(integ, "renderer", None)
    if renderer is not None:
        renderer.check(scene)  # raises SceneError before any kernel is traced
    film = scene.sensors()[sensor].film()
    size = film.crop_size()
    if size[0] == 0 or size[1] == 0:
        raise OptionError(f"image size must be positive (got {size[0]}x{size[1]})")
    kw = {"spp": int(spp)} if spp else {}
    img = mi.render(scene, integrator=integ, seed=seed, sensor=sensor, **kw)
    return np.array(img, dtype=np.float32)
