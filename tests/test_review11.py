r"""A user's review with their own volume data and their own choice of how to ray-cast it: awkward values
(Hounsfield units, constant grids, one voxel, magnitudes of 1e30 and 1e-30, integer dtypes), every
``data_format``, ``error_target``, extreme rates and bit counts, anisotropic spacing and the ``rcq bits`` /
``rcq precision`` recommendations. Each test's docstring says what the user did, what happened before and
what happens now, with the numbers measured."""

from __future__ import annotations

import mitsuba as mi
import numpy as np
import pytest

from rcq.errors import OptionError
from tests.conftest import grid_scene


def _blob(n=16):
    z, y, x = np.mgrid[0:n, 0:n, 0:n] / (n - 1)
    return np.exp(-((x - .4) ** 2 + (y - .5) ** 2 + (z - .6) ** 2) / 0.06)


def _render(data, integrator, **kw):
    d = grid_scene(data, integrator={"type": "raycast", **integrator}, env=[1, 1, 1], **kw)
    return np.array(mi.render(mi.load_dict(d), spp=1))


def test_float16_storage_of_a_grid_below_its_normal_range_is_refused_by_name():
    """A user's extinction grid is in small units (a blob peaking at 9.8e-31, ``scale`` 3e30: the same optical
    depth as a peak of 1 at scale 3) and they store it as ``data_format="float16"`` to halve the memory. The
    image was the environment alone (mean 1.0 against float32's 0.382; max difference 0.907), with no word:
    every value lies below float16's smallest subnormal (6e-8) and was stored as 0. float16's stated error
    (11 significant bits) holds for a grid only where its largest magnitude is a normal half (2^-14 = 6.1e-5
    or more): below it the subnormals' fixed spacing 2^-24 is coarser than 2^-11 of the largest value. Now
    such a grid is refused, as one above 65504 is, naming its largest value and what to use instead; a
    grid just above the bound (peak 1e-4, scale 3e4) renders within float16's error of float32 (measured
    max difference 3.3e-4; the bound, 2^-11 of the peak's optical depth over the box's depth of 2, is
    2.9e-3)."""
    b = _blob()
    ref = _render(b, {}, scale=3.0)
    assert abs(ref.mean() - 0.382) < 0.01
    with pytest.raises(Exception) as info:
        _render(b * 1e-30, {"data_format": "float16"}, scale=3e30)
    err = info.value if isinstance(info.value, OptionError) else info.value.__cause__
    assert isinstance(err, OptionError), info.value
    assert "float16" in str(err) and "9.81652e-31" in str(err) and "float32" in str(err), str(err)
    ok = _render(b * 1e-4, {"data_format": "float16"}, scale=3e4)
    assert np.abs(ok - ref).max() < 2.0**-11 * 3.0 * 2
