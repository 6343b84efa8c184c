"""review147: a review of the session's merges into the library (reviews 138, 139, 141, 143, 144).

Each test names what a user does, what happened before the fix and what happens now.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from rcq.errors import OptionError

DATA = "medium_shape.interior_medium.sigma_t.data"


def _absorbing_cube():
    """review139's sphere holding an absorbing medium (an 8^3 grid turned in it, 16^2, 1 spp): physical mode's data
    gradient goes by the replay by cells, its packet flush not paying at this size (``packed_cells`` None)."""
    from tests.test_review139 import _sphere_scene

    return _sphere_scene()[0]


def _data_gradient(scene) -> np.ndarray:
    params = mi.traverse(scene)
    dr.enable_grad(params[DATA])
    params.update()
    try:
        img = mi.render(scene, params, seed=1)
        dr.backward(dr.sum(img, axis=None))
        return np.array(dr.grad(params[DATA]), np.float64).ravel()
    finally:
        dr.disable_grad(params[DATA])
        params.update()


def _refusal(scene) -> str:
    """The message of the OptionError the data gradient raises (mi.render's op may wrap it in a RuntimeError)."""
    with pytest.raises((OptionError, RuntimeError)) as info:
        _data_gradient(scene)
    exc = info.value
    while not isinstance(exc, OptionError) and exc.__cause__ is not None:
        exc = exc.__cause__
    assert isinstance(exc, OptionError), info.value
    return str(exc)


# slow tier (session 36): five of the ten; the default run keeps each wrong brick once, both flush settings in
# turn: in [3-None], [0-True], [4.0-None], [True-True] and [4-None]
@pytest.mark.parametrize("brick, packed", [
    (3, None),
    pytest.param(3, True, marks=pytest.mark.slow),
    pytest.param(0, None, marks=pytest.mark.slow),
    (0, True),
    (4.0, None),
    pytest.param(4.0, True, marks=pytest.mark.slow),
    pytest.param(True, None, marks=pytest.mark.slow),
    (True, True),
    ("4", None),
    pytest.param("4", True, marks=pytest.mark.slow)])
def test_a_wrong_cell_brick_is_refused_naming_it_whatever_the_grid(brick, packed):
    """A user (or a benchmark) sets ``VolumeRenderer.cell_brick`` to something other than None or a power of two
    and differentiates a small grid's data. Before: on an 8^3 grid the packet flush does not pay
    (``packed_cells`` None), so the value was never looked at and the gradient came silently by rows (3, 0, True
    all "worked"; True was taken as bricks of 1); a grid where the packet pays, or ``packed_cells`` True, refused 3
    with "CellBricks: brick must be a power of two (got 3)", naming no setting the user knows, and took 0 as rows.
    Now every replay by cells refuses it, naming ``VolumeRenderer.cell_brick`` and what is allowed (the allowed
    values: the next test)."""
    scene = _absorbing_cube()
    R = scene.integrator().renderer
    R.packed_cells = packed
    R.cell_brick = brick
    said = _refusal(scene)
    assert "VolumeRenderer.cell_brick" in said and "None" in said and "power of two" in said, said
    assert repr(brick) in said, said


def test_cell_brick_none_and_powers_of_two_give_the_rows_gradient(one_thread):
    """The allowed values (the check above refuses none of them): None (rows) and bricks of 1, 2, 4, 8 with the
    packet flush forced give the same data gradient (one thread: the same sums, which tests/test_review139.py finds
    equal bit for bit; asserted here to 1e-6 of the largest entry)."""
    scene = _absorbing_cube()
    R = scene.integrator().renderer
    R.packed_cells = True
    out = {}
    for brick in (None, 1, 2, 4, 8):
        R.cell_brick = brick
        out[brick] = _data_gradient(scene)
    assert np.abs(out[None]).max() > 1e-3
    for brick in (1, 2, 4, 8):
        assert np.abs(out[brick] - out[None]).max() <= 1e-6 * np.abs(out[None]).max(), brick


def test_cell_bricks_too_large_for_32_bit_indices_say_what_to_set():
    """A user forces the packet flush (``VolumeRenderer.packed_cells = True``) on an 820^3 grid: its bricks of 4 hold
    824^3 places, 8 floats each, 4.47 G floats, beyond 32-bit indices (2^32 = 4.29 G). Before: "CellBricks: the
    grid's packed corner array has more floats than 32-bit indices reach", naming no setting. Now the message names
    the grid, the places and ``VolumeRenderer.packed_cells`` with the values that avoid it (None or False). (The rows
    object is a stand-in: the check comes before anything is read from it.)"""
    from types import SimpleNamespace

    from rcq.volume.packed import CellBricks

    rows = SimpleNamespace(format="float32", wrap="clamp", filter="trilinear", res=(820, 820, 820))
    with pytest.raises(OptionError) as info:
        CellBricks(rows, 4)
    said = str(info.value)
    assert 8 * 824**3 >= 2**32  # (the case is beyond the indices)
    for what in ("820x820x820", str(824**3), "VolumeRenderer.packed_cells", "None", "False"):
        assert what in said, (what, said)
